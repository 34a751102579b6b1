"""Models that know their action Jacobian ``dh/da`` (``KnownActionJacobian``: the analytic ``h``
and the inertial learner, ``dh/da = M(q)^-1``): it is autograd's, the agent's steps with it are
the steps without it (``AutogradJacobian``, the autograd route every other model takes), and its
derivative is autograd's too."""
import warnings
from pathlib import Path

import pytest
import torch

from torch_aif.inference import ActiveInferenceAgent, AgentConfig
from torch_aif.inference.free_energy import Belief, h_and_action_jacobian, h_input, model_jacobian
from torch_aif.learners import AutogradJacobian, InertialPredictor, analytic_g_v, analytic_h
from torch_aif.robot import Arm
from torch_aif.robot.camera import auto_camera

DT = torch.float64
SKEW3 = str(Path(__file__).resolve().parents[1] / "assets" / "arm3dof_skew.urdf")


def _arm(name, dtype=DT):
    if name == "general4":
        return Arm.from_urdf(GENERAL4, dtype=dtype)
    if name == "skew3":
        return Arm.from_urdf(SKEW3, dtype=dtype)
    from torch_aif.robot.zoo import load_zoo_arm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_zoo_arm(name, dtype=dtype)


def _h(kind, arm):
    """The analytic ``h``, or the inertial learner with a body that is not the arm's (the
    prior plus a perturbation: ``M_phi`` positive definite, every parameter non-trivial)."""
    if kind == "analytic":
        return analytic_h(arm)
    p = InertialPredictor(arm, armature=0.01).to(arm.dtype)   # its estimate stays float64
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        p.phi.add_(0.05 * torch.rand(p.phi.shape, generator=g, dtype=DT) * p.phi.abs().clamp_min(0.1))
    return p


def _belief(arm, batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = arm.n_dof
    lo, hi = torch.clamp(arm.q_lower, min=-3.0), torch.clamp(arm.q_upper, max=3.0)
    mu = lo + (hi - lo) * torch.rand(*batch, n, generator=g, dtype=DT)
    return mu, torch.randn(*batch, n, generator=g, dtype=DT), torch.randn(*batch, n, generator=g, dtype=DT)


def _agents_stepped_alike(name, kind, wrapper, seed, steps=5, **cfg):
    """Two float64 agents on arm ``name``, ``h`` of ``kind`` and ``wrapper(h)``, reset at the same
    belief and goal and stepped on the same noisy readings: equal actions (1e-12). Returns them."""
    arm = _arm(name)
    h = _h(kind, arm)
    g_v = analytic_g_v(arm, auto_camera(arm)[0])
    config = AgentConfig(torque_limit=[float(e) for e in arm.effort_limit.clamp(max=50.0)], **cfg)
    agents = [ActiveInferenceAgent(g_v=g_v, h=m, config=config) for m in (h, wrapper(h))]
    mu, _, _ = _belief(arm, (4,), seed=seed)
    for ag in agents:
        ag.reset(mu)
        ag.set_goal(q_star=mu[0] + 0.1)
    _assert_same_steps(agents, g_v, mu, seed + 1, steps)
    return agents


def _assert_same_steps(agents, g_v, mu, seed, steps=5):
    """Step two agents on the same noisy readings around ``mu (4, n)``: equal actions (1e-12)."""
    g = torch.Generator().manual_seed(seed)
    B, n = mu.shape
    for _ in range(steps):
        q = mu + 0.01 * torch.randn(B, n, generator=g, dtype=DT)
        obs = {"q": q, "qd": 0.05 * torch.randn(B, n, generator=g, dtype=DT), "v": g_v(q),
               "vd": torch.zeros(B, 2, dtype=DT), "visible": torch.ones(B, dtype=torch.bool)}
        a, b = (ag.step(obs) for ag in agents)
        assert a.abs().max() > 0
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12 * float(b.abs().max()))


