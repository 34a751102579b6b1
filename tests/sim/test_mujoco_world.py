"""MujocoWorld cross-checks: MuJoCo's dynamics vs the Arm, trajectories vs the built-in Simulator,
the marker detector vs the pinhole projection, occlusion, and the Simulator interface.

MuJoCo is in the ``test`` extra (``pip install -e ".[test]"``); without it the module is skipped.
"""
import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

import torch_aif  # noqa: E402,F401  (first: it sets MUJOCO_GL=egl before mujoco is imported)

pytest.importorskip("mujoco")

from torch_aif.robot import DEFAULT_URDF, Arm, PinholeCamera, default_camera  # noqa: E402
from torch_aif.robot.camera import sample_joint_configurations  # noqa: E402
from torch_aif.sim import Simulator  # noqa: E402
from torch_aif.sim.mujoco_world import LINK_GROUP, MujocoWorld, detect_marker, import_mujoco  # noqa: E402

ASSETS = os.path.join(os.path.dirname(__file__), "..", "assets")
ARM3 = os.path.join(ASSETS, "arm3dof_skew.urdf")


def _arm(name, dtype=torch.float64):
    if name == "default":
        return Arm.from_urdf(DEFAULT_URDF, dtype=dtype)
    if name == "arm3dof":
        return Arm.from_urdf(ARM3, dtype=dtype)
    from torch_aif.robot import ZooError, load_zoo_arm
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return load_zoo_arm(name, dtype=dtype)
    except ZooError as e:
        pytest.skip(str(e))


def _gl_error():
    """None when an offscreen renderer can be made here, else the world's one-line error."""
    arm = Arm.from_urdf(DEFAULT_URDF)
    try:
        MujocoWorld(arm, default_camera(arm), render_scale=0.1).close()
    except RuntimeError as e:
        return str(e)
    return None


_GL_ERROR = _gl_error()
#: rendering tests need an OpenGL backend (EGL here); without one they skip, naming why
needs_gl = pytest.mark.skipif(_GL_ERROR is not None, reason=f"no offscreen GL: {_GL_ERROR}")


@pytest.fixture(scope="module")
def default_world():
    arm = Arm.from_urdf(DEFAULT_URDF)
    cam = default_camera(arm)
    w = MujocoWorld(arm, cam, batch_shape=(48,), render_scale=0.5, marker_radius=0.02)
    yield arm, cam, w
    w.close()


