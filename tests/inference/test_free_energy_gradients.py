"""Gradients of the free energy: autograd vs central finite differences and the paper's closed forms."""
import pytest
import torch

from torch_aif.inference import (Belief, ImageGoal, JointGoal, Precisions, as_sensor_sample,
                                 belief_gradient, belief_update, direct_action_step, free_energy, h_input,
                                 model_jacobian)
from aif_models import LinearGv, PlanarCameraGv, TwoLinkH, tanh_mlp

DT = torch.float64
ALL_OFF = dict(q=0, qd=0, v=0, vd=0, h=0)
TERMS = {
    "q": dict(ALL_OFF, q=3.0),
    "qd": dict(ALL_OFF, qd=2.0),
    "v": dict(ALL_OFF, v=2e-3),
    "vd": dict(ALL_OFF, vd=1e-3),
    "h": dict(ALL_OFF, h=0.05),
}


def models(kind):
    if kind == "smooth":
        return PlanarCameraGv().double(), TwoLinkH().double()
    if kind == "mlp":
        return tanh_mlp(2, 2, seed=1), tanh_mlp(6, 2, seed=2)
    raise ValueError(kind)


def random_problem(batch_shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*batch_shape, *s, generator=g, dtype=DT)
    belief = Belief(0.5 * r(2), r(2), 3 * r(2))
    a = 2 * r(2)
    obs = dict(q=belief.mu + 0.1 * r(2), qd=belief.mu1 + 0.3 * r(2), v=300 + 50 * r(2),
               vd=100 * r(2), visible=torch.ones(batch_shape, dtype=torch.bool))
    return belief, a, obs


def fd_grad(fn, x, eps=1e-6):
    """Central differences of a per-element function fn(x) (...,) w.r.t. x (..., k), element-wise."""
    out = torch.zeros_like(x)
    for j in range(x.shape[-1]):
        d = torch.zeros_like(x)
        d[..., j] = eps
        out[..., j] = (fn(x + d) - fn(x - d)) / (2 * eps)
    return out


def all_grads_fd(belief, a, obs, g_v, h, prec, goals=()):
    F = lambda b, act: free_energy(b, act, obs, g_v, h, prec, goals)[0]
    mu, mu1, mu2 = belief
    return (fd_grad(lambda x: F(Belief(x, mu1, mu2), a), mu),
            fd_grad(lambda x: F(Belief(mu, x, mu2), a), mu1),
            fd_grad(lambda x: F(Belief(mu, mu1, x), a), mu2),
            fd_grad(lambda x: F(belief, x), a))


def all_grads_autograd(belief, a, obs, g_v, h, prec, goals=(), jvp_mode="forward"):
    xs = [t.clone().requires_grad_(True) for t in (*belief, a)]
    F, _ = free_energy(Belief(*xs[:3]), xs[3], obs, g_v, h, prec, goals, jvp_mode=jvp_mode)
    return torch.autograd.grad(F.sum(), xs, allow_unused=True, materialize_grads=True)


@pytest.mark.parametrize("kind", ["smooth", "mlp"])
@pytest.mark.parametrize("term", list(TERMS) + ["goal_joint_attractor", "goal_image_attractor",
                                                "goal_joint_static", "goal_image_static"])
def test_autograd_equals_finite_differences(kind, term, batch_shape):
    g_v, h = models(kind)
    belief, a, obs = random_problem(batch_shape)
    goals = ()
    if term.startswith("goal"):
        prec = dict(ALL_OFF)
        _, space, form = term.split("_")
        if space == "joint":
            goals = (JointGoal(torch.tensor([0.1, -0.1], dtype=DT), form, precision=0.7),)
        else:
            # a pixel near the model's range (a far target makes F huge and FD imprecise)
            with torch.no_grad():
                v0 = g_v(torch.zeros(2, dtype=DT))
            target = v0 + 0.05 * (v0.abs().max() + 1) * torch.tensor([1.0, -0.7], dtype=DT)
            goals = (ImageGoal(target, form, precision=0.7, damping=1e-2),)
    else:
        prec = TERMS[term]
    fd = all_grads_fd(belief, a, obs, g_v, h, prec, goals)
    for mode in ("forward", "reverse"):
        ag = all_grads_autograd(belief, a, obs, g_v, h, prec, goals, mode)
        for name, x, y in zip(("mu", "mu1", "mu2", "a"), ag, fd):
            torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-7, msg=lambda m: f"{term} d/d{name} ({mode}): {m}")
    # the agent's torch.func path gives the same belief gradient
    sample = as_sensor_sample(obs, 2, belief.mu.shape[:-1], belief.mu)
    pv = Precisions(**prec).values(belief.mu)
    g, F, terms = belief_gradient(belief, a, sample, g_v, h, pv, goals)
    for x, y in zip(g, fd[:3]):
        torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-7)


