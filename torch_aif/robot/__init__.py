"""The body: URDF arm, rigid-body dynamics (RNEA / CRBA / Eq. 22) and a pinhole camera.

``DEFAULT_URDF`` is the path of the shipped 2-DOF arm (shoulder yaw + shoulder pitch with a
lateral shoulder offset) and its fixed camera frame ``camera_optical_frame``; see
``assets/arm2dof.urdf`` for its parameters and :func:`default_camera` for the intrinsics.
Real arms (Panda, UR3/5/10, ...) come from the optional ``example-robot-data`` package through
:func:`load_zoo_arm` (:mod:`torch_aif.robot.zoo`).
"""
from pathlib import Path

from .arm import Arm
from .camera import (DEFAULT_CAMERA_FRAME, DEFAULT_INTRINSICS, PinholeCamera, auto_camera, camera_summary,
                     default_camera, workspace_visibility)
from .urdf import URDFError, URDFWarning
from .zoo import ZOO, ZooError, load_zoo_arm, zoo_names, zoo_urdf

#: Path (str) of the default robot shipped with the package.
DEFAULT_URDF = str(Path(__file__).resolve().parent / "assets" / "arm2dof.urdf")

__all__ = ["Arm", "PinholeCamera", "DEFAULT_URDF", "URDFError", "URDFWarning", "default_camera",
           "DEFAULT_CAMERA_FRAME", "DEFAULT_INTRINSICS", "ZOO", "ZooError", "load_zoo_arm",
           "zoo_names", "zoo_urdf", "auto_camera", "camera_summary", "workspace_visibility"]
