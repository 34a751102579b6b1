"""scaled_exploration: oscillator options derived from the body (issue 10), and the pair-grid
coverage metric. Coverage runs are short (seconds simulated at dt = 2 ms, a small batch)."""
import math
import os
import warnings
from pathlib import Path

import pytest
import torch

from torch_aif.sim import (DEFAULT_ARM_EXPLORATION, MatsuokaOscillator, Simulator, exploration_ranges,
                           joint_coverage, scaled_exploration)
from torch_aif.sim.exploration import OUTPUT_PEAK

ASSETS = Path(__file__).resolve().parents[1] / "assets"
_ERD = Path(os.environ.get("VIRTUAL_ENV", Path(__file__).resolve().parents[2] / ".venv")) / "lib"
PER_JOINT = ("tau_r", "tau_a", "gain", "bias", "kp", "kd", "center", "mod_period", "bias_mod", "bias_mod_period")


def _robot_data(rel):
    hits = sorted(_ERD.glob(f"python3*/site-packages/cmeel.prefix/share/example-robot-data/robots/{rel}"))
    return hits[0] if hits else None


def _load(name):
    from torch_aif.robot import DEFAULT_URDF, Arm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if name == "default":
            return Arm.from_urdf(DEFAULT_URDF)
        if name == "arm3dof":
            path = ASSETS / "arm3dof_skew.urdf"
            if not path.exists():
                pytest.skip("tests/assets/arm3dof_skew.urdf not present")
            return Arm.from_urdf(str(path))
        if name == "arm4dof":
            return Arm.from_urdf(str(ASSETS / "arm4dof_general.urdf"))
        if name == "planar2":
            return Arm.from_urdf(str(ASSETS / "planar2link.urdf"), gravity=(0.0, -9.81, 0.0))
        rel = {"ur5": "ur_description/urdf/ur5_robot.urdf", "panda": "panda_description/urdf/panda.urdf"}[name]
        path = _robot_data(rel)
        if path is None:
            pytest.skip(f"example-robot-data {rel} not installed")
        # installed but not loading is a failure, not a skip (the Panda's fingers lock by default)
        return Arm.from_urdf(str(path), ee_link="panda_hand" if name == "panda" else None)


def _explore(arm, opts, seconds, batch=2, dt=2e-3, seed=0):
    """q (T, B, n) of ``batch`` arms driven by the oscillator with ``opts`` (encoder feedback)."""
    n = arm.n_dof
    sim = Simulator(arm, None, batch_shape=(batch,), dt=dt, integrator="semi_implicit_euler", seed=seed,
                    true_acceleration=False)
    osc = MatsuokaOscillator(n, batch_shape=(batch,), dt=dt, seed=seed, dtype=arm.q_lower.dtype, **opts)
    steps = round(seconds / dt)
    Q = arm.q_lower.new_empty(steps + 1, batch, n)
    obs = sim.reset()
    Q[0] = obs.q_true
    with torch.no_grad():
        for k in range(1, steps + 1):
            obs = sim.step(osc.step(obs.q, obs.qd) if osc.feedback else osc.step())
            Q[k] = obs.q_true
    return Q


def _mean_cov(arm, Q, key):
    lo, hi = exploration_ranges(arm)
    return sum(joint_coverage(Q[:, b], lo.to(Q), hi.to(Q))[key] for b in range(Q.shape[1])) / Q.shape[1]


# ---------------------------------------------------------------------------------- the metric
def test_pair_grid_fraction_equals_grid_fraction_for_two_joints():
    g = torch.Generator().manual_seed(0)
    q = torch.rand(500, 2, generator=g, dtype=torch.float64) * 2 - 1
    c = joint_coverage(q, torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]))
    assert c["pair_grid_fraction"] == c["grid_fraction"] == c["pair_grid_fraction_min"]
    assert c["pair_grid_fraction_per_pair"] == [[0, 1, c["grid_fraction"]]]