def test_total_free_energy_gradient_all_terms(batch_shape):
    g_v, h = models("smooth")
    belief, a, obs = random_problem(batch_shape, seed=3)
    prec = dict(q=3.0, qd=[2.0, 0.5], v=2e-3, vd=[1e-3, 3e-3], h=[0.05, 0.02])
    goals = (JointGoal(torch.tensor([0.1, -0.1], dtype=DT), precision=0.3),)
    F, terms = free_energy(belief, a, obs, g_v, h, prec, goals)
    assert F.shape == batch_shape and set(terms) == {"q", "qd", "v", "vd", "h", "goal"}
    torch.testing.assert_close(F, sum(terms.values()))
    for x, y in zip(all_grads_autograd(belief, a, obs, g_v, h, prec, goals),
                    all_grads_fd(belief, a, obs, g_v, h, prec, goals)):
        torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-7)


def closed_forms(belief, a, obs, g_v, h, P):
    """The paper's Eqs. 13-15 (sign: dF/dmu~, F = +1/2 sum P e^2) and dF/da = -P_h (dh/da)^T e_h."""
    mu, mu1, mu2 = belief
    _, J = model_jacobian(g_v, mu)                                   # (..., 2, n)
    x = torch.cat([a, mu, mu1], -1)
    _, Jh = model_jacobian(h, x)                                     # (..., n, 3n)
    Jh_a, Jh_mu, Jh_mu1 = Jh[..., 0:2], Jh[..., 2:4], Jh[..., 4:6]
    e_h = mu2 - h(x)
    e_v = obs["v"] - g_v(mu)
    e_vd = obs["vd"] - (J @ mu1.unsqueeze(-1)).squeeze(-1)
    mv = lambda M, v: (M.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
    d_mu = -P["q"] * (obs["q"] - mu) - mv(J, P["v"] * e_v) - mv(Jh_mu, P["h"] * e_h)      # Eq. 13
    d_mu1 = -P["qd"] * (obs["qd"] - mu1) - mv(J, P["vd"] * e_vd) - mv(Jh_mu1, P["h"] * e_h)  # Eq. 14
    d_mu2 = P["h"] * e_h                                                                  # Eq. 15
    d_a = -mv(Jh_a, P["h"] * e_h)
    return d_mu, d_mu1, d_mu2, d_a


@pytest.mark.parametrize("case", ["vd_off", "linear_gv"])
@pytest.mark.parametrize("kind", ["smooth", "mlp"])
def test_autograd_equals_paper_closed_forms_where_exact(case, kind, batch_shape):
    g_v, h = models(kind)
    if case == "linear_gv":
        g_v = LinearGv()
    belief, a, obs = random_problem(batch_shape, seed=4)
    P = dict(q=3.0, qd=2.0, v=2e-3, vd=0.0 if case == "vd_off" else 1e-3, h=0.05)
    ag = all_grads_autograd(belief, a, obs, g_v, h, P)
    for x, y in zip(ag, closed_forms(belief, a, obs, g_v, h, P)):
        torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-10)
    # Eqs. 17-19: one Euler step of Eq. 16 with unit rates = D mu~ + the closed-form bracket
    sample = as_sensor_sample(obs, 2, belief.mu.shape[:-1], belief.mu)
    dt = 1e-3
    new, _, _ = belief_update(belief, a, sample, g_v, h, Precisions(**P).values(belief.mu),
                              (1.0, 1.0, 1.0), dt, scheme="euler")
    cf = closed_forms(belief, a, obs, g_v, h, P)
    torch.testing.assert_close((new.mu - belief.mu) / dt, belief.mu1 - cf[0])       # Eq. 17
    torch.testing.assert_close((new.mu1 - belief.mu1) / dt, belief.mu2 - cf[1])     # Eq. 18
    torch.testing.assert_close((new.mu2 - belief.mu2) / dt, -cf[2])                 # Eq. 19


