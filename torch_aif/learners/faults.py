"""Fault injection for learner streams: finite outliers of the kinds real sensors send.

Used by the fault-injection tests (tests/learners/test_faults.py) and the benchmark
``bench/bench_faults.py``, which feed a learner a stream with a fraction of its rows corrupted
and compare the held-out nMSE with the clean stream's.

Kinds (each corrupts whole rows ``(x (d_in,), y (d_out,))``):

* ``"x1e3"`` / ``"x1e30"``: the row scaled by 1e3 / 1e30 (a glitching encoder, a wrong unit,
  a mis-read register);
* ``"stuck"``: the target stuck at one constant, in-range value (the ``y`` of the stream's first
  row: a frozen sensor), the input left as it is.
"""
from __future__ import annotations

import torch

FAULT_KINDS = ("x1e3", "x1e30", "stuck")


def inject_outliers(x: torch.Tensor, y: torch.Tensor, kind: str, fraction: float = 0.01,
                    generator: torch.Generator | None = None):
    """Corrupt ``round(fraction * N)`` random rows of ``x (N, d_in)``, ``y (N, d_out)``.

    Returns ``(x', y', rows)`` (copies; ``rows (K,)`` the corrupted row indices, sorted).
    """
    if kind not in FAULT_KINDS:
        raise ValueError(f"inject_outliers: kind must be one of {FAULT_KINDS}, got {kind!r}")
    if x.dim() != 2 or y.dim() != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"inject_outliers: x (N, d_in) and y (N, d_out) expected, got "
                         f"{tuple(x.shape)} and {tuple(y.shape)}")
    n = x.shape[0]
    k = int(round(fraction * n))
    rows = torch.randperm(n, generator=generator)[:k].sort().values
    x, y = x.clone(), y.clone()
    if kind == "stuck":
        y[rows] = y[0].clone()
    else:
        s = 1e3 if kind == "x1e3" else 1e30
        x[rows] *= s
        y[rows] *= s
    return x, y, rows


def nmse(pred: torch.Tensor, true: torch.Tensor) -> float:
    """Mean over outputs of ``mean((pred - true)^2) / var(true)``; inf if ``pred`` is not finite."""
    if not torch.isfinite(pred).all():
        return float("inf")
    return float((((pred - true) ** 2).mean(0) / true.var(0).clamp_min(1e-12)).mean())


def model_is_finite(predictor) -> bool:
    """True if every floating parameter and buffer of ``predictor`` is finite (GPyTorch's
    constraint bounds, ``..._constraint.upper_bound = inf``, are not state and are skipped)."""
    named = list(predictor.named_parameters()) + list(predictor.named_buffers())
    return all(bool(torch.isfinite(t).all()) for n, t in named
               if t.is_floating_point() and "_constraint." not in n)


def stream(predictor, x: torch.Tensor, y: torch.Tensor, chunk: int = 100) -> dict:
    """Feed ``x (N, d_in)``, ``y (N, d_out)`` to ``predictor.update`` in chunks, in order.

    Returns the summed ``gated`` and ``rejected`` counts and whether the predictor's
    parameters and buffers stayed finite after every chunk (``always_finite``).
    """
    gated = rejected = 0.0
    finite = True
    for s in range(0, x.shape[0], chunk):
        st = predictor.update(x[s:s + chunk], y[s:s + chunk])
        gated += st.get("gated", 0.0)
        rejected += st.get("rejected", 0.0)
        finite = finite and model_is_finite(predictor)
    return {"gated": gated, "rejected": rejected, "always_finite": finite}
