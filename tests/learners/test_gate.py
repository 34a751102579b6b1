"""The outlier gate in front of every learner (torch_aif.learners.gate)."""
import pytest
import torch

from torch_aif.learners import make_predictor
from torch_aif.learners.faults import inject_outliers, model_is_finite
from torch_aif.learners.gate import OutlierGate


def _rows(n, d=4, seed=0, shift=0.0):
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 20, n)
    base = torch.stack([torch.sin(t * (k + 1) * 0.7 + k) for k in range(d)], -1)
    return base + 0.05 * torch.randn(n, d, generator=g) + shift


@pytest.mark.parametrize("scale", [1e3, 1e30, -1e3])
def test_scaled_rows_are_rejected_and_clean_rows_accepted(scale):
    gate = OutlierGate(4)
    v = _rows(2000)
    for s in range(0, 1000, 50):
        assert bool(gate(v[s:s + 50]).all())          # a clean stream: nothing gated
    bad = v[1000:1100].clone()
    hit = torch.arange(0, 100, 10)
    bad[hit] *= scale
    keep = gate(bad)
    assert torch.equal(~keep, torch.isin(torch.arange(100), hit))
    assert int(gate.n_gated) == 10


def test_a_stuck_row_far_outside_the_range_is_rejected_but_in_range_values_pass():
    gate = OutlierGate(4)
    v = _rows(1000)
    gate(v[:800])
    probe = torch.stack([v[900], v[900] + torch.tensor([40.0, 0, 0, 0])])
    assert gate(probe).tolist() == [True, False]


def test_a_sustained_shift_opens_the_gate_and_is_learned():
    """A real change (every row 2 ranges away) fails the test at first; the failure rate opens
    the gate after ~40 rows and the reservoir then takes the new rows in."""
    gate = OutlierGate(4)
    gate(_rows(1000))
    shifted = _rows(1000, seed=1, shift=50.0)
    accepted = torch.cat([gate(shifted[s:s + 10]) for s in range(0, 1000, 10)])
    first = int(accepted.float().argmax())
    assert 20 <= first <= 100
    assert bool(accepted[first + 50:].all())
    assert int(gate.n_open) > 0


def test_a_gross_batch_never_opens_the_gate():
    gate = OutlierGate(4)
    gate(_rows(1000))
    for _ in range(20):
        assert not bool(gate(_rows(64) * 1e30).any())
    assert float(gate.rate) == 0.0                   # gross rows do not count as a change
    assert bool(gate(_rows(64, seed=3)).all())


def test_first_batch_is_judged_against_itself():
    """Before min_rows accepted rows, the reference is the reservoir together with the batch: an
    x1e30 row in the very first batch is still caught."""
    gate = OutlierGate(4)
    v = _rows(100)
    v[7] *= 1e30
    keep = gate(v)
    assert keep.tolist() == [i != 7 for i in range(100)]


def test_state_round_trip_and_determinism():
    v = _rows(3000)
    v[::97] *= 1e3
    a, b = OutlierGate(4), OutlierGate(4)
    ka = torch.cat([a(v[s:s + 30]) for s in range(0, 1500, 30)])
    b.load_state_dict(a.state_dict())
    kb = torch.cat([b(v[s:s + 30]) for s in range(1500, 3000, 30)])
    ka2 = torch.cat([a(v[s:s + 30]) for s in range(1500, 3000, 30)])
    assert torch.equal(ka2, kb)
    assert int(a.n_gated) == int(b.n_gated) > 0
    assert (~ka).sum() > 0


def test_bad_options_are_named():
    with pytest.raises(ValueError, match="sigma"):
        OutlierGate(3, sigma=0)
    with pytest.raises(ValueError, match="open_rate"):
        OutlierGate(3, open_rate=1.5)
    with pytest.raises(ValueError, match="capacity"):
        OutlierGate(3, capacity=2)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        OutlierGate(3)(torch.zeros(5, 4))


@pytest.mark.parametrize("kind", ["mlp", "gp", "lwpr"])
def test_every_predictor_gates_and_counts(kind):
    g = torch.Generator().manual_seed(0)
    x = torch.rand(600, 2, generator=g) * 4 - 2
    y = torch.sin(x[:, :1]) * torch.cos(x[:, 1:])
    xb, yb, rows = inject_outliers(x, y, "x1e30", 0.02, torch.Generator().manual_seed(1))
    p = make_predictor(kind, 2, 1)
    gated = sum(p.update(xb[s:s + 50], yb[s:s + 50])["gated"] for s in range(0, 600, 50))
    assert gated >= len(rows) - 1          # a row or so may land before the gate has a scale
    assert gated <= len(rows) + 2
    assert int(p.gate.n_gated) == gated
    assert model_is_finite(p)
    assert bool(torch.isfinite(p(x)).all())


