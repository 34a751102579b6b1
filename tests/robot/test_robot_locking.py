"""Locked joints (locked_joints=, and the moving joints beyond ee_link), lenient zero limits and
the quiet kinematics parse: against the full arm held at the lock value, and hand-written
fixed-joint equivalents. Pinocchio's reduced model is compared in test_robot_zoo.py."""
import math
import warnings

import numpy as np
import pytest
import torch

from _robot_testlib import GENERAL_URDF, random_state, write_urdf
from torch_aif.robot import Arm, URDFError, URDFWarning
from torch_aif.robot.urdf import joint_motion, make_transform, matrix_to_rpy, parse_urdf, rpy_to_matrix

INERTIAL = """<inertial><origin xyz="0.1 0.02 -0.03" rpy="0.1 0.2 0.3"/><mass value="1.3"/>
  <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0.002" izz="0.025"/></inertial>"""


def robot(*parts):
    return '<?xml version="1.0"?>\n<robot name="t">\n' + "\n".join(parts) + "\n</robot>\n"


def link(name, mass=True):
    return f'<link name="{name}">{INERTIAL if mass else ""}</link>'


def joint(name, parent, child, jtype="revolute", axis="0 1 0", xyz="0.2 0 0", rpy="0 0 0", extra=None):
    if extra is None:
        extra = '<limit lower="-1" upper="1" effort="10" velocity="1"/>' if jtype in ("revolute", "prismatic") else ""
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{extra}</joint>')


