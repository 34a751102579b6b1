"""The body-scaling rule of the agent config (torch_aif/experiments/scaling.py, issue 10).

Unit part (seconds): the rule reproduces the default arm's reference measurement and gives back
the unchanged AgentConfig there, gives finite positive values on every body (3-DOF skew arm,
4-DOF general arm, UR5, Panda), is deterministic and JSON round-trips. Closed-loop part: see
``test_closed_loop_scaled_vs_unscaled``.
"""
import dataclasses
import json
import math
import os

import pytest
import torch

import torch_aif.robot as robot
from torch_aif.experiments.scaling import (REFERENCE, BodyScales, body_scales, scale_factors,
                                           scaled_agent_config)
from torch_aif.inference import AgentConfig

DT = torch.float64
ASSETS = os.path.join(os.path.dirname(__file__), os.pardir, "assets")
SKEW3 = os.path.join(ASSETS, "arm3dof_skew.urdf")
GEN4 = os.path.join(ASSETS, "arm4dof_general.urdf")


def look_at_camera(arm, fill=0.8, n=512, seed=0):
    """A fixed 640x480 camera (fx = fy = 640) looking at the end-effector workspace from the side
    and above, at the distance where the workspace spans ~``fill`` of the image."""
    gen = torch.Generator().manual_seed(seed)
    lo = torch.where(torch.isfinite(arm.q_lower), arm.q_lower, arm.q_lower.new_tensor(-math.pi))
    hi = torch.where(torch.isfinite(arm.q_upper), arm.q_upper, arm.q_upper.new_tensor(math.pi))
    q = lo + (hi - lo) * torch.rand(n, arm.n_dof, generator=gen, dtype=DT)
    with torch.no_grad():
        p = arm.forward_kinematics(q)
    c = 0.5 * (p.max(0).values + p.min(0).values)
    R = float((p - c).norm(dim=-1).max())
    f = -torch.tensor([-0.3, -1.0, 0.35], dtype=DT)
    f = f / f.norm()
    x = torch.linalg.cross(f, torch.tensor([0, 0, 1.0], dtype=DT))
    x = x / x.norm()
    Rm = torch.stack([x, torch.linalg.cross(f, x), f], -1)
    d = 3.0 * R
    for _ in range(30):
        T = torch.eye(4, dtype=DT)
        T[:3, :3], T[:3, 3] = Rm, c - d * f
        cam = robot.PinholeCamera(640., 640., 320., 240., 640, 480, T)
        pix, vis = cam.project(p)
        ext = max(float(((pix[:, 0] - 320).abs() / 320).max()), float(((pix[:, 1] - 240).abs() / 240).max()))
        if abs(ext - fill) < 0.01 and bool(vis.all()):
            break
        d = d * (ext / fill) ** 0.7
    return cam


def _camera(arm):
    if hasattr(robot, "auto_camera"):
        return robot.auto_camera(arm)[0]
    return look_at_camera(arm)


def _zoo(name):
    # only a missing example-robot-data skips (ZooError); a URDF that no longer loads fails
    try:
        return robot.load_zoo_arm(name, dtype=DT)
    except robot.ZooError as e:
        pytest.skip(f"{name} not available: {e}")


def _panda():
    return _zoo("panda")


def _ur5():
    return _zoo("ur5")


BODIES = {
    "skew3": lambda: robot.Arm.from_urdf(SKEW3, dtype=DT),
    "gen4": lambda: robot.Arm.from_urdf(GEN4, dtype=DT),
    "ur5": _ur5,
    "panda": _panda,
}


@pytest.fixture(scope="module")
def default_world():
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    return arm, robot.default_camera(arm)


def test_reference_reproduced_on_default_arm(default_world):
    """The stored reference is the default arm's measurement, and on the default arm the rule
    returns AgentConfig's own values (every factor 1), for the noise-free and the noisy preset."""
    arm, cam = default_world
    s = body_scales(arm, cam, n_samples=1024, seed=0)
    for k, v in REFERENCE.items():
        assert getattr(s, k) == pytest.approx(v, rel=1e-5), k
    f = scale_factors(s)
    for k, v in f.items():
        assert v == pytest.approx(1.0, rel=1e-5), k
    for base in (AgentConfig(), AgentConfig.for_noise()):
        out = scaled_agent_config(base, s)
        for fld in dataclasses.fields(AgentConfig):
            a, b = getattr(out, fld.name), getattr(base, fld.name)
            if fld.name == "torque_limit":
                assert a == arm.effort_limit.tolist()        # taken from the body
            elif isinstance(b, float):
                assert a == pytest.approx(b, rel=1e-5), fld.name
            else:
                assert a == b, fld.name
    # another sample of the joint ranges gives nearly the same factors (the rule is not a
    # property of the seed): within 10 %
    f2 = scale_factors(body_scales(arm, cam, n_samples=1024, seed=1))
    for k, v in f2.items():
        assert v == pytest.approx(1.0, rel=0.1), k


