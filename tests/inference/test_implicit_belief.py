"""The belief step at speed: standardised residuals, their Gauss-Newton curvature, the linearly
implicit descent (``scheme="implicit"``) and the model's jerk in the prediction (``predict_jerk``).

References: the energies of ``free_energy`` (residuals), central finite differences of the
autograd gradient in float64 (curvature), the linear system the step solves (descent), a stiff
quadratic whose explicit step is known to diverge (stability).
"""
import pytest
import torch

from torch_aif.inference import (ActiveInferenceAgent, AgentConfig, Belief, ImageGoal, JointGoal,
                                 as_sensor_sample, belief_curvature, belief_gradient, belief_update,
                                 free_energy, free_energy_residuals, h_input, implicit_descent,
                                 model_jvp)
from torch_aif.inference.free_energy import precision_values
from aif_models import PlanarCameraGv, TwoLinkH

DT = torch.float64
PREC = dict(q=300.0, qd=150.0, v=2e-3, vd=1e-3, h=0.05)


def problem(batch_shape, seed=0, consistent=False):
    """A belief, torque and observation; ``consistent``: the observation and ``mu2`` are what the
    models predict at the belief (every residual 0)."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*batch_shape, *s, generator=g, dtype=DT)
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    mu, mu1, a = 0.5 * r(2), 2.0 * r(2), 2.0 * r(2)
    if consistent:
        mu2 = h(h_input(a, mu, mu1)).detach()
        v, vd = (t.detach() for t in model_jvp(g_v, mu, mu1))
        obs = dict(q=mu.clone(), qd=mu1.clone(), v=v, vd=vd)
    else:
        mu2 = 3.0 * r(2)
        obs = dict(q=mu + 0.1 * r(2), qd=mu1 + 0.3 * r(2), v=300 + 50 * r(2), vd=100 * r(2))
    obs["visible"] = torch.ones(batch_shape, dtype=torch.bool)
    return Belief(mu, mu1, mu2), a, obs, g_v, h


def sample_and_prec(obs, mu, prec=PREC):
    return as_sensor_sample(obs, mu.shape[-1], mu.shape[:-1], mu), precision_values(prec, mu)


def fd_hessian(belief, a, obs, g_v, h, prec, goals=(), eps=1e-6):
    """``(..., 6, 6)`` central differences of the autograd gradient of F in cat(mu, mu1, mu2)."""
    x = torch.cat(belief, -1)
    sample, pv = sample_and_prec(obs, belief.mu, prec)

    def grad(x):
        g, _, _ = belief_gradient(Belief(x[..., :2], x[..., 2:4], x[..., 4:]), a, sample, g_v, h, pv, goals)
        return torch.cat(g, -1)

    cols = []
    for j in range(6):
        d = torch.zeros_like(x)
        d[..., j] = eps
        cols.append((grad(x + d) - grad(x - d)) / (2 * eps))
    return torch.stack(cols, -1)


@pytest.mark.parametrize("vd_window", [0.0, 0.01])
def test_half_squared_residuals_are_the_energies(batch_shape, vd_window):
    belief, a, obs, g_v, h = problem(batch_shape)
    goals = (JointGoal(torch.tensor([0.1, -0.2], dtype=DT), precision=0.7, name="joint"),
             ImageGoal(torch.tensor([330.0, 250.0], dtype=DT), precision=0.3, name="image",
                       rest=torch.zeros(2, dtype=DT), null_gain=1.0))
    obs["visible"] = torch.arange(max(1, int(torch.tensor(batch_shape).prod())) if batch_shape else 1
                                  ).reshape(batch_shape) % 2 == 0     # some frames masked out
    prec = dict(PREC, q=torch.tensor([300.0, 120.0], dtype=DT))       # per-joint precision
    sample, pv = sample_and_prec(obs, belief.mu, prec)
    _, terms = free_energy(belief, a, obs, g_v, h, prec, goals, vd_window=vd_window)
    z = free_energy_residuals(belief, a, sample, g_v, h, pv, goals, vd_window=vd_window)
    assert list(z) == list(terms)
    for name, e in terms.items():
        torch.testing.assert_close(0.5 * (z[name] ** 2).sum(-1), e, rtol=1e-12, atol=1e-12,
                                   msg=f"term {name}")


def test_curvature_is_the_hessian_where_every_residual_is_zero(batch_shape):
    belief, a, obs, g_v, h = problem(batch_shape, consistent=True)
    sample, pv = sample_and_prec(obs, belief.mu)
    H = belief_curvature(belief, a, sample, g_v, h, pv)
    assert H.shape == (*batch_shape, 6, 6)
    torch.testing.assert_close(H, fd_hessian(belief, a, obs, g_v, h, PREC), rtol=1e-6, atol=1e-5)
    torch.testing.assert_close(H, H.transpose(-1, -2))


def test_curvature_of_linear_residuals_is_the_hessian_anywhere():
    # encoders and a joint attractor: residuals linear in the belief, so J^T J is the Hessian
    belief, a, obs, g_v, h = problem((3,))
    prec = dict(q=300.0, qd=150.0, v=0, vd=0, h=0)
    goals = (JointGoal(torch.tensor([0.4, -0.3], dtype=DT), precision=0.5, kp=9.0, kd=4.0),)
    sample, pv = sample_and_prec(obs, belief.mu, prec)
    H = belief_curvature(belief, a, sample, g_v, h, pv, goals)
    torch.testing.assert_close(H, fd_hessian(belief, a, obs, g_v, h, prec, goals), rtol=1e-7, atol=1e-6)


def test_curvature_has_the_huber_weights():
    # one encoder reading 10 standard deviations off: its row's weight is c / |z| = 0.1
    belief, a, obs, g_v, h = problem((2,), consistent=True)
    prec = dict(q=100.0, qd=0, v=0, vd=0, h=0)
    obs["q"] = obs["q"].clone()
    obs["q"][0, 1] += 1.0                                  # z = sqrt(100) * 1 = 10
    sample, pv = sample_and_prec(obs, belief.mu, prec)
    H = belief_curvature(belief, a, sample, g_v, h, pv, huber=1.0)
    expect = torch.zeros(2, 6, 6, dtype=DT)
    expect[:, 0, 0] = expect[:, 1, 1] = 100.0
    expect[0, 1, 1] = 10.0
    torch.testing.assert_close(H, expect)


def test_implicit_descent_solves_its_linear_system():
    g = torch.Generator().manual_seed(3)
    B = torch.randn(4, 6, 6, generator=g, dtype=DT)
    H = B @ B.transpose(-1, -2) * 50.0
    grad = Belief(*torch.randn(3, 4, 2, generator=g, dtype=DT))
    rates, dts = (1.0, 3.0, 2e4), 2.5e-4
    d = implicit_descent(grad, H, rates, dts)
    K = torch.diag(torch.tensor([1.0, 1.0, 3.0, 3.0, 2e4, 2e4], dtype=DT))
    lhs = (torch.eye(6, dtype=DT) + dts * K @ H) @ torch.cat(d, -1).unsqueeze(-1)
    torch.testing.assert_close(lhs.squeeze(-1), -dts * (K @ torch.cat(grad, -1).unsqueeze(-1)).squeeze(-1))
    # a tiny step is the explicit one, to second order
    tiny = implicit_descent(grad, H, rates, 1e-12)        # dt K H ~ 1e-5
    expl = -1e-12 * (K @ torch.cat(grad, -1).unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(torch.cat(tiny, -1), expl, rtol=1e-3, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_implicit_step_is_stable_where_the_explicit_one_diverges(dtype):
    # encoder precision such that dt k0 P_q = 50 (the explicit step's bound is 2)
    belief, a, obs, g_v, h = problem((3,))
    belief = Belief(*(t.to(dtype) for t in belief))
    obs = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in obs.items()}
    prec = dict(q=5e4, qd=0, v=0, vd=0, h=0)
    sample, pv = sample_and_prec(obs, belief.mu, prec)
    e0 = (belief.mu - obs["q"]).abs().max()
    out = {}
    for scheme in ("predict_correct", "implicit"):
        b = belief
        for _ in range(20):
            b, _, _ = belief_update(b, a.to(dtype), sample, g_v, h, pv, (1.0, 1.0, 1.0), 1e-3,
                                    shift=False, scheme=scheme)
        out[scheme] = (b.mu - obs["q"]).abs().max()
    assert out["predict_correct"] > 1e10 * e0                 # |1 - 50|^20
    assert out["implicit"] < 1e-20 * e0 + 1e-5                # (1/51)^20


def test_predict_jerk_moves_mu2_with_the_model():
    # rates ~0: the update is the prediction alone. mu2 is h under the last interval's torque
    # a_prev; the torque of this interval is a
    belief, a, obs, g_v, h = problem((3,), consistent=True)
    a_prev = a + torch.tensor([0.4, -0.3], dtype=DT)
    belief = Belief(belief.mu, belief.mu1, h(h_input(a_prev, belief.mu, belief.mu1)).detach())
    sample, pv = sample_and_prec(obs, belief.mu)
    dt, tiny = 1e-3, (1e-12, 1e-12, 1e-12)
    for scheme in ("predict_correct", "implicit"):
        b, _, _ = belief_update(belief, a, sample, g_v, h, pv, tiny, dt, scheme=scheme,
                                predict_jerk=True, previous_action=a_prev)
        # implicit: to the sample's time in one move, to second order
        mu_p = belief.mu + dt * belief.mu1 + (0.5 * dt * dt * belief.mu2 if scheme == "implicit" else 0)
        mu1_p = belief.mu1 + dt * belief.mu2
        torch.testing.assert_close(b.mu, mu_p)
        torch.testing.assert_close(b.mu1, mu1_p)
        # h at the predicted state under this interval's torque: the motion and the torque step
        torch.testing.assert_close(b.mu2, h(h_input(a, mu_p, mu1_p)), rtol=1e-9, atol=1e-9)
        held, _, _ = belief_update(belief, a, sample, g_v, h, pv, tiny, dt, scheme=scheme)
        torch.testing.assert_close(held.mu2, belief.mu2, rtol=1e-9, atol=1e-9)
    # the agent passes its state's action as a_prev: perceiving, the last efference copy
    agent = ActiveInferenceAgent(g_v, h, AgentConfig(scheme="implicit", predict_jerk=True, act=False,
                                                     k0=1e-12, k1=1e-12, k2=1e-12))
    agent.reset(belief.mu, belief.mu1, belief.mu2)
    agent.state = agent.state._replace(a=a_prev)
    agent.step(obs, applied_action=a)
    mu_p = belief.mu + dt * belief.mu1 + 0.5 * dt * dt * belief.mu2
    torch.testing.assert_close(agent.belief.mu2, h(h_input(a, mu_p, belief.mu1 + dt * belief.mu2)),
                               rtol=1e-9, atol=1e-9)


def rk4_two_link(h, q, qd, a, dt, steps):
    """True trajectory of the two-link model under a constant torque (RK4, fine step)."""
    out = []
    f = lambda q, qd: (qd, h(h_input(a, q, qd)))
    for _ in range(steps):
        k1 = f(q, qd)
        k2 = f(q + dt / 2 * k1[0], qd + dt / 2 * k1[1])
        k3 = f(q + dt / 2 * k2[0], qd + dt / 2 * k2[1])
        k4 = f(q + dt * k3[0], qd + dt * k3[1])
        q = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        qd = qd + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out.append((q, qd))
    return out


@pytest.mark.parametrize("p_h", [0.02, pytest.param(2.0, marks=pytest.mark.slow)])
def test_implicit_jerk_belief_tracks_a_fast_arm_the_default_belief_loses(p_h):
    """A two-link arm spinning at ~15-20 rad/s, exact models, noise-free encoders. With the
    default precision of the dynamics term (0.02) the default scheme's belief drifts off the arm
    (it holds ``mu2`` over the step, and the descent removes the jerk's ``e_h`` by moving ``mu``);
    with a 100x stronger one its explicit step diverges. The implicit step alone is stable but
    drifts the same way; with the model's jerk (``predict_jerk``) the belief follows the arm."""
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    q0 = torch.tensor([[0.3, -0.5], [1.0, 0.2]], dtype=DT)
    qd0 = torch.tensor([[15.0, -18.0], [-12.0, 20.0]], dtype=DT)
    a = torch.tensor([[0.5, -0.2], [-0.3, 0.1]], dtype=DT)
    dt, n_sub = 1e-3, 10
    traj = rk4_two_link(h, q0, qd0, a, dt / n_sub, 250 * n_sub)[n_sub - 1::n_sub]   # 0.25 s
    prec = dict(q=400.0, qd=200.0, v=0, vd=0, h=p_h)
    errs = {}
    for name, kw in (("default", {}), ("implicit", dict(scheme="implicit")),
                     ("implicit_jerk", dict(scheme="implicit", predict_jerk=True))):
        b = Belief(q0.clone(), qd0.clone(), h(h_input(a, q0, qd0)))
        worst = torch.zeros((), dtype=DT)
        for q, qd in traj:
            sample, pv = sample_and_prec(dict(q=q, qd=qd), b.mu, prec)
            b, _, _ = belief_update(b, a, sample, g_v, h, pv, (1.0, 1.0, 2e4), dt, n_iter=4, **kw)
            worst = torch.maximum(worst, torch.nan_to_num((b.mu - q).abs().max(), nan=1e9))
        errs[name] = float(worst)
    assert errs["implicit_jerk"] < 3e-3, errs          # measured 1.0-1.1e-3 (worst over 0.5 s)
    # the default step's belief is 0.21 rad off after 0.175 s (p_h 0.02; 0.57 by 0.3 s)
    assert errs["default"] > 0.1 and errs["implicit"] > 0.1, errs


def test_agent_runs_the_implicit_scheme_in_both_dtypes(batch_shape):
    for dtype in (torch.float32, torch.float64):
        g_v, h = PlanarCameraGv().to(dtype), TwoLinkH().to(dtype)
        cfg = AgentConfig(scheme="implicit", predict_jerk=True, n_iter=2)
        agent = ActiveInferenceAgent(g_v, h, cfg)
        agent.reset(torch.full((*batch_shape, 2), 0.1, dtype=dtype))
        agent.set_goal(q_star=torch.tensor([0.3, -0.2], dtype=dtype))
        q = torch.full((*batch_shape, 2), 0.12, dtype=dtype)
        for _ in range(5):
            a = agent.step(dict(q=q, qd=torch.zeros_like(q)))
        assert a.shape == (*batch_shape, 2) and a.dtype == dtype and bool(torch.isfinite(a).all())
        assert agent.belief.mu.dtype == dtype


def test_bad_scheme_and_jerk_with_euler_are_named():
    with pytest.raises(ValueError, match="scheme"):
        AgentConfig(scheme="rk4").check()
    with pytest.raises(ValueError, match="predict_jerk"):
        AgentConfig(scheme="euler", predict_jerk=True).check()
