"""Real robot arms from the installed ``example-robot-data`` package, loaded unedited.

The pip package ``example-robot-data`` (the ``robots`` extra: ``pip install "torch_aif[robots]"``)
has no Python module: its URDFs and meshes are data files under
``<prefix>/cmeel.prefix/share/example-robot-data/robots/``. :func:`zoo_urdf` finds them through
the distribution's file list (:func:`importlib.metadata.files`), so nothing is copied into this
repository and no site-packages path is hard-coded.

Each :data:`ZOO` entry holds the URDF path relative to that ``robots/`` folder and the
:meth:`~torch_aif.robot.Arm.from_urdf` defaults for the robot (``ee_link``, ``locked_joints``).
"""
from __future__ import annotations

import importlib.metadata
import os
from dataclasses import dataclass, field

__all__ = ["ZOO", "ZooEntry", "ZooError", "zoo_names", "zoo_urdf", "load_zoo_arm"]

DISTRIBUTION = "example-robot-data"
_ROBOTS_DIR = "share/example-robot-data/robots/"  # inside the distribution's cmeel.prefix/


class ZooError(LookupError):
    """An unknown zoo name, or ``example-robot-data`` not installed / missing the file."""


@dataclass(frozen=True)
class ZooEntry:
    """One robot: ``urdf`` relative to ``example-robot-data/robots/``, and the Arm defaults."""
    urdf: str
    ee_link: str | None = None
    locked_joints: dict = field(default_factory=dict)
    note: str = ""


#: name -> ZooEntry. Every entry loads with ``load_zoo_arm(name)`` (tests/robot/test_robot_zoo.py).
ZOO: dict = {
    "panda": ZooEntry("panda_description/urdf/panda.urdf", "panda_hand",
                      note="Franka Panda, 7 DOF; the two finger joints are locked at 0"),
    "ur3": ZooEntry("ur_description/urdf/ur3_robot.urdf", "tool0", note="Universal Robots UR3, 6 DOF"),
    "ur5": ZooEntry("ur_description/urdf/ur5_robot.urdf", "tool0", note="Universal Robots UR5, 6 DOF"),
    "ur10": ZooEntry("ur_description/urdf/ur10_robot.urdf", "tool0", note="Universal Robots UR10, 6 DOF"),
    "double_pendulum": ZooEntry("double_pendulum_description/urdf/double_pendulum.urdf",
                                note="2 DOF; its lower == upper == 0 limits read as unlimited"),
    "kinova": ZooEntry("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector",
                       note="Kinova Jaco j2s6s200, 6 DOF (3 continuous joints)"),
    "z1": ZooEntry("z1_description/urdf/z1.urdf", "gripperStator",
                   note="Unitree Z1, 6 DOF; the gripper joint is locked at 0"),
    "so100": ZooEntry("so_arm_description/urdf/so100.urdf", "gripper",
                      note="SO-100, 5 DOF; the jaw joint is locked at 0"),
    "xarm7": ZooEntry("xarm_description/urdf/xarm7.urdf", "link_eef", note="UFactory xArm7, 7 DOF"),
}


def zoo_names() -> list:
    """Sorted names of :data:`ZOO`."""
    return sorted(ZOO)


def _entry(name: str) -> ZooEntry:
    if name not in ZOO:
        raise ZooError(f"unknown zoo robot {name!r}; known: {', '.join(zoo_names())}")
    return ZOO[name]


def zoo_urdf(name: str) -> str:
    """Absolute path (str) of robot ``name``'s URDF inside the installed ``example-robot-data``.

    Raises:
        ZooError: ``name`` not in :data:`ZOO` (the message lists the known names); the package
            not installed (the message says ``pip install "torch_aif[robots]"``); the file not
            in the installed version.
    """
    entry = _entry(name)
    try:
        dist = importlib.metadata.distribution(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        raise ZooError(f"zoo robot {name!r} needs the {DISTRIBUTION!r} package: "
                       'pip install "torch_aif[robots]"') from None
    suffix = _ROBOTS_DIR + entry.urdf
    candidates = [f for f in (dist.files or []) if str(f).replace(os.sep, "/").endswith(suffix)]
    if candidates:
        path = str(dist.locate_file(candidates[0]))
    else:  # no RECORD file list: try the cmeel layout directly
        path = str(dist.locate_file("cmeel.prefix/" + suffix))
    if not os.path.isfile(path):
        raise ZooError(f"zoo robot {name!r}: {entry.urdf} is not in the installed {DISTRIBUTION} "
                       f"{dist.version}; try pip install -U \"torch_aif[robots]\"")
    return os.path.abspath(path)


def load_zoo_arm(name: str, **kw):
    """``Arm.from_urdf(zoo_urdf(name), **defaults)`` with the entry's ``ee_link`` and
    ``locked_joints`` as defaults; ``kw`` (``ee_link``, ``locked_joints``, ``dtype``, ``device``,
    ``gravity``) overrides them."""
    from .arm import Arm

    entry = _entry(name)
    args = {"ee_link": entry.ee_link, "locked_joints": dict(entry.locked_joints)}
    args.update(kw)
    return Arm.from_urdf(zoo_urdf(name), **args)
