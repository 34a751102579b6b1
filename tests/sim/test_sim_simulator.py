import math

import pytest
import torch

from _sim_bodies import default_arm, pendulum, random_state, undamped
from torch_aif.sim import Observation, SensorNoise, Simulator

INTEGRATORS = ["semi_implicit_euler", "rk4"]


def total_energy(arm, q, qd):
    return arm.kinetic_energy(q, qd) + arm.potential_energy(q)


# ------------------------------------------------------------------ energy (issue 2: "what it must show")
@pytest.mark.slow
def test_energy_drift_default_arm_rk4_10s():
    """Damping and torque off: total energy of the default arm drifts < 1e-4 (relative) over
    10 s with RK4 at 1 ms (issue 2). Relative to the largest kinetic energy reached (the energy
    that is actually exchanged; independent of the potential's zero), which is stricter than
    relative to |E0|; both are checked. 4 arms from random states, checked every 50 ms.
    (The slowest test here: 40k forward-dynamics calls; inference_mode trims autograd overhead.)"""
    arm, _ = default_arm()
    arm = undamped(arm)
    B = 4
    sim = Simulator(arm, None, batch_shape=(B,), dt=1e-3, integrator="rk4", joint_limits="none",
                    true_acceleration=False)
    gen = torch.Generator().manual_seed(1)
    q0, qd0 = random_state(arm, (B,), gen)
    zero = torch.zeros(B, arm.n_dof, dtype=torch.float64)
    with torch.inference_mode():
        sim.reset(q0, 2.0 * qd0)
        E0 = total_energy(arm, sim.q, sim.qd)
        drift = torch.zeros(B, dtype=torch.float64)
        ke_max = arm.kinetic_energy(sim.q, sim.qd)
        for k in range(10_000):
            obs = sim.step(zero)
            if k % 50 == 49:
                E = total_energy(arm, obs.q_true, obs.qd_true)
                drift = torch.maximum(drift, (E - E0).abs())
                ke_max = torch.maximum(ke_max, arm.kinetic_energy(obs.q_true, obs.qd_true))
    assert sim.t == pytest.approx(10.0)
    assert (ke_max > 0.1).all()  # the arms really move
    rel = drift / ke_max
    print(f"energy drift over 10 s (RK4, 1 ms): max |dE| / max KE = {rel.max():.3e}, "
          f"max |dE| / |E0| = {(drift / E0.abs()).max():.3e}")
    assert rel.max() < 1e-4, f"relative energy drift {rel.tolist()}"
    assert (drift / E0.abs()).max() < 1e-4


def test_energy_error_semi_implicit_euler_first_order():
    """Semi-implicit Euler (in q, qd with a configuration-dependent mass matrix it is not
    symplectic): its energy error over 1 s shrinks linearly with dt."""
    arm, _ = pendulum()
    arm = undamped(arm)
    zero = torch.zeros(2, dtype=torch.float64)

    def max_err(dt):
        sim = Simulator(arm, None, dt=dt, integrator="semi_implicit_euler", joint_limits="none")
        sim.reset(torch.tensor([1.0, -0.5], dtype=torch.float64))
        E0 = total_energy(arm, sim.q, sim.qd)
        err = 0.0
        for _ in range(round(1.0 / dt)):
            obs = sim.step(zero)
            err = max(err, float((total_energy(arm, obs.q_true, obs.qd_true) - E0).abs()))
        return err / abs(float(E0))

    e1, e2 = max_err(4e-3), max_err(2e-3)
    assert e2 < 1e-2
    assert 1.6 < e1 / e2 < 2.5, (e1, e2)