def test_eq13_drops_the_jacobian_dependence_of_e_vd():
    """Eq. 13 omits d e_vd / d mu = -d(J_gv(mu) mu1)/d mu: with a nonlinear g_v and P_vd > 0
    autograd (= finite differences) differs from Eq. 13 by exactly -P_vd (d(J_gv mu1)/dmu)^T e_vd."""
    g_v, h = models("smooth")
    belief, a, obs = random_problem((5,), seed=5)
    P = dict(q=3.0, qd=2.0, v=2e-3, vd=1e-3, h=0.05)
    ag_mu = all_grads_autograd(belief, a, obs, g_v, h, P)[0]
    eq13 = closed_forms(belief, a, obs, g_v, h, P)[0]
    mu, mu1, _ = belief
    # the dropped term, built independently: finite differences of J_gv(mu) mu1 in mu
    Jmu1 = lambda m: (model_jacobian(g_v, m)[1] @ mu1.unsqueeze(-1)).squeeze(-1)   # (..., 2)
    eps = 1e-6
    cols = []
    for j in range(2):
        d = torch.zeros_like(mu)
        d[..., j] = eps
        cols.append((Jmu1(mu + d) - Jmu1(mu - d)) / (2 * eps))
    dJmu1 = torch.stack(cols, -1)                                                  # (..., 2, n)
    e_vd = obs["vd"] - Jmu1(mu)
    dropped = -(dJmu1.transpose(-1, -2) @ (P["vd"] * e_vd).unsqueeze(-1)).squeeze(-1)
    assert (ag_mu - eq13).abs().max() > 1e-3 * eq13.abs().max()   # Eq. 13 is not exact here
    torch.testing.assert_close(ag_mu, eq13 + dropped, rtol=1e-6, atol=1e-8)


def test_direct_action_gradient_is_dF_da():
    g_v, h = models("mlp")
    belief, a, obs = random_problem((4,), seed=6)
    P = dict(ALL_OFF, h=0.05)
    fd = all_grads_fd(belief, a, obs, g_v, h, P)[3]
    delta, dF_da = direct_action_step(belief, a, h, torch.tensor(0.05, dtype=DT), damping=0.0)
    torch.testing.assert_close(dF_da, fd, rtol=1e-6, atol=1e-8)
    # undamped Gauss-Newton on a square Jacobian: delta = J^-1 P_h e_h
    x = torch.cat([a, belief.mu, belief.mu1], -1)
    _, J = model_jacobian(lambda u: h(h_input(u, belief.mu, belief.mu1)), a)
    want = torch.linalg.solve(J, 0.05 * (belief.mu2 - h(x)))
    torch.testing.assert_close(delta, want, rtol=1e-6, atol=1e-9)


@pytest.fixture(scope="module")
def arm_models():
    import torch_aif.learners as learners
    import torch_aif.robot as robot
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    cam = robot.default_camera(arm)
    return learners.analytic_g_v(arm, cam), learners.analytic_h(arm)


@pytest.mark.parametrize("term", list(TERMS) + ["goal_image_attractor"])
def test_autograd_equals_finite_differences_analytic_arm(arm_models, term):
    """The same check with the ground-truth models of the default arm (camera + RNEA/CRBA)."""
    g_v, h = arm_models
    belief, a, obs = random_problem((3,), seed=7)
    goals, prec = (), TERMS.get(term, dict(ALL_OFF))
    if term == "goal_image_attractor":
        with torch.no_grad():
            target = g_v(torch.tensor([0.3, -0.2], dtype=DT))
        goals = (ImageGoal(target, precision=0.7, damping=1e-2),)
    fd = all_grads_fd(belief, a, obs, g_v, h, prec, goals)
    ag = all_grads_autograd(belief, a, obs, g_v, h, prec, goals)
    for name, x, y in zip(("mu", "mu1", "mu2", "a"), ag, fd):
        torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-6,
                                   msg=lambda m: f"{term} d/d{name}: {m}")