@pytest.mark.parametrize("kind", ["analytic", "inertial"])
@pytest.mark.parametrize("name", ["skew3", "panda"])
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_known_action_jacobian_is_autograds(kind, name, batch):
    arm = _arm(name)
    h = _h(kind, arm)
    mu, mu1, a = _belief(arm, batch)
    y, J = h_and_action_jacobian(h, a, mu, mu1)
    y_ref, J_ref = model_jacobian(lambda u: h(h_input(u, mu, mu1)), a)
    assert y.shape == (*batch, arm.n_dof) and J.shape == (*batch, arm.n_dof, arm.n_dof)
    torch.testing.assert_close(y, y_ref, rtol=1e-12, atol=1e-12 * float(y_ref.abs().max()))
    torch.testing.assert_close(J, J_ref, rtol=1e-12, atol=1e-12 * float(J_ref.abs().max()))
    # and the fallback route is still autograd's for the wrapped model
    y_fb, J_fb = h_and_action_jacobian(AutogradJacobian(h), a, mu, mu1)
    assert torch.equal(J_fb, J_ref) and torch.equal(y_fb, y_ref)


@pytest.mark.parametrize("kind", ["analytic", "inertial"])
def test_known_action_jacobian_is_differentiable_like_autograds(kind):
    """A gradient through the provided ``dh/da`` (in ``a``, ``mu``, ``mu1``) is autograd's
    second derivative of ``h``."""
    arm = _arm("skew3")
    h = _h(kind, arm)
    mu, mu1, a = _belief(arm, (3,), seed=2)
    w = torch.randn(3, arm.n_dof, arm.n_dof, dtype=DT, generator=torch.Generator().manual_seed(3))

    def loss(route):
        return lambda a, mu, mu1: (route(a, mu, mu1)[1] * w).sum() + route(a, mu, mu1)[0].sum()

    known = torch.func.grad(loss(lambda a, m, m1: h_and_action_jacobian(h, a, m, m1)), argnums=(0, 1, 2))
    ref = torch.func.grad(loss(lambda a, m, m1: model_jacobian(lambda u: h(h_input(u, m, m1)), a)),
                          argnums=(0, 1, 2))
    for g, g_ref in zip(known(a, mu, mu1), ref(a, mu, mu1)):
        torch.testing.assert_close(g, g_ref, rtol=1e-10, atol=1e-10 * float(g_ref.abs().max()))


@pytest.mark.parametrize("kind", ["analytic", "inertial"])
@pytest.mark.parametrize("name", ["skew3", "panda"])
def test_agent_steps_with_the_known_jacobian_equal_the_autograd_route(kind, name):
    agents = _agents_stepped_alike(name, kind, AutogradJacobian, seed=5, action_sensory="identity")
    for x, y in zip(agents[0].state, agents[1].state):
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12)


