"""URDF reading for :mod:`torch_aif.robot`: our own parse of joints, limits, damping and inertias.

pytorch-kinematics builds the kinematic chain (used for forward kinematics), but it drops the
``<inertial>`` blocks and ``<dynamics damping=...>`` and keeps offsets in float32. This module
parses the file itself with :mod:`xml.etree.ElementTree`, in float64, validates it, and extracts
the serial chain that the rigid-body dynamics of :mod:`torch_aif.robot.arm` runs on.

CONVENTIONS
-----------
* ``T_a_b`` is the 4x4 pose of frame ``b`` in frame ``a`` (``p_a = T_a_b @ p_b``).
* URDF ``rpy`` are fixed-axis roll, pitch, yaw: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* A joint's frame is its child link's frame at ``q = 0``; the joint axis is given in it.
* A link without ``<inertial>`` (or with zero mass) is a massless frame.
* ``continuous`` is a revolute joint without position limits.
* A revolute joint with ``<limit lower="0" upper="0">`` (a common way of writing "no limit") is
  read as unlimited, and a zero ``effort`` / ``velocity`` limit as no limit, with one
  :class:`URDFWarning` per file naming the joints.
* The dynamics chain is the path from the root link to ``ee_link``. Links hanging off that path
  through *fixed* joints only (camera, tool frames, rigidly bolted masses) are lumped into the
  moving body they are attached to; any moving joint off the path makes the tree non-serial.
* Locking (:func:`lock_joints`) turns a moving joint into a fixed one at a position ``value``:
  its origin becomes ``T_parent_joint @ motion(value)`` (rotation by ``value`` about the axis for
  revolute / continuous, translation by ``value`` along it for prismatic), so the links it
  carries are lumped like any fixed side branch. Moving joints beyond ``ee_link`` (fingers,
  tools) are locked at ``clamp(0, lower, upper)`` by :func:`resolve_chain`.
"""
from __future__ import annotations

import math
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
MOVING_JOINT_TYPES = ("revolute", "continuous", "prismatic")


class URDFError(ValueError):
    """A URDF file that cannot be turned into an :class:`~torch_aif.robot.Arm`.

    The message names the file (when known) and the offending joint / link / element.
    """


class URDFWarning(UserWarning):
    """A URDF that loads, but with a reading the author may not have meant (a ``lower == upper
    == 0`` revolute range read as unlimited; attributes / tags that the kinematics parser does
    not know and ignores). At most one per file and kind; the message names the file."""


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw (3,) -> rotation (3, 3): ``Rz(y) @ Ry(p) @ Rx(r)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ], dtype=np.float64)


def make_transform(xyz, rpy) -> np.ndarray:
    """(3,), (3,) -> (4, 4) homogeneous transform ``[R(rpy) xyz; 0 1]`` in float64."""
    T = np.eye(4, dtype=np.float64)
    T[:3, :3] = rpy_to_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def matrix_to_rpy(R) -> np.ndarray:
    """Rotation (3, 3) -> URDF roll-pitch-yaw (3,), the inverse of :func:`rpy_to_matrix`.

    ``pitch = atan2(-R20, sqrt(R00^2 + R10^2))``, ``roll = atan2(R21, R22)``,
    ``yaw = atan2(R10, R00)``; at ``|pitch| = pi/2`` (gimbal lock) yaw is set to 0 and
    ``roll = atan2(-R12, R11)``.
    """
    R = np.asarray(R, dtype=np.float64)
    cp = math.hypot(R[0, 0], R[1, 0])
    pitch = math.atan2(-R[2, 0], cp)
    if cp > 1e-12:
        return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])
    return np.array([math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0])


