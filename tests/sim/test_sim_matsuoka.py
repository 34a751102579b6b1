import math

import pytest
import torch

from _sim_bodies import BATCH_SHAPES, default_arm
from torch_aif.sim import DEFAULT_ARM_EXPLORATION, MatsuokaOscillator, Simulator, joint_coverage


def zero_crossing_period(x, dt):
    s = torch.sign(x)
    zc = ((s[1:] * s[:-1]) < 0).nonzero().flatten()
    return 2.0 * float(zc.diff().double().mean()) * dt


@pytest.mark.parametrize("batch_shape", BATCH_SHAPES, ids=lambda s: f"B{s}")
def test_shapes_and_dtype(batch_shape):
    for dtype in (torch.float32, torch.float64):
        osc = MatsuokaOscillator(3, batch_shape=batch_shape, dtype=dtype)
        tau = osc.step()
        assert tau.shape == batch_shape + (3,) and tau.dtype == dtype
        assert osc.rollout(5).shape == (5,) + batch_shape + (3,)


def test_bounded_and_oscillating_with_distinct_periods():
    """Open loop: |tau - bias(t)| <= gain * u (1 + mod_depth) (x_i <= u since v, y >= 0), the
    output keeps oscillating (no decay), and the joints' periods differ (default tau_r spread)."""
    dt = 2e-3
    osc = MatsuokaOscillator(2, batch_shape=(4,), dt=dt, gain=[2.0, 3.0], u=1.5, mod_depth=0.4,
                             mod_period=5.0, bias=[0.5, -0.2], seed=1)
    tau = osc.rollout(8000)                                     # (T, 4, 2), 16 s
    bias = torch.tensor([0.5, -0.2], dtype=torch.float64)
    bound = torch.tensor([2.0, 3.0], dtype=torch.float64) * 1.5 * 1.4
    assert ((tau - bias).abs() <= bound + 1e-12).all()
    late = tau[4000:] - bias
    assert (late.abs().amax(0) > 0.2 * bound).all()              # still oscillating after 8 s
    p0 = zero_crossing_period(late[:, 0, 0], dt)
    p1 = zero_crossing_period(late[:, 0, 1], dt)
    assert 0.2 < p0 < 3.0 and 0.2 < p1 < 3.0
    assert abs(p1 / p0 - 1.0) > 0.2, (p0, p1)


def test_amplitude_proportional_to_u():
    """The equations are homogeneous of degree one in (x, v, u) and the initial state scales
    with u, so doubling u doubles the output exactly."""
    a = MatsuokaOscillator(2, batch_shape=(3,), u=1.0, seed=4).rollout(1000)
    b = MatsuokaOscillator(2, batch_shape=(3,), u=2.0, seed=4).rollout(1000)
    torch.testing.assert_close(b, 2.0 * a, rtol=1e-12, atol=1e-12)


def test_per_arm_parameters():
    base = MatsuokaOscillator(2, batch_shape=(2,), gain=1.0, seed=2).rollout(500)
    scaled = MatsuokaOscillator(2, batch_shape=(2,), gain=[[1.0, 1.0], [3.0, 3.0]], seed=2).rollout(500)
    torch.testing.assert_close(scaled[:, 0], base[:, 0])
    torch.testing.assert_close(scaled[:, 1], 3.0 * base[:, 1])


def test_seeded_reproducible_and_resumable():
    a = MatsuokaOscillator(2, batch_shape=(3,), mod_depth=0.3, bias_mod=0.5, seed=9)
    b = MatsuokaOscillator(2, batch_shape=(3,), mod_depth=0.3, bias_mod=0.5, seed=9)
    c = MatsuokaOscillator(2, batch_shape=(3,), mod_depth=0.3, bias_mod=0.5, seed=10)
    ta, tb, tc = a.rollout(200), b.rollout(200), c.rollout(200)
    assert torch.equal(ta, tb) and not torch.equal(ta, tc)
    assert not torch.equal(ta[:, 0], ta[:, 1])  # batch elements start from different states
    state = a.get_state()
    cont = a.rollout(100)
    d = MatsuokaOscillator(2, batch_shape=(3,), mod_depth=0.3, bias_mod=0.5, seed=0)
    d.set_state(state)
    assert torch.equal(d.rollout(100), cont)
    a.reset(9)
    assert torch.equal(a.rollout(200), ta)


