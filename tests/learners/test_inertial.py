"""InertialPredictor (``h`` by inertial-parameter regression): it learns a body it was not told,
from the exploration stream, on several arms; derivatives, shapes, dtypes, state, forgetting,
outliers and its config errors."""
import copy
import warnings

import pytest
import torch

from torch_aif.learners import InertialPredictor, analytic_h, inertial_h
from torch_aif.learners.stream import ExplorationStream, held_out_trajectory
from torch_aif.robot import DEFAULT_URDF, Arm
from torch_aif.sim import scaled_exploration

from pathlib import Path

ASSETS = Path(__file__).resolve().parents[1] / "assets"
URDFS = {"default": DEFAULT_URDF, "skew3": str(ASSETS / "arm3dof_skew.urdf"),
         "general4": str(ASSETS / "arm4dof_general.urdf")}


def _arm(name, dtype=torch.float64):
    return Arm.from_urdf(URDFS[name], dtype=dtype)


def _osc(arm):
    return {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in scaled_exploration(arm).items()}


def _stream(arm, n_samples, seed=0, qdd_target="true"):
    st = ExplorationStream(arm, None, batch_shape=(16,), seed=seed, oscillator=_osc(arm), qdd_target=qdd_target)
    return st.take(n_samples)["h"]


def _heldout(arm):
    ho = held_out_trajectory(arm, None, duration=1.0, oscillator=_osc(arm), seed=12345)
    ok = ~ho["at_limit"]
    return ho["x_h"][ok], ho["qdd"][ok]


def _random_rows(arm, n, seed=0):
    """``(x = (a, q, qd), y = qdd)`` at random states (q in the ranges, torques within a third of
    the effort limits) with the exact ``h``: no simulation, every parameter excited."""
    g = torch.Generator().manual_seed(seed)
    lo = torch.clamp(arm.q_lower, min=-3.0)
    hi = torch.clamp(arm.q_upper, max=3.0)
    q = lo + (hi - lo) * torch.rand(n, arm.n_dof, generator=g, dtype=arm.dtype)
    qd = torch.randn(n, arm.n_dof, generator=g, dtype=arm.dtype)
    eff = torch.where(torch.isfinite(arm.effort_limit), arm.effort_limit, torch.full_like(arm.effort_limit, 10.0))
    a = eff / 3 * (2 * torch.rand(n, arm.n_dof, generator=g, dtype=arm.dtype) - 1)
    with torch.no_grad():
        return torch.cat([a, q, qd], -1), arm.forward_dynamics(q, qd, a)


def _nmse(p, x, y):
    with torch.no_grad():
        return float((((p(x) - y) ** 2).mean(0) / y.var(0)).mean())


@pytest.mark.parametrize("name", ["default", "skew3", "general4"])
def test_learns_the_body_exactly_from_exact_rows(name):
    arm = _arm(name)
    x, y = _random_rows(arm, 400)
    xh, yh = _random_rows(arm, 300, seed=1)
    p = InertialPredictor(arm).double()
    assert _nmse(p, xh, yh) > 1e-2             # the prior is not the body
    for s in range(0, 400, 40):
        p.update(x[s:s + 40], y[s:s + 40])
    assert _nmse(p, xh, yh) < 1e-9
    torch.testing.assert_close(p.beta, arm.damping, rtol=1e-4, atol=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["default", "skew3", "general4"])
def test_learns_the_body_from_the_exploration_stream(name):
    """Exact targets: the rigid-body model is exact, so what is left is the ridge's pull toward
    the prior in the weakly excited directions (~5e-6 on the 4-DOF arm at 1,600 samples, ~1e-9 on
    the others); the finite-difference targets of the real stream leave an O(dt) bias, still far
    below the MLP's (1e-2 - 1e-1 on these streams)."""
    arm = _arm(name)
    x, y = _stream(arm, 1600)
    xh, yh = _heldout(arm)
    p = InertialPredictor(arm).double()
    assert _nmse(p, xh, yh) > 1e-2             # the prior is not the body
    for s in range(0, x.shape[0], 160):        # online, in chunks
        p.update(x[s:s + 160], y[s:s + 160])
    assert _nmse(p, xh, yh) < 1e-4
    torch.testing.assert_close(p.beta, arm.damping, rtol=0.3, atol=1e-3)   # damping: the least excited
    xf, yf = _stream(arm, 1600, seed=1, qdd_target="finite_difference")
    q = InertialPredictor(arm).double()
    q.update(xf, yf)
    assert _nmse(q, xh, yh) < 1e-3