def quiet(fn, *a, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning expected
        return fn(*a, **kw)


# --------------------------------------------------------------------------- geometry helpers
def test_matrix_to_rpy_inverts_rpy_to_matrix():
    rng = np.random.default_rng(0)
    cases = [rng.uniform(-3, 3, 3) for _ in range(200)]
    cases[0:3] = [np.array([0.3, math.pi / 2, -0.4]), np.array([0.3, -math.pi / 2, 1.0]), np.zeros(3)]
    for rpy in cases:
        R = rpy_to_matrix(rpy)
        assert np.abs(rpy_to_matrix(matrix_to_rpy(R)) - R).max() < 1e-12


def test_joint_motion_rotates_about_and_translates_along_the_axis():
    a = np.array([0.0, 0.6, 0.8])
    T = joint_motion(a, 0.7, revolute=True)
    assert np.abs(T[:3, :3] @ a - a).max() < 1e-15 and np.abs(T[:3, 3]).max() == 0
    assert np.isclose(np.trace(T[:3, :3]), 1 + 2 * math.cos(0.7))
    T = joint_motion(a, 0.05, revolute=False)
    assert np.allclose(T[:3, 3], 0.05 * a) and np.array_equal(T[:3, :3], np.eye(3))


# ---------------------------------------------------------------- locked == full arm held there
@pytest.mark.parametrize("locked", [{"j2": 0.13}, {"j3": 2.5}, {"j1": -0.7, "j4": 0.9}],
                         ids=["prismatic", "continuous", "two_revolute"])
def test_locked_arm_equals_full_arm_held_at_the_lock(locked):
    """M_r(q_r) = M(q)[free, free], tau_r = tau[free] (locked qd = qdd = 0), every link pose
    equal, with q = q_r and the lock values inserted."""
    full = Arm.from_urdf(GENERAL_URDF)
    arm = Arm.from_urdf(GENERAL_URDF, locked_joints=locked)
    assert arm.locked_joints == locked and arm.n_dof == full.n_dof - len(locked)
    free = [full.joint_names.index(nm) for nm in arm.joint_names]
    assert arm.joint_names == [nm for nm in full.joint_names if nm not in locked]
    qr, qdr, qddr = random_state(arm, (20,), seed=1)
    q = torch.zeros(20, full.n_dof, dtype=torch.float64)
    qd, qdd = torch.zeros_like(q), torch.zeros_like(q)
    q[:, free], qd[:, free], qdd[:, free] = qr, qdr, qddr
    for nm, v in locked.items():
        q[:, full.joint_names.index(nm)] = v
    M, Mr = full.mass_matrix(q), arm.mass_matrix(qr)
    assert (Mr - M[:, free][:, :, free]).abs().max() < 1e-12
    tau, taur = full.inverse_dynamics(q, qd, qdd), arm.inverse_dynamics(qr, qdr, qddr)
    assert (taur - tau[:, free]).abs().max() < 1e-12
    assert torch.equal(arm.q_lower, full.q_lower[free]) and torch.equal(arm.q_upper, full.q_upper[free])
    assert torch.equal(arm.damping, full.damping[free])
    for name in full.link_names:
        assert (arm.frame_pose(qr, name) - full.frame_pose(q, name)).abs().max() < 1e-12, name
        assert (arm.dynamics_frame_pose(qr, name) - full.frame_pose(q, name)).abs().max() < 1e-12, name


def test_locked_joint_equals_the_hand_written_fixed_joint(tmp_path):
    """Locking j2 (axis z, origin (0.2, 0, 0) rpy (0.1, 0, 0)) at 0.4 is the URDF with j2 fixed
    at origin ``T(xyz, rpy) @ Rz(0.4)``; a locked prismatic joint, the origin shifted along the axis."""
    base = [link("base", False), joint("j1", "base", "l1"), link("l1"),
            joint("j2", "l1", "l2", axis="0 0 1", rpy="0.1 0 0"), link("l2"),
            joint("j3", "l2", "l3", "prismatic", axis="0.6 0 0.8", xyz="0.3 0 0"), link("l3"),
            joint("tool", "l3", "tip", "fixed"), link("tip", False)]
    T2 = make_transform([0.2, 0, 0], [0.1, 0, 0]) @ joint_motion([0, 0, 1], 0.4, True)
    hand = list(base)
    hand[3] = joint("j2", "l1", "l2", "fixed", xyz=" ".join(repr(float(v)) for v in T2[:3, 3]),
                    rpy=" ".join(repr(float(v)) for v in matrix_to_rpy(T2[:3, :3])))
    hand[5] = joint("j3", "l2", "l3", "fixed", xyz=f"{0.3 + 0.6 * 0.05!r} 0 {0.8 * 0.05!r}")
    arm = quiet(Arm.from_urdf, write_urdf(tmp_path, robot(*base)), locked_joints={"j2": 0.4, "j3": 0.05})
    ref = quiet(Arm.from_urdf, write_urdf(tmp_path, robot(*hand), "hand.urdf"))
    assert arm.joint_names == ref.joint_names == ["j1"] and arm.ee_link == "tip"
    q = torch.linspace(-1, 1, 7, dtype=torch.float64)[:, None]
    for fn in ("mass_matrix", "gravity_torques", "forward_kinematics"):
        assert (getattr(arm, fn)(q) - getattr(ref, fn)(q)).abs().max() < 1e-12, fn
    for k in ("body_mass", "body_first_moment", "body_inertia"):
        assert (getattr(arm, k) - getattr(ref, k)).abs().max() < 1e-12, k


def test_locked_joints_are_fixed_in_the_xml_handed_to_pytorch_kinematics():
    from torch_aif.robot.urdf import resolve_chain
    model = parse_urdf(GENERAL_URDF)
    chain = resolve_chain(model, None, {"j3": 2.5})
    assert [j.name for j in chain.joints] == ["j1", "j2", "j4"] and model.locked == {"j3": 2.5}
    e = model.joint_element("j3")
    assert e.get("type") == "fixed" and e.find("limit") is None and len(e.findall("origin")) == 1
    xyz = [float(v) for v in e.find("origin").get("xyz").split()]
    rpy = [float(v) for v in e.find("origin").get("rpy").split()]
    assert np.abs(make_transform(xyz, rpy) - model.joints["j3"].origin).max() < 1e-15


# ----------------------------------------------------------------- automatic locks beyond ee_link
def _gripper(tmp_path, lo1="0", hi1="0.04", lo2="-0.5", hi2="-0.1"):
    parts = [link("base", False), joint("j1", "base", "l1"), link("l1"),
             joint("j2", "l1", "hand"), link("hand"),
             joint("tcp_joint", "hand", "tcp", "fixed"), link("tcp", False),
             joint("f1", "hand", "finger1", "prismatic", extra=f'<limit lower="{lo1}" upper="{hi1}" effort="1" velocity="1"/>'),
             link("finger1"),
             joint("f2", "hand", "finger2", "revolute", extra=f'<limit lower="{lo2}" upper="{hi2}" effort="1" velocity="1"/>'),
             link("finger2")]
    return write_urdf(tmp_path, robot(*parts), "gripper.urdf")


def test_fingers_beyond_the_default_ee_link_are_locked_at_zero_clamped(tmp_path):
    path = _gripper(tmp_path, lo1="0.01")
    arm = quiet(Arm.from_urdf, path)
    assert arm.ee_link == "hand" and arm.joint_names == ["j1", "j2"]
    assert arm.locked_joints == {"f1": 0.01, "f2": -0.1}
    # an explicit value for a joint beyond ee_link wins over the automatic one, and locking one
    # finger does not move the default ee_link into the other
    arm2 = quiet(Arm.from_urdf, path, locked_joints={"f2": -0.3})
    assert arm2.ee_link == "hand" and arm2.locked_joints == {"f2": -0.3, "f1": 0.01}
    # the finger masses ride on the hand body
    assert float(arm.body_mass[-1]) == pytest.approx(3 * 1.3)
    # a chosen ee_link locks what lies beyond it too
    arm3 = quiet(Arm.from_urdf, path, ee_link="l1")
    assert arm3.joint_names == ["j1"] and arm3.locked_joints == {"j2": 0.0, "f1": 0.01, "f2": -0.1}


def test_locking_the_other_branch_of_a_root_fork_makes_a_serial_arm(tmp_path):
    """A tree forking before any moving joint has no default ee_link; locking the other branch
    gives one (the default is then taken on the locked tree)."""
    parts = [link("base", False), joint("j1", "base", "l1"), link("l1"), joint("j2", "l1", "l2"), link("l2"),
             joint("tool", "l2", "tip", "fixed"), link("tip", False),
             joint("side_joint", "base", "side"), link("side")]
    path = write_urdf(tmp_path, robot(*parts))
    with pytest.raises(URDFError, match="before any moving joint"):
        Arm.from_urdf(path)
    arm = quiet(Arm.from_urdf, path, locked_joints={"side_joint": 0.2})
    assert arm.ee_link == "tip" and arm.joint_names == ["j1", "j2"] and arm.locked_joints == {"side_joint": 0.2}


def test_locked_arm_moves_dtype_and_device():
    arm = Arm.from_urdf(GENERAL_URDF, locked_joints={"j2": 0.1}).to(torch.float32)
    q = torch.zeros(arm.n_dof)
    assert arm.mass_matrix(q).dtype == torch.float32 and arm.locked_joints == {"j2": 0.1}


# ------------------------------------------------------------------------------- lenient limits
def test_zero_revolute_range_reads_as_unlimited_with_one_warning(tmp_path, capfd):
    parts = [link("base", False),
             joint("j1", "base", "l1", extra='<limit lower="0" upper="0" effort="0" velocity="0"/>'), link("l1"),
             joint("j2", "l1", "l2", extra='<limit lower="0" upper="0" effort="3" velocity="2"/>'), link("l2")]
    path = write_urdf(tmp_path, robot(*parts), "pend.urdf")
    with pytest.warns(URDFWarning) as rec:
        arm = Arm.from_urdf(path)
    assert len(rec) == 1 and "pend.urdf" in str(rec[0].message) and "'j1', 'j2'" in str(rec[0].message)
    assert torch.isinf(arm.q_lower).all() and torch.isinf(arm.q_upper).all()
    assert arm.effort_limit.tolist() == [math.inf, 3.0] and arm.velocity_limit.tolist() == [math.inf, 2.0]
    assert capfd.readouterr() == ("", "")
    parts[1] = joint("j1", "base", "l1", "prismatic", extra='<limit lower="0" upper="0" effort="1" velocity="1"/>')
    with pytest.raises(URDFError, match=r"joint 'j1' has an empty range \(lower == upper == 0.0\)"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts), "prism.urdf"))


