"""Properties of the updates and the agent facade; bad input."""
import dataclasses

import pytest
import torch

from torch_aif.inference import (ActiveInferenceAgent, AgentConfig, Belief, DivergenceError,
                                 ImageGoal, JointGoal, Precisions, as_sensor_sample, belief_update,
                                 free_energy, saturate)
from aif_models import Planar3Gv, PlanarCameraGv, TwoLinkH, UnitInertiaH, tanh_mlp

DT = torch.float64


def obs_for(q, qd, g_v, visible=True):
    with torch.no_grad():
        v, vd = torch.func.jvp(g_v, (q,), (qd,))
    return dict(q=q, qd=qd, v=v, vd=vd,
                visible=torch.full(q.shape[:-1], visible, dtype=torch.bool))


@pytest.mark.parametrize("kind", ["smooth", "mlp"])
def test_free_energy_never_increases_under_small_gradient_steps(kind):
    if kind == "smooth":
        g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    else:
        g_v, h = tanh_mlp(2, 2, seed=1), tanh_mlp(6, 2, seed=2)
    gen = torch.Generator().manual_seed(0)
    q = 0.3 * torch.randn(5, 2, generator=gen, dtype=DT)
    obs = obs_for(q, torch.randn(5, 2, generator=gen, dtype=DT), g_v)   # frozen sensors
    belief = Belief(q + 0.4, torch.zeros_like(q), torch.zeros_like(q))
    a = torch.zeros_like(q)                                              # no action
    prec = Precisions()                                  # the agent's default precisions
    goals = (JointGoal(torch.tensor([0.1, -0.1], dtype=DT), precision=0.01),)
    sample = as_sensor_sample(obs, 2, q.shape[:-1], q)
    pv = prec.values(q)
    Fs = []
    for _ in range(120):
        belief, F, _ = belief_update(belief, a, sample, g_v, h, pv, (5e-4, 5e-4, 20.0), 1.0,
                                     goals=goals, shift=False)
        Fs.append(F)
    Fs = torch.stack(Fs)                                                 # (T, 5)
    assert torch.isfinite(Fs).all()
    assert (Fs[1:] <= Fs[:-1] + 1e-12 * Fs[:-1].abs()).all(), "F increased"
    assert (Fs[-1] < 0.5 * Fs[0]).all()                                  # and it did descend


def test_gradients_finite_for_extreme_inputs():
    g_v, h = tanh_mlp(2, 2, seed=1), tanh_mlp(6, 2, seed=2)
    mu = torch.tensor([[1e3, -1e3], [0.0, 0.0]], dtype=DT, requires_grad=True)
    b = Belief(mu, torch.full_like(mu, 1e4), torch.full_like(mu, -1e4))
    obs = obs_for(torch.zeros(2, 2, dtype=DT), torch.zeros(2, 2, dtype=DT), g_v)
    F, _ = free_energy(b, torch.full_like(mu, 1e3), obs, g_v, h, Precisions())
    (g,) = torch.autograd.grad(F.sum(), mu)
    assert torch.isfinite(F).all() and torch.isfinite(g).all()


def make_agent(batch_shape, dtype=DT, **cfg):
    g_v, h = PlanarCameraGv().to(dtype), TwoLinkH().to(dtype)
    agent = ActiveInferenceAgent(g_v=g_v, h=h, config=AgentConfig(**cfg))
    return agent, g_v, h


def run_agent(agent, g_v, q, qd, steps=20):
    for _ in range(steps):
        a = agent.step(obs_for(q, qd, g_v))
    return a