def test_sensory_action_gradient_matches_finite_differences():
    """Eq. 21 path: (ds/da)^T P e through the one-step sensor prediction, and the identity form."""
    from torch_aif.inference import sensory_action_gradient
    g_v, h = models("smooth")
    belief, a, obs = random_problem((4,), seed=8)
    P = Precisions(q=3.0, qd=2.0, v=2e-3, vd=1e-3, h=0.05)
    pv = P.values(a)
    sample = as_sensor_sample(obs, 2, a.shape[:-1], a)
    mu, mu1, _ = belief
    dt_a = 0.05
    got = sensory_action_gradient(belief, a, sample, g_v, h, pv, "forward", dt_a=dt_a)
    with torch.no_grad():
        v_pred = g_v(mu)
        vd_pred = (model_jacobian(g_v, mu)[1] @ mu1.unsqueeze(-1)).squeeze(-1)
    cot = [pv["q"] * (obs["q"] - mu), pv["qd"] * (obs["qd"] - mu1), pv["v"] * (obs["v"] - v_pred),
           pv["vd"] * (obs["vd"] - vd_pred)]

    def pairing(act):                                   # sum_k cot_k . s_k+(a), per element
        qd_p = mu1 + dt_a * h(h_input(act, mu, mu1))
        q_p = mu + dt_a * qd_p
        _, J = model_jacobian(g_v, q_p)
        s = [q_p, qd_p, g_v(q_p), (J @ qd_p.unsqueeze(-1)).squeeze(-1)]
        return sum((c * x).sum(-1) for c, x in zip(cot, s))

    torch.testing.assert_close(got, fd_grad(pairing, a), rtol=1e-6, atol=1e-9)
    ident = sensory_action_gradient(belief, a, sample, g_v, h, pv, "identity", c=0.7)
    torch.testing.assert_close(ident, 0.7 * (cot[0] + cot[1]))


# ---------------------------------------------------------------- a camera whose vd is a frame difference
def test_visual_prediction_window_is_the_frame_difference_of_a_constant_acceleration_path():
    """``vd_window = T``: the prediction is what a camera that differences two frames T apart
    reports on a path of constant joint acceleration through the belief, ``q(t) = mu + mu1 t +
    mu2 t^2 / 2`` (frames at t = 0 and t = -T), here built from the path directly; T -> 0 gives
    the instantaneous ``J_gv(mu) mu1`` at first order, T = 0 is that product exactly."""
    from torch_aif.inference import visual_prediction
    from torch_aif.inference.free_energy import model_jvp
    g_v, _ = models("smooth")
    belief, _, _ = random_problem((5,), seed=11)
    mu, mu1, mu2 = belief
    q = lambda t: mu + mu1 * t + 0.5 * mu2 * t * t
    inst = model_jvp(g_v, mu, mu1)[1]
    v0, vd0 = visual_prediction(g_v, mu, mu1, mu2, vd_window=0.0)
    torch.testing.assert_close(vd0, inst, rtol=0, atol=0)
    torch.testing.assert_close(v0, g_v(mu), rtol=0, atol=0)
    errs = []
    for T in (0.02, 0.01, 0.005):
        v, vd = visual_prediction(g_v, mu, mu1, mu2, vd_window=T)
        torch.testing.assert_close(v, g_v(mu), rtol=0, atol=0)
        torch.testing.assert_close(vd, (g_v(q(0.0)) - g_v(q(-T))) / T, rtol=1e-12, atol=1e-9)
        errs.append(float((vd - inst).abs().max()))
    assert errs[0] > 1e-3                              # the window matters at these speeds
    assert 1.7 < errs[0] / errs[1] < 2.3 and 1.7 < errs[1] / errs[2] < 2.3   # O(T)