def test_pair_grid_fraction_three_joints_and_one_joint():
    lo, hi = -torch.ones(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)
    s = torch.linspace(-0.999, 0.999, 1000, dtype=torch.float64)
    # joints 0 and 1 move together (the diagonal: 10 of 100 cells), joint 2 stays at 0.5 (10 cells)
    q = torch.stack([s, s, torch.full_like(s, 0.5)], -1)
    c = joint_coverage(q, lo, hi)
    assert [p[:2] for p in c["pair_grid_fraction_per_pair"]] == [[0, 1], [0, 2], [1, 2]]
    assert c["pair_grid_fraction_per_pair"][0][2] == pytest.approx(0.10)
    assert c["pair_grid_fraction"] == pytest.approx(0.10) and c["pair_grid_fraction_min"] == pytest.approx(0.10)
    assert c["grid_fraction"] == pytest.approx(10 / 1000)
    c1 = joint_coverage(q[:, :1], lo[:1], hi[:1])
    assert c1["pair_grid_fraction"] == pytest.approx(1.0) == c1["grid_fraction"]


def test_margin_per_joint():
    q = torch.tensor([[0.0, 0.17]], dtype=torch.float64)
    lo, hi = torch.tensor([-1.0, -0.1]), torch.tensor([1.0, 0.2])
    assert joint_coverage(q, lo, hi)["near_limit_fraction_per_joint"] == [0.0, 1.0]
    assert joint_coverage(q, lo, hi, margin=[0.05, 0.02])["near_limit_fraction_per_joint"] == [0.0, 0.0]
    with pytest.raises(ValueError, match="margin"):
        joint_coverage(q, lo, hi, margin=[0.05, 0.05, 0.05])


# ---------------------------------------------------------------------------------- the rule
@pytest.mark.parametrize("name", ["default", "arm3dof", "arm4dof", "planar2", "ur5", "panda"])
def test_options_per_joint_within_effort(name):
    arm = _load(name)
    n = arm.n_dof
    opts = scaled_exploration(arm)
    for k in PER_JOINT:
        assert len(opts[k]) == n and all(math.isfinite(x) for x in opts[k]), k
    effort = arm.effort_limit.double()
    f64 = lambda k: torch.tensor(opts[k], dtype=torch.float64)  # noqa: E731
    bias, bias_mod = f64("bias"), f64("bias_mod")
    kp, kd = f64("kp"), f64("kd")
    lo, hi = exploration_ranges(arm)
    r = (hi - lo) / 2
    assert bool((kp > 0).all()) and bool((kd >= 0).all())
    # feed-forward within the effort limit; the virtual equilibrium swing within the range
    assert bool((bias.abs() + bias_mod.abs() <= effort + 1e-9).all())
    assert bool((f64("gain") * OUTPUT_PEAK / kp <= r + 1e-9).all())
    assert bool(((f64("center") - lo - r).abs() < 1e-12).all())
    assert bool((r <= math.pi + 1e-12).all())              # UR5: +-2 pi cut to one turn
    MatsuokaOscillator(n, batch_shape=(3,), **opts)        # accepted (oscillation condition etc.)
    assert scaled_exploration(arm) == opts                  # deterministic


def test_default_arm_close_to_hand_tuned():
    """On the default arm the rule lands near the hand-tuned DEFAULT_ARM_EXPLORATION where it
    matters, in radians: the virtual-equilibrium swing ``gain Y / kp`` and offset swing
    ``bias_mod / kp`` within 50 %; bias of the same sign and size; the same periods and time
    constants. In N m the elbow comes out ~5x stiffer (its spring also carries the shoulder's
    inertial push) with gains to match; test_default_arm_coverage_not_worse measures the result."""
    opts = scaled_exploration(_load("default"))
    d = dict(DEFAULT_ARM_EXPLORATION)
    for o in (opts, d):
        o["_swing"] = [g * OUTPUT_PEAK / k for g, k in zip(o["gain"], o["kp"])]
        o["_offset"] = [b / k for b, k in zip(o["bias_mod"], o["kp"])]
    assert opts["_swing"] == pytest.approx(d["_swing"], rel=0.5)
    assert opts["_offset"] == pytest.approx(d["_offset"], rel=0.5)
    for k in ("kp", "gain"):
        assert d[k][0] / 2.5 <= opts[k][0] <= 2.5 * d[k][0], (k, opts[k], d[k])
    assert d["bias"][0] / 2 > opts["bias"][0] > 2 * d["bias"][0] and abs(opts["bias"][1]) < 0.1
    assert opts["mod_period"] == pytest.approx(d["mod_period"])
    assert opts["bias_mod_period"] == pytest.approx(d["bias_mod_period"])
    assert opts["mod_depth"] == d["mod_depth"]
    assert opts["tau_r"] == pytest.approx([0.1, 0.1 * (1 + 5 ** 0.5) / 2], rel=0.05)