# ---------------------------------------------------------------------------- dynamics
@pytest.mark.parametrize("name", ["default", "arm3dof", "panda"])
def test_mass_matrix_and_bias_match_arm(name):
    """mj_fullM vs Arm.mass_matrix and qfrc_bias vs C qd + G (Arm.bias_forces holds beta qd too,
    MuJoCo puts damping in qfrc_passive) at random states, relative 1e-6 in float64."""
    arm = _arm(name)
    w = MujocoWorld(arm, None, joint_limits="none")
    q = sample_joint_configurations(arm, 16, seed=2)
    qd = 2.0 * torch.randn(16, arm.n_dof, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    M, bias = w.mujoco_dynamics(q.numpy(), qd.numpy())
    M_arm = arm.mass_matrix(q).numpy()
    b_arm = (arm.bias_forces(q, qd) - arm.damping * qd).numpy()
    assert np.abs(M - M_arm).max() <= 1e-6 * np.abs(M_arm).max()
    assert np.abs(bias - b_arm).max() <= 1e-6 * np.abs(b_arm).max()
    # the comparison is not empty: the bias varies with the state and M has coupling
    assert np.abs(b_arm).max() > 0.1 and np.abs(M_arm[:, 0, 1]).max() > 1e-3


def _sine_torques(arm, B, k, dt, phase):
    amp = 0.4 * torch.clamp(arm.effort_limit, max=20.0)
    return amp * torch.sin(2 * math.pi * 1.5 * k * dt + phase)


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", pytest.param("rk4", marks=pytest.mark.slow)])
@pytest.mark.parametrize("name", ["default", pytest.param("arm3dof", marks=pytest.mark.slow)])
def test_trajectory_matches_simulator(name, integrator):
    """1 s of sinusoidal torques (hitting the joint limits: the clamp rule is the same) from the
    same start: MuJoCo and the built-in simulator agree to 1e-4 rad."""
    arm = _arm(name)
    B, dt = 3, 1e-3
    kw = dict(batch_shape=(B,), dt=dt, integrator=integrator, joint_limits="clamp", true_acceleration=False)
    w, s = MujocoWorld(arm, None, **kw), Simulator(arm, None, **kw)
    phase = 6.28 * torch.rand(B, arm.n_dof, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    w.reset(), s.reset()
    moved = 0.0
    for k in range(int(round(1.0 / dt))):
        tau = _sine_torques(arm, B, k, dt, phase)
        ow, os_ = w.step(tau), s.step(tau)
        moved = max(moved, float(os_.q_true.abs().max()))
    assert w.t == pytest.approx(1.0) and w.steps == 1000
    assert float((ow.q_true - os_.q_true).abs().max()) < 1e-4
    assert float((ow.qd_true - os_.qd_true).abs().max()) < 1e-3
    assert moved > 0.3  # the arms really moved


def test_euler_damping_is_explicit():
    """Without mjDSBL_EULERDAMP MuJoCo's Euler would treat damping implicitly; the world's
    semi-implicit Euler must equal qd' = qd + dt M^-1 (tau - b - beta qd) with beta qd explicit."""
    arm = _arm("default")
    w = MujocoWorld(arm, None, dt=0.01, integrator="semi_implicit_euler", joint_limits="none")
    q0 = torch.tensor([0.2, -0.4], dtype=torch.float64)
    qd0 = torch.tensor([3.0, -4.0], dtype=torch.float64)
    w.reset(q0, qd0)
    obs = w.step(torch.zeros(2, dtype=torch.float64))
    qd1 = qd0 + 0.01 * arm.forward_dynamics(q0, qd0, torch.zeros(2, dtype=torch.float64))
    assert torch.allclose(obs.qd_true, qd1, atol=1e-12, rtol=0)
    assert torch.allclose(obs.q_true, q0 + 0.01 * qd1, atol=1e-12, rtol=0)


def test_mujoco_joint_limits_stop_the_joint():
    """joint_limits='mujoco': MuJoCo's soft limit holds the shoulder near its limit under a torque
    that pushes it out (the clamp is off: a small overshoot is allowed)."""
    arm = _arm("default")
    w = MujocoWorld(arm, None, joint_limits="mujoco")
    w.reset(torch.tensor([1.4, 0.0], dtype=torch.float64))
    for _ in range(500):
        obs = w.step(torch.tensor([15.0, 0.0], dtype=torch.float64))
    q = float(obs.q_true[0])
    assert 1.45 < q < 1.55
    free = MujocoWorld(arm, None, joint_limits="none")
    free.reset(torch.tensor([1.4, 0.0], dtype=torch.float64))
    for _ in range(500):
        obs = free.step(torch.tensor([15.0, 0.0], dtype=torch.float64))
    assert float(obs.q_true[0]) > 2.0  # without limits it swings through


def test_sensor_noise_stream_is_the_simulators():
    """Same seed and noise: the encoder noise (obs - truth) is the built-in simulator's (to the
    1e-16 by which the two trajectories differ; another draw would be ~1e-2 off)."""
    from torch_aif.sim import SensorNoise
    arm = _arm("default")
    kw = dict(batch_shape=(2,), noise=SensorNoise(q=0.01, qd=0.05), seed=7, joint_limits="none")
    w, s = MujocoWorld(arm, None, **kw), Simulator(arm, None, integrator="semi_implicit_euler", **kw)
    pairs = [(w.reset(), s.reset())]
    tau = torch.tensor([1.0, -1.0], dtype=torch.float64)
    pairs += [(w.step(tau), s.step(tau)) for _ in range(5)]
    for ow, os_ in pairs:
        torch.testing.assert_close(ow.q - ow.q_true, os_.q - os_.q_true, rtol=0, atol=1e-12)
        torch.testing.assert_close(ow.qd - ow.qd_true, os_.qd - os_.qd_true, rtol=0, atol=1e-12)


def test_torque_limit_and_float32():
    arm = _arm("default", torch.float32)
    w = MujocoWorld(arm, None, batch_shape=(2,))
    obs = w.step(torch.tensor([[100.0, -100.0], [1.0, 2.0]]))
    assert obs.q.dtype == torch.float32 and obs.q.shape == (2, 2)
    assert obs.tau.tolist() == [[20.0, -8.0], [1.0, 2.0]]
    np.testing.assert_allclose(w.mj_model.actuator_ctrlrange, [[-20, 20], [-8, 8]])


# ---------------------------------------------------------------------------- camera and detector
def _fully_visible(world, q):
    """Marker area with the arm drawn / with the arm hidden (group LINK_GROUP off): 1 when
    nothing covers the marker. Test-side ground truth only."""
    mujoco = import_mujoco()
    opt = mujoco.MjvOption()
    opt.geomgroup[LINK_GROUP] = 0
    _, area_all, _ = detect_marker(world.render(q))
    _, area_alone, found_alone = detect_marker(world.render(q, opt))
    return (area_all >= 0.99 * area_alone) & found_alone


@needs_gl
def test_detector_matches_pinhole_projection(default_world):
    """Default arm and camera rendered at 320x240: the detected marker centre agrees with the
    pinhole projection of the end-effector to < 0.5 px RMS (camera pixels) where it is fully seen."""
    arm, cam, w = default_world
    q = sample_joint_configurations(arm, 48, seed=1)
    w.reset(q)
    v_true, in_image = cam.ee_pixels(arm, q)
    uv, area, found = detect_marker(w.images)
    v = torch.as_tensor(uv) / w.render_scale  # a centred camera: render pixels = render_scale x camera pixels
    torch.testing.assert_close(v, torch.as_tensor(w.render_geometry.to_camera(uv)), rtol=0, atol=1e-9)
    full = torch.as_tensor(_fully_visible(w, q) & found) & in_image
    assert int(full.sum()) >= 24
    err = (v - v_true)[full]
    rms = float(err.pow(2).sum(-1).mean().sqrt())
    assert rms < 0.5, rms
    assert torch.equal(torch.as_tensor(found), in_image)  # the default camera sees every sample


@needs_gl
def test_detector_with_off_centre_intrinsics():
    """fx != fy and a shifted principal point (rendered on a larger symmetric image, detections
    mapped back): the detector still agrees with the projection (a wrong sign or scale would be
    tens of pixels off)."""
    arm = _arm("default")
    cam = PinholeCamera.looking_at([0.2, -1.6, 1.0], [0.15, 0.0, 0.6], fx=300.0, fy=340.0, cx=180.0,
                                   cy=110.0, width=320, height=240)
    w = MujocoWorld(arm, cam, batch_shape=(16,), marker_radius=0.02)
    q = sample_joint_configurations(arm, 16, seed=4)
    w.reset(q)
    uv, _, found = detect_marker(w.images)
    v_true, in_image = cam.ee_pixels(arm, q)
    ok = torch.as_tensor(_fully_visible(w, q) & found) & in_image
    assert int(ok.sum()) >= 6
    # f = fy = 340 render px: width = 2 f max(cx, W - cx) / fx = 408, height = 2 max(cy, H - cy) = 260
    assert (w.renderer.width, w.renderer.height) == (408, 260)
    err = (torch.as_tensor(w.render_geometry.to_camera(uv)) - v_true)[ok]
    assert float(err.pow(2).sum(-1).mean().sqrt()) < 0.5


@needs_gl
def test_occluded_marker_is_not_visible():
    """A camera behind the elbow looking down the forearm at the marker: the projection is in the
    image, but the arm hides the marker, so visible is False; from the other side it is seen."""
    arm = _arm("default")
    q = torch.tensor([0.3, 0.6], dtype=torch.float64)
    elbow = arm.frame_pose(q, "forearm")[:3, 3]
    ee = arm.forward_kinematics(q)
    d = (elbow - ee) / torch.linalg.norm(elbow - ee)
    intr = dict(fx=200.0, fy=200.0, cx=160.0, cy=120.0, width=320, height=240)
    for eye, seen in ((elbow + 0.15 * d, False), (ee - 0.6 * d, True)):
        cam = PinholeCamera.looking_at(eye, ee, up=[1.0, 0.0, 0.0], **intr)
        w = MujocoWorld(arm, cam, batch_shape=(), marker_radius=0.02, link_radius=0.015)
        w.reset(q)
        obs = w.step(torch.zeros(2, dtype=torch.float64))  # a second frame (vd needs two)
        _, in_image = cam.ee_pixels(arm, q)
        assert bool(in_image)
        assert bool(obs.visible) is seen
        w.close()


@needs_gl
def test_observation_comes_from_the_image_not_the_projection(default_world, monkeypatch):
    """Shifting the camera's projection by 100 px moves v_true but not v (no leak)."""
    arm, cam, w = default_world
    q = sample_joint_configurations(arm, 48, seed=5)
    v_ref = w.reset(q).v.clone()
    orig = cam.ee_pixels_and_velocity

    def shifted(arm_, q_, qd_):
        v, vd, vis = orig(arm_, q_, qd_)
        return v + 100.0, vd, vis

    monkeypatch.setattr(cam, "ee_pixels_and_velocity", shifted)
    obs = w.reset(q)
    assert torch.equal(obs.v, v_ref)
    assert float((obs.v_true - obs.v).abs().min()) > 90.0


@needs_gl
def test_camera_period_visible_and_finite_difference_vd():
    """camera_period=5: frames at steps 0, 5, 10; visible needs two successive detections (none
    at reset); vd = (v_k - v_{k-5}) / (5 dt); between frames visible is False and v is held."""
    arm = _arm("default")
    cam = default_camera(arm)
    w = MujocoWorld(arm, cam, batch_shape=(2,), camera_period=5, render_scale=0.5, marker_radius=0.02)
    obs = w.reset(torch.tensor([[0.1, 0.2], [-0.3, 0.5]], dtype=torch.float64))
    assert not obs.visible.any()
    v_prev = obs.v.clone()
    tau = torch.tensor([[3.0, 1.0], [-2.0, 0.5]], dtype=torch.float64)
    for k in range(1, 11):
        obs = w.step(tau)
        if k % 5:
            assert not obs.visible.any() and torch.equal(obs.v, v_prev)
        else:
            assert obs.visible.all()
            torch.testing.assert_close(obs.vd, (obs.v - v_prev) / (5 * w.dt))
            v_prev = obs.v.clone()


@needs_gl
def test_frame_difference_vd_is_predicted_by_the_windowed_camera_model():
    """The detector's vd is a difference of two frames one camera period apart, so it lags the
    instantaneous image velocity by about half a period. The world says so (``vd_window``, which
    ``agent_config`` gives an agent whose config leaves it ``None``), and the windowed prediction
    (``visual_prediction`` with that window, on the true q, qd, qdd at the frame) explains the
    frame difference of the true projections to a tenth of the lag, and the detections up to the
    detector's own noise (~15 px/s here: 0.1 px over 10 ms, twice). Joint limits off: a clamp
    inside the window is not a constant-acceleration path."""
    from torch_aif.experiments.build import agent_config
    from torch_aif.inference import AgentConfig, visual_prediction
    arm = _arm("default")
    cam = default_camera(arm)
    w = MujocoWorld(arm, cam, batch_shape=(3,), camera_period=10, render_scale=0.5, marker_radius=0.02,
                    joint_limits="none")
    assert w.vd_window == pytest.approx(10 * w.dt) and Simulator(arm, cam).vd_window == 0.0
    assert agent_config(AgentConfig(vd_window=None), arm, world=w)[0].vd_window == pytest.approx(0.01)
    assert agent_config(AgentConfig(vd_window=None), arm)[0].vd_window == 0.0
    assert agent_config(AgentConfig(vd_window=0.0), arm, world=w)[0].vd_window == 0.0
    g_v = lambda q: cam.ee_pixels(arm, q)[0]
    obs = w.reset(torch.tensor([[0.1, 0.2], [-0.3, 0.5], [0.6, -0.4]], dtype=torch.float64))
    tau = torch.tensor([[6.0, 2.0], [-5.0, 1.5], [4.0, -3.0]], dtype=torch.float64)
    err = {k: [] for k in ("det_inst", "det_win", "true_inst", "true_win")}
    v_prev = None
    for k in range(1, 301):
        obs = w.step(tau * math.cos(0.02 * k))
        if k % 10:
            continue
        if v_prev is not None and obs.visible.all():
            frame_diff = (obs.v_true - v_prev) / w.vd_window
            _, vd_win = visual_prediction(g_v, obs.q_true, obs.qd_true, obs.qdd_true, vd_window=w.vd_window)
            for key, a, b in (("det_inst", obs.vd, obs.vd_true), ("det_win", obs.vd, vd_win),
                              ("true_inst", frame_diff, obs.vd_true), ("true_win", frame_diff, vd_win)):
                err[key].append((a - b).norm(dim=-1))
        v_prev = obs.v_true.clone()
    e = {k: float(torch.cat(v).mean()) for k, v in err.items()}
    assert len(err["det_inst"]) >= 25 and e["true_inst"] > 20.0, e   # px/s: the lag at these accelerations
    assert e["true_win"] < 0.2 * e["true_inst"], e
    assert e["det_win"] < 0.7 * e["det_inst"], e


@needs_gl
def test_state_round_trip_reproduces_observations():
    arm = _arm("default")
    w = MujocoWorld(arm, default_camera(arm), batch_shape=(2,), camera_period=2, render_scale=0.5,
                    marker_radius=0.02)
    w.reset(torch.tensor([0.2, -0.2], dtype=torch.float64))
    tau = torch.tensor([1.0, -0.5], dtype=torch.float64)
    for _ in range(3):
        w.step(tau)
    state = w.get_state()
    first = [w.step(tau) for _ in range(4)]
    w.set_state(state)
    again = [w.step(tau) for _ in range(4)]
    for a, b in zip(first, again):
        assert torch.equal(a.q_true, b.q_true) and torch.equal(a.v, b.v) and torch.equal(a.vd, b.vd)
        assert torch.equal(a.visible, b.visible)


# ---------------------------------------------------------------------------- errors
def test_bad_arguments_are_one_line():
    arm = _arm("default")
    cases = [
        (dict(joint_limits="soft"), ValueError, "joint_limits"),
        (dict(render_scale=0.0), ValueError, "render_scale"),
        (dict(marker_radius=0.01, link_radius=0.02), ValueError, "link_radius"),
        (dict(camera=object()), TypeError, "camera"),
        (dict(integrator="implicit"), ValueError, "integrator"),
    ]
    for kw, exc, word in cases:
        with pytest.raises(exc) as info:
            MujocoWorld(arm, **kw)
        assert word in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ValueError, match="tau has shape"):
        MujocoWorld(arm).step(torch.zeros(3, dtype=torch.float64))


def test_payload_and_gravity_follow_the_arm():
    """A payload added before and after the world was built (and gravity changed) reaches MuJoCo:
    M and the bias agree with the Arm's again, and a trajectory with the payload agrees with
    the built-in simulator; clear_payload brings the URDF model back."""
    arm = _arm("arm3dof")
    arm.add_payload(0.4, [0.03, -0.02, 0.05])
    w = MujocoWorld(arm, None, joint_limits="none")
    arm.add_payload(0.7, [0.0, 0.04, 0.0])
    arm.set_gravity([0.5, 0.0, -9.0])
    q = sample_joint_configurations(arm, 8, seed=6)
    qd = torch.randn(8, arm.n_dof, dtype=torch.float64, generator=torch.Generator().manual_seed(8))
    for _ in range(2):
        M, bias = w.mujoco_dynamics(q.numpy(), qd.numpy())
        M_arm, b_arm = arm.mass_matrix(q).numpy(), (arm.bias_forces(q, qd) - arm.damping * qd).numpy()
        assert np.abs(M - M_arm).max() <= 1e-6 * np.abs(M_arm).max()
        assert np.abs(bias - b_arm).max() <= 1e-6 * np.abs(b_arm).max()
        arm.clear_payload()  # second pass: the URDF model again
    arm.add_payload(1.5, [0.02, 0.0, 0.0])
    s = Simulator(arm, None, integrator="semi_implicit_euler", joint_limits="none")
    w.reset(), s.reset()
    tau = torch.tensor([2.0, -1.0, 0.5], dtype=torch.float64)
    for _ in range(300):
        ow, os_ = w.step(tau), s.step(tau)
    assert float((ow.q_true - os_.q_true).abs().max()) < 1e-9
    loaded = float(ow.q_true.abs().max())
    arm.clear_payload()
    w.reset()
    for _ in range(300):
        ow = w.step(tau)
    assert abs(float(ow.q_true.abs().max()) - loaded) > 1e-3  # the payload mattered


@pytest.mark.slow
def test_missing_gl_backend_is_one_line():
    """A GL backend whose library is missing (OSMesa here) gives a one-line error naming
    MUJOCO_GL and the fix; checked in a subprocess so this process keeps its EGL context."""
    import ctypes.util
    if ctypes.util.find_library("OSMesa"):
        pytest.skip("OSMesa is installed here: MUJOCO_GL=osmesa would render")
    code = ("from torch_aif.robot import DEFAULT_URDF, Arm, default_camera\n"
            "from torch_aif.sim.mujoco_world import MujocoWorld\n"
            "arm = Arm.from_urdf(DEFAULT_URDF)\n"
            "try:\n    MujocoWorld(arm, default_camera(arm))\n    print('RENDERED')\n"
            "except (RuntimeError, ImportError) as e:\n    print('ERROR', repr(str(e)))\n")
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}  # mujoco.egl set it here
    env["MUJOCO_GL"] = "osmesa"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    line = out.stdout.strip().splitlines()[-1]
    assert line.startswith("ERROR") and "MUJOCO_GL='osmesa'" in line and "\\n" not in line, out.stdout + out.stderr
    assert "egl" in line  # the fix is named


