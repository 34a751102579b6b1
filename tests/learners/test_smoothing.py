"""WindowedAcceleration: exact on polynomials, consistent with the true h on a simulated arm,
its stated noise gain, joint-stop dropping, checkpoint round trip; OnlineH with noisy sensors."""
import math

import pytest
import torch

import torch_aif.robot as robot
from torch_aif.learners.smoothing import WindowedAcceleration
from torch_aif.sim import MatsuokaOscillator, SensorNoise, Simulator


@pytest.fixture(scope="module")
def arm():
    return robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=torch.float64)


def test_kernel_is_a_weighted_mean_and_exact_on_polynomials():
    dt = 1e-3
    f = WindowedAcceleration(dt, window=0.02)
    assert f.N == 21 and f.delay == pytest.approx(0.01)
    assert float(f._K.sum()) == pytest.approx(1.0, abs=1e-12) and bool((f._K >= 0).all())
    # q = a t^2 / 2 + b t + c (constant acceleration): every estimate exact at the window centre
    a, b, c = torch.tensor([[1.5, -4.0]]), torch.tensor([[0.3, 0.7]]), torch.tensor([[0.2, -0.1]])
    for i in range(f.N + 3):
        t = i * dt
        f.push(a * t ** 2 / 2 + b * t + c, a * t + b, torch.full((1, 2), 2.0) + 0.0 * t)
    x, y = f.sample()
    tc = (f.N + 3 - 1 - f.m) * dt
    torch.testing.assert_close(y, a, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(x[:, 2:4], (a * tc ** 2 / 2 + b * tc + c), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(x[:, 4:6], a * tc + b, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(x[:, :2], torch.full((1, 2), 2.0))
    # the shortest window is the central difference
    g = WindowedAcceleration(dt, window=0.0)
    assert g.N == 3
    torch.testing.assert_close(g._w, torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64) / (2 * dt))


def _run(arm, noise, window, steps=1500, B=8, seed=0):
    """Drive B arms with an oscillator; return smoothed samples and the true h at their inputs."""
    sim = Simulator(arm, None, batch_shape=(B,), dt=1e-3, noise=noise, seed=seed)
    osc = MatsuokaOscillator(arm.n_dof, batch_shape=(B,), dt=1e-3, seed=seed, dtype=torch.float64,
                             gain=(8.0, 3.0), kp=(10.0, 3.0), kd=(1.0, 0.3))
    f = WindowedAcceleration(1e-3, window, arm.q_lower, arm.q_upper)
    obs = sim.reset(q0=torch.zeros(B, arm.n_dof, dtype=torch.float64))
    xs, ys = [], []
    for k in range(steps):
        obs = sim.step(osc.step(obs.q, obs.qd))
        f.push(obs.q, obs.qd, obs.tau)
        if k % 10 == 0:
            got = f.sample()
            if got is not None:
                xs.append(got[0]); ys.append(got[1])
    return f, torch.cat(xs), torch.cat(ys)


@pytest.mark.slow
def test_noiseless_samples_match_the_true_h(arm):
    f, x, y = _run(arm, SensorNoise(), window=0.05)
    n = arm.n_dof
    h = arm.forward_dynamics(x[:, n:2 * n], x[:, 2 * n:], x[:, :n])
    spread = y.std(0)
    rel = ((y - h).pow(2).mean(0).sqrt() / spread)
    assert x.shape[0] > 500
    assert float(rel.max()) < 0.02, rel     # the smoothing bias, a few % of the spread at most


@pytest.mark.slow
def test_noise_gain_as_stated_and_far_below_the_central_difference(arm):
    sigma = 0.05
    f, x1, y1 = _run(arm, SensorNoise(qd=sigma), window=0.05, seed=3)
    # the error against the true h at the sample's own inputs: noise plus the (small) smoothing bias
    n = arm.n_dof
    h1 = arm.forward_dynamics(x1[:, n:2 * n], x1[:, 2 * n:], x1[:, :n])
    err = (y1 - h1).std(0)
    expected = sigma * f.noise_gain
    assert f.noise_gain == pytest.approx(1 / (1e-3 * math.sqrt(2 * sum(i * i for i in range(1, 26)))))
    assert bool((err < 1.3 * expected + 0.02 * y1.std(0)).all()), (err, expected)
    assert bool((err > 0.7 * expected).all()), (err, expected)
    central = sigma / (math.sqrt(2) * 1e-3)
    assert central / expected > 50


def test_samples_touching_a_stop_are_dropped_and_state_round_trips():
    dt = 1e-3
    lo, hi = torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0])
    f = WindowedAcceleration(dt, 0.01, lo, hi)
    for i in range(f.N):
        q = torch.tensor([[0.0, 0.0], [0.0, 1.0 if i == 3 else 0.5]])
        f.push(q, torch.zeros(2, 2), torch.zeros(2, 2))
    x, y = f.sample()
    assert x.shape == (1, 6)           # the second arm touched its stop inside the window
    g = WindowedAcceleration(dt, 0.01, lo, hi)
    g.load_state_dict(f.state_dict())
    f.push(torch.zeros(2, 2), torch.ones(2, 2), torch.zeros(2, 2))
    g.push(torch.zeros(2, 2), torch.ones(2, 2), torch.zeros(2, 2))
    torch.testing.assert_close(f.sample(), g.sample())
    with pytest.raises(ValueError, match="qdd_window"):
        WindowedAcceleration(dt, 0.05).load_state_dict(f.state_dict())
    with pytest.raises(ValueError, match="window"):
        WindowedAcceleration(dt, -1.0)