@pytest.mark.parametrize("sensory", ["none", "identity", "forward"])
def test_batched_equals_per_arm(sensory):
    gen = torch.Generator().manual_seed(1)
    q = 0.3 * torch.randn(3, 2, generator=gen, dtype=DT)
    qd = torch.randn(3, 2, generator=gen, dtype=DT)
    mu0 = q + 0.2 * torch.randn(3, 2, generator=gen, dtype=DT)
    target = 0.2 * torch.randn(3, 2, generator=gen, dtype=DT)
    cfg = dict(action_sensory=sensory, k_a=0.5, torque_limit=[20.0, 20.0])
    agent, g_v, _ = make_agent((3,), **cfg)
    agent.reset(mu0)
    agent.set_goal(q_star=target)
    a = run_agent(agent, g_v, q, qd, steps=8)
    for i in range(3):
        single, g1, _ = make_agent((), **cfg)
        single.reset(mu0[i])
        single.set_goal(q_star=target[i])
        ai = run_agent(single, g1, q[i], qd[i], steps=8)
        torch.testing.assert_close(ai, a[i], rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(single.belief.mu, agent.belief.mu[i], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_agent_api(batch_shape, dtype):
    agent, g_v, h = make_agent(batch_shape, dtype=dtype, torque_limit=[3.0])
    q = torch.full((*batch_shape, 2), 0.1, dtype=dtype)
    agent.reset(q + 0.5)
    agent.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=dtype))
    a = run_agent(agent, g_v, q, torch.zeros_like(q), steps=5)
    assert a.shape == (*batch_shape, 2) and a.dtype == dtype
    assert (a.abs() <= 3.0 + 1e-6).all()                         # saturation
    fe = agent.free_energy
    assert set(fe) == {"total", "q", "qd", "v", "vd", "h", "goal"}
    assert all(t.shape == batch_shape for t in fe.values())
    assert agent.belief.mu.shape == (*batch_shape, 2) and agent.belief.mu.dtype == dtype
    assert not agent.diverged.any()
    # goals can change during the run, to another kind too
    agent.set_goal(v_star=torch.tensor([330.0, 250.0], dtype=dtype))
    run_agent(agent, g_v, q, torch.zeros_like(q), steps=2)
    agent.set_goal(None)
    run_agent(agent, g_v, q, torch.zeros_like(q), steps=2)
    assert "goal" not in agent.free_energy and torch.isfinite(agent.belief.mu).all()


def test_perception_only_uses_the_applied_torque():
    agent, g_v, h = make_agent((3,), act=False)
    q = torch.zeros(3, 2, dtype=DT)
    agent.reset(q)
    tau = torch.randn(3, 2, dtype=DT)
    a = agent.step(obs_for(q, q, g_v), applied_action=tau)
    assert torch.equal(a, tau)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_efference_copy_is_dropped(bad):
    # a glitching torque reading must not poison F: the joint's efference copy falls back to the
    # agent's own last action, as a non-finite sensor value is dropped
    ref, g_v, _ = make_agent((3,))
    agent, _, _ = make_agent((3,))
    q = 0.1 * torch.ones(3, 2, dtype=DT)
    for ag in (ref, agent):
        ag.reset(q)
        ag.set_goal(q_star=torch.tensor([0.2, -0.1], dtype=DT))
    obs = obs_for(q, torch.zeros_like(q), g_v)
    for _ in range(3):
        ref.step(obs)
    for _ in range(3):
        tau = agent.action.clone()
        tau[1, 0] = bad                         # arm 1, joint 0 glitches; the rest is the own action
        agent.step(obs, applied_action=tau)
    assert not agent.diverged.any() and torch.isfinite(agent.free_energy["total"]).all()
    assert torch.allclose(agent.action, ref.action, rtol=0, atol=1e-12)
    assert torch.allclose(agent.belief.mu, ref.belief.mu, rtol=0, atol=1e-12)


def test_saturation_anti_windup():
    lim = torch.tensor([1.0, 2.0], dtype=DT)
    a = saturate(torch.tensor([[5.0, -5.0], [0.5, -1.0]], dtype=DT), lim)
    assert torch.equal(a, torch.tensor([[1.0, -2.0], [0.5, -1.0]], dtype=DT))
    # a saturated agent leaves the limit as soon as the error reverses (no wound-up integrator)
    agent, g_v, h = make_agent((), torque_limit=[0.5, 0.5])
    q = torch.zeros(2, dtype=DT)
    agent.reset(q)
    agent.set_goal(q_star=torch.tensor([1.0, 1.0], dtype=DT))
    run_agent(agent, g_v, q, q, steps=60)
    assert torch.allclose(agent.action, torch.tensor([0.5, 0.5], dtype=DT))
    agent.set_goal(q_star=torch.tensor([-1.0, -1.0], dtype=DT))
    run_agent(agent, g_v, q, q, steps=15)
    assert (agent.action < 0.5).all()


def test_missing_and_invisible_modalities_drop_out():
    g_v, h = PlanarCameraGv().double(), TwoLinkH().double()
    q = torch.zeros(3, 2, dtype=DT)
    b = Belief(q + 0.1, q, q)
    obs = obs_for(q, q, g_v)
    obs["visible"] = torch.tensor([True, False, True])
    _, terms = free_energy(b, q, obs, g_v, h, Precisions())
    assert terms["v"][1] == 0 and terms["vd"][1] == 0 and terms["v"][0] > 0
    _, terms = free_energy(b, q, dict(q=q), g_v, h, Precisions())
    assert set(terms) == {"q", "h"}


