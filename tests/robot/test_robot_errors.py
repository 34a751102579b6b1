"""Bad input to torch_aif.robot gets a clear error naming the culprit."""
import math

import pytest
import torch

from _robot_testlib import GENERAL_URDF, default_arm64, write_urdf  # noqa: F401 (fixture)
from torch_aif.robot import DEFAULT_URDF, Arm, PinholeCamera, URDFError, default_camera

INERTIAL = """<inertial><origin xyz="0.1 0 0"/><mass value="1.0"/>
  <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>"""


def robot(*parts):
    return '<?xml version="1.0"?>\n<robot name="t">\n' + "\n".join(parts) + "\n</robot>\n"


def link(name, mass=True):
    return f'<link name="{name}">{INERTIAL if mass else ""}</link>'


def joint(name, parent, child, jtype="revolute", axis="0 1 0", xyz="0.2 0 0", extra=None):
    if extra is None:
        extra = '<limit lower="-1" upper="1" effort="10" velocity="1"/>' if jtype in ("revolute", "prismatic") else ""
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>{extra}</joint>')


def good_parts():
    return [link("base", mass=False), joint("j1", "base", "l1"), link("l1"),
            joint("j2", "l1", "l2"), link("l2"), joint("tool", "l2", "tip", "fixed"), link("tip", False)]


def test_good_inline_robot_loads(tmp_path):
    arm = Arm.from_urdf(write_urdf(tmp_path, robot(*good_parts())))
    assert arm.joint_names == ["j1", "j2"] and arm.ee_link == "tip"


def test_missing_file_names_the_path(tmp_path):
    missing = str(tmp_path / "nope" / "arm.urdf")
    with pytest.raises(FileNotFoundError, match="nope/arm.urdf"):
        Arm.from_urdf(missing)


def test_malformed_xml_names_file_and_parser_message(tmp_path):
    path = write_urdf(tmp_path, robot(*good_parts()).replace("</joint>", "</jointt>", 1), "broken.urdf")
    with pytest.raises(URDFError, match=r"broken\.urdf: malformed XML: mismatched tag: line \d+"):
        Arm.from_urdf(path)


def test_not_a_robot_element(tmp_path):
    with pytest.raises(URDFError, match="expected <robot>"):
        Arm.from_urdf(write_urdf(tmp_path, "<sdf><model/></sdf>"))


def test_branching_moving_side_branch_names_the_joint(tmp_path):
    parts = good_parts() + [joint("side_joint", "l1", "side", "revolute"), link("side")]
    path = write_urdf(tmp_path, robot(*parts))
    with pytest.raises(URDFError, match=r"branching \(non-serial\) tree: moving joint 'side_joint'"
                                        r".*locked_joints=\{'side_joint': value\}") as e:
        Arm.from_urdf(path, ee_link="tip")
    assert "\n" not in str(e.value)
    # the fix the message names
    arm = Arm.from_urdf(path, ee_link="tip", locked_joints={"side_joint": 0.5})
    assert arm.joint_names == ["j1", "j2"] and arm.locked_joints == {"side_joint": 0.5}
    # the default ee_link stops where the moving branches split (like the Panda's hand) and
    # locks what lies beyond
    arm = Arm.from_urdf(path)
    assert arm.ee_link == "l1" and arm.joint_names == ["j1"]
    assert arm.locked_joints == {"j2": 0.0, "side_joint": 0.0}


def test_branching_before_any_moving_joint_is_an_error(tmp_path):
    parts = good_parts() + [joint("side_joint", "base", "side", "revolute"), link("side")]
    with pytest.raises(URDFError, match=r"branching \(non-serial\) tree: link 'base' has several "
                                        r"branches.*'j1', 'side_joint'.*before any moving joint"
                                        r".*locked_joints="):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


@pytest.mark.parametrize("locked, match", [
    ({"j9": 0.1}, r"locked_joints names 'j9', which is not a joint of the URDF \(moving joints: \['j1', 'j2'\]\)"),
    ({"tool": 0.0}, r"locked_joints names joint 'tool', which is a fixed joint"),
    ({"j2": 1.5}, r"locked_joints\['j2'\] = 1.5 is outside the joint range \[-1.0, 1.0\]"),
    ({"j2": math.nan}, r"locked_joints\['j2'\] = nan is not finite"),
    ({"j2": "a"}, r"locked_joints\['j2'\] = 'a' is not a number"),
])
def test_bad_locked_joints_name_the_joint(tmp_path, locked, match):
    with pytest.raises(URDFError, match=match) as e:
        Arm.from_urdf(write_urdf(tmp_path, robot(*good_parts())), locked_joints=locked)
    assert "\n" not in str(e.value) and "robot.urdf" in str(e.value)


def test_locking_every_moving_joint_leaves_no_moving_joint(tmp_path):
    path = write_urdf(tmp_path, robot(*good_parts()))
    with pytest.raises(URDFError, match="no moving joint between the root 'base' and ee_link 'tip'"):
        Arm.from_urdf(path, locked_joints={"j1": 0.0, "j2": 0.0})
    with pytest.raises(TypeError, match="locked_joints must be a mapping"):
        Arm.from_urdf(path, locked_joints=["j1"])