# ---------------------------------------------------------------------------- config wiring
@needs_gl
@pytest.mark.slow
def test_config_sim_mujoco_builds_the_world():
    from torch_aif.experiments.build import build_arm, build_sim
    from torch_aif.experiments.config import ConfigError, compose
    cfg = compose("paper", ["sim=mujoco"])
    arm, cam = build_arm(cfg.robot)
    w = build_sim(cfg.sim, arm, cam, (2,), 0)
    assert isinstance(w, MujocoWorld) and (w.renderer.width, w.renderer.height) == (320, 240)
    assert w.render_geometry.focal == 250.0
    assert w.camera_period == 10 and w.integrator == "semi_implicit_euler"
    assert type(build_sim(compose("paper", []).sim, arm, cam, (2,), 0)) is Simulator
    for ov, key in ((["sim=mujoco", "sim.mujoco.render_scale=0"], "sim.mujoco.render_scale"),
                    (["sim=mujoco", "sim.mujoco.colour=1"], "sim.mujoco.colour"),
                    (["sim.joint_limits=mujoco"], "sim.joint_limits"),
                    (["sim.engine=bullet"], "sim.engine")):
        with pytest.raises(ConfigError) as info:
            compose("paper", ov)
        assert str(info.value).startswith(key) and "\n" not in str(info.value)