@pytest.mark.parametrize("integrator,order", [("semi_implicit_euler", 1), ("rk4", 4)])
def test_integrator_convergence_order(integrator, order):
    """Global error at t = 0.2 s against a fine RK4 reference halves by 2**order with dt."""
    arm, _ = pendulum()
    q0 = torch.tensor([1.2, -0.7], dtype=torch.float64)
    tau = torch.tensor([0.3, -0.2], dtype=torch.float64)

    def run(dt, integrator=integrator):
        sim = Simulator(arm, None, dt=dt, integrator=integrator, joint_limits="none")
        sim.reset(q0)
        for _ in range(round(0.2 / dt)):
            sim.step(tau)
        return torch.cat([sim.q, sim.qd])

    ref = run(1e-3, "rk4")  # RK4 error at 1 ms is ~1e-4 of that at 10 ms: negligible
    e1 = (run(0.02) - ref).abs().max()
    e2 = (run(0.01) - ref).abs().max()
    ratio = float(e1 / e2)
    assert 2 ** order * 0.7 < ratio < 2 ** order * 1.4, ratio


# ------------------------------------------------------------------ shapes, dtypes, batching
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_batch_shapes(body, batch_shape, integrator):
    arm, cam = body
    n = arm.n_dof
    sim = Simulator(arm, cam, batch_shape=batch_shape, integrator=integrator)
    obs = sim.reset()
    assert isinstance(obs, Observation)
    tau = torch.full(batch_shape + (n,), 0.1, dtype=torch.float64)
    for _ in range(3):
        obs = sim.step(tau)
    for name in ("q", "qd", "qdd_true", "q_true", "qd_true", "tau"):
        assert getattr(obs, name).shape == batch_shape + (n,), name
    for name in ("v", "vd", "v_true", "vd_true"):
        assert getattr(obs, name).shape == batch_shape + (2,), name
    assert obs.visible.shape == batch_shape and obs.visible.dtype == torch.bool
    assert obs.t == pytest.approx(3e-3)
    for name in ("q", "qd", "v", "vd", "qdd_true"):
        assert torch.isfinite(getattr(obs, name)).all(), name


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtype_follows_arm(dtype):
    arm, cam = default_arm(dtype)
    sim = Simulator(arm, cam, batch_shape=(3,), integrator="rk4")
    gen = torch.Generator().manual_seed(0)
    q0, qd0 = random_state(arm, (3,), gen)
    sim.reset(q0, qd0)
    tau = torch.full((3, arm.n_dof), 0.2, dtype=dtype)
    for _ in range(50):
        obs = sim.step(tau)
    for name in ("q", "qd", "v", "vd", "qdd_true", "tau"):
        assert getattr(obs, name).dtype == dtype, name
    # float32 follows float64 closely over 50 steps
    arm64, cam64 = default_arm(torch.float64)
    sim64 = Simulator(arm64, cam64, batch_shape=(3,), integrator="rk4")
    sim64.reset(q0.double(), qd0.double())
    for _ in range(50):
        obs64 = sim64.step(tau.double())
    tol = 1e-4 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(obs.q.double(), obs64.q, atol=tol, rtol=0)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_batched_equals_looped(body, integrator):
    arm, cam = body
    B = 3
    gen = torch.Generator().manual_seed(3)
    q0, qd0 = random_state(arm, (B,), gen)
    taus = 0.5 * torch.randn(20, B, arm.n_dof, generator=gen, dtype=torch.float64)
    sim = Simulator(arm, cam, batch_shape=(B,), integrator=integrator, camera_period=2)
    sim.reset(q0, qd0)
    batched = [sim.step(t) for t in taus]
    for b in range(B):
        one = Simulator(arm, cam, batch_shape=(), integrator=integrator, camera_period=2)
        one.reset(q0[b], qd0[b])
        for k, t in enumerate(taus):
            o = one.step(t[b])
            for name in ("q", "qd", "v", "vd", "qdd_true", "tau"):
                torch.testing.assert_close(getattr(o, name), getattr(batched[k], name)[b], atol=1e-12, rtol=1e-12)
            assert bool(o.visible) == bool(batched[k].visible[b])


