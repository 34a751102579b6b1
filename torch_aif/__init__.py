"""torch_aif: active inference on robots whose body models are learned online.

Layout (imports point one way: experiments -> inference, learners, sim -> robot):

* :mod:`torch_aif.robot`       the body: URDF, kinematics, rigid-body dynamics, camera
* :mod:`torch_aif.sim`         the world: batched simulator, integrators, noise, Matsuoka exploration
* :mod:`torch_aif.learners`    predictors behind one interface, replay buffer, analytic ground truth
* :mod:`torch_aif.inference`   free energy, belief and action updates, goals, the agent facade
* :mod:`torch_aif.experiments` configs, logging, checkpoints, figures shared by ``train/`` scripts
"""
__version__ = "0.1.0"


def _default_mujoco_gl() -> None:
    """MuJoCo picks its OpenGL backend once, when it is first imported (pytorch-kinematics imports
    it too), from ``MUJOCO_GL``. Unless the user chose one, use EGL (headless offscreen rendering,
    no display needed) when ``libEGL`` is present; otherwise leave MuJoCo's default, and the MuJoCo
    world's renderer says what to install or set (:mod:`torch_aif.sim.mujoco_world`)."""
    import ctypes.util
    import os
    import sys
    global _MUJOCO_GL_LATE
    if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"
        _MUJOCO_GL_LATE = "mujoco" in sys.modules  # imported before us: it chose without EGL


_MUJOCO_GL_LATE = False


_default_mujoco_gl()