@pytest.mark.parametrize("name", sorted(BODIES))
def test_finite_positive_on_every_body(name):
    arm = BODIES[name]()
    cam = _camera(arm)
    s = body_scales(arm, cam, n_samples=128, seed=0)
    for k in ("h_stiffness", "gn_ratio", "accel_ratio", "pixel_scale", "mass_eig_min", "mass_eig_max"):
        v = getattr(s, k)
        assert math.isfinite(v) and v > 0, (name, k, v)
    assert all(math.isfinite(x) and x > 0 for x in s.qdd_max)
    cfg = scaled_agent_config(AgentConfig(), s)
    for k in ("p_h", "k2", "gn_gain", "goal_precision", "p_v", "p_vd", "gn_damping", "goal_kp", "goal_kd"):
        v = getattr(cfg, k)
        assert math.isfinite(v) and v > 0, (name, k, v)
    assert cfg.torque_limit == arm.effort_limit.tolist()
    # the invariants of the rule hold
    base = AgentConfig()
    assert cfg.k2 * cfg.p_h == pytest.approx(base.k2 * base.p_h)
    assert cfg.gn_gain * cfg.p_h == pytest.approx(base.gn_gain * base.p_h)
    assert cfg.goal_precision / cfg.p_h == pytest.approx(base.goal_precision / base.p_h)
    assert cfg.goal_kd / math.sqrt(cfg.goal_kp) == pytest.approx(base.goal_kd / math.sqrt(base.goal_kp))
    assert cfg.p_h * s.h_stiffness <= base.p_h * REFERENCE["h_stiffness"] * (1 + 1e-9)
    assert cfg.p_v * s.pixel_scale ** 2 == pytest.approx(base.p_v * REFERENCE["pixel_scale"] ** 2)
    # the noise-free encoder precisions are kept; the noisy preset's correct the belief at least
    # as fast, relative to the body's S^(1/4), as on the default arm
    assert (cfg.p_q, cfg.p_qd) == (base.p_q, base.p_qd)
    noisy0 = AgentConfig.for_noise()
    noisy = scaled_agent_config(noisy0, s)
    for k in ("p_q", "p_qd"):
        rate, rate_ref = getattr(noisy, k) / s.h_stiffness ** 0.25, getattr(noisy0, k) / REFERENCE["h_stiffness"] ** 0.25
        assert rate >= rate_ref * (1 - 1e-9) or getattr(noisy, k) == getattr(base, k), (name, k)
        assert getattr(noisy0, k) <= getattr(noisy, k) <= getattr(base, k), (name, k)


def test_encoder_precisions_raised_only_below_the_noise_free_defaults(default_world):
    """``f_s = (S / S_ref)^(1/4)`` raises a low encoder precision (a noisy preset) up to the
    noise-free default, never lowers one and never raises one at or above the default."""
    arm, cam = default_world
    s = dataclasses.replace(body_scales(arm, cam, n_samples=64, seed=0), h_stiffness=16 * REFERENCE["h_stiffness"])
    assert scale_factors(s)["f_s"] == pytest.approx(2.0)
    base = AgentConfig()
    cases = [((20.0, 20.0), (40.0, 40.0)),          # noisy preset: x2
             ((300.0, 150.0), (400.0, 200.0)),      # x2, capped at the noise-free defaults
             ((1000.0, 500.0), (1000.0, 500.0)),    # above the defaults: kept
             ((0.0, 5.0), (0.0, 10.0))]             # an encoder term that is off stays off
    for (pq, pqd), want in cases:
        out = scaled_agent_config(dataclasses.replace(base, p_q=pq, p_qd=pqd), s)
        assert (out.p_q, out.p_qd) == pytest.approx(want), (pq, pqd)
    # a softer body than the default arm (S < S_ref) keeps them
    soft = dataclasses.replace(s, h_stiffness=REFERENCE["h_stiffness"] / 10)
    assert scale_factors(soft)["f_s"] == 1.0
    assert scaled_agent_config(AgentConfig.for_noise(), soft).p_q == AgentConfig.for_noise().p_q


