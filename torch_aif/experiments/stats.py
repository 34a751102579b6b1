"""Statistics of a sweep over seeds: mean, sample standard deviation and a 95 % Student-t interval.

For the ``n`` finite values ``x_i`` of one metric in one group of jobs (the jobs that agree on
every swept key except ``seed``)::

    mean = sum(x_i) / n
    std  = sqrt(sum((x_i - mean)^2) / (n - 1))          (the sample std, ddof = 1)
    95 % interval = mean -+ t_{0.975, n-1} * std / sqrt(n)

i.e. the two-sided 95 % confidence interval of the mean for normally distributed values with
unknown variance (Student t with ``n - 1`` degrees of freedom). ``t_{0.975, df}`` comes from the
table :data:`T975` for ``df <= 30`` (values to 4 decimals, checked against ``scipy.stats.t`` in the
tests where scipy is installed) and from the Cornish-Fisher expansion of the t quantile in
``1/df`` beyond (error < 1e-4 there): scipy is not a dependency of the package, and one table
keeps the numbers the same with or without it. With ``n = 1`` the std and the interval are empty.

Success rates: a metric whose name ends in ``_success`` with every value in ``[0, 1]`` also gets
the count of successes over the seeds, ``k/N``: for booleans ``k`` is the number of true values
and ``N`` the number of seeds; for fractions the job must report how many trials the fraction is
over as ``<prefix>_n`` (``reach_image_success`` and ``reach_image_n``), and ``k = sum(fraction *
n)`` when every ``fraction * n`` is a whole number (else the count is left empty: the fraction is
then not over those ``n`` trials).
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

#: t_{0.975, df} for df = 1..30 (two-sided 95 %)
T975 = (12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
        2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
        2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423)
_Z975 = 1.959963984540054


def t975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df >= 1`` degrees of freedom."""
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    if df <= len(T975):
        return T975[df - 1]
    z = _Z975   # Cornish-Fisher expansion (Abramowitz & Stegun 26.7.5), three terms
    g1 = (z ** 3 + z) / 4
    g2 = (5 * z ** 5 + 16 * z ** 3 + 3 * z) / 96
    g3 = (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / 384
    return z + g1 / df + g2 / df ** 2 + g3 / df ** 3


def mean_std_ci(values: Sequence[float]) -> tuple[float, float | None, float | None, float | None]:
    """``(mean, std, low, high)`` of ``values`` (module docstring); ``None`` where ``n < 2``."""
    n = len(values)
    if n == 0:
        raise ValueError("no values")
    m = sum(values) / n
    if n < 2:
        return m, None, None, None
    s = math.sqrt(sum((x - m) ** 2 for x in values) / (n - 1))
    h = t975(n - 1) * s / math.sqrt(n)
    return m, s, m - h, m + h


def _number(v: Any) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(float(v)):
        return float(v)
    return None


def _successes(name: str, vals: list, jobs: list[dict]) -> str | None:
    if not name.endswith("_success") or not all(0.0 <= x <= 1.0 for x in vals):
        return None
    raw = [j[name] for j in jobs]
    if all(isinstance(v, bool) for v in raw):
        return f"{sum(raw)}/{len(raw)}"
    n_key = name[: -len("_success")] + "_n"
    ns = [_number(j.get(n_key)) for j in jobs]
    if any(n is None for n in ns):
        return None
    ks = [x * n for x, n in zip(vals, ns)]
    if any(abs(k - round(k)) > 1e-6 for k in ks):
        return None
    return f"{int(round(sum(ks)))}/{int(round(sum(ns)))}"


def seed_summary(rows: Iterable[dict], group_keys: Sequence[str], seed_key: str = "seed",
                 skip: Sequence[str] = ("status", "error")) -> list[dict]:
    """One row per (group, numeric metric) over the rows with ``status == "ok"``.

    ``rows``: the sweep's per-job rows (swept keys, ``status``, the job's scalar metrics).
    Groups: the distinct values of ``group_keys`` (the swept keys except ``seed_key``), in order
    of appearance. Columns: the group keys, ``metric``, ``n`` (finite values), ``mean``, ``std``,
    ``ci95_low``, ``ci95_high``, ``seeds`` (of those values, comma-separated) and ``successes``
    (``k/N`` for success metrics, see the module docstring; else ``None``).
    """
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r.get("status", "ok") != "ok":
            continue
        groups.setdefault(tuple(r.get(k) for k in group_keys), []).append(r)
    out = []
    for gval, jobs in groups.items():
        metrics: list[str] = []
        for j in jobs:
            for k, v in j.items():
                if k in group_keys or k == seed_key or k in skip or k in metrics:
                    continue
                if isinstance(v, (bool, int, float)):
                    metrics.append(k)
        for name in metrics:
            have = [j for j in jobs if _number(j.get(name)) is not None]
            if not have:
                continue
            vals = [_number(j[name]) for j in have]
            m, s, lo, hi = mean_std_ci(vals)
            out.append({**dict(zip(group_keys, gval)), "metric": name, "n": len(vals), "mean": m,
                        "std": s, "ci95_low": lo, "ci95_high": hi,
                        "seeds": ",".join(str(j.get(seed_key)) for j in have),
                        "successes": _successes(name, vals, have)})
    return out