def test_old_checkpoints_without_the_gate_load():
    p = make_predictor("mlp", 2, 1)
    p.update(torch.randn(100, 2), torch.randn(100, 1))
    state = {k: v for k, v in p.state_dict().items() if not k.startswith("gate.")}
    q = make_predictor("mlp", 2, 1)
    q.load_state_dict(state)                  # strict: the missing gate keys are accepted
    assert int(q.gate.n_accepted) == 0
    torch.testing.assert_close(q(torch.zeros(3, 2)), p(torch.zeros(3, 2)))


def test_set_gate_replaces_and_disables():
    p = make_predictor("mlp", 2, 1)
    p.set_gate(enabled=False)
    x = torch.randn(200, 2)
    x[5] *= 1e30
    st = p.update(x, torch.randn(200, 1))
    assert st["gated"] == 0.0


def test_gate_options_from_the_config():
    from torch_aif.experiments.build import build_predictor
    from torch_aif.experiments.config import ConfigError, compose
    from torch_aif.robot import DEFAULT_URDF, Arm
    cfg = compose("learn", ["predictor=mlp", "+h.gate.sigma=5.0", "+h.gate.enabled=true"])
    arm = Arm.from_urdf(DEFAULT_URDF)
    h = build_predictor(cfg.h, "h", arm, None, torch.float64)
    assert h.gate.sigma == 5.0 and h.gate.enabled
    with pytest.raises(ConfigError, match=r"h\.gate\.bogus: unknown option"):
        compose("learn", ["predictor=mlp", "+h.gate.bogus=1"])
    bad = compose("learn", ["predictor=mlp", "+h.gate.sigma=-1"])
    with pytest.raises(ConfigError, match=r"h\.gate: .*sigma"):
        build_predictor(bad.h, "h", arm, None, torch.float64)


def test_residual_test_catches_an_in_range_stuck_target_of_a_trained_model():
    """y stuck at an in-range value passes the scale test but not the prediction-error test."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3000, 2, generator=g) * 4 - 2
    y = torch.sin(x[:, :1]) * torch.cos(x[:, 1:])
    for residual in (True, False):
        torch.manual_seed(0)
        p = make_predictor("gp", 2, 1)
        p.set_gate(residual=residual, stuck=False)         # the residual test alone
        for s in range(0, 2500, 100):
            p.update(x[s:s + 100], y[s:s + 100])
        probe_x = x[2500:2600]
        probe_y = torch.full((100, 1), 0.9)                # inside the range [-1, 1] of y
        far = (p(probe_x) - probe_y).abs()[:, 0] > 0.5     # rows where 0.9 is clearly wrong
        st = p.update(probe_x, probe_y)
        if residual:
            assert st["gated"] >= int(far.sum()) > 20
        else:
            assert st["gated"] == 0


def test_checkpoints_from_before_the_residual_test_load():
    p = make_predictor("mlp", 2, 1)
    p.update(torch.randn(100, 2), torch.randn(100, 1))
    state = {k: v for k, v in p.state_dict().items() if k not in ("gate.resid", "gate.n_resid")}
    q = make_predictor("mlp", 2, 1)
    q.load_state_dict(state)
    assert int(q.gate.n_accepted) == 100 and int(q.gate.n_resid) == 0


def test_exact_repeats_of_a_target_are_rejected_as_a_stuck_sensor():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(400, 2, generator=g) * 4 - 2
    y = torch.sin(x[:, :1]) * torch.cos(x[:, 1:]) + 0.01 * torch.randn(400, 1, generator=g)
    p = make_predictor("mlp", 2, 1)
    p.set_gate(residual=False)
    assert p.update(x[:300], y[:300])["gated"] == 0       # noisy data never repeats
    frozen = y[300:].clone()
    frozen[20:] = frozen[19]                              # the sensor freezes at row 19
    st = p.update(x[300:], frozen)
    assert st["gated"] == 80 and int(p.gate.n_stuck) == 80
    assert float(p.gate.rate) == 0.0                      # a freeze never opens the gate


def test_a_disabled_gate_loads_a_gated_checkpoint():
    p = make_predictor("mlp", 2, 1)
    p.update(torch.randn(100, 2), torch.randn(100, 1))
    q = make_predictor("mlp", 2, 1)
    q.set_gate(enabled=False)
    q.load_state_dict(p.state_dict())
    torch.testing.assert_close(q(torch.zeros(3, 2)), p(torch.zeros(3, 2)))


def test_a_stream_that_starts_at_rest_is_not_locked_out():
    """Most rows exactly at rest (MAD 0), then the arm moves: the moving rows get in."""
    rest = torch.zeros(200, 3)
    t = torch.linspace(0, 1, 400)[:, None]
    moving = torch.cat([0.5 * t, 2.0 * t ** 2, torch.sin(3 * t)], -1)
    gate = OutlierGate(3)
    gate(rest)
    accepted = torch.cat([gate(moving[s:s + 10]) for s in range(0, 400, 10)])
    assert bool(accepted[-100:].all())
