"""Models that know their action Jacobian ``dh/da`` (``KnownActionJacobian``: the analytic ``h``
and the inertial learner, ``dh/da = M(q)^-1``): it is autograd's, the agent's steps with it are
the steps without it (``AutogradJacobian``, the autograd route every other model takes), and its
derivative is autograd's too."""
import warnings
from pathlib import Path

import pytest
import torch

from torch_aif.inference import ActiveInferenceAgent, AgentConfig
from torch_aif.inference.free_energy import h_and_action_jacobian, h_input, model_jacobian
from torch_aif.learners import AutogradJacobian, InertialPredictor, analytic_g_v, analytic_h
from torch_aif.robot import Arm
from torch_aif.robot.camera import auto_camera

DT = torch.float64
SKEW3 = str(Path(__file__).resolve().parents[1] / "assets" / "arm3dof_skew.urdf")


def _arm(name):
    if name == "skew3":
        return Arm.from_urdf(SKEW3, dtype=DT)
    from torch_aif.robot.zoo import load_zoo_arm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_zoo_arm(name, dtype=DT)


def _h(kind, arm):
    """The analytic ``h``, or the inertial learner with a body that is not the arm's (the
    prior plus a perturbation: ``M_phi`` positive definite, every parameter non-trivial)."""
    if kind == "analytic":
        return analytic_h(arm)
    p = InertialPredictor(arm, armature=0.01).double()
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
    arm = _arm(name)
    n = arm.n_dof
    h = _h(kind, arm)
    g_v = analytic_g_v(arm, auto_camera(arm)[0])
    cfg = AgentConfig(torque_limit=[float(e) for e in arm.effort_limit.clamp(max=50.0)], action_sensory="identity")
    agents = [ActiveInferenceAgent(g_v=g_v, h=m, config=cfg) for m in (h, AutogradJacobian(h))]
    mu, _, _ = _belief(arm, (4,), seed=5)
    for ag in agents:
        ag.reset(mu)
        ag.set_goal(q_star=mu[0] + 0.1)
    g = torch.Generator().manual_seed(6)
    for _ in range(5):
        q = mu + 0.01 * torch.randn(4, n, generator=g, dtype=DT)
        obs = {"q": q, "qd": 0.05 * torch.randn(4, n, generator=g, dtype=DT), "v": g_v(q),
               "vd": torch.zeros(4, 2, dtype=DT), "visible": torch.ones(4, dtype=torch.bool)}
        a_known, a_auto = (ag.step(obs) for ag in agents)
        assert a_known.abs().max() > 0
        torch.testing.assert_close(a_known, a_auto, rtol=1e-12, atol=1e-12 * float(a_auto.abs().max()))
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
