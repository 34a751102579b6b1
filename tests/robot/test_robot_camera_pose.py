"""Placing the camera without editing a URDF: looking_at, from_pose, a camera riding on a link
with an offset, auto_camera (the whole end-effector workspace in view), camera_summary."""
import importlib.metadata
import json
import math
import time

import pytest
import torch

from _robot_testlib import GENERAL_URDF, PLANAR_URDF
from torch_aif.robot import DEFAULT_URDF, Arm, PinholeCamera
from torch_aif.robot.camera import (auto_camera, camera_summary, joint_sampling_ranges, look_at_transform,
                                    workspace_visibility)
from torch_aif.robot.urdf import make_transform

F64 = torch.float64
INTR = dict(fx=500.0, fy=450.0, cx=320.0, cy=240.0, width=640, height=480)


def _ur5_urdf():
    try:
        from torch_aif.robot.zoo import zoo_urdf
        return zoo_urdf("ur5")
    except ImportError:  # the zoo module is optional here: find the file in the distribution
        files = importlib.metadata.files("example-robot-data") or []
        hits = [f for f in files if str(f).endswith("ur_description/urdf/ur5_robot.urdf")]
        if not hits:
            pytest.skip("example-robot-data has no ur5_robot.urdf")
        return str(hits[0].locate())


def _rpy_of(R):
    """Inverse of the URDF rpy convention R = Rz(y) Ry(p) Rx(r) (away from pitch = +-pi/2)."""
    return [math.atan2(R[2][1], R[2][2]), -math.asin(R[2][0]), math.atan2(R[1][0], R[0][0])]


# ---------------------------------------------------------------- looking_at
def test_looking_at_geometry():
    eye, target = [1.0, -2.0, 1.5], [0.2, 0.3, 0.8]
    cam = PinholeCamera.looking_at(eye, target, **INTR)
    T = cam.T_world_cam
    R = T[:3, :3]
    torch.testing.assert_close(R.T @ R, torch.eye(3, dtype=F64), rtol=0, atol=1e-12)
    assert abs(float(torch.det(R)) - 1.0) < 1e-12
    torch.testing.assert_close(T[:3, 3], torch.tensor(eye, dtype=F64))
    t = torch.tensor(target, dtype=F64)
    pix, vis = cam.project(t)
    torch.testing.assert_close(pix, torch.tensor([320.0, 240.0], dtype=F64), rtol=0, atol=1e-9)
    assert bool(vis)
    # a point above the target (world z) is above it in the image (smaller v), same column
    pix_up, _ = cam.project(t + torch.tensor([0.0, 0.0, 0.1], dtype=F64))
    assert pix_up[1] < 240.0 - 1.0 and abs(float(pix_up[0]) - 320.0) < 1e-9
    # image right = forward x up
    d = (t - torch.tensor(eye, dtype=F64))
    right = torch.linalg.cross(d, torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    pix_r, _ = cam.project(t + 0.1 * right / right.norm())
    assert pix_r[0] > 321.0 and abs(float(pix_r[1]) - 240.0) < 1e-9
    # the hand-built camera of test_projection_by_hand: at (0, -2, 0) looking along +y, z up
    T_hand = torch.tensor([[1.0, 0, 0, 0], [0, 0, 1, -2], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=F64)
    torch.testing.assert_close(look_at_transform([0, -2, 0], [0, 0, 0]), T_hand, rtol=0, atol=1e-15)
    assert cam.placement["mode"] == "look_at"


@pytest.mark.parametrize("eye,target,up,match", [
    ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], (0, 0, 1), "target .* equals eye"),
    ([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], (0, 0, 1), "parallel to the viewing direction"),
    ([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], (0, 0, -3), "parallel to the viewing direction"),
    ([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], (0, 0, 0), "parallel to the viewing direction"),
    ([1.0, 0.0], [0.0, 0.0, 0.0], (0, 0, 1), "eye must be 3 finite numbers"),
])
def test_looking_at_errors_one_line(eye, target, up, match):
    with pytest.raises(ValueError, match=match) as ei:
        PinholeCamera.looking_at(eye, target, up, **INTR)
    assert "\n" not in str(ei.value)


