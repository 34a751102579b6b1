"""Glitching sensors: the Huber sensory energy (``sensor_huber``) and the simulator's glitches."""
import pytest
import torch

from torch_aif.inference import (ActiveInferenceAgent, AgentConfig, Belief, Precisions,
                                 as_sensor_sample, belief_gradient, free_energy)
from torch_aif.inference.free_energy import gaussian_energy
from torch_aif.inference.updates import sensory_action_gradient
from aif_models import PlanarCameraGv, TwoLinkH

DT = torch.float64
PREC = dict(q=20.0, qd=20.0, v=3e-3, vd=2e-4, h=0.02)


def _problem(seed=0, batch=(4,)):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*batch, *s, generator=g, dtype=DT)  # noqa: E731
    belief = Belief(0.5 * r(2), r(2), 3 * r(2))
    a = 2 * r(2)
    # errors from well inside to far beyond 1 standard deviation (0.22 rad, 18 px)
    obs = dict(q=belief.mu + 0.5 * r(2), qd=belief.mu1 + 0.5 * r(2), v=300 + 40 * r(2),
               vd=20 * r(2), visible=torch.ones(batch, dtype=torch.bool))
    return belief, a, obs


def test_huber_energy_matches_its_closed_form_and_the_quadratic_within_c():
    e = torch.tensor([[0.1, -0.3], [2.0, -5.0]], dtype=DT)
    P = torch.tensor([4.0, 1.0], dtype=DT)
    c = 1.0
    z = P.sqrt() * e
    want = torch.where(z.abs() <= c, 0.5 * z ** 2, c * z.abs() - 0.5 * c ** 2).sum(-1)
    torch.testing.assert_close(gaussian_energy(e, P, huber=c), want, rtol=0, atol=1e-15)
    # row 0 lies within c: identical to the quadratic
    torch.testing.assert_close(gaussian_energy(e[:1], P, huber=c), gaussian_energy(e[:1], P), rtol=0, atol=0)
    assert float(gaussian_energy(e[1:], P, huber=c)) < float(gaussian_energy(e[1:], P))


@pytest.mark.parametrize("huber", [0.5, 1.0, 3.0])
def test_huber_belief_gradient_matches_finite_differences(huber):
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    belief, a, obs = _problem()
    sample = as_sensor_sample(obs, 2, torch.Size([4]), belief.mu)
    prec = Precisions(**PREC).values(belief.mu)
    grads, _, _ = belief_gradient(belief, a, sample, g_v, h, prec, huber=huber)
    F = lambda b: free_energy(b, a, obs, g_v, h, PREC, huber=huber)[0]  # noqa: E731
    eps = 1e-6
    for k in range(3):
        fd = torch.zeros_like(belief[k])
        for j in range(2):
            d = torch.zeros_like(belief[k])
            d[..., j] = eps
            plus = list(belief); plus[k] = belief[k] + d  # noqa: E702
            minus = list(belief); minus[k] = belief[k] - d  # noqa: E702
            fd[..., j] = (F(Belief(*plus)) - F(Belief(*minus))) / (2 * eps)
        torch.testing.assert_close(grads[k], fd, rtol=1e-6, atol=1e-6)


def test_huber_sensory_action_gradient_is_the_clipped_precision_weighted_error():
    """identity mode: ``c (dF/dq + dF/dqd)`` of the Huber energy, checked against autograd in s."""
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    belief, a, obs = _problem(seed=3)
    sample = as_sensor_sample(obs, 2, torch.Size([4]), belief.mu)
    prec = Precisions(**PREC).values(belief.mu)
    got = sensory_action_gradient(belief, a, sample, g_v, h, prec, "identity", huber=1.0)
    q = obs["q"].clone().requires_grad_(True)
    qd = obs["qd"].clone().requires_grad_(True)
    E = (gaussian_energy(q - belief.mu, prec["q"], huber=1.0)
         + gaussian_energy(qd - belief.mu1, prec["qd"], huber=1.0)).sum()
    dq, dqd = torch.autograd.grad(E, (q, qd))
    torch.testing.assert_close(got, dq + dqd, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("scale", [1e3, 1e30])
def test_a_glitching_encoder_moves_the_belief_no_more_than_a_c_sigma_error(scale):
    """One step with q x scale on joint 0: the quadratic energy throws the belief (or makes it
    non-finite), the Huber one moves it by at most dt k0 sqrt(P_q) c."""
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    moves, flagged = {}, {}
    for c in (0.0, 1.0):
        cfg = AgentConfig.for_noise(sensor_huber=c, act=False)
        agent = ActiveInferenceAgent(g_v, h, cfg)
        q0 = torch.tensor([[0.4, -0.2]], dtype=DT)
        agent.reset(q0)
        obs = dict(q=q0.clone(), qd=torch.zeros(1, 2, dtype=DT))
        agent.step(obs)
        clean = agent.belief.mu.clone()
        agent.reset(q0)
        bad = dict(q=q0.clone(), qd=torch.zeros(1, 2, dtype=DT))
        bad["q"][0, 0] *= scale
        agent.step(bad)
        moves[c] = (agent.belief.mu - clean).abs()[0, 0]
        flagged[c] = bool(agent.diverged.any())
    bound = cfg.dt * cfg.k0 * cfg.p_q ** 0.5 * 1.0 * (1 + 1e-9)
    assert float(moves[1.0]) <= bound
    assert float(moves[1.0]) > 0.5 * bound                       # it still moves (a bounded pull)
    assert not flagged[1.0]
    # the quadratic energy: the belief is thrown, or F explodes and the arm is flagged diverged
    assert flagged[0.0] or float(moves[0.0]) > 100 * bound


def test_noisy_preset_and_config_check():
    assert AgentConfig.for_noise().sensor_huber == 1.0
    assert AgentConfig().sensor_huber == 0.0                     # the paper's quadratic energies
    with pytest.raises(ValueError, match="sensor_huber"):
        AgentConfig(sensor_huber=-1.0).check()


@pytest.mark.slow  # one FastAgent compile (minutes on a loaded 2-core machine)
def test_fast_agent_agrees_with_the_eager_agent_under_glitches():
    """The compiled agent runs the same Huber energies (and the same f_max rule), float64."""
    from torch_aif.inference import FastAgent
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    cfg = AgentConfig.for_noise(action_sensory="forward", torque_limit=[5.0, 5.0])
    eager, fast = ActiveInferenceAgent(g_v, h, cfg), FastAgent(g_v=g_v, h=h, config=cfg)
    g = torch.Generator().manual_seed(5)
    for ag in (eager, fast):
        ag.reset(torch.full((3, 2), 0.2, dtype=DT))
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=DT))
    for t in range(30):
        obs = dict(q=0.2 + 0.01 * torch.randn(3, 2, generator=g, dtype=DT),
                   qd=0.05 * torch.randn(3, 2, generator=g, dtype=DT),
                   v=300 + torch.randn(3, 2, generator=g, dtype=DT),
                   vd=torch.zeros(3, 2, dtype=DT), visible=torch.ones(3, dtype=torch.bool))
        if t % 7 == 3:
            obs["q"][t % 3, 0] *= 1e30 if t % 2 else 1e3
            obs["v"][(t + 1) % 3, 1] *= 1e3
        a_e, a_f = eager.step(obs), fast.step(obs)
        torch.testing.assert_close(a_f, a_e, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.belief.mu, eager.belief.mu, rtol=1e-9, atol=1e-9)
    assert not bool(eager.diverged.any()) and not bool(fast.diverged.any())