# ------------------------------------------------------------------ noise and reproducibility
def _run(seed, noise, steps=30, batch=(2,)):
    arm, cam = pendulum()
    sim = Simulator(arm, cam, batch_shape=batch, noise=noise, seed=seed, camera_period=2)
    sim.reset(torch.tensor([0.3, 0.2], dtype=torch.float64))
    tau = torch.tensor([0.2, -0.1], dtype=torch.float64)
    return [sim.step(tau) for _ in range(steps)]


def test_reproducible_with_seed():
    noise = SensorNoise(q=0.01, qd=0.05, v=1.0, vd=3.0)
    a, b, c = _run(7, noise), _run(7, noise), _run(8, noise)
    for oa, ob in zip(a, b):
        for name in ("q", "qd", "v", "vd"):
            assert torch.equal(getattr(oa, name), getattr(ob, name)), name
    assert not torch.equal(a[-1].q, c[-1].q)
    # the true state does not depend on the noise seed
    assert torch.equal(a[-1].q_true, c[-1].q_true)


def test_noise_statistics():
    noise = SensorNoise(q=0.01, qd=0.05, v=2.0, vd=7.0)
    arm, cam = pendulum()
    B = 20000
    sim = Simulator(arm, cam, batch_shape=(B,), noise=noise, seed=0)
    obs = sim.reset(torch.tensor([0.3, 0.2], dtype=torch.float64), torch.tensor([0.5, -0.4], dtype=torch.float64))
    for name, std in (("q", 0.01), ("qd", 0.05), ("v", 2.0), ("vd", 7.0)):
        err = getattr(obs, name) - getattr(obs, name + "_true")
        n = err.numel()
        assert err.mean().abs() < 5 * std / math.sqrt(n), name
        assert abs(float(err.std()) / std - 1.0) < 0.03, name
    # modalities and joints are independent draws
    e = torch.cat([obs.q - obs.q_true, obs.qd - obs.qd_true, obs.v - obs.v_true], -1)
    corr = torch.corrcoef(e.T)
    off = corr - torch.diag(torch.diag(corr))
    assert off.abs().max() < 0.05
    # zero noise = exact
    clean = _run(0, SensorNoise(), steps=2)[-1]
    assert torch.equal(clean.q, clean.q_true) and torch.equal(clean.v, clean.v_true)


@pytest.mark.parametrize("bad", [dict(q=-0.1), dict(v=float("nan")), dict(qd=float("inf"))])
def test_bad_noise_rejected(bad):
    with pytest.raises(ValueError, match=list(bad)[0]):
        SensorNoise(**bad)


# ------------------------------------------------------------------ camera rate and visibility
def test_camera_period_drops_samples():
    arm, cam = pendulum()
    sim = Simulator(arm, cam, batch_shape=(2,), camera_period=3)
    obs = sim.reset(torch.tensor([0.3, 0.2], dtype=torch.float64))
    assert obs.visible.all()  # step 0 is a camera step and the pendulum is in view
    last_v = obs.v
    tau = torch.tensor([1.0, -1.0], dtype=torch.float64)
    for k in range(1, 10):
        obs = sim.step(tau)
        if k % 3 == 0:
            assert obs.visible.all(), k
            assert not torch.equal(obs.v, last_v)  # a fresh sample (the arm moves)
            v_now, _ = cam.ee_pixels(arm, obs.q_true)
            torch.testing.assert_close(obs.v, v_now)
            last_v = obs.v
        else:
            assert not obs.visible.any(), k
            assert torch.equal(obs.v, last_v)  # v holds the last sample, finite
            assert torch.isfinite(obs.vd).all()