# ---------------------------------------------------------------------------- pictures
@needs_gl
def test_camera_frames_annotate_and_write_a_gif(tmp_path):
    from PIL import Image

    from torch_aif.sim.mujoco_world import CameraFrames
    arm = _arm("default")
    w = MujocoWorld(arm, default_camera(arm), batch_shape=(2,), camera_period=5, render_scale=0.5,
                    marker_radius=0.02)
    frames = CameraFrames(w, period=0.01)
    assert frames.every == 10
    obs = w.reset(torch.tensor([0.2, -0.3], dtype=torch.float64))
    v_hat = obs.v_true + 30.0  # a prediction 30 px off, drawn in cyan
    for k in range(1, 31):
        obs = w.step(torch.zeros(2, 2, dtype=torch.float64))
        if frames.due(k):
            img = frames.record(obs, v_hat)
    assert len(frames.frames) == 3
    uv = w.render_geometry.to_render(obs.v[0].numpy())
    c, r = int(uv[0]), int(uv[1])
    assert tuple(img[r, c + 3]) == CameraFrames.GREEN  # the detection's cross (visible)
    uh = w.render_geometry.to_render(v_hat[0].numpy())
    assert tuple(img[int(uh[1]), int(uh[0]) + 3]) == CameraFrames.CYAN
    path = frames.write_gif(tmp_path / "camera.gif")
    with Image.open(path) as gif:
        assert gif.n_frames == 3 and gif.size == (320, 240)
    # through a checkpoint (torch.save, weights_only load) and back: the same frames, bit for bit
    torch.save(frames.state_dict(), tmp_path / "frames.pt")
    back = CameraFrames(w, period=0.01)
    back.load_state_dict(torch.load(tmp_path / "frames.pt", weights_only=True))
    assert len(back.frames) == 3 and all(np.array_equal(a, b) for a, b in zip(frames.frames, back.frames))
    assert (tmp_path / "frames.pt").stat().st_size < 3 * img.nbytes / 10   # compressed