@pytest.mark.slow
def test_default_arm_coverage_not_worse():
    """12 s on two arms: the scaled options cover the default arm's grid better than the
    hand-tuned ones (measured here: 75.5 % vs 65 %, near a limit 6.9 % vs 8.8 %; over 60 s x 4 arms
    see the module docstring of torch_aif.sim.exploration; short windows are noisy, hence the
    2-point slack on the near-limit share)."""
    arm = _load("default")
    q_s = _explore(arm, scaled_exploration(arm), 12.0)
    q_d = _explore(arm, DEFAULT_ARM_EXPLORATION, 12.0)
    g_s, g_d = _mean_cov(arm, q_s, "grid_fraction"), _mean_cov(arm, q_d, "grid_fraction")
    n_s, n_d = _mean_cov(arm, q_s, "near_limit_fraction"), _mean_cov(arm, q_d, "near_limit_fraction")
    assert g_s >= g_d, (g_s, g_d)
    assert n_s <= n_d + 0.02, (n_s, n_d)


@pytest.mark.slow
def test_arm3dof_coverage_scaled_beats_unscaled():
    """10 s on two 3-DOF arms. The 2-element defaults are refused for 3 joints; padded to 3 joints
    (the elbow's values repeated) they cover half as much and sit near a stop 18-28 % of the time
    (measured, seeds 0-2: pair-grid 0.24-0.25 vs 0.50-0.52 scaled, near a limit 0.7-2.2 % scaled)."""
    arm = _load("arm3dof")
    with pytest.raises(ValueError, match=r"broadcast to \(\*batch_shape, n\) = \(3,\), got shape \(2,\)"):
        MatsuokaOscillator(3, **DEFAULT_ARM_EXPLORATION)
    padded = {k: (v + v[-1:] if isinstance(v, list) else v) for k, v in DEFAULT_ARM_EXPLORATION.items()}
    q_s = _explore(arm, scaled_exploration(arm), 10.0)
    q_u = _explore(arm, padded, 10.0)
    p_s, p_u = _mean_cov(arm, q_s, "pair_grid_fraction"), _mean_cov(arm, q_u, "pair_grid_fraction")
    assert p_s >= 0.4 > p_u, (p_s, p_u)
    assert _mean_cov(arm, q_s, "near_limit_fraction") <= 0.05 < _mean_cov(arm, q_u, "near_limit_fraction")


def test_bad_arguments():
    arm = _load("default")
    with pytest.raises(ValueError, match="swing"):
        scaled_exploration(arm, swing=0.0)
    with pytest.raises(ValueError, match="mod_depth"):
        scaled_exploration(arm, mod_depth=1.0)
    with pytest.raises(ValueError, match="samples"):
        scaled_exploration(arm, samples=0)