def test_it_is_not_told_the_body():
    """The predictor keeps a copy of the kinematics with zero inertias: a change of the arm's
    masses after construction changes nothing, and two arms that differ only in mass give the
    same prediction before learning."""
    arm = _arm("skew3")
    p = InertialPredictor(arm).double()
    assert float(p.kinematics.body_mass.abs().sum()) == 0.0 and float(p.kinematics.damping.abs().sum()) == 0.0
    xh, _ = _random_rows(arm, 50)
    before = p(xh)
    arm.add_payload(3.0)
    torch.testing.assert_close(p(xh), before, rtol=0, atol=0)


def test_first_and_second_derivatives_match_finite_differences():
    arm = _arm("general4")
    p = InertialPredictor(arm).double()
    x, y = _random_rows(arm, 300)
    p.update(x, y)
    xs = x[:3].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(p, (xs,), eps=1e-6, atol=1e-5, rtol=1e-4)
    assert torch.autograd.gradgradcheck(p, (xs,), eps=1e-6, atol=1e-4, rtol=1e-3)


def _zoo_or_asset(name):
    if name == "panda":
        from torch_aif.robot.zoo import load_zoo_arm
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return load_zoo_arm("panda", dtype=torch.float64)
    return _arm(name)


def _true_body(arm) -> InertialPredictor:
    """The predictor with the arm's own inertial parameters and damping as its estimate."""
    p = InertialPredictor(arm).double()
    p.phi.copy_(torch.cat([arm.inertial_parameters().reshape(-1), arm.damping]))
    return p


@pytest.mark.parametrize("name", ["skew3", "general4", "panda"])
def test_with_the_true_body_it_is_the_arms_forward_dynamics(name):
    """``M_theta^-1 (a - b_theta - beta qd)`` at ``theta`` = the arm's parameters is
    ``Arm.forward_dynamics`` (its own CRBA, RNEA and Cholesky solve, checked against Pinocchio)."""
    arm = _zoo_or_asset(name)
    x, y = _random_rows(arm, 64, seed=2)
    with torch.no_grad():
        out = _true_body(arm)(x)
    torch.testing.assert_close(out, y, rtol=1e-12, atol=1e-12 * float(y.abs().max()))