@pytest.mark.parametrize("kind", ["smooth", "mlp"])
def test_windowed_vd_term_gradients_equal_finite_differences(kind, batch_shape):
    """The windowed optical-flow term depends on mu, mu1 and mu2 (through the extrapolation
    back to t - T); autograd and the agent's torch.func path equal central differences."""
    g_v, h = models(kind)
    belief, a, obs = random_problem(batch_shape, seed=12)
    prec, T = dict(ALL_OFF, vd=1e-3), 0.05
    F = lambda b, act: free_energy(b, act, obs, g_v, h, prec, vd_window=T)[0]
    mu, mu1, mu2 = belief
    fd = (fd_grad(lambda x: F(Belief(x, mu1, mu2), a), mu),
          fd_grad(lambda x: F(Belief(mu, x, mu2), a), mu1),
          fd_grad(lambda x: F(Belief(mu, mu1, x), a), mu2))
    assert float(fd[2].abs().max()) > 0                # mu2 enters through mu_b
    xs = [t.clone().requires_grad_(True) for t in belief]
    Fa, _ = free_energy(Belief(*xs), a, obs, g_v, h, prec, vd_window=T)
    ag = torch.autograd.grad(Fa.sum(), xs)
    sample = as_sensor_sample(obs, 2, belief.mu.shape[:-1], belief.mu)
    g, _, _ = belief_gradient(belief, a, sample, g_v, h, Precisions(**prec).values(belief.mu),
                              vd_window=T)
    for name, x, y, z in zip(("mu", "mu1", "mu2"), ag, g, fd):
        torch.testing.assert_close(x, z, rtol=1e-6, atol=1e-7, msg=lambda m: f"d/d{name}: {m}")
        torch.testing.assert_close(y, z, rtol=1e-6, atol=1e-7, msg=lambda m: f"func d/d{name}: {m}")
    with pytest.raises(ValueError, match="vd_window"):
        free_energy(belief, a, obs, g_v, h, prec, vd_window=-0.01)


def test_windowed_sensory_action_gradient_matches_finite_differences():
    """Eq. 21's one-step prediction with a frame-difference vd: the predicted frame difference
    at (q+, qd+, qdd+ = h(a, mu, mu1)), differentiated in a, equals central differences."""
    from torch_aif.inference import sensory_action_gradient, visual_prediction
    g_v, h = models("smooth")
    belief, a, obs = random_problem((4,), seed=13)
    pv = Precisions(q=3.0, qd=2.0, v=2e-3, vd=1e-3, h=0.05).values(a)
    sample = as_sensor_sample(obs, 2, a.shape[:-1], a)
    mu, mu1, mu2 = belief
    dt_a, T = 0.05, 0.01
    got = sensory_action_gradient(belief, a, sample, g_v, h, pv, "forward", dt_a=dt_a, vd_window=T)
    with torch.no_grad():
        v_pred, vd_pred = visual_prediction(g_v, mu, mu1, mu2, vd_window=T)
    cot = [pv["q"] * (obs["q"] - mu), pv["qd"] * (obs["qd"] - mu1), pv["v"] * (obs["v"] - v_pred),
           pv["vd"] * (obs["vd"] - vd_pred)]

    def pairing(act):
        qdd_p = h(h_input(act, mu, mu1))
        qd_p = mu1 + dt_a * qdd_p
        q_p = mu + dt_a * qd_p
        back = q_p - T * qd_p + 0.5 * T * T * qdd_p
        s = [q_p, qd_p, g_v(q_p), (g_v(q_p) - g_v(back)) / T]
        return sum((c * x).sum(-1) for c, x in zip(cot, s))

    # eps 1e-4: the difference over T divides the central difference's rounding by T
    torch.testing.assert_close(got, fd_grad(pairing, a, eps=1e-4), rtol=1e-6, atol=1e-8)
    plain = sensory_action_gradient(belief, a, sample, g_v, h, pv, "forward", dt_a=dt_a)
    assert float((got - plain).abs().max()) > 1e-6      # the window changes the action's path