def test_speed_governor_acts_only_above_the_limit():
    """``speed_limit, speed_gain``: the torque is unchanged below the limit (bit for bit) and loses
    ``speed_gain (|qd| - limit)`` above it, per joint, opposing the motion."""
    kw = dict(gain=[2.0, 1.0], kp=[1.0, 1.0], kd=[0.1, 0.1], seed=3, dtype=torch.float64)
    plain = MatsuokaOscillator(2, batch_shape=(3,), **kw)
    gov = MatsuokaOscillator(2, batch_shape=(3,), speed_limit=[1.0, 2.0], speed_gain=[5.0, 0.5], **kw)
    q = torch.zeros(3, 2, dtype=torch.float64)
    qd = torch.tensor([[0.5, -1.9], [1.5, 0.0], [-3.0, 4.0]], dtype=torch.float64)
    t0, t1 = plain.torque(q, qd), gov.torque(q, qd)
    excess = torch.tensor([[0.0, 0.0], [0.5, 0.0], [-2.0, 2.0]], dtype=torch.float64)
    torch.testing.assert_close(t1, t0 - torch.tensor([5.0, 0.5], dtype=torch.float64) * excess, rtol=0, atol=1e-15)
    assert torch.equal(t1[0], t0[0])
    assert MatsuokaOscillator(2, speed_limit=[1.0, 1.0], speed_gain=1.0).feedback   # needs the encoders
    assert not MatsuokaOscillator(2, speed_limit=None, speed_gain=1.0).feedback     # no limit: off
    with pytest.raises(ValueError, match="speed_gain must be >= 0"):
        MatsuokaOscillator(2, speed_limit=1.0, speed_gain=-1.0)
    with pytest.raises(ValueError, match="speed_limit"):
        MatsuokaOscillator(2, speed_limit=[1.0, -1.0], speed_gain=1.0)


@pytest.mark.parametrize("name", ["default", "arm3dof", "ur5", "panda"])
def test_max_speed_governor_options(name):
    """``scaled_exploration(arm, max_speed=f)`` adds the governor at ``f`` times the URDF velocity
    limits; without it the options are exactly the default rule's. The explicit damper is far
    from its stability bound at poses the rule did not sample: ``dt lambda_max(M^-1 K) < 1.5``
    (the rule aims at 1 on its own samples; the bound of the explicit step is 2; before the
    coupled bound the Panda's per-joint rule gave 3.25 and the governor chattered)."""
    arm = _load(name)
    base = scaled_exploration(arm)
    assert "speed_limit" not in base and "speed_gain" not in base
    opts = scaled_exploration(arm, max_speed=0.8)
    assert {k: v for k, v in opts.items() if not k.startswith("speed_")} == base
    vlim = arm.velocity_limit.double()
    torch.testing.assert_close(torch.tensor(opts["speed_limit"], dtype=torch.float64), 0.8 * vlim)
    g = torch.tensor(opts["speed_gain"], dtype=torch.float64)
    assert bool((g > 0).all()) and bool(torch.isfinite(g).all())
    lo, hi = exploration_ranges(arm)
    gen = torch.Generator().manual_seed(123)
    q = (lo + (hi - lo) * torch.rand(512, arm.n_dof, generator=gen, dtype=torch.float64)).to(arm.q_lower.dtype)
    with torch.no_grad():
        M = arm.mass_matrix(q).double()
    lam = torch.linalg.eigvals(torch.linalg.solve(M, torch.diag(g).expand_as(M))).real
    assert 1e-3 * float(lam.max()) < 1.5
    with pytest.raises(ValueError, match="max_speed"):
        scaled_exploration(arm, max_speed=0.0)


@pytest.mark.slow
def test_max_speed_governor_bounds_the_speed():
    """Driven by the scaled oscillator, the UR5 exceeds its URDF velocity limits many times over
    (60 s of ``train/explore.py``: peak 15.5x, results/any_robot/ur5/explore_speed.json); with the
    governor at the limits (``max_speed=1``) the peak stays within 2.5x (2.36x in these 2 s).
    Here 2 s of 2 arms."""
    arm = _load("ur5")
    vlim = arm.velocity_limit.double()
    peaks = {}
    for ms in (None, 1.0):
        sim = Simulator(arm, None, batch_shape=(2,), dt=1e-3, seed=0, true_acceleration=False)
        osc = MatsuokaOscillator(arm.n_dof, batch_shape=(2,), dt=1e-3, seed=0, dtype=arm.q_lower.dtype,
                                 **scaled_exploration(arm, max_speed=ms))
        obs, peak = sim.reset(), 0.0
        with torch.no_grad():
            for _ in range(2000):
                obs = sim.step(osc.step(obs.q, obs.qd))
                peak = max(peak, float((obs.qd_true.abs() / vlim).max()))
        peaks[ms] = peak
    assert peaks[None] > 3.0
    assert peaks[1.0] < 2.5