def test_visible_false_out_of_image():
    """``visible`` is the camera's own in-image flag on camera steps; ``v`` stays finite."""
    arm, _ = pendulum()
    from _pendulum import PlaneCamera
    cam = PlaneCamera(f=200.0, depth=0.5)  # 400 px/m: only |x| <= 0.4 m, |z| <= 0.3 m is in view
    q0 = torch.tensor([[0.0, 0.0], [0.0, 2.5]], dtype=torch.float64)  # stretched down / folded
    v, vis = cam.ee_pixels(arm, q0)
    assert vis.tolist() == [False, True]
    sim = Simulator(arm, cam, batch_shape=(2,))
    obs = sim.reset(q0)
    assert obs.visible.tolist() == [False, True]
    torch.testing.assert_close(obs.v, v)
    assert torch.isfinite(obs.v).all() and torch.isfinite(obs.vd).all()


def test_no_camera():
    arm, _ = pendulum()
    sim = Simulator(arm, None, batch_shape=(3,))
    obs = sim.step(torch.zeros(3, 2, dtype=torch.float64))
    assert not obs.visible.any() and torch.equal(obs.v, torch.zeros(3, 2, dtype=torch.float64))


# ------------------------------------------------------------------ limits
def test_torque_limit_clamps():
    arm, cam = pendulum()  # effort limits (20, 10)
    sim = Simulator(arm, cam, batch_shape=(2,))
    obs = sim.step(torch.tensor([[100.0, -100.0], [5.0, 3.0]], dtype=torch.float64))
    assert obs.tau.tolist() == [[20.0, -10.0], [5.0, 3.0]]
    sim2 = Simulator(arm, cam, torque_limit=1.0)
    assert sim2.step(torch.tensor([3.0, -0.5], dtype=torch.float64)).tau.tolist() == [1.0, -0.5]
    with pytest.raises(ValueError, match="torque_limit"):
        Simulator(arm, cam, torque_limit=-1.0)
    with pytest.raises(ValueError, match="torque_limit"):
        Simulator(arm, cam, torque_limit=[1.0, 2.0, 3.0])


@pytest.mark.parametrize("case", ["pendulum-semi_implicit_euler", pytest.param("pendulum-rk4", marks=pytest.mark.slow),
                                  pytest.param("default_arm-semi_implicit_euler", marks=pytest.mark.slow)])
def test_joint_limit_inelastic_stop(case):
    name, integrator = case.split("-")
    arm, cam = {"pendulum": pendulum, "default_arm": default_arm}[name]()
    lim = arm.effort_limit.clamp(max=50.0)
    sim = Simulator(arm, cam, batch_shape=(2,), integrator=integrator, true_acceleration=False)
    sim.reset()
    push = torch.stack([lim, -lim])  # arm 0 pushes every joint up, arm 1 down
    for _ in range(1000 if name == "pendulum" else 500):  # the default arm is lighter: faster to its stops
        obs = sim.step(push)
        assert (obs.q_true >= arm.q_lower).all() and (obs.q_true <= arm.q_upper).all()
    at_upper = obs.q_true[0] == arm.q_upper
    at_lower = obs.q_true[1] == arm.q_lower
    assert at_upper.any() and at_lower.any()  # pushed onto a stop
    assert (obs.qd_true[0][at_upper] == 0).all() and (obs.qd_true[1][at_lower] == 0).all()
    # reverse the torque: the joints leave the stops (the inward velocity is kept)
    for _ in range(20):
        obs = sim.step(-push)
    assert (obs.q_true[0][at_upper] < arm.q_upper[at_upper]).all()
    assert (obs.q_true[1][at_lower] > arm.q_lower[at_lower]).all()


def test_joint_limits_none_passes_through():
    arm, cam = pendulum()
    sim = Simulator(arm, cam, joint_limits="none")
    sim.reset(torch.tensor([1.9, 0.0], dtype=torch.float64), torch.tensor([5.0, 0.0], dtype=torch.float64))
    for _ in range(100):
        obs = sim.step(torch.zeros(2, dtype=torch.float64))
    assert obs.q_true[0] > arm.q_upper[0]