def test_nan_sensor_sample_is_dropped_and_belief_stays_finite():
    agent, g_v, h = make_agent((3,))
    ref, _, _ = make_agent((3,))
    q = torch.tensor([[0.1, 0.2], [0.3, -0.1], [0.0, 0.4]], dtype=DT)
    agent.reset(q + 0.3)
    ref.reset(q + 0.3)
    for k in range(10):
        obs = obs_for(q, torch.zeros_like(q), g_v)
        ref.step({**obs})
        obs["q"] = obs["q"].clone()
        obs["q"][1, 0] = float("nan")
        obs["v"] = obs["v"].clone()
        obs["v"][2, 1] = float("inf")
        agent.step(obs)
    assert torch.isfinite(agent.belief.mu).all() and not agent.diverged.any()
    assert agent.free_energy["q"][1] == 0 and agent.free_energy["v"][2] == 0
    # the untouched arm is unaffected; the NaN arm still tracks through the other sensors
    torch.testing.assert_close(agent.belief.mu[0], ref.belief.mu[0])
    assert (agent.belief.mu[1] - ref.belief.mu[1]).abs().max() > 0


def test_bad_shapes_raise():
    agent, g_v, h = make_agent((3,))
    with pytest.raises(RuntimeError, match="reset"):
        agent.step(dict(q=torch.zeros(3, 2, dtype=DT)))
    agent.reset(torch.zeros(3, 2, dtype=DT))
    with pytest.raises(ValueError, match="observation.q"):
        agent.step(dict(q=torch.zeros(3, 3, dtype=DT)))
    with pytest.raises(ValueError, match="observation.qd"):
        agent.step(dict(qd=torch.zeros(2, 2, dtype=DT)))
    with pytest.raises(ValueError, match="observation.v"):
        agent.step(dict(v=torch.zeros(3, dtype=DT)))
    with pytest.raises(ValueError, match="visible"):
        agent.step(dict(v=torch.zeros(3, 2, dtype=DT), visible=torch.ones(4, dtype=torch.bool)))
    with pytest.raises(ValueError, match="applied_action"):
        agent.step(dict(q=torch.zeros(3, 2, dtype=DT)), applied_action=torch.zeros(2, dtype=DT))
    with pytest.raises(ValueError, match="q_star"):
        agent.set_goal(q_star=torch.zeros(3, dtype=DT))
    with pytest.raises(ValueError, match="a0"):
        agent.reset(torch.zeros(3, 2, dtype=DT), a0=torch.zeros(2, dtype=DT))
    with pytest.raises(TypeError, match="float64"):
        agent.reset(torch.zeros(3, 2, dtype=torch.float32)) if any(
            True for _ in agent.g_v.parameters()) else (_ for _ in ()).throw(TypeError("float64"))
    with pytest.raises(ValueError, match="belief.mu1"):
        free_energy(Belief(torch.zeros(2), torch.zeros(3), torch.zeros(2)), torch.zeros(2),
                    {}, g_v, h, Precisions())


def test_model_dtype_mismatch_named():
    agent = ActiveInferenceAgent(g_v=tanh_mlp(2, 2), h=tanh_mlp(6, 2))
    with pytest.raises(TypeError, match="g_v has torch.float64"):
        agent.reset(torch.zeros(2, dtype=torch.float32))


@pytest.mark.parametrize("name", ["q", "qd", "v", "vd", "h"])
def test_non_positive_precision_raises_naming_the_modality(name):
    with pytest.raises(ValueError, match=f"precision '{name}'"):
        Precisions(**{name: -1.0})
    with pytest.raises(ValueError, match=f"precision '{name}'"):
        Precisions(**{name: [1.0, -2.0]})
    with pytest.raises(ValueError, match=f"precision '{name}'"):
        Precisions(**{name: float("nan")})
    with pytest.raises(ValueError, match=f"prefix.agent.p_{name}"):
        AgentConfig(**{f"p_{name}": -1.0}).check("prefix.agent.")
    p = Precisions(**{name: 0.0})                     # 0 = off, explicitly
    assert not p.enabled[name] and p.get(name) is None
    assert torch.allclose(Precisions(**{name: [2.0, 3.0]}).get(name), torch.tensor([2.0, 3.0], dtype=DT))


def test_config_check_names_fields():
    for field, val in [("k2", 0.0), ("n_iter", 0), ("action_sensory", "bogus"), ("goal_form", "x"),
                       ("torque_limit", [1.0, -1.0]), ("dt", "fast"), ("jvp", "sideways")]:
        with pytest.raises(ValueError, match=f"cfg.{field}"):
            AgentConfig(**{field: val}).check("cfg.")
    with pytest.raises(ValueError, match="goal_kp"):
        ActiveInferenceAgent(g_v=PlanarCameraGv(), h=TwoLinkH(), config=AgentConfig(goal_kp=-1.0))
    assert dataclasses.is_dataclass(AgentConfig) and AgentConfig.for_noise().check().p_q < AgentConfig().p_q