@needs_gl
@pytest.mark.slow
def test_reach_on_mujoco_writes_camera_gif(tmp_path):
    """reach sim=mujoco end to end (analytic models, 0.1 s): metrics, and camera.gif of arm 0."""
    import json
    from pathlib import Path

    from torch_aif.experiments import cli
    from torch_aif.experiments.reach import run_reach
    argv = [f"out_dir={tmp_path}", "name=mj", "sim=mujoco", "predictor=analytic", "duration=0.1",
            "goal.n_random=1", "progress=false", "figures=false"]
    assert cli.main("reach", run_reach, argv) == 0
    d = Path(tmp_path) / "reach" / "mj"
    m = json.loads((d / "metrics.json").read_text())
    assert m["n_goals"] == 2 and (d / "camera.gif").is_file()


def _gif_frames(path):
    from PIL import Image, ImageSequence
    with Image.open(path) as gif:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]


@needs_gl
@pytest.mark.slow
def test_reach_on_mujoco_resumed_writes_the_same_camera_gif(tmp_path, monkeypatch, crash_after):
    """A reach sim=mujoco killed after its first checkpoint and resumed writes the camera.gif of an
    uninterrupted run (frame count and pixels): the frames recorded before the checkpoint come
    back from it, those the killed run recorded after it are not kept twice.

    0.15 s at dt 1 ms: frames at steps 50, 100, 150 (every 0.05 s), checkpoints at 60, 120 and
    150; the crash comes at the log point of step 100, after its frame was recorded."""
    from torch_aif.experiments import cli
    from torch_aif.experiments.reach import run_reach
    argv = [f"out_dir={tmp_path}", "sim=mujoco", "predictor=analytic", "duration=0.15", "checkpoint_period=0.06",
            "progress=false", "figures=false", "tensorboard=true", "threads=0"]
    assert cli.main("reach", run_reach, [*argv, "name=ref"]) == 0

    saved = crash_after(lambda saved, step, values: saved == [60] and step == 100)
    with pytest.raises(KeyboardInterrupt):
        cli.main("reach", run_reach, [*argv, "name=crash"])
    monkeypatch.undo()
    d = tmp_path / "reach"
    assert saved == [60] and not (d / "crash" / "metrics.json").exists()
    assert cli.main("reach", run_reach, [*argv, "name=crash"]) == 0

    ref, res = _gif_frames(d / "ref" / "camera.gif"), _gif_frames(d / "crash" / "camera.gif")
    assert len(ref) == 3 and len(res) == len(ref)
    assert not np.array_equal(ref[0], ref[2])   # the arm moved: the frames are not all alike
    for a, b in zip(ref, res):
        assert np.array_equal(a, b)        # rendering is deterministic given the state: bit-exact
    assert (d / "crash" / "camera.gif").read_bytes() == (d / "ref" / "camera.gif").read_bytes()
    # tensorboard's camera/frame images: the same steps (the killed run's step 100 purged)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def image_steps(run_dir):
        ea = EventAccumulator(str(run_dir / "tb"), size_guidance={"images": 0})
        ea.Reload()
        return [e.step for e in ea.Images("camera/frame")]
    assert image_steps(d / "crash") == image_steps(d / "ref") == [50, 100, 150]