def test_reset_defaults_and_errors():
    arm, cam = pendulum()
    sim = Simulator(arm, cam, batch_shape=(3,))
    obs = sim.reset()
    assert torch.equal(obs.q_true, torch.zeros(3, 2, dtype=torch.float64)) and obs.t == 0.0
    obs = sim.reset(torch.tensor([0.1, 0.2], dtype=torch.float64), 0.5)  # broadcast
    assert torch.equal(obs.q_true, torch.tensor([[0.1, 0.2]] * 3, dtype=torch.float64))
    assert torch.equal(obs.qd_true, torch.full((3, 2), 0.5, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"q0 of shape \(4, 2\)"):
        sim.reset(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="joint 1"):
        sim.reset(torch.tensor([0.0, 3.0]))
    with pytest.raises(ValueError, match="qd0 contains NaN"):
        sim.reset(None, torch.tensor([0.0, float("nan")]))
    # zeros are clipped into limits that exclude zero
    arm2 = pendulum()[0]
    arm2.q_lower[0] = 0.5
    assert Simulator(arm2, None).reset().q_true[0] == 0.5


def test_bad_constructor_arguments():
    arm, cam = pendulum()
    with pytest.raises(ValueError, match="integrator"):
        Simulator(arm, cam, integrator="euler")
    with pytest.raises(ValueError, match="dt"):
        Simulator(arm, cam, dt=0.0)
    with pytest.raises(ValueError, match="camera_period"):
        Simulator(arm, cam, camera_period=0)
    with pytest.raises(ValueError, match="joint_limits"):
        Simulator(arm, cam, joint_limits="bounce")
    with pytest.raises(ValueError, match="batch_shape"):
        Simulator(arm, cam, batch_shape=(0,))
    with pytest.raises(TypeError, match="arm"):
        Simulator(object(), cam)


# ------------------------------------------------------------------ bad torque leaves the state untouched
@pytest.mark.parametrize("bad,match", [
    (torch.tensor([[0.0, float("nan")], [0.0, 0.0]]), "NaN/inf.*index \\(0, 1\\)"),
    (torch.tensor([[0.0, 0.0], [float("inf"), 0.0]]), "NaN/inf.*index \\(1, 0\\)"),
    (torch.zeros(2, 3), r"tau has shape \(2, 3\)"),
    (torch.zeros(3, 2), r"tau has shape \(3, 2\)"),
])
def test_bad_torque_leaves_state_untouched(bad, match):
    arm, cam = pendulum()
    sim = Simulator(arm, cam, batch_shape=(2,), noise=SensorNoise(q=0.1), seed=3)
    sim.reset(torch.tensor([0.3, 0.2], dtype=torch.float64), torch.tensor([0.1, 0.0], dtype=torch.float64))
    sim.step(torch.ones(2, 2))
    before = sim.get_state()
    with pytest.raises(ValueError, match=match):
        sim.step(bad)
    after = sim.get_state()
    for k, v in before.items():
        assert (torch.equal(v, after[k]) if isinstance(v, torch.Tensor) else v == after[k]), k
    # and it continues exactly as if the bad call had not happened
    ref = Simulator(arm, cam, batch_shape=(2,), noise=SensorNoise(q=0.1), seed=3)
    ref.reset(torch.tensor([0.3, 0.2], dtype=torch.float64), torch.tensor([0.1, 0.0], dtype=torch.float64))
    ref.step(torch.ones(2, 2))
    assert torch.equal(sim.step(torch.ones(2, 2)).q, ref.step(torch.ones(2, 2)).q)


def test_bad_torque_type():
    arm, cam = pendulum()
    sim = Simulator(arm, cam)
    with pytest.raises(TypeError, match="tau"):
        sim.step("zero")


# ------------------------------------------------------------------ checkpointing
def test_get_set_state_resumes_exactly():
    arm, cam = pendulum()
    noise = SensorNoise(q=0.01, qd=0.02, v=1.0, vd=2.0)
    tau = torch.tensor([0.4, -0.3], dtype=torch.float64)
    sim = Simulator(arm, cam, batch_shape=(2,), noise=noise, camera_period=3, seed=5)
    sim.reset(torch.tensor([0.3, 0.2], dtype=torch.float64))
    for _ in range(7):
        sim.step(tau)
    state = sim.get_state()
    cont = [sim.step(tau) for _ in range(8)]
    other = Simulator(arm, cam, batch_shape=(2,), noise=noise, camera_period=3, seed=99)
    other.set_state(state)
    resumed = [other.step(tau) for _ in range(8)]
    for a, b in zip(cont, resumed):
        assert a.t == b.t
        for name in ("q", "qd", "v", "vd", "visible", "q_true"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
    with pytest.raises(ValueError, match="shape"):
        Simulator(arm, cam, batch_shape=(3,)).set_state(state)
    torch.save(state, "/dev/null")  # a plain dict of tensors and ints: saveable


def test_glitches_scale_readings_at_the_given_rate_reproducibly():
    """glitch_rate: each element of q, qd, v, vd is multiplied by glitch_scale with that
    probability (noise-free here, so a hit is exactly true * scale); rate 0 draws nothing."""
    arm, cam = default_arm()
    torch.manual_seed(0)

    def run(noise, seed=3, steps=40):
        sim = Simulator(arm, cam, batch_shape=(50,), noise=noise, seed=seed)
        sim.reset(q0=torch.full((50, 2), 0.3, dtype=torch.float64))
        out = []
        for _ in range(steps):
            o = sim.step(torch.full((50, 2), 0.5, dtype=torch.float64))
            out.append(o)
        return out

    glitchy = run(SensorNoise(glitch_rate=0.05, glitch_scale=1e3))
    hits = total = 0
    for o in glitchy:
        for read, true in ((o.q, o.q_true), (o.qd, o.qd_true), (o.v, o.v_true), (o.vd, o.vd_true)):
            hit = read != true
            assert torch.equal(read[hit], true[hit] * 1e3)
            hits += int(hit.sum())
            total += hit.numel()
    assert 0.04 < hits / total < 0.06
    again = run(SensorNoise(glitch_rate=0.05, glitch_scale=1e3))
    assert all(torch.equal(a.q, b.q) and torch.equal(a.v, b.v) for a, b in zip(glitchy, again))
    clean = run(SensorNoise())
    assert all(torch.equal(o.q, o.q_true) for o in clean)
    with pytest.raises(ValueError, match="glitch_rate"):
        SensorNoise(glitch_rate=1.5)


def test_glitch_scale_one_is_the_same_noise_sequence_without_the_glitches():
    """The control of the glitch experiments (results/noisy_online_g_v/): ``glitch_scale = 1``
    draws the same random numbers as ``glitch_scale = 1e3`` at the same rate, so the two noisy
    streams are equal everywhere but at the glitched elements, and there the glitched reading is
    the control's reading times the scale."""
    arm, cam = default_arm()
    torch.manual_seed(0)

    def run(scale):
        sim = Simulator(arm, cam, batch_shape=(20,), noise=SensorNoise(q=0.01, qd=0.05, v=1.0, vd=1.0,
                        glitch_rate=0.05, glitch_scale=scale), seed=5)
        sim.reset(q0=torch.full((20, 2), 0.3, dtype=torch.float64))
        return [sim.step(torch.full((20, 2), 0.5, dtype=torch.float64)) for _ in range(30)]

    glitchy, control = run(1e3), run(1.0)
    n_hit = 0
    for g, c in zip(glitchy, control):
        assert torch.equal(g.q_true, c.q_true)          # the glitches never reach the body here
        for name in ("q", "qd", "v", "vd"):
            a, b = getattr(g, name), getattr(c, name)
            hit = a != b
            assert torch.allclose(a[hit], b[hit] * 1e3, rtol=1e-12, atol=0.0), name
            n_hit += int(hit.sum())
    assert n_hit > 0