# ---------------------------------------------------------------- from_pose
def test_from_pose_urdf_convention_and_round_trip():
    # yaw = pi/2: the camera's x axis is the world y axis
    cam = PinholeCamera.from_pose([0.1, 0.2, 0.3], [0.0, 0.0, math.pi / 2], **INTR)
    torch.testing.assert_close(cam.T_world_cam[:3, 0], torch.tensor([0.0, 1.0, 0.0], dtype=F64), rtol=0, atol=1e-15)
    xyz, rpy = [0.4, -1.1, 0.9], [0.3, -0.7, 2.2]
    cam = PinholeCamera.from_pose(xyz, rpy, **INTR)
    torch.testing.assert_close(cam.T_world_cam, torch.as_tensor(make_transform(xyz, rpy)), rtol=0, atol=0)
    back = _rpy_of(cam.T_world_cam[:3, :3].tolist())
    assert max(abs(a - b) for a, b in zip(back, rpy)) < 1e-12
    # looking_at -> rpy -> from_pose: the same camera, the same pixels
    la = PinholeCamera.looking_at([1.0, -2.0, 1.5], [0.2, 0.3, 0.8], **INTR)
    fp = PinholeCamera.from_pose(la.T_world_cam[:3, 3].tolist(), _rpy_of(la.T_world_cam[:3, :3].tolist()), **INTR)
    torch.testing.assert_close(fp.T_world_cam, la.T_world_cam, rtol=0, atol=1e-12)
    pts = torch.randn(5, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(fp.project(pts)[0], la.project(pts)[0], rtol=0, atol=1e-9)


# ---------------------------------------------------------------- camera on a parent link
def _planar_by_hand(q1, q2):
    """Planar 2-link (l1 = 0.5, l2 = 0.4, joints about z): tip position and T_world_l1 = Rz(q1)."""
    tip = [0.5 * math.cos(q1) + 0.4 * math.cos(q1 + q2), 0.5 * math.sin(q1) + 0.4 * math.sin(q1 + q2), 0.0]
    c, s = math.cos(q1), math.sin(q1)
    T = torch.tensor([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=F64)
    return torch.tensor(tip, dtype=F64), T


def test_camera_on_parent_link_follows_it():
    arm = Arm.from_urdf(PLANAR_URDF)
    # 1.2 m above link l1's origin, looking down at the point 0.6 m along l1, image up = l1's +x
    T_off = look_at_transform([0.0, 0.0, 1.2], [0.6, 0.0, 0.0], [1.0, 0.0, 0.0])
    cam = PinholeCamera.from_frame(arm, "l1", T_frame_cam=T_off, **INTR)
    assert cam.frame_name == "l1"
    for q1, q2 in [(0.0, 0.0), (0.7, -0.4), (-2.0, 1.3), (2.9, 2.5)]:
        q = torch.tensor([q1, q2], dtype=F64)
        tip, T_wl = _planar_by_hand(q1, q2)
        T_wc = T_wl @ T_off                                   # T_world_cam = T_world_parent(q) T_parent_cam
        pc = T_wc[:3, :3].T @ (tip - T_wc[:3, 3])
        expected = torch.stack([500.0 * pc[0] / pc[2] + 320.0, 450.0 * pc[1] / pc[2] + 240.0])
        pix, vis = cam.ee_pixels(arm, q)
        torch.testing.assert_close(pix, expected, rtol=0, atol=1e-9)
        assert bool(vis)
    # the pixel moves with q2 only: the camera turns with link l1
    v_a = cam.ee_pixels(arm, torch.tensor([0.0, 0.5], dtype=F64))[0]
    v_b = cam.ee_pixels(arm, torch.tensor([1.3, 0.5], dtype=F64))[0]
    torch.testing.assert_close(v_a, v_b, rtol=0, atol=1e-9)
    # its Jacobian (autograd through the moving pose) matches central differences
    q = torch.tensor([0.4, -0.9], dtype=F64)
    J = cam.ee_pixel_jacobian(arm, q)
    h = 1e-6
    fd = torch.stack([(cam.ee_pixels(arm, q + h * e)[0] - cam.ee_pixels(arm, q - h * e)[0]) / (2 * h)
                      for e in torch.eye(2, dtype=F64)], -1)
    torch.testing.assert_close(J, fd, rtol=1e-6, atol=1e-6)
    # an offset on the root link is a fixed camera, the same as from_pose / looking_at in the world
    fixed = PinholeCamera.from_frame(arm, arm.root_link, T_frame_cam=T_off, **INTR)
    assert fixed.frame_name is None
    torch.testing.assert_close(fixed.T_world_cam, T_off, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="T_frame_cam must be a finite rigid transform"):
        PinholeCamera.from_frame(arm, "l1", T_frame_cam=2 * torch.eye(4, dtype=F64), **INTR)


def test_camera_on_link_with_offset_general_arm_float32():
    """The moving-frame path with an offset, float32 arm: pixel = projection through the
    link's FK pose composed with the offset."""
    arm = Arm.from_urdf(GENERAL_URDF, dtype=torch.float32)
    T_off = torch.as_tensor(make_transform([0.05, -0.02, 0.1], [0.2, -0.1, 0.4]))
    cam = PinholeCamera.from_frame(arm, "tool_camera", T_frame_cam=T_off, **INTR)
    q = torch.tensor([[0.3, 0.05, -1.0, 0.4], [-1.2, 0.1, 2.0, -0.8]], dtype=torch.float32)
    T_wc = arm.frame_pose(q, "tool_camera") @ T_off.float()
    expected = cam.project(arm.forward_kinematics(q), T_wc)
    got = cam.ee_pixels(arm, q)
    torch.testing.assert_close(got[0], expected[0])
    assert torch.equal(got[1], expected[1])


# ---------------------------------------------------------------- auto_camera
ROBOTS = {"default": lambda: DEFAULT_URDF, "general4": lambda: GENERAL_URDF, "ur5": _ur5_urdf}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_auto_camera_sees_the_workspace(robot, dtype):
    arm = Arm.from_urdf(ROBOTS[robot](), dtype=dtype)
    t0 = time.perf_counter()
    cam, info = auto_camera(arm)
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, f"auto_camera took {elapsed:.2f} s"
    assert cam.frame_name is None and cam.K.dtype == dtype
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 640.0, 640.0, 320.0, 240.0)
    assert info["visible_fraction"] == 1.0
    assert 0.5 <= info["fill"] <= 0.95, info["fill"]
    assert info["min_depth"] > 0
    # 2000 fresh samples (another seed): >= 99 % in the image
    assert workspace_visibility(arm, cam, 2000, seed=12345) >= 0.99
    # image Jacobian d pixel / d q: full rank (sigma_min > 0) on the samples; near-singular
    # configurations (sigma_min <= 1e-6 sigma_max) are allowed on at most 1 % of them
    from torch_aif.robot.camera import sample_joint_configurations
    q = sample_joint_configurations(arm, 2000, seed=777)
    sv = torch.linalg.svdvals(cam.ee_pixel_jacobian(arm, q).double())
    assert float((sv[:, 1] > 1e-6 * sv[:, 0]).double().mean()) >= 0.99
    assert info["jacobian"]["sigma_min_median"] > 1.0 and info["jacobian"]["singular_fraction"] <= 0.01
    # the pose: T_world_cam in info is the camera's, eye = its origin, target projects to the centre
    torch.testing.assert_close(cam.T_world_cam.double(), torch.tensor(info["T_world_cam"], dtype=F64),
                               rtol=0, atol=1e-6)
    pix, _ = cam.project(torch.tensor(info["target"], dtype=dtype))
    torch.testing.assert_close(pix.double(), torch.tensor([320.0, 240.0], dtype=F64), rtol=0, atol=1e-2)
    # world z is up in the image when the view is not vertical
    if abs(info["view_direction"][2]) < 0.99:
        p_up, _ = cam.project(torch.tensor(info["target"], dtype=dtype) + torch.tensor([0.0, 0.0, 0.05], dtype=dtype))
        assert float(p_up[1]) < 240.0
    json.dumps(camera_summary(cam))


def test_auto_camera_is_deterministic_and_honours_options():
    arm = Arm.from_urdf(DEFAULT_URDF)
    a, ia = auto_camera(arm)
    b, ib = auto_camera(arm)
    assert torch.equal(a.T_world_cam, b.T_world_cam) and ia == ib
    c, ic = auto_camera(arm, width=320, height=240, fx=400.0, fill=0.6)
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (320, 240, 400.0, 400.0, 160.0, 120.0)
    assert abs(ic["fill"] - 0.6) < 0.02 and ic["visible_fraction"] == 1.0
    for bad in (0.0, 1.5, -0.2):
        with pytest.raises(ValueError, match=r"fill must be in \(0, 1\]"):
            auto_camera(arm, fill=bad)


def test_joint_sampling_ranges_unlimited_joints():
    arm = Arm.from_urdf(GENERAL_URDF)     # j1 [-2, 2], j2 prismatic [-0.1, 0.2], j3 continuous, j4 [-1.5, 1.5]
    lo, hi = joint_sampling_ranges(arm)
    torch.testing.assert_close(lo, torch.tensor([-2.0, -0.1, -math.pi, -1.5], dtype=F64))
    torch.testing.assert_close(hi, torch.tensor([2.0, 0.2, math.pi, 1.5], dtype=F64))


def test_workspace_visibility_blind_camera():
    arm = Arm.from_urdf(DEFAULT_URDF)
    cam, info = auto_camera(arm)
    # the same camera turned around: it sees nothing
    eye = torch.tensor(info["eye"], dtype=F64)
    away = PinholeCamera.looking_at(eye, 2 * eye - torch.tensor(info["target"], dtype=F64), **INTR)
    assert workspace_visibility(arm, away, 500) == 0.0
    with pytest.raises(ValueError, match="sees none of the end-effector workspace") as ei:
        workspace_visibility(arm, away, 500, raise_if_blind=True)
    assert "\n" not in str(ei.value)
    assert workspace_visibility(arm, cam, 500, raise_if_blind=True) == 1.0


def test_camera_summary_json():
    arm = Arm.from_urdf(PLANAR_URDF)
    T_off = look_at_transform([0.0, 0.0, 1.2], [0.6, 0.0, 0.0], [1.0, 0.0, 0.0])
    for cam, mode in [(auto_camera(arm)[0], "auto"),
                      (PinholeCamera.looking_at([1.0, 0.0, 2.0], [0.0, 0.0, 0.0], **INTR), "look_at"),
                      (PinholeCamera.from_pose([0.0, 0.0, 2.0], [math.pi, 0.0, 0.0], **INTR), "pose"),
                      (PinholeCamera.from_frame(arm, "l1", T_frame_cam=T_off, **INTR), "frame")]:
        s = json.loads(json.dumps(camera_summary(cam)))
        assert s["placement"]["mode"] == mode
        assert {"fx", "fy", "cx", "cy", "width", "height", "T_world_cam", "frame"} <= set(s)
        assert len(s["T_world_cam"]) == 4
    assert s["frame"] == "l1" and s["T_frame_cam"] == T_off.tolist()