@pytest.mark.parametrize("name", ["skew3", "panda"])
def test_input_jacobian_matches_finite_differences(name):
    """``d qdd / d(a, q, qd)`` (the analytic Jacobian behind autograd) against central differences, float64."""
    arm = _zoo_or_asset(name)
    p = _true_body(arm)
    x, _ = _random_rows(arm, 2, seed=3)
    assert torch.autograd.gradcheck(p, (x.clone().requires_grad_(True),), eps=1e-5, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("name", ["general4", "panda"])
def test_jacobian_by_every_route_is_the_arms(name):
    """The analytic input Jacobian through every route the agent may take (autograd,
    ``torch.func`` VJP under vmap, forward mode, a dual tensor) and its derivative (``torch.func.grad``
    over the Jacobian) equal autograd through ``Arm.forward_dynamics`` at the true body."""
    from torch_aif.inference.free_energy import model_jacobian
    import torch.autograd.forward_ad as fwAD
    arm = _zoo_or_asset(name)
    p = _true_body(arm)
    x, _ = _random_rows(arm, 3, seed=4)
    n = arm.n_dof
    ref_fn = lambda x: arm.forward_dynamics(x[..., n:2 * n], x[..., 2 * n:], x[..., :n])   # noqa: E731
    J_ref = model_jacobian(ref_fn, x)[1]
    tol = dict(rtol=1e-9, atol=1e-9 * float(J_ref.abs().max()))
    torch.testing.assert_close(torch.autograd.functional.jacobian(p, x).diagonal(dim1=0, dim2=2).permute(2, 0, 1),
                               J_ref, **tol)
    for mode in ("reverse", "forward"):
        torch.testing.assert_close(model_jacobian(p, x, mode)[1], J_ref, **tol)
    t = torch.randn_like(x)
    with fwAD.dual_level():
        tangent = fwAD.unpack_dual(p(fwAD.make_dual(x.clone().requires_grad_(True), t))).tangent
    torch.testing.assert_close(tangent, (J_ref @ t.unsqueeze(-1)).squeeze(-1), **tol)
    hess = lambda f: torch.func.grad(lambda x: (model_jacobian(f, x)[1] ** 2).sum())(x)   # noqa: E731
    H_ref = hess(ref_fn)
    torch.testing.assert_close(hess(p), H_ref, rtol=1e-8, atol=1e-8 * float(H_ref.abs().max()))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("shape", [(), (1,), (2, 5)])
def test_shapes_and_dtypes(dtype, shape):
    arm = _arm("skew3")
    x, y = _random_rows(arm, 300)
    p = InertialPredictor(arm).to(dtype)
    p.update(x.to(dtype), y.to(dtype))
    assert p.phi.dtype == torch.float64 and p.A.dtype == torch.float64    # the estimate stays float64
    xq = x[:10].reshape(-1, 9)[: (1 if not shape else int(torch.tensor(shape).prod()))].reshape(*shape, 9).to(dtype)
    out = p(xq)
    assert out.shape == (*shape, 3) and out.dtype == dtype
    ref = InertialPredictor(arm).double()
    ref.update(x, y)
    tol = dict(rtol=2e-3, atol=2e-3 * float(y.abs().max())) if dtype == torch.float32 else dict(rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(out.double(), ref(xq.double()), **tol)


@pytest.mark.slow
def test_state_dict_round_trip_and_forgetting_a_changed_body():
    arm = _arm("skew3")
    x, y = _stream(arm, 2000)
    p = InertialPredictor(arm).double()
    p.update(x, y)
    q = InertialPredictor(arm).double()
    q.load_state_dict(copy.deepcopy(p.state_dict()))
    xh, yh = _heldout(arm)   # a stream, not random rows: forgetting matters where the data are poor
    torch.testing.assert_close(q(xh), p(xh), rtol=0, atol=0)
    # the body changes (a 1.5 kg payload); a few hundred new samples after forget_samples()
    # learn it, while without forgetting the old data keep the model near the old body
    heavy = copy.deepcopy(arm)
    heavy.add_payload(1.5)
    xn, yn = _stream(heavy, 320, seed=3)
    xh2, yh2 = _heldout(heavy)
    assert q.forget_samples() == int(q.n_seen)
    q.update(xn, yn)
    p.update(xn, yn)
    assert _nmse(q, xh2, yh2) < 0.1 * _nmse(p, xh2, yh2)


def test_outlier_rows_are_gated_and_the_model_stays_finite():
    arm = _arm("skew3")
    x, y = _random_rows(arm, 3000)
    xh, yh = _random_rows(arm, 300, seed=1)
    clean = InertialPredictor(arm).double()
    dirty = InertialPredictor(arm).double()
    g = torch.Generator().manual_seed(0)
    yb = y.clone()
    rows = torch.randperm(y.shape[0], generator=g)[: y.shape[0] // 100]
    yb[rows] *= 1e3
    gated = 0.0
    for s in range(0, x.shape[0], 160):
        clean.update(x[s:s + 160], y[s:s + 160])
        gated += dirty.update(x[s:s + 160], yb[s:s + 160])["gated"]
    assert torch.isfinite(dirty.phi).all()
    assert gated >= 0.9 * rows.numel()
    assert _nmse(dirty, xh, yh) < 2 * _nmse(clean, xh, yh) + 1e-6


def test_bad_options_and_inputs():
    arm = _arm("default")
    with pytest.raises(ValueError, match="invalid ridge"):
        InertialPredictor(arm, ridge=0)
    with pytest.raises(ValueError, match="invalid forgetting"):
        InertialPredictor(arm, forgetting=1.5)
    with pytest.raises(TypeError, match="needs a torch_aif.robot.Arm"):
        InertialPredictor(object())
    p = inertial_h(arm)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 6\)"):
        p(torch.zeros(4, 5, dtype=torch.float64))


def test_configs_build_it_for_h_and_refuse_it_for_g_v():
    from torch_aif.experiments.build import build_arm, build_predictor
    from torch_aif.experiments.config import ConfigError, compose
    root = Path(__file__).resolve().parents[2] / "configs"
    cfg = compose("paper", ["h=inertial", "h.options.ridge=1e-7"], root)
    assert cfg.h.kind == "inertial"
    h = build_predictor(cfg.h, "h", build_arm(cfg.robot)[0], None, torch.float64)
    assert isinstance(h, InertialPredictor) and h.ridge == 1e-7
    with pytest.raises(ConfigError, match=r"g_v\.kind: 'inertial' models h only"):
        compose("paper", ["g_v.kind=inertial"], root)
    with pytest.raises(ConfigError, match=r"h\.options.*ridgee"):
        compose("paper", ["h=inertial", "+h.options.ridgee=1"], root)


@pytest.mark.slow
def test_fast_agent_traces_it_and_agrees_with_the_eager_agent():
    from torch_aif.inference import ActiveInferenceAgent, AgentConfig
    from torch_aif.inference.fast import FastAgent
    from torch_aif.learners import analytic_g_v
    from torch_aif.robot import default_camera
    arm = _arm("default")
    h = InertialPredictor(arm).double()
    x, y = _stream(arm, 800)
    h.update(x, y)
    g_v = analytic_g_v(arm, default_camera(arm))
    cfg = AgentConfig()
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg)
    q0 = torch.full((3, 2), 0.2, dtype=torch.float64)
    for ag in (eager, fast):
        ag.reset(q0)
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=torch.float64))
    g = torch.Generator().manual_seed(0)
    xn, yn = _stream(arm, 400, seed=5)
    for t in range(20):
        if t == 10:
            h.update(xn, yn)            # learning in place: the traced graph must see the new estimate
        q = q0 + 0.01 * torch.randn(3, 2, generator=g, dtype=torch.float64)
        obs = {"q": q, "qd": 0.01 * torch.randn(3, 2, generator=g, dtype=torch.float64), "v": g_v(q),
               "vd": torch.zeros(3, 2, dtype=torch.float64), "visible": torch.ones(3, dtype=torch.bool)}
        torch.testing.assert_close(fast.step(obs), eager.step(obs), rtol=1e-9, atol=1e-9)
    assert len(fast._graphs) == 1, "the inertial h must be traced once, not run eagerly or re-traced"