def test_deterministic_and_json(default_world):
    arm = robot.Arm.from_urdf(SKEW3, dtype=DT)
    cam = _camera(arm)
    a = body_scales(arm, cam, n_samples=64, seed=3)
    b = body_scales(arm, cam, n_samples=64, seed=3)
    assert a == b
    back = BodyScales.from_dict(json.loads(a.to_json()))
    assert back == a
    assert scaled_agent_config(None, a) == scaled_agent_config(AgentConfig(), back)
    # no camera: the camera precisions stay; inf efforts survive JSON
    c = body_scales(arm, None, n_samples=16)
    assert c.pixel_scale is None
    assert scaled_agent_config(AgentConfig(), c).p_v == AgentConfig().p_v
    d = dataclasses.replace(c, effort=[float("inf")] * 3)
    assert BodyScales.from_dict(json.loads(d.to_json())) == d
    assert scaled_agent_config(AgentConfig(), d).torque_limit is None
    with pytest.raises(ValueError, match=r"needs the body's scales"):
        scaled_agent_config(AgentConfig(), None)


def _panda_or_copy(tmp_path):
    """The Panda (fingers locked) through the zoo, or a copy of its URDF with fixed fingers."""
    try:
        return robot.load_zoo_arm("panda", dtype=DT)
    except robot.ZooError:   # not installed through the package's file list: look for the file
        pass
    import glob
    import site
    paths = []
    for sp in site.getsitepackages():
        paths += glob.glob(os.path.join(sp, "cmeel.prefix/share/example-robot-data/robots/"
                                            "panda_description/urdf/panda.urdf"))
    if not paths:
        pytest.skip("example-robot-data (the Panda URDF) not installed")
    text = open(paths[0]).read().replace('type="prismatic"', 'type="fixed"')
    p = tmp_path / "panda_fixed_fingers.urdf"
    p.write_text(text)
    return robot.Arm.from_urdf(str(p), ee_link="panda_hand", dtype=DT)


@pytest.mark.slow
def test_closed_loop_scaled_vs_unscaled(tmp_path):
    """Panda, analytic models, 3 random joint goals, 0.15 s (150 steps, a few seconds per config
    on one core). With the default config the ``h`` term is ~100x too stiff for the explicit
    belief update at 1 ms (dt k0 p_h S ~ 17 against ~0.16 on the default arm): the belief leaves
    the arm within 0.1 s (measured: |mu - q| 89 rad at 0.1 s, one arm flagged diverged at 0.15 s).
    With the scaled config it tracks the arm (|mu - q| < 6e-3 rad) and every arm moves toward its
    goal. The full protocol (20 + 10 goals, 5 s) is in the issue-10 report."""
    import torch_aif.learners as learners
    import torch_aif.sim as sim_mod
    from torch_aif.inference import ActiveInferenceAgent

    torch.manual_seed(0)
    arm = _panda_or_copy(tmp_path)
    cam = _camera(arm)
    g_v, h = learners.analytic_g_v(arm, cam), learners.analytic_h(arm)
    gen = torch.Generator().manual_seed(0)
    lo, hi = arm.q_lower, arm.q_upper
    q_goal = lo + 0.1 * (hi - lo) + 0.8 * (hi - lo) * torch.rand(3, arm.n_dof, generator=gen, dtype=DT)
    scaled = scaled_agent_config(AgentConfig(), body_scales(arm, cam))
    unscaled = AgentConfig(torque_limit=arm.effort_limit.tolist())
    out = {}
    for name, cfg in (("scaled", scaled), ("unscaled", unscaled)):
        sim = sim_mod.Simulator(arm, cam, batch_shape=(3,), integrator="semi_implicit_euler",
                                true_acceleration=False)
        obs = sim.reset()
        err0 = (obs.q_true - q_goal).norm(dim=-1)
        agent = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
        agent.reset(obs.q.clone())
        agent.set_goal(q_star=q_goal)
        belief_err = torch.zeros(3, dtype=DT)
        for _ in range(150):
            obs = sim.step(agent.step(obs))
            belief_err = torch.maximum(belief_err, (agent.belief.mu - obs.q_true).abs().max(-1).values)
        out[name] = dict(belief_err=belief_err, progress=err0 - (obs.q_true - q_goal).norm(dim=-1),
                         diverged=agent.diverged.clone())
    print({k: {a: b.tolist() for a, b in v.items()} for k, v in out.items()})
    s, u = out["scaled"], out["unscaled"]
    assert not s["diverged"].any()
    assert (s["belief_err"] < 0.02).all()
    assert (s["progress"] > 0.2).all()                  # every arm moves toward its goal
    assert bool(u["diverged"].any()) or bool((u["belief_err"] > 1.0).any())
