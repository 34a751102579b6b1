"""The shared base of the learners that are given the robot's kinematics (``inertial``,
``projective``): a copy of the arm that keeps its kinematic tree and drops what they learn, and
estimates that stay float64 whatever the module's dtype."""
from __future__ import annotations

import copy

import torch

from .base import Predictor

#: the Arm buffers that describe the body's inertia and friction (zeroed in the kinematics copy)
BODY_BUFFERS = ("body_mass", "body_first_moment", "body_inertia", "_base_mass", "_base_first_moment",
                "_base_inertia", "damping")


def kinematics_copy(arm):
    """A deep copy of ``arm`` with every inertial parameter and the damping set to zero: its
    kinematics (joint axes, frames, limits, gravity) are the arm's, its body is nobody's."""
    kin = copy.deepcopy(arm)
    with torch.no_grad():
        for name in BODY_BUFFERS:
            getattr(kin, name).zero_()
    return kin


class KinematicPredictor(Predictor):
    """A :class:`Predictor` built on ``arm``'s kinematics (``self.kinematics``, a
    :func:`kinematics_copy`). The buffers named in ``FLOAT64_BUFFERS`` (the estimate and its
    normal equations) stay float64 through ``.to(dtype)``."""

    @classmethod
    def joints_of(cls, arm, required: str) -> int:
        """``arm.n_dof``, or a one-line TypeError if ``arm`` is not an Arm with method ``required``
        (call it before ``__init__``: the feature sizes depend on it)."""
        n = getattr(arm, "n_dof", None)
        if not isinstance(n, int) or not hasattr(arm, required):
            raise TypeError(f"{cls.__name__} needs a torch_aif.robot.Arm, got {type(arm).__name__}")
        return n

    def __init__(self, arm, in_features: int, out_features: int):
        super().__init__(in_features, out_features)
        self.n = int(arm.n_dof)
        self.kinematics = kinematics_copy(arm)

    def _apply(self, fn, *args, **kwargs):
        super()._apply(fn, *args, **kwargs)
        self._restore_float64()
        return self