def _min_eig_ratio(p, q):
    n = p.n
    M, _ = p.kinematics.dynamics_with(p.theta.to(p.kinematics.dtype), q, torch.zeros_like(q))
    lam = torch.linalg.eigvalsh(M)
    return float((lam[..., 0] / lam[..., -1].abs()).min())


def test_trust_region_keeps_the_mass_matrix_positive_definite():
    """Rows that only an indefinite ``M`` can fit (accelerations against the torque, at a few
    poses): the plain solve gives an indefinite ``M_phi``, the trust region raises the ridge until
    ``M_phi`` is positive definite at the batch's states."""
    arm = _arm("skew3")
    x, y = _random_rows(arm, 12)
    q = x[:, 3:6]
    bad = InertialPredictor(arm, prior_rows=0.0).double()
    bad.A.zero_()
    Yw = bad._regressor(q, x[:, 6:], -y).reshape(-1, 33)
    aw = (x[:, :3] * bad.weight).reshape(-1)
    bad.A.add_(Yw.T @ Yw)
    bad.b.add_(Yw.T @ aw)
    bad.rows.fill_(12)
    assert bad._solve() == 0                    # unguarded: it accepts the first solve
    assert _min_eig_ratio(bad, q) < 1e-6        # ... and that M is indefinite or singular there
    raises = bad._solve(q)
    assert raises > 0
    assert _min_eig_ratio(bad, q) > 1e-6