# ---------------------------------------------------------- kinematics parser: one warning, quiet
def _with_unknowns(tmp_path):
    parts = [link("base", False),
             joint("j1", "base", "l1", extra='<limit lower="-1" upper="1" effort="1" velocity="1"/>'
                                             '<dynamics damping="0.1" mu_viscous="3" K="7"/>'),
             link("l1"),
             joint("j2", "l1", "l2", extra='<limit lower="-1" upper="1" effort="1" velocity="1"/>'
                                             '<dynamics damping="0.1" mu_viscous="3"/>'),
             link("l2"),
             '<transmission name="t1"><type>x</type><joint name="j1"><hardwareInterface>E</hardwareInterface>'
             '</joint></transmission>', '<gazebo reference="l1"><mu1>0.2</mu1></gazebo>']
    return write_urdf(tmp_path, robot(*parts), "unknown.urdf")


def test_unknown_attributes_give_one_warning_and_no_output(tmp_path, capfd):
    """Unknown <dynamics> attributes: one URDFWarning listing them; <transmission> (here one that
    pytorch-kinematics' parser would reject: no <actuator>) and <gazebo> are not handed to it."""
    from pytorch_kinematics.urdf_parser_py import xml_reflection as xmlr
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core
    hooks = (core.on_error, xmlr.on_error)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        arm = Arm.from_urdf(_with_unknowns(tmp_path))
    assert arm.n_dof == 2 and torch.equal(arm.damping, torch.tensor([0.1, 0.1], dtype=torch.float64))
    assert len(rec) == 1 and rec[0].category is URDFWarning, [str(w.message) for w in rec]
    msg = str(rec[0].message)
    assert "unknown.urdf" in msg and "'mu_viscous'" in msg and "'K'" in msg and msg.count("mu_viscous") == 1
    assert capfd.readouterr() == ("", "")
    assert (core.on_error, xmlr.on_error) == hooks  # restored


def test_parser_hook_is_restored_on_an_exception(tmp_path, monkeypatch):
    import pytorch_kinematics as pk
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core
    hook = core.on_error

    def boom(text):
        assert core.on_error is not hook  # swapped while building
        raise RuntimeError("boom")
    monkeypatch.setattr(pk, "build_chain_from_urdf", boom)
    with pytest.raises(URDFError, match="pytorch-kinematics could not build the chain: boom"):
        Arm.from_urdf(GENERAL_URDF)
    assert core.on_error is hook
