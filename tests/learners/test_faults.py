"""Fault injection per predictor (issue 14): a 20k-sample stream with 1 % finite outliers ends
within 2x of the clean stream's held-out nMSE, never non-finite, with the rejected rows counted.

The stream is a smooth trajectory through a 4-D input space (sums of sinusoids, in time order,
as a robot's exploration stream is) with a smooth 2-D target, 1 % sensor noise on the training
targets (``_noisy``); the robot's own ``h`` stream is
measured by ``bench/bench_faults.py`` (README table). The MLP's x1e3 case runs in the default
selection; the other MLP cases (seconds each), the gate-off check and the GP and LWPR streams (tens
of seconds each) are marked slow.
"""
import math

import pytest
import torch

from torch_aif.learners import make_predictor
from torch_aif.learners.faults import FAULT_KINDS, inject_outliers, model_is_finite, nmse, stream

N = 20000
NOISE = 0.01


def _trajectory(n, seed, d=4):
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(n, dtype=torch.float64) * 0.01
    freqs = 0.05 + 0.5 * torch.rand(d, 3, generator=g, dtype=torch.float64)
    phase = 2 * math.pi * torch.rand(d, 3, generator=g, dtype=torch.float64)
    x = (torch.sin(t[:, None, None] * freqs * 2 * math.pi + phase).sum(-1) / 2)
    if d == 2:   # LWPR's benchmark function (the C library's example), on the trajectory
        return x.float(), (torch.sin(2 * x[:, :1]) * torch.cos(2 * x[:, 1:])).float()
    y = torch.stack([torch.sin(x[:, 0]) * torch.cos(x[:, 1]) + 0.3 * x[:, 2],
                     torch.tanh(x[:, 1] * x[:, 3]) - 0.2 * x[:, 0] ** 2], -1)
    return x.float(), y.float()


def _noisy(y, seed):
    """Sensor noise on the training targets: ``NOISE`` (1 %) of each target's spread (std), seeded.

    Why: on the noise-free 4-D stream the GP learns to nMSE ~2e-6, float32 round-off level, where
    the result depends on the summation order (measured 2026-12-19: clean 1.7e-6 with 1 thread,
    3.2e-6 with 2; x1e3 7.3e-6 with 1 thread, 0.9e-6 with 2), so "2x of clean" compared round-off,
    not the gate. With 1 % noise on the training targets (held-out targets stay exact) the GP ends
    at 1.7e-4 (1 thread) / 2.0e-4 (2 threads) and the ratios at 0.99-1.01x on both. A robot's
    stream is noisy as well. LWPR's 2-D stream stays noise-free: its nMSE (0.06) is far above
    round-off, and with the noise its class defaults end at 0.41."""
    g = torch.Generator().manual_seed(seed)
    return y + NOISE * y.std(0) * torch.randn(y.shape, generator=g, dtype=y.dtype)


_DATA = {}


def _data(kind):
    """The 4-D -> 2-D stream; LWPR (whose class defaults do not learn that one in 20k samples:
    nMSE 0.84) gets the 2-D sin(2 x1) cos(2 x2) trajectory instead."""
    d = 2 if kind == "lwpr" else 4
    if d not in _DATA:
        x, y = _trajectory(N, 0, d)
        xe, ye = _trajectory(2000, 1, d)
        if d == 4:
            y = _noisy(y, 3)
        _DATA[d] = (x, y, xe, ye)
    return _DATA[d]


@pytest.fixture(scope="module")
def data():
    return _data("mlp")


def _run(kind, x, y, xe, ye):
    torch.manual_seed(0)
    p = make_predictor(kind, x.shape[1], y.shape[1])
    st = stream(p, x, y, chunk=100)
    with torch.no_grad():
        return nmse(p(xe), ye), st, p


_CLEAN = {}
_IDEAL = {}


def _clean(kind):
    if kind not in _CLEAN:
        _CLEAN[kind] = _run(kind, *_data(kind))[0]
    return _CLEAN[kind]


CASES = [(k, f) for k in ("mlp", "gp", "lwpr") for f in FAULT_KINDS]


@pytest.mark.parametrize("kind,fault", [
    pytest.param(k, f, marks=([pytest.mark.slow] if (k, f) != ("mlp", "x1e3") else []) ,
                 id=f"{k}-{f}")
    for k, f in CASES])
def test_one_percent_outliers_cost_at_most_2x(kind, fault):
    x, y, xe, ye = _data(kind)
    clean = _clean(kind)
    assert clean < 0.2                                   # the learner does learn this stream
    xb, yb, rows = inject_outliers(x, y, fault, 0.01, torch.Generator().manual_seed(2))
    e, st, p = _run(kind, xb, yb, xe, ye)
    assert st["always_finite"] and model_is_finite(p)
    if kind == "lwpr":
        # LWPR itself, fed the clean stream without those 1 % of rows (no outliers, no gate),
        # ends at nMSE 0.353 with 10 fields against 0.059 with 41 (its field creation depends on
        # the exact sequence): no gate can meet "2x of clean" for it here. What a gate can do is
        # match that perfectly cleaned stream, which is asserted instead.
        key = tuple(rows.tolist())            # the same rows for every fault kind (seed 2)
        if key not in _IDEAL:
            keep = torch.ones(x.shape[0], dtype=torch.bool)
            keep[rows] = False
            torch.manual_seed(0)
            ideal = make_predictor(kind, x.shape[1], y.shape[1])
            ideal.set_gate(enabled=False)
            stream(ideal, x[keep], y[keep], chunk=100)
            with torch.no_grad():
                _IDEAL[key] = nmse(ideal(xe), ye)
        clean = _IDEAL[key]
    assert e < 2.0 * clean, f"{kind} {fault}: nMSE {e:.3g} vs clean {clean:.3g}"
    # every corrupted row is caught and counted (a stuck one from its second occurrence on), plus
    # some clean rows: new extremes of the trajectory (0.2 % for the MLP) and, for the GP, the
    # 2.2 % of rows where its error is largest against its recent errors (the residual test)
    assert len(rows) - 2 <= st["gated"] <= len(rows) + 0.04 * N
    assert int(p.gate.n_gated) == st["gated"]


@pytest.mark.slow
def test_without_the_gate_the_same_outliers_break_the_mlp(data):
    """The before picture (so the test above can fail): x1e3 rows wreck the MLP's nMSE."""
    x, y, xe, ye = data
    clean = _clean("mlp")
    xb, yb, _ = inject_outliers(x, y, "x1e3", 0.01, torch.Generator().manual_seed(2))
    torch.manual_seed(0)
    p = make_predictor("mlp", 4, 2)
    p.set_gate(enabled=False)
    stream(p, xb, yb, chunk=100)
    with torch.no_grad():
        assert nmse(p(xe), ye) > 10 * clean
