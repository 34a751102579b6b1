"""ProjectivePredictor (``g_v`` by online camera calibration on the known forward kinematics):
it learns cameras it was not given, on several arms; noise, derivatives, shapes, dtypes, state,
forgetting, outliers and its config errors."""
import copy
from pathlib import Path

import pytest
import torch

from torch_aif.learners import ProjectivePredictor, projective_g_v
from torch_aif.robot import DEFAULT_URDF, Arm, PinholeCamera, auto_camera, default_camera

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def _body(name, dtype=torch.float64):
    if name == "default":
        arm = Arm.from_urdf(DEFAULT_URDF, dtype=dtype)
        return arm, default_camera(arm)
    arm = Arm.from_urdf(str(ASSETS / {"skew3": "arm3dof_skew.urdf", "general4": "arm4dof_general.urdf"}[name]),
                        dtype=dtype)
    return arm, auto_camera(arm)[0]


def _samples(arm, cam, n, seed=0):
    """Visible (q, v) pairs, q uniform in the joint ranges (unlimited joints: +-pi)."""
    g = torch.Generator().manual_seed(seed)
    lo = torch.where(torch.isfinite(arm.q_lower), arm.q_lower, torch.full_like(arm.q_lower, -3.14))
    hi = torch.where(torch.isfinite(arm.q_upper), arm.q_upper, torch.full_like(arm.q_upper, 3.14))
    q = lo + (hi - lo) * torch.rand(4 * n, arm.n_dof, generator=g, dtype=arm.dtype)
    v, vis = cam.ee_pixels(arm, q)
    return q[vis][:n], v[vis][:n]


@pytest.mark.parametrize("name", ["default", "skew3", "general4"])
def test_recovers_the_camera_exactly_and_averages_detection_noise(name):
    arm, cam = _body(name)
    q, v = _samples(arm, cam, 400)
    qh, vh = _samples(arm, cam, 300, seed=1)
    p = ProjectivePredictor(arm).double()
    assert float((p(qh) - vh).norm(dim=-1).max()) > 10.0            # the prior is not the camera
    for s in range(0, 400, 16):
        p.update(q[s:s + 16], v[s:s + 16])
    assert float((p(qh) - vh).norm(dim=-1).max()) < 1e-6
    noisy = ProjectivePredictor(arm).double()
    g = torch.Generator().manual_seed(2)
    noisy.update(q, v + 0.5 * torch.randn(v.shape, generator=g, dtype=v.dtype))
    rmse = float((noisy(qh) - vh).norm(dim=-1).pow(2).mean().sqrt())
    assert rmse < 0.25, rmse                                          # 0.5 px per axis in, averaged


def test_another_camera_is_another_model():
    """Nothing of the camera is given: two cameras on the same arm give two different fits,
    each exact for its own camera."""
    arm, cam = _body("skew3")
    other = PinholeCamera.looking_at([2.0, -1.5, 1.0], [0.0, 0.0, 0.4], fx=400, fy=420, cx=300, cy=250,
                                     width=640, height=480).to(torch.float64)
    for c in (cam, other):
        q, v = _samples(arm, c, 200)
        qh, vh = _samples(arm, c, 100, seed=1)
        p = projective_g_v(arm).double()
        p.update(q, v)
        assert float((p(qh) - vh).norm(dim=-1).max()) < 1e-6


def test_first_and_second_derivatives_match_finite_differences():
    arm, cam = _body("general4")
    p = ProjectivePredictor(arm).double()
    p.update(*_samples(arm, cam, 100))
    q = _samples(arm, cam, 3, seed=4)[0].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(p, (q,), eps=1e-6, atol=1e-5, rtol=1e-4)
    assert torch.autograd.gradgradcheck(p, (q,), eps=1e-6, atol=1e-4, rtol=1e-3)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("shape", [(), (1,), (2, 5)])
def test_shapes_and_dtypes(dtype, shape):
    arm, cam = _body("skew3")
    q, v = _samples(arm, cam, 100)
    p = ProjectivePredictor(arm).to(dtype)
    p.update(q.to(dtype), v.to(dtype))
    assert p.P.dtype == torch.float64 and p.S.dtype == torch.float64
    qq = _samples(arm, cam, 10, seed=3)[0][: max(1, int(torch.tensor(shape).prod()) if shape else 1)]
    qq = qq.reshape(*shape, 3)
    out = p(qq.to(dtype))
    assert out.shape == (*shape, 2) and out.dtype == dtype
    tol = dict(rtol=1e-3, atol=0.05) if dtype == torch.float32 else dict(rtol=1e-9, atol=1e-6)
    torch.testing.assert_close(out.double(), cam.ee_pixels(arm, qq)[0], **tol)


def test_state_round_trip_forgetting_a_moved_camera_and_outliers():
    arm, cam = _body("skew3")
    q, v = _samples(arm, cam, 300)
    p = ProjectivePredictor(arm).double()
    p.update(q, v)
    r = ProjectivePredictor(arm).double()
    r.load_state_dict(copy.deepcopy(p.state_dict()))
    qh, vh = _samples(arm, cam, 100, seed=1)
    torch.testing.assert_close(r(qh), p(qh), rtol=0, atol=0)
    # the camera moves: after forget_samples the new camera is learned from new samples
    moved = PinholeCamera.looking_at([1.5, 1.5, 1.2], [0.0, 0.0, 0.4], fx=500, fy=500, cx=320, cy=240,
                                     width=640, height=480).to(torch.float64)
    qn, vn = _samples(arm, moved, 200, seed=5)
    qm, vm = _samples(arm, moved, 100, seed=6)
    assert r.forget_samples() == int(r.n_seen)
    r.set_gate(enabled=False)        # a moved camera is a change of every row: not an outlier
    r.update(qn, vn)
    assert float((r(qm) - vm).norm(dim=-1).max()) < 1e-6
    # 1 % of the rows x1e3, after the first 100 (the gate takes a learner's first rows on trust):
    # gated, and the fit stays exact to the pixel
    d = ProjectivePredictor(arm).double()
    vb = v.clone()
    vb[[100, 200, 250]] *= 1e3
    gated = sum(d.update(q[s:s + 30], vb[s:s + 30])["gated"] for s in range(0, 300, 30))
    assert gated >= 3
    assert float((d(qh) - vh).norm(dim=-1).max()) < 1e-3


def test_bad_options_and_configs():
    arm, _ = _body("default")
    with pytest.raises(ValueError, match="invalid forgetting"):
        ProjectivePredictor(arm, forgetting=0)
    with pytest.raises(TypeError, match="needs a torch_aif.robot.Arm"):
        ProjectivePredictor("arm.urdf")
    from torch_aif.experiments.build import build_arm, build_predictor
    from torch_aif.experiments.config import ConfigError, compose
    root = Path(__file__).resolve().parents[2] / "configs"
    cfg = compose("paper", ["g_v=projective", "h=inertial"], root)
    arm, cam = build_arm(cfg.robot)
    assert isinstance(build_predictor(cfg.g_v, "g_v", arm, cam, torch.float64), ProjectivePredictor)
    with pytest.raises(ConfigError, match=r"h\.kind: 'projective' models g_v only"):
        compose("paper", ["h.kind=projective"], root)
    with pytest.raises(ConfigError, match=r"g_v\.options.*forgettin"):
        compose("paper", ["g_v=projective", "+g_v.options.forgettin=1"], root)