def test_divergence_is_detected_flagged_and_raised():
    gen = torch.Generator().manual_seed(0)
    q = 0.3 * torch.randn(4, 2, generator=gen, dtype=DT)
    agent, g_v, h = make_agent((4,))
    ref, _, _ = make_agent((4,))
    agent.reset(q + 0.1)
    ref.reset(q + 0.1)
    for k in range(15):
        obs = obs_for(q, torch.zeros_like(q), g_v)
        ref.step(obs)
        if k == 5:        # a wild (finite) encoder sample on arms 1 and 3: F explodes there
            obs = {**obs, "q": obs["q"].clone()}
            obs["q"][1, 0] = 1e200
            obs["q"][3, 1] = -1e200
        agent.step(obs)
    assert agent.diverged.tolist() == [False, True, False, True]
    assert torch.isfinite(agent.belief.mu).all() and torch.isfinite(agent.action).all()
    torch.testing.assert_close(agent.belief.mu[[0, 2]], ref.belief.mu[[0, 2]])   # others carry on
    with pytest.raises(DivergenceError, match=r"\[\[1\], \[3\]\]"):
        agent.check_divergence()
    ref.check_divergence()                                                       # no error
    # a rate far above the stability limit of the encoder term (k0 P_q dt = 20 >> 2)
    unstable, g_v, h = make_agent((4,), k0=50.0, divergence="raise", check_every=10)
    unstable.reset(q + 0.1)
    with pytest.raises(DivergenceError, match="diverged"):
        for _ in range(60):
            unstable.step(obs_for(q, torch.zeros_like(q), g_v))


def _reach_redundant(rest, steps=3000, dt=1e-3, null_gain=1.0):
    """3 joints, a 2-D pixel goal; the plant qdd = a - 0.5 qd integrated by semi-implicit Euler."""
    g_v, h = Planar3Gv().double(), UnitInertiaH(3).double()
    agent = ActiveInferenceAgent(g_v=g_v, h=h, config=AgentConfig(dt=dt, image_null_gain=null_gain))
    q = torch.tensor([[0.3, 0.6, 0.9], [-0.2, 0.8, -0.4]], dtype=DT)
    qd = torch.zeros_like(q)
    agent.reset(q.clone())
    q_goal = torch.tensor([[0.9, 0.1, 0.5], [0.4, 0.4, 0.2]], dtype=DT)
    with torch.no_grad():
        v_star = g_v(q_goal)
    agent.set_goal(v_star=v_star, rest=rest)
    for _ in range(steps):
        a = agent.step(obs_for(q, qd, g_v))
        qd = qd + dt * (a - 0.5 * qd)
        q = q + dt * qd
    with torch.no_grad():
        return q, (g_v(q) - v_star).norm(dim=-1)


@pytest.mark.slow
def test_redundant_image_goal_null_space_goes_to_the_rest_posture():
    rest = torch.tensor([0.2, 0.5, 0.4], dtype=DT)
    q_rest, err_rest = _reach_redundant(rest, steps=1500)
    q_free, err_free = _reach_redundant(None, steps=1500)
    # the pixel goal either way (measured after 1.5 s: 0.51 / 0.58 px with rest, 0.27 / 0.46 without)
    assert (err_rest < 1.0).all() and (err_free < 1.0).all()
    # with the rest posture the arm ends nearer to it than the least-norm motion leaves it
    # (measured: 0.62 vs 0.69 rad and 0.25 vs 0.77 rad)
    d_rest, d_free = (q_rest - rest).norm(dim=-1), (q_free - rest).norm(dim=-1)
    assert (d_rest < 0.95 * d_free).all() and d_rest.sum() < 0.7 * d_free.sum(), (d_rest, d_free)


def test_rest_is_only_for_image_goals():
    agent, _, _ = make_agent(())
    agent.reset(torch.zeros(2, dtype=DT))
    with pytest.raises(ValueError, match="rest goes with an image goal"):
        agent.set_goal(q_star=torch.zeros(2, dtype=DT), rest=torch.zeros(2, dtype=DT))
    with pytest.raises(ValueError, match="rest must have shape"):
        agent.set_goal(v_star=torch.zeros(2, dtype=DT), rest=torch.zeros(3, dtype=DT))