def test_auto_target_follows_the_declared_velocity_noise():
    from torch_aif.experiments.learn import resolve_qdd_target
    assert resolve_qdd_target("auto", 0.05) == "smoothed"
    assert resolve_qdd_target("auto", 0.0) == "finite_difference"
    assert resolve_qdd_target("true", 0.05) == "true"


def _ramps_with_a_glitch():
    """Noisy ramps ``(T=200, 4 arms, 2 joints)`` at 1 kHz and the same ``qd`` with its reading of
    arm 2, joint 1 at step 30 scaled x1e3: ``dt, T, q, qd, glitchy_qd, tau``."""
    g = torch.Generator().manual_seed(0)
    dt, T = 1e-3, 200
    t = torch.arange(T, dtype=torch.float64)[:, None, None] * dt
    qd = 0.5 + 3.0 * t + 0.05 * torch.randn(T, 4, 2, generator=g, dtype=torch.float64)
    q = 0.2 + 0.5 * t + 1.5 * t ** 2 + 0.01 * torch.randn(T, 4, 2, generator=g, dtype=torch.float64)
    tau = torch.ones(T, 4, 2, dtype=torch.float64)
    glitchy = qd.clone()
    glitchy[30, 2, 1] *= 1e3
    return dt, T, q, qd, glitchy, tau


def test_a_glitch_drops_the_windows_that_hold_it_and_nothing_else():
    """Noisy ramps (4 arms, 2 joints); one qd reading of arm 2 scaled x1e3 at step 30: exactly
    the samples whose window holds it are dropped for arm 2; every other sample is unchanged."""
    dt, T, q, qd, glitchy, tau = _ramps_with_a_glitch()
    out = {}
    for name, v in (("clean", qd), ("glitch", glitchy)):
        s = WindowedAcceleration(dt, 0.05)
        rows = []
        for k in range(T):
            s.push(q[k], v[k], tau[k])
            smp = s.sample()
            rows.append(None if smp is None else smp)
        out[name] = (rows, s.n_glitch_dropped)
    N = WindowedAcceleration(dt, 0.05).N
    assert out["clean"][1] == 0
    # windows end at steps N-1 .. T-1; those holding step 30 end at max(N-1, 30) .. 30+N-1
    assert out["glitch"][1] == 30 + N - 1 - max(N - 1, 30) + 1
    for k, (a, b) in enumerate(zip(out["clean"][0], out["glitch"][0])):
        if a is None:
            assert b is None
            continue
        holds = k - N + 1 <= 30 <= k
        if holds:
            assert b[0].shape[0] == 3
            torch.testing.assert_close(b[1], a[1][[0, 1, 3]], rtol=0, atol=0)
        else:
            torch.testing.assert_close(b[1], a[1], rtol=0, atol=0)
    with pytest.raises(ValueError, match="hampel"):
        WindowedAcceleration(dt, 0.05, hampel=-1.0)


def test_replace_mode_keeps_every_sample_and_removes_the_glitch():
    """``glitch="replace"``: the same noisy ramps and glitch as above; no sample is dropped, every
    sample whose window does not hold the glitch is bit-identical to the clean stream's, and those
    that hold it stay within the target's noise of the clean ones (the reading replaced by the
    window's median, not the x1e3 value)."""
    dt, T, q, qd, glitchy, tau = _ramps_with_a_glitch()
    out = {}
    for name, v in (("clean", qd), ("glitch", glitchy)):
        s = WindowedAcceleration(dt, 0.05, glitch="replace")
        out[name] = ([s.push(q[k], v[k], tau[k]) or s.sample() for k in range(T)], s)
    clean, glitch = out["clean"][0], out["glitch"][0]
    N = out["clean"][1].N
    assert out["clean"][1].n_glitch_replaced == 0
    assert out["glitch"][1].n_glitch_replaced == 30 + N - 1 - max(N - 1, 30) + 1
    assert out["glitch"][1].n_glitch_dropped == 0
    noise = 0.05 * out["clean"][1].noise_gain                  # the target's noise, rad/s^2
    for k, (a, b) in enumerate(zip(clean, glitch)):
        if a is None:
            assert b is None
            continue
        assert b[0].shape == a[0].shape                           # nothing dropped
        if k - N + 1 <= 30 <= k:
            torch.testing.assert_close(b[1][[0, 1, 3]], a[1][[0, 1, 3]], rtol=0, atol=0)
            assert float((b[1][2] - a[1][2]).abs().max()) < noise
            assert float((b[0][2] - a[0][2]).abs().max()) < 0.05  # qd_c: one reading of 51 moved
        else:
            torch.testing.assert_close(b[1], a[1], rtol=0, atol=0)
    with pytest.raises(ValueError, match="glitch"):
        WindowedAcceleration(dt, 0.05, glitch="median")