def joint_motion(axis, value: float, revolute: bool) -> np.ndarray:
    """(4, 4) motion of a joint at position ``value`` in its own frame: rotation by ``value``
    (rad) about the unit ``axis`` (3,) (Rodrigues: ``1 + sin(v) K + (1 - cos(v)) K^2``,
    ``K = [axis]x``) if ``revolute``, else translation by ``value`` (m) along ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    T = np.eye(4)
    if revolute:
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1.0 - math.cos(value)) * (K @ K)
    else:
        T[:3, 3] = value * a
    return T


@dataclass
class JointSpec:
    """One URDF ``<joint>``. ``origin`` is ``T_parent_joint`` (4, 4); ``axis`` is unit (3,)."""
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float = -math.inf
    upper: float = math.inf
    effort: float = math.inf
    velocity: float = math.inf
    damping: float = 0.0

    @property
    def moving(self) -> bool:
        return self.type in MOVING_JOINT_TYPES

    @property
    def revolute(self) -> bool:
        return self.type in ("revolute", "continuous")


@dataclass
class LinkSpec:
    """One URDF ``<link>``: mass, centre of mass ``com`` (3,) and inertia ``inertia`` (3, 3) about
    the centre of mass, both expressed in the link frame (the ``<inertial><origin rpy>`` applied)."""
    name: str
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))


@dataclass
class URDFModel:
    """A parsed, validated URDF tree (no serial-chain checks yet: see :func:`extract_chain`)."""
    name: str
    links: dict
    joints: dict
    root: str
    source: str  # file path or "<string>", used in error messages
    xml: ET.Element  # canonicalized tree: <link>, <joint>, <material> only; moving joints with an explicit <axis>
    locked: dict = field(default_factory=dict)  # joint name -> value, see lock_joints

    def joint_element(self, name: str) -> ET.Element:
        """The ``<joint name=...>`` element of :attr:`xml` (direct child of ``<robot>``)."""
        for e in self.xml.findall("joint"):
            if e.get("name") == name:
                return e
        raise KeyError(name)  # pragma: no cover - parse_urdf built both from one tree

    def child_joints(self, link: str) -> list:
        return [j for j in self.joints.values() if j.parent == link]

    def parent_joint(self, link: str):
        for j in self.joints.values():
            if j.child == link:
                return j
        return None

    def to_xml_string(self) -> str:
        return ET.tostring(self.xml, encoding="unicode")


def _floats(text, n, what, src):
    try:
        vals = [float(v) for v in text.split()]
    except (ValueError, AttributeError):
        raise URDFError(f"{src}: {what} must be {n} numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise URDFError(f"{src}: {what} must be {n} finite numbers, got {text!r}")
    return vals


def _float_attr(elem, key, what, src, default=None):
    text = elem.get(key)
    if text is None:
        if default is None:
            raise URDFError(f"{src}: {what} is missing attribute {key!r}")
        return default
    try:
        val = float(text)
    except ValueError:
        raise URDFError(f"{src}: {what} attribute {key}={text!r} is not a number") from None
    if math.isnan(val):
        raise URDFError(f"{src}: {what} attribute {key} is NaN")
    return val


def _origin(elem, what, src):
    o = elem.find("origin")
    if o is None:
        return np.zeros(3), np.zeros(3)
    xyz = _floats(o.get("xyz", "0 0 0"), 3, f"{what} <origin xyz>", src)
    rpy = _floats(o.get("rpy", "0 0 0"), 3, f"{what} <origin rpy>", src)
    return np.array(xyz), np.array(rpy)


def _parse_link(elem, src) -> LinkSpec:
    name = elem.get("name")
    if not name:
        raise URDFError(f"{src}: a <link> has no name")
    spec = LinkSpec(name)
    inertial = elem.find("inertial")
    if inertial is None:
        return spec
    what = f"link {name!r} <inertial>"
    m = inertial.find("mass")
    if m is None:
        raise URDFError(f"{src}: {what} has no <mass>")
    mass = _float_attr(m, "value", f"{what} <mass>", src)
    if not (math.isfinite(mass) and mass >= 0):
        raise URDFError(f"{src}: {what} mass must be finite and >= 0, got {mass}")
    xyz, rpy = _origin(inertial, what, src)
    I_elem = inertial.find("inertia")
    if I_elem is None:
        I_inert = np.zeros((3, 3))
        if mass > 0:
            raise URDFError(f"{src}: {what} has mass {mass} but no <inertia>")
    else:
        k = {key: _float_attr(I_elem, key, f"{what} <inertia>", src, default=0.0)
             for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        I_inert = np.array([[k["ixx"], k["ixy"], k["ixz"]],
                            [k["ixy"], k["iyy"], k["iyz"]],
                            [k["ixz"], k["iyz"], k["izz"]]])
        if not np.all(np.isfinite(I_inert)):
            raise URDFError(f"{src}: {what} inertia is not finite")
        # A physical inertia is positive semi-definite and its principal moments obey the
        # triangle inequality; anything else makes M(q) indefinite for some q.
        ev = np.linalg.eigvalsh(I_inert)
        scale = max(1e-12, float(np.abs(ev).max()))
        if ev.min() < -1e-9 * scale or (ev[0] + ev[1] < ev[2] - 1e-9 * scale):
            raise URDFError(f"{src}: {what} inertia is not physical (principal moments "
                            f"{ev.tolist()} must be >= 0 and satisfy the triangle inequality)")
    R = rpy_to_matrix(rpy)
    spec.mass = mass
    spec.com = xyz
    spec.inertia = R @ I_inert @ R.T  # rotate the inertial frame into the link frame
    return spec


def _parse_joint(elem, src, link_names, notes) -> JointSpec:
    """One ``<joint>``; appends its name to ``notes`` when a limit was read leniently."""
    name = elem.get("name")
    if not name:
        raise URDFError(f"{src}: a <joint> has no name")
    what = f"joint {name!r}"
    jtype = elem.get("type")
    if jtype not in SUPPORTED_JOINT_TYPES:
        raise URDFError(f"{src}: {what} has type {jtype!r}; supported joint types are "
                        f"{', '.join(SUPPORTED_JOINT_TYPES)}")
    links = {}
    for tag in ("parent", "child"):
        e = elem.find(tag)
        if e is None or not e.get("link"):
            raise URDFError(f"{src}: {what} has no <{tag} link=...>")
        if e.get("link") not in link_names:
            raise URDFError(f"{src}: {what} names {tag} link {e.get('link')!r}, which is not a <link>")
        links[tag] = e.get("link")
    xyz, rpy = _origin(elem, what, src)
    axis = np.array([1.0, 0.0, 0.0])  # URDF default
    a = elem.find("axis")
    if a is not None:
        axis = np.array(_floats(a.get("xyz", "1 0 0"), 3, f"{what} <axis xyz>", src))
    norm = float(np.linalg.norm(axis))
    if jtype != "fixed" and norm < 1e-12:
        raise URDFError(f"{src}: {what} has a zero <axis>")
    axis = axis / norm if norm > 0 else axis
    spec = JointSpec(name, jtype, links["parent"], links["child"], make_transform(xyz, rpy), axis)
    lim = elem.find("limit")
    if lim is not None and jtype != "fixed":
        spec.effort = abs(_float_attr(lim, "effort", f"{what} <limit>", src, default=math.inf))
        spec.velocity = abs(_float_attr(lim, "velocity", f"{what} <limit>", src, default=math.inf))
        if jtype != "continuous":
            spec.lower = _float_attr(lim, "lower", f"{what} <limit>", src, default=0.0)
            spec.upper = _float_attr(lim, "upper", f"{what} <limit>", src, default=0.0)
            if spec.lower > spec.upper:
                raise URDFError(f"{src}: {what} has lower limit {spec.lower} > upper limit {spec.upper}")
            if spec.lower == spec.upper == 0.0 and jtype == "revolute":
                # a common way of writing "no limit" (e.g. example-robot-data's double pendulum);
                # parse_urdf warns once per file
                spec.lower, spec.upper = -math.inf, math.inf
                notes.append(name)
            elif spec.lower == spec.upper:
                raise URDFError(f"{src}: {what} has an empty range (lower == upper == {spec.lower}); "
                                "use a fixed joint, or give <limit lower=... upper=...>")
        for key in ("effort", "velocity"):
            if getattr(spec, key) == 0.0:  # "0" = not given (a zero torque limit would freeze it)
                setattr(spec, key, math.inf)
                notes.append(name)
    dyn = elem.find("dynamics")
    if dyn is not None:
        spec.damping = _float_attr(dyn, "damping", f"{what} <dynamics>", src, default=0.0)
        if not (math.isfinite(spec.damping) and spec.damping >= 0):
            raise URDFError(f"{src}: {what} damping must be finite and >= 0, got {spec.damping}")
    return spec


def parse_urdf(source) -> URDFModel:
    """Parse and validate a URDF file (path) or XML string.

    Args:
        source: a path (``str`` / ``os.PathLike``) to a ``.urdf`` file, or the XML text itself
            (recognized by a leading ``<``).

    Raises:
        FileNotFoundError: the path does not exist (the message names it).
        URDFError: malformed XML (file and parser message), unsupported joint types, unknown or
            duplicate links/joints, a link with two parents, no single root, bad numbers.
    """
    text = os.fspath(source) if isinstance(source, os.PathLike) else source
    if not isinstance(text, str):
        raise TypeError(f"URDF source must be a path or an XML string, got {type(source).__name__}")
    if text.lstrip().startswith("<"):
        src, xml_text = "<URDF string>", text
    else:
        src = text
        if not os.path.isfile(src):
            raise FileNotFoundError(f"URDF file not found: {src!r}")
        with open(src, encoding="utf-8") as f:
            xml_text = f.read()
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as e:
        raise URDFError(f"{src}: malformed XML: {e}") from None
    if root.tag != "robot":
        raise URDFError(f"{src}: the root element is <{root.tag}>, expected <robot>")
    # The canonical tree keeps what kinematics needs: <transmission>, <gazebo>, <ros2_control>
    # ... are for controllers and simulators, and pytorch-kinematics' parser rejects some of them
    # (a <transmission> without <actuator>) or complains about their tags.
    for e in list(root):
        if e.tag not in ("link", "joint", "material"):
            root.remove(e)

    links = {}
    for e in root.findall("link"):
        spec = _parse_link(e, src)
        if spec.name in links:
            raise URDFError(f"{src}: duplicate link name {spec.name!r}")
        links[spec.name] = spec
    if not links:
        raise URDFError(f"{src}: the URDF has no <link>")
    joints = {}
    lenient = []  # joints whose zero limits were read as "no limit"
    for e in root.findall("joint"):
        spec = _parse_joint(e, src, links, lenient)
        if spec.name in joints:
            raise URDFError(f"{src}: duplicate joint name {spec.name!r}")
        joints[spec.name] = spec
        if spec.moving and e.find("axis") is None:
            # pytorch-kinematics defaults a missing axis to z; URDF says x. Make it explicit.
            ET.SubElement(e, "axis", {"xyz": "1 0 0"})

    parents = {}
    for j in joints.values():
        if j.child in parents:
            raise URDFError(f"{src}: link {j.child!r} has two parent joints "
                            f"({parents[j.child]!r} and {j.name!r}); a URDF must be a tree")
        parents[j.child] = j.name
    roots = [name for name in links if name not in parents]
    if len(roots) != 1:
        raise URDFError(f"{src}: expected exactly one root link (a link that is no joint's child), "
                        f"found {roots or 'none (the joints form a cycle)'}")
    # every link reachable from the root (no cycles / detached pieces)
    seen, stack = set(), [roots[0]]
    while stack:
        link = stack.pop()
        seen.add(link)
        stack.extend(j.child for j in joints.values() if j.parent == link)
    if seen != set(links):
        raise URDFError(f"{src}: links {sorted(set(links) - seen)} are not connected to the root "
                        f"{roots[0]!r} (a cycle in the joints?)")
    if lenient:
        names = ", ".join(repr(n) for n in dict.fromkeys(lenient))
        warnings.warn(f"{src}: joint(s) {names}: <limit> with lower == upper == 0 read as an "
                      "unlimited revolute joint, effort / velocity 0 read as no limit",
                      URDFWarning, stacklevel=4)
    return URDFModel(root.get("name", ""), links, joints, roots[0], src, root)


@dataclass
class SerialChain:
    """The dynamics chain of a URDF, in float64 numpy, one entry per moving joint ``k``.

    Body ``k`` is the child link of moving joint ``k`` plus every link rigidly attached to it
    (through fixed joints) before the next moving joint; its frame is that child link's frame.

    Fields (``n`` moving joints):
        joints: list[JointSpec] in chain order (root to ee).
        T_tree: (n, 4, 4) ``T_{body k-1}_{joint k}`` at ``q = 0`` (body -1 = the root link = world).
        mass: (n,), first_moment: (n, 3) ``m c``, inertia_origin: (n, 3, 3) rotational inertia
            about the body-frame origin, all in body coordinates.
        T_body_link: dict link name -> (body index or -1 for the root, (4, 4) ``T_body_link``).
        ee_link: name; root: name.
    """
    joints: list
    T_tree: np.ndarray
    mass: np.ndarray
    first_moment: np.ndarray
    inertia_origin: np.ndarray
    T_body_link: dict
    ee_link: str
    root: str


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _has_moving(model: URDFModel, link: str) -> bool:
    """True if the subtree below ``link`` holds a moving joint."""
    return any(j.moving or _has_moving(model, j.child) for j in model.child_joints(link))


def default_ee_link(model: URDFModel) -> str:
    """The default end-effector link of a tree.

    From the root, follow the unique child branch that holds moving joints. Stop at the first
    link where several branches hold moving joints (the Panda's ``panda_hand``, whose two finger
    joints branch off it): the chain ends there and the moving joints beyond are locked by
    :func:`resolve_chain`. With no moving branch left, keep following a single child (tool /
    ee frames) to a leaf, stopping where fixed children branch.

    Raises:
        URDFError: the tree branches into several moving branches before any moving joint
            (e.g. a humanoid torso): there is no serial arm to pick.
    """
    link, moved = model.root, False
    while True:
        kids = model.child_joints(link)
        moving_kids = [j for j in kids if j.moving or _has_moving(model, j.child)]
        if len(moving_kids) > 1:
            if moved:
                return link
            names = [j.name for j in moving_kids]
            raise URDFError(f"{model.source}: branching (non-serial) tree: link {link!r} has "
                            f"several branches with moving joints (through joints {names}) before "
                            "any moving joint; pass ee_link= to choose one, and lock the joints of "
                            "the others with locked_joints={name: value}")
        if moving_kids:
            moved = moved or moving_kids[0].moving
            link = moving_kids[0].child
            continue
        if len(kids) == 1:
            link = kids[0].child
            continue
        return link


# kept for older imports
_default_ee_link = default_ee_link


def moving_joints_beyond(model: URDFModel, ee_link: str) -> list:
    """Moving joints (JointSpec) in the subtree below ``ee_link``, depth first."""
    out, stack = [], [ee_link]
    while stack:
        for j in model.child_joints(stack.pop()):
            if j.moving:
                out.append(j)
            stack.append(j.child)
    return out


def lock_joints(model: URDFModel, values: dict) -> None:
    """Turn moving joints into fixed joints, in place, in :attr:`URDFModel.joints` and in
    :attr:`URDFModel.xml` (what pytorch-kinematics gets), and record them in ``model.locked``.

    A joint locked at ``v`` gets the origin ``T_parent_joint @ motion(v)`` (see
    :func:`joint_motion`), so the links it carries are rigidly attached to its parent link and
    :func:`extract_chain` lumps their masses and inertias into the body of that link.

    Args:
        values: joint name -> position (rad for revolute / continuous, m for prismatic).

    Raises:
        URDFError: a name that is not a joint (the message lists the moving joints), a fixed
            joint, a non-finite value, or a value outside ``[lower, upper]`` (names the range).
    """
    src = model.source
    for name, value in values.items():
        j = model.joints.get(name)
        if j is None:
            moving = [nm for nm, jj in model.joints.items() if jj.moving]
            raise URDFError(f"{src}: locked_joints names {name!r}, which is not a joint of the URDF "
                            f"(moving joints: {moving})")
        if not j.moving:
            what = "was already locked" if name in model.locked else "is a fixed joint"
            raise URDFError(f"{src}: locked_joints names joint {name!r}, which {what}; "
                            "only moving joints can be locked")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise URDFError(f"{src}: locked_joints[{name!r}] = {value!r} is not a number") from None
        if not math.isfinite(v):
            raise URDFError(f"{src}: locked_joints[{name!r}] = {v} is not finite")
        if not j.lower <= v <= j.upper:
            raise URDFError(f"{src}: locked_joints[{name!r}] = {v} is outside the joint range "
                            f"[{j.lower}, {j.upper}]")
        j.origin = j.origin @ joint_motion(j.axis, v, j.revolute)
        j.type = "fixed"
        j.lower, j.upper, j.effort, j.velocity, j.damping = -math.inf, math.inf, math.inf, math.inf, 0.0
        e = model.joint_element(name)
        e.set("type", "fixed")
        for tag in ("origin", "limit", "dynamics", "mimic", "safety_controller", "calibration"):
            for sub in e.findall(tag):
                e.remove(sub)
        xyz, rpy = j.origin[:3, 3], matrix_to_rpy(j.origin[:3, :3])
        ET.SubElement(e, "origin", {"xyz": " ".join(repr(float(x)) for x in xyz),
                                    "rpy": " ".join(repr(float(x)) for x in rpy)})
        model.locked[name] = v


def resolve_chain(model: URDFModel, ee_link: str | None = None,
                  locked_joints: dict | None = None) -> SerialChain:
    """Lock joints, pick ``ee_link`` and extract the serial chain (modifies ``model`` in place).

    1. ``ee_link`` defaults to :func:`default_ee_link` of the tree *as given*: locking joints
       does not move it (locking one Panda finger keeps ``panda_hand``, it does not make the
       other finger the chain's end). Only when the tree as given has no default (it branches
       before any moving joint) is the default taken on the tree after step 2;
    2. every joint in ``locked_joints`` is locked at its value (:func:`lock_joints`);
    3. every moving joint beyond ``ee_link`` is locked at ``clamp(0, lower, upper)``;
    4. :func:`extract_chain`. ``model.locked`` then holds every lock (name -> value used).
    """
    if ee_link is None:
        try:
            ee_link = default_ee_link(model)
        except URDFError:
            if not locked_joints:
                raise
    lock_joints(model, dict(locked_joints or {}))
    if ee_link is None:
        ee_link = default_ee_link(model)
    elif ee_link not in model.links:
        raise URDFError(f"{model.source}: ee_link {ee_link!r} is not a link of the URDF "
                        f"(links: {sorted(model.links)})")
    auto = {j.name: min(max(0.0, j.lower), j.upper) for j in moving_joints_beyond(model, ee_link)}
    lock_joints(model, auto)
    return extract_chain(model, ee_link)


def extract_chain(model: URDFModel, ee_link: str | None = None) -> SerialChain:
    """Serial dynamics chain from the root to ``ee_link`` (default: :func:`default_ee_link`),
    with no locking (see :func:`resolve_chain` for that).

    Raises:
        URDFError: ``ee_link`` unknown; a moving joint not on the root-to-``ee_link`` path
            ("branching (non-serial) tree", naming the joint); no moving joint; a moving joint
            whose subtree carries no mass (the mass matrix would be singular), naming the joint.
    """
    src = model.source
    if ee_link is None:
        ee_link = default_ee_link(model)
    if ee_link not in model.links:
        raise URDFError(f"{src}: ee_link {ee_link!r} is not a link of the URDF "
                        f"(links: {sorted(model.links)})")
    path = []  # joints from root to ee_link
    link = ee_link
    while link != model.root:
        j = model.parent_joint(link)
        path.append(j)
        link = j.parent
    path.reverse()
    on_path = {j.name for j in path}
    beyond = set()  # links below ee_link
    stack = [ee_link]
    while stack:
        for j in model.child_joints(stack.pop()):
            beyond.add(j.child)
            stack.append(j.child)
    for j in model.joints.values():
        if j.moving and j.child in beyond:
            raise URDFError(f"{src}: moving joint {j.name!r} lies beyond ee_link {ee_link!r} "
                            "(the dynamics chain ends at ee_link); choose a later ee_link or lock "
                            "it with locked_joints={name: value}")
        if j.moving and j.name not in on_path:
            raise URDFError(f"{src}: branching (non-serial) tree: moving joint {j.name!r} "
                            f"(parent link {j.parent!r}, child link {j.child!r}) is not on the path "
                            f"from the root {model.root!r} to ee_link {ee_link!r}; only fixed side "
                            f"branches are supported: lock it with locked_joints={{{j.name!r}: value}}")
    moving = [j for j in path if j.moving]
    if not moving:
        raise URDFError(f"{src}: no moving joint between the root {model.root!r} and ee_link {ee_link!r}")

    # Assign every link to a body (-1 = root/world) with its fixed pose in that body's frame.
    T_body_link = {model.root: (-1, np.eye(4))}
    body_of_joint = {j.name: k for k, j in enumerate(moving)}
    stack = [model.root]
    while stack:
        parent = stack.pop()
        b, T_b_parent = T_body_link[parent]
        for j in model.child_joints(parent):
            if j.moving:
                T_body_link[j.child] = (body_of_joint[j.name], np.eye(4))
            else:
                T_body_link[j.child] = (b, T_b_parent @ j.origin)
            stack.append(j.child)

    n = len(moving)
    T_tree = np.zeros((n, 4, 4))
    for k, j in enumerate(moving):
        b_parent, T_b_parent = T_body_link[j.parent]
        if b_parent != k - 1:  # pragma: no cover - holds for a serial path by construction
            raise URDFError(f"{src}: internal error: joint {j.name!r} is not attached to body {k - 1}")
        T_tree[k] = T_b_parent @ j.origin

    mass = np.zeros(n)
    first = np.zeros((n, 3))
    inertia = np.zeros((n, 3, 3))
    for name, (b, T) in T_body_link.items():
        spec = model.links[name]
        if b < 0 or spec.mass == 0 and not np.any(spec.inertia):
            continue
        R, p = T[:3, :3], T[:3, 3]
        c = R @ spec.com + p  # centre of mass in the body frame
        mass[b] += spec.mass
        first[b] += spec.mass * c
        # parallel-axis theorem: I_o = R I_c R^T + m [c]x [c]x^T
        inertia[b] += R @ spec.inertia @ R.T + spec.mass * (_skew(c) @ _skew(c).T)

    subtree = np.cumsum(mass[::-1])[::-1]
    for k, j in enumerate(moving):
        if subtree[k] <= 0:
            raise URDFError(f"{src}: moving joint {j.name!r} moves no mass: every link from its child "
                            f"{j.child!r} to ee_link {ee_link!r} is massless (no <inertial>), so the "
                            "mass matrix would be singular; give those links an <inertial> block")
    return SerialChain(moving, T_tree, mass, first, inertia, T_body_link, ee_link, model.root)


def build_pk_chain(model: URDFModel):
    """pytorch-kinematics chain of the whole tree of ``model`` (its canonical :attr:`~URDFModel.xml`,
    locked joints fixed), with the parser's complaints gathered into one :class:`URDFWarning`.

    pytorch-kinematics' bundled ``urdf_parser_py`` reports every attribute or tag it does not
    know (Panda: ``<dynamics mu_viscous=... D=... K=...>``; ``<transmission>`` details) on stderr,
    one line each, through the module-level hook ``xml_reflection.core.on_error``. The hook is
    replaced for the duration of the build only (restored on exit, also on an exception); the
    distinct names are then reported in one warning.
    """
    import pytorch_kinematics as pk
    from pytorch_kinematics.urdf_parser_py import xml_reflection as xmlr
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core as xmlr_core

    messages = []
    holders = [(m, m.on_error) for m in (xmlr_core, xmlr) if hasattr(m, "on_error")]
    try:
        for m, _ in holders:
            m.on_error = messages.append
        try:
            chain = pk.build_chain_from_urdf(model.to_xml_string())
        except Exception as e:  # pragma: no cover - our own parse validated the file already
            raise URDFError(f"{model.source}: pytorch-kinematics could not build the chain: {e}") from e
    finally:
        for m, hook in holders:
            m.on_error = hook
    if messages:
        names = []
        for msg in messages:
            parts = msg.split('"')  # 'Unknown attribute "mu_viscous" in /robot[...]/...'
            kind = msg.split(" ")[1] if msg.startswith("Unknown ") and len(parts) >= 3 else None
            item = f"{kind} {parts[1]!r}" if kind else msg
            if item not in names:
                names.append(item)
        warnings.warn(f"{model.source}: the kinematics URDF parser ignored {len(messages)} unknown "
                      f"item(s): {', '.join(names)} (harmless: torch_aif reads joints, limits, "
                      "damping and inertias itself)", URDFWarning, stacklevel=4)
    return chain