def test_fixed_side_branch_with_mass_is_lumped(tmp_path):
    """A massive link bolted on through a fixed joint is rigid: it joins its body (as Pinocchio
    and URDF semantics do), it is not a branch of the kinematic tree."""
    parts = good_parts() + [joint("bolt", "l1", "weight", "fixed"), link("weight")]
    arm = Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))
    plain = Arm.from_urdf(write_urdf(tmp_path, robot(*good_parts()), "plain.urdf"))
    assert float(arm.body_mass[0]) == pytest.approx(float(plain.body_mass[0]) + 1.0)
    assert "weight" in arm.link_names


def test_massless_moving_subtree_names_the_joint(tmp_path):
    parts = [link("base", False), joint("j1", "base", "l1"), link("l1"),
             joint("j2", "l1", "l2"), link("l2", mass=False), joint("tool", "l2", "tip", "fixed"),
             link("tip", False)]
    with pytest.raises(URDFError, match=r"moving joint 'j2' moves no mass.*<inertial>"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


def test_mass_on_the_axis_only_is_singular(tmp_path):
    """Mass in the subtree, but none that the joint can accelerate: still a clear error."""
    point = ('<link name="l2"><inertial><origin xyz="0 0 0"/><mass value="1.0"/>'
             '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>')
    parts = [link("base", False), joint("j1", "base", "l1"), link("l1"), joint("j2", "l1", "l2"), point]
    with pytest.raises(URDFError, match=r"mass matrix is singular.*'j2'"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


@pytest.mark.parametrize("jtype", ["floating", "planar", "spherical"])
def test_unsupported_joint_type_names_the_joint(tmp_path, jtype):
    parts = good_parts()
    parts[3] = joint("j2", "l1", "l2", jtype, extra="")
    with pytest.raises(URDFError, match=rf"joint 'j2' has type '{jtype}'; supported joint types"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


@pytest.mark.parametrize("bad, match", [
    ('<limit lower="1" upper="-1" effort="1" velocity="1"/>', r"joint 'j2' has lower limit 1.0 > upper"),
    ('<limit lower="abc" upper="1" effort="1" velocity="1"/>', r"joint 'j2' <limit> attribute lower='abc'"),
    ('<limit lower="0.5" upper="0.5" effort="1" velocity="1"/>',
     r"joint 'j2' has an empty range \(lower == upper == 0.5\)"),
    ('<limit lower="-1" upper="1" effort="1" velocity="1"/><dynamics damping="-0.1"/>',
     r"joint 'j2' damping must be finite and >= 0"),
])
def test_bad_joint_numbers_name_the_joint(tmp_path, bad, match):
    parts = good_parts()
    parts[3] = joint("j2", "l1", "l2", extra=bad)
    with pytest.raises(URDFError, match=match):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


def test_zero_axis_names_the_joint(tmp_path):
    parts = good_parts()
    parts[3] = joint("j2", "l1", "l2", axis="0 0 0")
    with pytest.raises(URDFError, match="joint 'j2' has a zero <axis>"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


@pytest.mark.parametrize("inertial, match", [
    ('<inertial><mass value="-1"/><inertia ixx="1" iyy="1" izz="1"/></inertial>', "mass must be finite and >= 0"),
    ('<inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="5"/></inertial>', "inertia is not physical"),
    ('<inertial><mass value="1"/><inertia ixx="-1" iyy="1" izz="1"/></inertial>', "inertia is not physical"),
    ('<inertial><mass value="1"/></inertial>', "has mass 1.0 but no <inertia>"),
])
def test_bad_inertial_names_the_link(tmp_path, inertial, match):
    parts = good_parts()
    parts[4] = f'<link name="l2">{inertial}</link>'
    with pytest.raises(URDFError, match=rf"link 'l2' <inertial>.*{match}"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts)))


def test_tree_structure_errors(tmp_path):
    parts = good_parts() + [joint("j3", "l1", "l2", "fixed")]
    with pytest.raises(URDFError, match="link 'l2' has two parent joints"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts), "a.urdf"))
    parts = good_parts()
    parts[1] = joint("j1", "base", "ghost")
    with pytest.raises(URDFError, match="joint 'j1' names child link 'ghost'"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*parts), "b.urdf"))
    with pytest.raises(URDFError, match="ee_link 'hand' is not a link"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*good_parts()), "c.urdf"), ee_link="hand")
    # the moving joints beyond ee_link are locked, and then none is left
    with pytest.raises(URDFError, match="d.urdf: no moving joint between the root 'base' and ee_link 'base'"):
        Arm.from_urdf(write_urdf(tmp_path, robot(*good_parts()), "d.urdf"), ee_link="base")
    only_fixed = robot(link("base", False), joint("bolt", "base", "l1", "fixed"), link("l1"))
    with pytest.raises(URDFError, match="no moving joint"):
        Arm.from_urdf(write_urdf(tmp_path, only_fixed, "e.urdf"))