def test_feedback_term_and_errors():
    kw = dict(batch_shape=(2,), gain=[2.0, 1.0], seed=3)
    open_loop = MatsuokaOscillator(2, **kw)
    fb = MatsuokaOscillator(2, kp=[5.0, 2.0], kd=[0.5, 0.1], center=[0.2, -0.1], **kw)
    assert fb.feedback and not open_loop.feedback
    q = torch.tensor([[0.3, 0.0], [-0.5, 0.4]], dtype=torch.float64)
    qd = torch.tensor([[1.0, -2.0], [0.0, 0.5]], dtype=torch.float64)
    expected = open_loop.step() + torch.tensor([5.0, 2.0]) * (torch.tensor([0.2, -0.1]) - q) \
        - torch.tensor([0.5, 0.1]) * qd
    torch.testing.assert_close(fb.step(q, qd), expected.double())
    with pytest.raises(ValueError, match="pass the measured q and qd"):
        fb.step()
    with pytest.raises(ValueError, match="q must be a tensor"):
        fb.step(torch.zeros(3, 2), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="open loop"):
        fb.rollout(3)


@pytest.mark.parametrize("kwargs,match", [
    (dict(w=5.0), "no oscillation"),                # w > 1 + b: one neuron wins for ever
    (dict(w=1.1, tau_r=0.1, tau_a=0.1), "no oscillation"),
    (dict(tau_r=-0.1), "tau_r must be > 0"),
    (dict(gain=[1.0, 2.0, 3.0]), "gain must be a float or broadcast"),
    (dict(mod_depth=1.0), "mod_depth"),
    (dict(kp=-1.0), "kp and kd"),
    (dict(gain=float("nan")), "gain must be finite"),
])
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MatsuokaOscillator(2, **kwargs)


@pytest.mark.slow
def test_default_arm_exploration_covers_without_hammering_limits():
    """The tuned options on the default arm (arm 0) against a plain open-loop oscillator with the
    same gains but no feed-forward or feedback (arm 1), in one batch, 8 s, 4 ms steps.
    Requirement: the tuned one visits >= 40 % of a 10 x 10 joint grid and spends < 15 % of the
    time within 0.05 rad of a limit; the plain one shows why the tuning is needed (it sags onto a
    stop). The full 60 s / 1 ms numbers are reported by train/explore.py."""
    arm, _ = default_arm()
    dt = 4e-3
    opts = {k: torch.tensor(v, dtype=torch.float64).expand(2, 2).clone() for k, v in DEFAULT_ARM_EXPLORATION.items()}
    for k in ("bias", "kp", "kd", "bias_mod"):
        opts[k][1] = 0.0
    osc = MatsuokaOscillator(2, batch_shape=(2,), dt=dt, seed=0, **opts)
    sim = Simulator(arm, None, batch_shape=(2,), dt=dt, integrator="semi_implicit_euler", true_acceleration=False)
    obs = sim.reset()
    Q = []
    with torch.inference_mode():
        for _ in range(round(8.0 / dt)):
            obs = sim.step(osc.step(obs.q, obs.qd))
            Q.append(obs.q_true)
    Q = torch.stack(Q)
    tuned = joint_coverage(Q[:, 0], arm.q_lower, arm.q_upper, bins=10, margin=0.05)
    plain = joint_coverage(Q[:, 1], arm.q_lower, arm.q_upper, bins=10, margin=0.05)
    print("tuned", tuned, "\nplain", plain)
    assert tuned["grid_fraction"] >= 0.4
    assert tuned["near_limit_fraction"] < 0.15
    assert plain["near_limit_fraction"] > 0.3
    assert math.isfinite(float(Q.abs().max()))