def test_the_compiled_agents_binding_keeps_the_known_jacobian_on_the_graphs_tensors():
    """``FastAgent`` (inductor) calls the models with the graph's tensors (``functional_call``):
    the known ``dh/da`` must be bound the same way (it reads those tensors, not the module's)."""
    from torch_aif.inference.fast import _Bound, _module_structure
    arm = _arm("skew3")
    h = _h("inertial", arm)
    _, names, tensors = _module_structure(h)
    other = _h("inertial", arm)
    with torch.no_grad():
        other.phi.mul_(1.1)
    swapped = tuple(t * 1.1 if name == "phi" else t for name, t in zip(names, tensors))
    mu, mu1, a = _belief(arm, (3,), seed=4)
    bound = _Bound(h, dict(zip(names, swapped)))
    y, J = h_and_action_jacobian(bound, a, mu, mu1)
    y_ref, J_ref = h_and_action_jacobian(other, a, mu, mu1)
    torch.testing.assert_close(y, y_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(J, J_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(bound(h_input(a, mu, mu1)), y_ref, rtol=1e-12, atol=1e-12)
    assert not hasattr(_Bound(AutogradJacobian(h), {}), "value_and_action_jacobian")


# --------------------------------------------------------------------------------------------
# the input VJP (KnownInputVJP, issue 13): the belief update's one product g^T dh/dx per step
# --------------------------------------------------------------------------------------------
GENERAL4 = str(Path(__file__).resolve().parents[1] / "assets" / "arm4dof_general.urdf")   # has a prismatic joint


def _x_and_cotangent(arm, batch, seed):
    mu, mu1, a = _belief(arm, batch, seed)
    g = torch.randn(*batch, arm.n_dof, generator=torch.Generator().manual_seed(seed + 1), dtype=DT)
    return h_input(a, mu, mu1).to(arm.dtype), g.to(arm.dtype)


def _full_jacobian(kind, h, arm, x):
    """``dh/dx (..., n, 3n)`` by the route before issue 13: the inertial learner's analytic
    ``(n, 3n)`` Jacobian (``forward_dynamics_with(jacobian=True)``), autograd through
    ``Arm.forward_dynamics`` for the analytic ``h``."""
    n = arm.n_dof
    if kind == "inertial":
        J = h._qdd_jacobian(x.reshape(-1, 3 * n), h.phi)
        return J.reshape(*x.shape[:-1], n, 3 * n)
    return model_jacobian(lambda u: arm.forward_dynamics(u[..., n:2 * n], u[..., 2 * n:], u[..., :n]), x)[1]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("kind", ["analytic", "inertial"])
@pytest.mark.parametrize("name", ["skew3", "general4", "panda"])
@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_the_input_vjp_is_g_times_the_full_jacobian(dtype, kind, name, batch):
    """``value_and_input_vjp``: the value is ``h(x)`` exactly (the same operations) and
    ``vjp(g) = g^T dh/dx`` of the full Jacobian, on the 3-DOF arm, the 4-DOF arm with a prismatic
    joint and the Panda, for leading shapes ``()``, ``(5,)``, ``(2, 3)``."""
    arm = _arm(name, dtype)
    h = _h(kind, arm)
    x, g = _x_and_cotangent(arm, batch, seed=11)
    y, vjp = h.value_and_input_vjp(x)
    assert torch.equal(y, h(x))
    out = vjp(g)
    assert out.shape == (*batch, 3 * arm.n_dof) and out.dtype == dtype
    ref = (g.unsqueeze(-2) @ _full_jacobian(kind, h, arm, x)).squeeze(-2)
    # float32: two float32 routes through different operations (M^-1 applied to g, or to dID)
    tol = 1e-12 if dtype == torch.float64 else 2e-4
    assert float(ref.abs().max()) > 1e-3
    torch.testing.assert_close(out, ref, rtol=tol, atol=tol * float(ref.abs().max()))
    if dtype == torch.float32:     # and close to the float64 product
        arm64 = _arm(name, DT)
        y64, vjp64 = _h(kind, arm64).value_and_input_vjp(x.double())
        ref64 = vjp64(g.double())
        torch.testing.assert_close(out.double(), ref64, rtol=1e-3, atol=1e-3 * float(ref64.abs().max()))


@pytest.mark.parametrize("kind", ["analytic", "inertial"])
def test_the_input_vjp_is_differentiable_like_autograds(kind):
    """A gradient through ``vjp(g)`` (in ``x`` and ``g``) is autograd's second derivative of ``h``."""
    arm = _arm("skew3")
    h = _h(kind, arm)
    x, g = _x_and_cotangent(arm, (3,), seed=12)
    w = torch.randn(3, 3 * arm.n_dof, dtype=DT, generator=torch.Generator().manual_seed(13))

    def known(x, g):
        y, vjp = h.value_and_input_vjp(x)
        return (vjp(g) * w).sum() + y.sum()

    def ref(x, g):
        y, vjp_fn = torch.func.vjp(AutogradJacobian(h), x)
        return (vjp_fn(g)[0] * w).sum() + y.sum()

    for a, b in zip(torch.func.grad(known, argnums=(0, 1))(x, g), torch.func.grad(ref, argnums=(0, 1))(x, g)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10 * float(b.abs().max()))


@pytest.mark.parametrize("name", ["skew3", "general4", "panda"])
def test_the_inertial_first_order_backward_is_the_vjp(name):
    """``_KnownJacobian``'s plain backward (no graph of the gradient) is the VJP without ``J``
    (its evaluation kept for the next backward on the same graph): ``g J`` every time, and
    ``torch.autograd.functional.jacobian`` (one backward per output) is ``J``."""
    arm = _arm(name, DT)
    h = _h("inertial", arm)
    x, g = _x_and_cotangent(arm, (4,), seed=14)
    J = _full_jacobian("inertial", h, arm, x)
    xr = x.clone().requires_grad_(True)
    y = h(xr)
    g2 = torch.randn_like(g)
    outs = []
    for cot in (g, g2, g):                           # the kept evaluation: the same numbers again
        got, = torch.autograd.grad(y, xr, cot, retain_graph=True)
        ref = (cot.unsqueeze(-2) @ J).squeeze(-2)
        torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12 * float(ref.abs().max()))
        outs.append(got)
    assert torch.equal(outs[0], outs[2])             # reentrant (gradcheck asks for it)
    J_fn = torch.autograd.functional.jacobian(h, x).diagonal(dim1=0, dim2=2).permute(2, 0, 1)
    torch.testing.assert_close(J_fn, J, rtol=1e-12, atol=1e-12 * float(J.abs().max()))


@pytest.mark.parametrize("kind", ["analytic", "inertial"])
def test_the_belief_gradient_with_the_input_vjp_is_autograds_and_as_differentiable(kind):
    """``belief_gradient`` with ``h.value_and_input_vjp`` equals autograd through ``h``
    (``AutogradBeliefGradient``), per-joint ``P_h`` and a goal included, and so does its
    derivative in the belief (``torch.func.jacrev`` over the whole gradient)."""
    from torch_aif.inference.free_energy import as_sensor_sample
    from torch_aif.inference.goals import JointGoal
    from torch_aif.inference.updates import belief_gradient
    from torch_aif.learners import AutogradBeliefGradient
    arm = _arm("skew3")
    n = arm.n_dof
    h = _h(kind, arm)
    g_v = analytic_g_v(arm, auto_camera(arm)[0])
    mu, mu1, a = _belief(arm, (3,), seed=15)
    mu2 = torch.randn(3, n, dtype=DT, generator=torch.Generator().manual_seed(16))
    obs = {"q": mu + 0.01, "qd": mu1 - 0.02, "v": g_v(mu) + 1.0, "vd": torch.zeros(3, 2, dtype=DT)}
    sample = as_sensor_sample(obs, n, mu.shape[:-1], mu)
    prec = {"q": torch.tensor(400.0, dtype=DT), "qd": torch.tensor(200.0, dtype=DT), "v": torch.tensor(2e-3, dtype=DT),
            "vd": torch.tensor(1e-3, dtype=DT), "h": torch.tensor([0.02, 0.05, 0.01], dtype=DT)}
    goal = JointGoal(mu[0] + 0.1, "attractor", 0.01, 25.0, 10.0).to(mu)
    goal.prepare(mu)

    def grad_of(model):
        return lambda m, m1, m2: tuple(belief_gradient(Belief(m, m1, m2), a, sample, g_v, model, prec, (goal,))[0])

    new, old = grad_of(h), grad_of(AutogradBeliefGradient(h))
    for x, y in zip(new(mu, mu1, mu2), old(mu, mu1, mu2)):
        assert float(y.abs().max()) > 0
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12 * float(y.abs().max()))
    for x, y in zip(torch.func.jacrev(new, argnums=(0, 1))(mu, mu1, mu2),
                    torch.func.jacrev(old, argnums=(0, 1))(mu, mu1, mu2)):
        for u, v in zip(x, y):
            torch.testing.assert_close(u, v, rtol=1e-9, atol=1e-9 * max(float(v.abs().max()), 1.0))


@pytest.mark.parametrize("kind", ["analytic", "inertial"])
@pytest.mark.parametrize("name", ["skew3", "general4", "panda"])
def test_agent_steps_with_the_input_vjp_equal_the_autograd_belief_gradient(kind, name):
    """Five eager agent steps (float64) with ``h.value_and_input_vjp`` equal those with the belief
    gradient by autograd through ``h`` (``AutogradBeliefGradient``, the route before issue 13)."""
    from torch_aif.learners import AutogradBeliefGradient
    agents = _agents_stepped_alike(name, kind, AutogradBeliefGradient, seed=17)
    for x, y in zip(agents[0].state, agents[1].state):
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12 * max(float(y.abs().max()), 1.0) if y.is_floating_point() else 0)
    torch.testing.assert_close(agents[0].free_energy["total"], agents[1].free_energy["total"], rtol=1e-12, atol=1e-12)