def test_continuous_joint_has_no_limits():
    arm = Arm.from_urdf(GENERAL_URDF)
    k = arm.joint_names.index("j3")
    assert math.isinf(arm.q_lower[k]) and math.isinf(arm.q_upper[k])
    assert float(arm.effort_limit[k]) == 20.0
    assert arm.damping.tolist() == [0.2, 0.3, 0.05, 0.0]


@pytest.mark.parametrize("method, nargs", [
    ("forward_kinematics", 1), ("ee_jacobian", 1), ("mass_matrix", 1), ("gravity_torques", 1),
    ("potential_energy", 1), ("bias_forces", 2), ("kinetic_energy", 2),
    ("inverse_dynamics", 3), ("forward_dynamics", 3),
])
def test_wrong_tensor_shape_names_argument_and_expected_shape(default_arm64, method, nargs):
    fn = getattr(default_arm64, method)
    good = torch.zeros(4, 2, dtype=torch.float64)
    names = ["q", "qd", "qdd" if method == "inverse_dynamics" else "tau"]
    for bad_pos in range(nargs):
        args = [good] * nargs
        args[bad_pos] = torch.zeros(4, 3, dtype=torch.float64)
        with pytest.raises(ValueError, match=rf"{names[bad_pos]} must have shape \(\.\.\., 2\).*\(4, 3\)"):
            fn(*args)
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\).*got \(\)"):
        fn(*([torch.tensor(0.0, dtype=torch.float64)] + [good] * (nargs - 1)))


def test_wrong_type_dtype_and_broadcast(default_arm64):
    arm = default_arm64
    with pytest.raises(TypeError, match=r"q must be a torch.Tensor of shape \(\.\.\., 2\)"):
        arm.forward_kinematics([0.1, 0.2])
    with pytest.raises(TypeError, match="q has dtype torch.float32 but the Arm is torch.float64"):
        arm.mass_matrix(torch.zeros(2))
    with pytest.raises(ValueError, match=r"batch shapes do not broadcast: q \(3, 2\), qd \(4, 2\)"):
        arm.bias_forces(torch.zeros(3, 2, dtype=torch.float64), torch.zeros(4, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="unknown frame 'hand'"):
        arm.frame_pose(torch.zeros(2, dtype=torch.float64), "hand")
    with pytest.raises(ValueError, match=r"gravity must be a finite vector of shape \(3,\)"):
        arm.set_gravity((0.0, -9.81))
    with pytest.raises(ValueError, match="payload mass must be finite and >= 0"):
        arm.add_payload(-1.0)
    with pytest.raises(ValueError, match=r"com_offset must be a finite vector of shape \(3,\)"):
        arm.add_payload(1.0, com_offset=(0.0, 0.0))


def test_camera_bad_input():
    eye = torch.eye(4, dtype=torch.float64)
    with pytest.raises(ValueError, match="fx must be a finite positive focal length"):
        PinholeCamera(0.0, 500.0, 320.0, 240.0, 640, 480, eye)
    with pytest.raises(ValueError, match="width must be a positive integer"):
        PinholeCamera(500.0, 500.0, 320.0, 240.0, 640.5, 480, eye)
    with pytest.raises(ValueError, match=r"T_world_cam must have shape \(4, 4\)"):
        PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480, torch.eye(3))
    skewed = eye.clone()
    skewed[0, 1] = 0.5
    with pytest.raises(ValueError, match="T_world_cam must be a rigid transform"):
        PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480, skewed)
    cam = PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480, eye)
    with pytest.raises(ValueError, match=r"points must have shape \(\.\.\., 3\), got \(5, 2\)"):
        cam.project(torch.zeros(5, 2))
    arm = Arm.from_urdf(GENERAL_URDF)
    with pytest.raises(ValueError, match="default_camera needs a link 'camera_optical_frame'"):
        default_camera(arm)
    with pytest.raises(ValueError, match="unknown camera frame 'eye'"):
        PinholeCamera.from_frame(arm, "eye", 500.0, 500.0, 320.0, 240.0, 640, 480)
    arm2 = Arm.from_urdf(DEFAULT_URDF)
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\)"):
        default_camera(arm2).ee_pixel_velocity(arm2, torch.zeros(3, dtype=torch.float64),
                                                torch.zeros(2, dtype=torch.float64))


def test_behind_camera_is_not_visible_and_finite():
    """A point behind the camera or exactly in its plane: visible False, pixels finite, and the
    gradient through the projection stays finite too."""
    cam = PinholeCamera(500.0, 500.0, 320.0, 240.0, 640, 480, torch.eye(4, dtype=torch.float64))
    pts = torch.tensor([[0.1, 0.1, -2.0], [0.1, 0.1, 0.0], [float("nan"), 0.0, 1.0]],
                       dtype=torch.float64, requires_grad=True)
    pix, vis = cam.project(pts)
    assert vis.tolist() == [False, False, False]
    assert torch.isfinite(pix).all()
    (g,) = torch.autograd.grad(pix[:2].sum(), pts)
    assert torch.isfinite(g[:2]).all()
