"""MLPPredictor(structure="rigid_body"): the structure it promises, what it learns, its errors
(its written-out backpropagation is checked against autograd in tests/learners/test_mlp.py)."""
import math

import pytest
import torch

from torch_aif.learners import MLPPredictor

DTYPES = [torch.float32, torch.float64]


def _rb(n=3, revolute=None, **kw):
    return MLPPredictor(3 * n, n, hidden=(16, 16), structure="rigid_body", revolute=revolute, seed=1, **kw)


def _observe(p, n, seed=0):
    """Feed enough rows to move the normalisers off identity (so the tests see the real maps)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(400, 3 * n, generator=g, dtype=torch.float64) * 2 + 0.5
    y = torch.randn(400, n, generator=g, dtype=torch.float64) * 30 - 4
    p.update(x.to(p.norm_x.mean), y.to(p.norm_y.mean))
    return p


def test_prediction_is_affine_in_torque_quadratic_in_velocity_periodic_in_revolute_angles():
    n = 3
    p = _observe(_rb(n, revolute=[True, False, True]).double(), n)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(7, 3 * n, generator=g, dtype=torch.float64)
    d = torch.randn(7, n, generator=g, dtype=torch.float64)

    def h(a=0.0, dq=0.0, dqd=0.0):
        z = x.clone()
        z[:, :n] += a * d
        z[:, n:2 * n] += dq
        z[:, 2 * n:] += dqd * d
        return p(z)
    # second difference in the torque vanishes (affine), third in the velocity vanishes (quadratic)
    torch.testing.assert_close(h(a=1) - 2 * h() + h(a=-1), torch.zeros(7, n, dtype=torch.float64),
                               atol=1e-9, rtol=0)
    third = h(dqd=2) - 3 * h(dqd=1) + 3 * h() - h(dqd=-1)
    torch.testing.assert_close(third, torch.zeros(7, n, dtype=torch.float64), atol=1e-8, rtol=0)
    with torch.no_grad():
        assert float((h(dqd=1) - 2 * h() + h(dqd=-1)).abs().max()) > 1e-6   # but not linear in qd
    # a full turn of the revolute joints changes nothing; the prismatic joint is not periodic
    turn = torch.tensor([2 * math.pi, 0.0, 2 * math.pi], dtype=torch.float64)
    torch.testing.assert_close(h(dq=turn), h(), atol=1e-9, rtol=0)
    slide = torch.tensor([0.0, 2 * math.pi, 0.0], dtype=torch.float64)
    with torch.no_grad():
        assert float((h(dq=slide) - h()).abs().max()) > 1e-6


def _rigid_body_stream(n_rows, seed, torque=0.3):
    """``h`` of the 3-DOF skew arm (its analytic forward dynamics) at random states, torques
    ``torque * effort * N(0, 1)``."""
    from torch_aif.robot import Arm
    from pathlib import Path
    arm = Arm.from_urdf(Path(__file__).parents[1] / "assets" / "arm3dof_skew.urdf").double()
    g = torch.Generator().manual_seed(seed)
    lo, hi = arm.q_lower, arm.q_upper
    q = lo + (hi - lo) * torch.rand(n_rows, 3, generator=g, dtype=torch.float64)
    qd = torch.randn(n_rows, 3, generator=g, dtype=torch.float64) * 2
    tau = torch.randn(n_rows, 3, generator=g, dtype=torch.float64) * arm.effort_limit * torque
    return torch.cat([tau, q, qd], -1), arm.forward_dynamics(q, qd, tau)


@pytest.mark.slow
def test_generalises_to_torques_beyond_those_seen_better_than_the_plain_network():
    """Same stream, chunks, steps and widths; held-out states of the same distribution but twice
    the torques: the structure is affine in the torque by construction, the plain network must
    extrapolate (on this arm's exploration stream the structure halves the nMSE, see
    ``bench/bench_mlp_stream.py``)."""
    x, y = _rigid_body_stream(6000, seed=0)
    xh, yh = _rigid_body_stream(2000, seed=1, torque=0.6)
    scores = {}
    for structure in ("plain", "rigid_body"):
        p = MLPPredictor(9, 3, hidden=(32, 32), structure=structure, seed=0).double()
        for i in range(0, len(x), 50):
            p.update(x[i:i + 50], y[i:i + 50])
        with torch.no_grad():
            scores[structure] = float((((p(xh) - yh) ** 2).mean(0) / yh.var(0)).mean())
    assert scores["rigid_body"] < 0.5 * scores["plain"], scores   # measured 0.027 vs 0.113
    assert scores["rigid_body"] < 0.05, scores


@pytest.mark.parametrize("dtype", DTYPES)
def test_state_round_trip_continues_identically(dtype):
    n = 2
    p = _observe(_rb(n).to(dtype), n)
    q = _rb(n).to(dtype)
    q.load_state_dict(p.state_dict())
    x = torch.randn(40, 3 * n, dtype=torch.float64).to(dtype)
    y = torch.randn(40, n, dtype=torch.float64).to(dtype)
    p.update(x, y)
    q.update(x, y)
    torch.testing.assert_close(p(x), q(x), rtol=0, atol=0)


def test_bad_options_are_one_line_errors():
    with pytest.raises(ValueError, match="structure='rigid_body' is for h.*in_features=4, out_features=2"):
        MLPPredictor(4, 2, structure="rigid_body")
    with pytest.raises(ValueError, match="revolute must have one entry per joint \\(3\\), got 2"):
        MLPPredictor(9, 3, structure="rigid_body", revolute=[True, True])
    with pytest.raises(ValueError, match="unknown structure 'lagrangian'; valid: plain, rigid_body"):
        MLPPredictor(9, 3, structure="lagrangian")
    with pytest.raises(ValueError, match="revolute is an option of structure='rigid_body'"):
        MLPPredictor(9, 3, revolute=[True] * 3)
    with pytest.raises(ValueError, match="readout adaptation needs structure='plain'"):
        _rb().enable_readout_adaptation(100)


@pytest.mark.slow
def test_config_passes_the_urdfs_joint_types():
    """``h.options.structure=rigid_body`` from a config: the prismatic joints of the 4-DOF test
    arm are not encoded as angles; ``g_v`` with it is refused with the config key."""
    from pathlib import Path
    from torch_aif.experiments.build import build_arm, build_predictor
    from torch_aif.experiments.config import ConfigError, compose
    urdf = Path(__file__).parents[1] / "assets" / "arm4dof_general.urdf"
    cfg = compose("learn", [f"robot.urdf={urdf}", "predictor=mlp", "+h.options.structure=rigid_body"])
    arm, camera = build_arm(cfg.robot, torch.float64, "cpu")
    h = build_predictor(cfg.h, "h", arm, camera, torch.float64)
    assert h.rb_revolute.tolist() == [bool(r) for r in arm.is_revolute.tolist()]
    assert not all(h.rb_revolute.tolist())
    bad = compose("learn", [f"robot.urdf={urdf}", "predictor=mlp", "+g_v.options.structure=rigid_body"])
    with pytest.raises(ConfigError, match="g_v.options: .*structure='rigid_body' is for h"):
        build_predictor(bad.g_v, "g_v", arm, camera, torch.float64)


@pytest.mark.slow
def test_compiled_agent_traces_the_rigid_body_h_and_matches_eager():
    """FastAgent (inductor backend) with a rigid-body ``h`` of one revolute and one prismatic
    joint equals the eager agent over a few steps (the structure uses static index buffers)."""
    from torch_aif.inference import ActiveInferenceAgent, AgentConfig
    from torch_aif.inference.fast import FastAgent
    n = 2
    g_v = MLPPredictor(n, 2, hidden=(8,), seed=2).double()
    h = _observe(_rb(n, revolute=[True, False]).double(), n)
    cfg = AgentConfig(torque_limit=[2.0, 2.0])
    eager, fast = (A(g_v=g_v, h=h, config=cfg) for A in (ActiveInferenceAgent, FastAgent))
    g = torch.Generator().manual_seed(0)
    for ag in (eager, fast):
        ag.reset(torch.full((n,), 0.2, dtype=torch.float64))
        ag.set_goal(q_star=torch.tensor([0.1, -0.1], dtype=torch.float64))
    for _ in range(5):
        obs = {"q": 0.3 * torch.randn(n, generator=g, dtype=torch.float64),
               "qd": 0.3 * torch.randn(n, generator=g, dtype=torch.float64)}
        a_e, a_f = eager.step(obs), fast.step(obs)
        torch.testing.assert_close(a_f, a_e, rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(fast.state.mu, eager.state.mu, rtol=1e-9, atol=1e-10)
    assert len(fast._graphs) == 1
