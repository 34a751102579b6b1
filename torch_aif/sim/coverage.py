"""How well a joint trajectory covers joint space (for tuning and reporting exploration)."""
from __future__ import annotations

import math

import torch
from torch import Tensor


def joint_coverage(q: Tensor, q_lower: Tensor, q_upper: Tensor, bins: int = 10, margin: float = 0.05) -> dict:
    """Coverage statistics of a trajectory ``q (T, n)`` inside the joint-limit box.

    * ``grid_fraction``: fraction of the ``bins**n`` cells of the box ``[q_lower, q_upper]`` that
      the trajectory visits (infinite limits are replaced by ``[-pi, pi]``). Comparable across
      runs of one body only, and hopeless beyond n = 3 or 4 (10**7 cells for 7 joints);
    * ``pair_grid_fraction``: the mean, over all ``n (n - 1) / 2`` joint pairs, of the fraction of
      the ``bins x bins`` cells of that pair's plane that the trajectory visits (for ``n = 1`` the
      fraction of the ``bins`` cells); equals ``grid_fraction`` for ``n = 2``, and means the same
      for any ``n``. ``pair_grid_fraction_min``: the worst pair; ``pair_grid_fraction_per_pair``
      (list of ``(i, j, fraction)``);
    * ``range_fraction`` (list, per joint): ``(max q - min q) / (upper - lower)``;
    * ``near_limit_fraction``: fraction of samples with any joint within ``margin`` (a float, or
      one per joint, e.g. smaller for a prismatic joint) of a finite limit;
      ``near_limit_fraction_per_joint`` (list);
    * ``at_limit_fraction``: fraction of samples with any joint exactly on a finite limit (the
      simulator's end stop).
    """
    if q.dim() != 2:
        raise ValueError(f"q must have shape (T, n), got {tuple(q.shape)}")
    if isinstance(bins, bool) or not isinstance(bins, int) or bins < 1:
        raise ValueError(f"bins must be a positive int, got {bins!r}")
    n = q.shape[-1]
    lo = torch.where(torch.isfinite(q_lower), q_lower, q_lower.new_full((), -math.pi)).to(q)
    hi = torch.where(torch.isfinite(q_upper), q_upper, q_upper.new_full((), math.pi)).to(q)
    cell = ((q - lo) / (hi - lo) * bins).floor().long().clamp(0, bins - 1)   # (T, n)
    weights = bins ** torch.arange(n, device=q.device)
    flat = (cell * weights).sum(-1)
    visited = torch.unique(flat).numel()
    if n == 1:
        pairs = [(0, 0, visited / bins)]
    else:
        pairs = [(i, j, torch.unique(cell[:, i] * bins + cell[:, j]).numel() / bins ** 2)
                 for i in range(n) for j in range(i + 1, n)]
    fin_lo, fin_hi = torch.isfinite(q_lower).to(q.device), torch.isfinite(q_upper).to(q.device)
    m = torch.as_tensor(margin, dtype=q.dtype, device=q.device)
    if m.dim() > 1 or (m.dim() == 1 and m.numel() != n):
        raise ValueError(f"margin must be a float or of shape ({n},), got shape {tuple(m.shape)}")
    near = ((q - q_lower.to(q) < m) & fin_lo) | ((q_upper.to(q) - q < m) & fin_hi)   # (T, n)
    at = ((q <= q_lower.to(q)) & fin_lo) | ((q >= q_upper.to(q)) & fin_hi)
    return {
        "grid_bins": bins,
        "grid_fraction": visited / bins ** n,
        "pair_grid_fraction": sum(p[2] for p in pairs) / len(pairs),
        "pair_grid_fraction_min": min(p[2] for p in pairs),
        "pair_grid_fraction_per_pair": [list(p) for p in pairs],
        "range_fraction": ((q.max(0).values - q.min(0).values) / (hi - lo)).tolist(),
        "near_limit_margin": m.tolist(),
        "near_limit_fraction": float(near.any(-1).double().mean()),
        "near_limit_fraction_per_joint": near.double().mean(0).tolist(),
        "at_limit_fraction": float(at.any(-1).double().mean()),
    }
