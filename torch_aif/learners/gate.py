"""An outlier gate in front of every learner: finite garbage is rejected before it is learned.

A glitching encoder or a mis-detected marker sends finite values far from anything the body can
produce (a value x1e3, x1e30, a sensor stuck at a constant). :class:`Predictor.update` drops
non-finite rows; this gate drops the finite rows that lie implausibly far from the data accepted
so far, and counts them. It sees the joint row ``v = cat([x, y]) (d,)``, ``d = d_in + d_out``.

THE TEST (per row, per feature ``i``)
--------------------------------------
Reference statistics come from a reservoir of ``capacity`` accepted rows (uniform over the whole
accepted stream, so its spread covers every region the stream has visited, not only the latest):
the median ``m_i``, the robust scale ``s_i = 1.4826 MAD_i`` and the range ``r_i = max_i - min_i``.

* ``z_i = |v_i - m_i| / s_i``; the row **fails** if ``z_i > sigma`` for some feature (default
  ``sigma = 12``: ~8 standard deviations of a Gaussian would already be one in 10^15; robot
  data are bounded, so its rows stay within a few ``s`` of the median).
* the row is **gross** if ``|v_i - m_i| > hard * r_i`` for some feature (default ``hard = 1e3``:
  a thousand times the whole range seen so far).
* Only features whose range is positive are tested (a feature that has been exactly constant,
  e.g. a velocity before the arm first moves, has no scale yet).
* Until ``min_rows`` rows are accepted, the statistics are those of the reservoir together with
  the batch itself (robust to a minority of outliers in the batch); with fewer rows than that in
  all, everything finite is accepted.
* **Prediction error** (``residual``, on by default): once ``residual_after`` rows are accepted,
  the learner passes the residuals ``r = y - f(x) (N, d_out)`` of its current model too, and a
  row also fails if ``|r_j - m_r,j| > residual_sigma s_r,j`` for some output (default 30: a
  model's errors are heavy-tailed, its worst regions give ~10-20 robust sigmas, and those are the
  samples it most needs; a stuck target is ~1/sqrt(nMSE) = 50 robust sigmas of a good model), with the median and robust
  scale of the residuals of the last ``capacity // 2`` accepted rows (a ring: the model improves,
  so old residuals would make the test lax). This catches what the scale test cannot: a target
  stuck at an in-range value, which a trained model predicts badly.

* **A stuck sensor** (``stuck``, on by default): a target row ``y`` bit-for-bit equal to one of
  the last ``capacity`` target rows offered (or to an earlier row of the same call) is
  rejected. Continuous, noisy measurements never repeat exactly; a frozen sensor repeats its
  last value. The first reading of a freeze passes; every repeat after it is caught. Like gross
  rows, repeats never open the gate.

A CHANGE OF THE BODY IS NOT AN OUTLIER
--------------------------------------
Outliers are rare; a real change (a payload, a region of the joint space not visited before)
makes many consecutive rows fail. The gate keeps the failure rate of the rows it saw as an
exponential average over ``horizon`` rows (gross rows excluded); while that rate (of the rows
before the current call) is above
``open_rate`` (default 0.2, twenty times the 1 % outlier rate of the fault-injection tests) the
gate is **open**: failing rows are accepted (and enter the reservoir, so the scale grows to the
new data and the gate closes again), except gross rows and rows beyond ``open_sigma`` (default
100) robust standard deviations: no change of the body moves a reading that far at once, and
without this bound a spell of failing rows (a model's heavy-tailed errors in a new region, a
glitch burst) let x1e3 outliers in while the gate was open. Those far rows are let in only
after ``horizon`` rows in a row were all rejected (a stream that starts at rest, MAD 0, and then
moves would otherwise lock itself out); gross rows never.

The gate's state is buffers (saved with the learner, so a resumed run gates exactly as the
uninterrupted one); the reservoir's replacement slots come from a deterministic low-discrepancy
sequence of the row counter, not from a random generator, for the same reason.
"""
from __future__ import annotations

import math

import torch
from torch import nn

_GOLDEN = 0.6180339887498949  # frac(n * golden ratio): a low-discrepancy sequence on [0, 1)


class OutlierGate(nn.Module):
    """Rejects gross outliers among rows ``v (N, d)`` (module doc for the test and its rule).

    Args:
        num_features: ``d`` (``d_in + d_out`` of the learner).
        sigma: robust z-score above which a row fails (default 12).
        hard: a row is gross beyond ``hard`` times the range seen (default 1e3).
        open_rate: failure rate (exponential average) above which the gate opens (default 0.2).
        horizon: rows of that average (default 200).
        capacity: reservoir size (default 512).
        min_rows: accepted rows before the reservoir alone is the reference (default 32).
        enabled: ``False`` accepts every row (and keeps no statistics).
        refresh: recompute the reference statistics after this many newly accepted rows
            (default 16; always while fewer than ``min_rows`` are accepted).
        residual: test the model's prediction errors too (default True; needs ``num_outputs``).
        residual_after: accepted rows before the residual test starts (default 1000).
        residual_sigma: robust z-score of a residual above which a row fails (default 30).
        num_outputs: ``d_out`` (the size of the residual rows); 0 disables the residual test.
        stuck: reject exact repeats of recent target rows (default True; needs ``num_outputs``).
        open_sigma: rows beyond this robust z-score are rejected even while the gate is open
            (default 100).
    """

    def __init__(self, num_features: int, *, sigma: float = 12.0, hard: float = 1e3,
                 open_rate: float = 0.2, horizon: int = 200, capacity: int = 512,
                 min_rows: int = 32, enabled: bool = True, refresh: int = 16,
                 residual: bool = True, residual_after: int = 1000, residual_sigma: float = 30.0,
                 num_outputs: int = 0, stuck: bool = True, open_sigma: float = 100.0):
        super().__init__()
        name = "OutlierGate"
        for key, val in (("sigma", sigma), ("hard", hard), ("residual_sigma", residual_sigma),
                         ("open_sigma", open_sigma)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not val > 0 \
                    or not math.isfinite(val):
                raise ValueError(f"{name}: {key} must be a finite number > 0, got {val!r}")
        if isinstance(open_rate, bool) or not isinstance(open_rate, (int, float)) \
                or not 0.0 < open_rate <= 1.0:
            raise ValueError(f"{name}: open_rate must be in (0, 1], got {open_rate!r}")
        for key, val, lo in (("horizon", horizon, 1), ("capacity", capacity, 8),
                             ("min_rows", min_rows, 2), ("refresh", refresh, 1)):
            if isinstance(val, bool) or not isinstance(val, int) or val < lo:
                raise ValueError(f"{name}: {key} must be an int >= {lo}, got {val!r}")
        for key, val in (("enabled", enabled), ("residual", residual), ("stuck", stuck)):
            if not isinstance(val, bool):
                raise ValueError(f"{name}: {key} must be true or false, got {val!r}")
        if isinstance(residual_after, bool) or not isinstance(residual_after, int) or residual_after < 0:
            raise ValueError(f"{name}: residual_after must be an int >= 0, got {residual_after!r}")
        self.d = int(num_features)
        self.sigma, self.hard, self.open_rate = float(sigma), float(hard), float(open_rate)
        self.horizon, self.capacity, self.min_rows = horizon, capacity, min_rows
        self.enabled, self.refresh = enabled, refresh
        self.d_out = int(num_outputs)
        self.residual = bool(residual) and self.d_out > 0 and enabled
        self.residual_after = residual_after
        self.residual_sigma = float(residual_sigma)
        self.open_sigma = float(open_sigma)
        ring = capacity // 2 if self.residual else 0
        self.register_buffer("resid", torch.zeros(ring, self.d_out))
        self.register_buffer("n_resid", torch.zeros((), dtype=torch.long))
        self.stuck = bool(stuck) and self.d_out > 0 and enabled
        self.register_buffer("recent_y", torch.zeros(capacity if self.stuck else 0, self.d_out))
        self.register_buffer("n_recent", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_stuck", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_in_a_row", torch.zeros((), dtype=torch.long))   # rows rejected in a row
        # a disabled gate keeps no rows (analytic models carry it in their state_dict)
        self.register_buffer("reservoir", torch.zeros(capacity if enabled else 0, self.d))
        self.register_buffer("n_accepted", torch.zeros((), dtype=torch.long))
        self.register_buffer("stats_at", torch.full((), -1, dtype=torch.long))
        self.register_buffer("median", torch.zeros(self.d))
        self.register_buffer("scale", torch.ones(self.d))
        self.register_buffer("range", torch.zeros(self.d))
        self.register_buffer("rate", torch.zeros((), dtype=torch.float64))
        self.register_buffer("n_gated", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_open", torch.zeros((), dtype=torch.long))

    @property
    def wants_residuals(self) -> bool:
        """True when the next call should get the model's residuals (``forward(v, r)``)."""
        return self.residual and int(self.n_accepted) >= self.residual_after

    # ------------------------------------------------------------------ statistics
    @staticmethod
    def _robust(ref: torch.Tensor):
        """Median, ``1.4826 MAD`` and range of ``ref (M, d)``, each ``(d,)``."""
        med = ref.median(0).values
        mad = (ref - med).abs().median(0).values
        return med, 1.4826 * mad, ref.amax(0) - ref.amin(0)

    def _reference(self, v: torch.Tensor):
        n = min(int(self.n_accepted), self.capacity)
        if n < self.min_rows:
            ref = torch.cat([self.reservoir[:n], v.to(self.reservoir.dtype)])
            if ref.shape[0] < self.min_rows:
                return None
            return self._robust(ref)
        if int(self.stats_at) < 0 or int(self.n_accepted) - int(self.stats_at) >= self.refresh:
            med, s, r = self._robust(self.reservoir[:n])
            self.median.copy_(med)
            self.scale.copy_(s)
            self.range.copy_(r)
            self.stats_at.fill_(int(self.n_accepted))
        return self.median, self.scale, self.range

    def _offer(self, v: torch.Tensor) -> None:
        """Fold accepted rows ``v (K, d)`` into the reservoir (reservoir sampling, deterministic)."""
        v = v.to(self.reservoir.dtype)
        k0, cap = int(self.n_accepted), self.capacity
        fill = max(0, min(cap - k0, v.shape[0]))
        if fill:
            self.reservoir[k0:k0 + fill] = v[:fill]
        if v.shape[0] > fill:
            # k: rows accepted so far, this one included; slot j = floor(frac(k g) k), kept if < cap
            k = torch.arange(k0 + fill + 1, k0 + v.shape[0] + 1, dtype=torch.float64)
            j = torch.floor(torch.remainder(k * _GOLDEN, 1.0) * k).long()
            for i, jj in zip((torch.nonzero(j < cap).flatten() + fill).tolist(), j[j < cap].tolist()):
                self.reservoir[jj] = v[i]      # in order: a later row replaces an earlier one
        self.n_accepted += v.shape[0]

    # ------------------------------------------------------------------ the gate
    def _residual_fail(self, r: torch.Tensor) -> torch.Tensor:
        """Rows ``r (N, d_out)`` whose residual is implausible against the recent residuals."""
        m = min(int(self.n_resid), self.resid.shape[0])
        if m < self.min_rows:
            return torch.zeros(r.shape[0], dtype=torch.bool, device=r.device)
        med, s, rng = self._robust(self.resid[:m])
        dev = (r.to(med.dtype) - med).abs()
        return ((dev > self.residual_sigma * s) & (rng > 0)).any(-1)

    def _repeats(self, y: torch.Tensor) -> torch.Tensor:
        """Rows of ``y (N, d_out)`` equal, bit for bit, to a remembered or an earlier row."""
        m = min(int(self.n_recent), self.recent_y.shape[0])
        y = y.to(self.recent_y.dtype)
        rep = torch.zeros(y.shape[0], dtype=torch.bool, device=y.device)
        if m:
            rep = (y[:, None, :] == self.recent_y[None, :m, :]).all(-1).any(-1)
        if 1 < y.shape[0] <= 64:   # a repeat of an earlier row of this call
            same = (y[:, None, :] == y[None, :, :]).all(-1)
            rep = rep | torch.tril(same, diagonal=-1).any(-1)
        elif y.shape[0] > 64:      # (large calls: O(N log N), not N^2 memory)
            _, inv = torch.unique(y, dim=0, return_inverse=True)
            order = torch.arange(y.shape[0], device=y.device)
            first = torch.full((int(inv.max()) + 1,), y.shape[0], dtype=order.dtype, device=y.device)
            first = first.scatter_reduce(0, inv, order, reduce="amin")
            rep = rep | (first[inv] != order)
        self._ring_push(self.recent_y, self.n_recent, y)
        return rep

    @staticmethod
    def _ring_push(ring: torch.Tensor, count: torch.Tensor, rows: torch.Tensor) -> None:
        """Write ``rows (K, k)`` into the ring buffer ``ring (cap, k)`` after ``count`` rows."""
        cap = ring.shape[0]
        rows = rows.to(ring.dtype)[-cap:]
        idx = (torch.arange(rows.shape[0]) + int(count)) % cap
        ring[idx] = rows
        count += rows.shape[0]

    @torch.no_grad()
    def forward(self, v: torch.Tensor, r: torch.Tensor | None = None) -> torch.Tensor:
        """Test finite rows ``v (N, d)`` (and their residuals ``r (N, d_out)`` when
        :attr:`wants_residuals`); return the boolean mask ``(N,)`` of accepted rows.

        Accepted rows enter the reservoir (their residuals the ring); rejected ones are counted
        in ``n_gated``.
        """
        if v.dim() != 2 or v.shape[-1] != self.d:
            raise ValueError(f"OutlierGate: rows must have shape (N, {self.d}), got {tuple(v.shape)}")
        n = v.shape[0]
        if not self.enabled or n == 0:
            return torch.ones(n, dtype=torch.bool, device=v.device)
        res = r if (r is not None and self.residual) else None
        if res is not None and (res.shape != (n, self.d_out)):
            raise ValueError(f"OutlierGate: residuals must have shape ({n}, {self.d_out}), got {tuple(res.shape)}")
        if res is not None and not bool(torch.isfinite(res).all()):
            res = torch.where(torch.isfinite(res), res, torch.full_like(res, float("inf")))
        ref = self._reference(v)
        if ref is None:
            accept = torch.ones(n, dtype=torch.bool, device=v.device)
        else:
            med, s, rng = ref
            dev = (v.to(med.dtype) - med).abs()
            tested = rng > 0
            fail = ((dev > self.sigma * s) & tested).any(-1)
            gross = ((dev > self.hard * rng) & tested).any(-1)
            # far: beyond open_sigma robust sigmas (the scale floored at range / 20): not accepted
            # while the gate is open, only after `horizon` rows in a row were all rejected (a
            # stream that starts at rest, MAD 0, then moves fast must not lock itself out)
            far = ((dev > self.open_sigma * torch.maximum(s, rng / 20)) & tested).any(-1) & ~gross
            if res is not None:
                fail = fail | self._residual_fail(res)
            if self.stuck:
                rep = self._repeats(v[:, self.d - self.d_out:])
                self.n_stuck += int(rep.sum())
                fail, gross = fail | rep, gross | rep
            plain = fail & ~gross
            # open on the evidence of the rows before this batch: one burst of outliers in a
            # single call is rejected, a change that persists opens the gate on the next call
            is_open = float(self.rate) > self.open_rate
            locked = int(self.n_in_a_row) >= self.horizon
            a = 1.0 - (1.0 - 1.0 / self.horizon) ** n
            self.rate.mul_(1.0 - a).add_(a * float(plain.sum()) / n)
            accept = ~fail | (plain & ~far & is_open) | (plain & far & locked)
            if locked and bool((plain & far).any()):
                self.stats_at.fill_(-1)        # an escape: the next call sees the new rows
            if is_open:
                self.n_open += int((plain & accept).sum())
        self.n_gated += int((~accept).sum())
        if bool(accept.any()):
            self.n_in_a_row.zero_()
        else:
            self.n_in_a_row += n
        self._offer(v[accept])
        if res is not None and bool(accept.any()):
            ok = accept & torch.isfinite(res).all(-1)
            self._ring_push(self.resid, self.n_resid, res[ok])
        return accept

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):
        # learners saved before the gate existed start the gate from scratch; a disabled gate
        # (h.gate.enabled=false on a pretrained model) ignores the saved one
        if not self.enabled or not any(k.startswith(prefix) for k in state_dict):
            return
        # saved before the residual test existed: its ring starts empty
        for name in ("resid", "n_resid", "recent_y", "n_recent", "n_stuck", "n_in_a_row"):
            if prefix + name not in state_dict:
                state_dict[prefix + name] = getattr(self, name).clone()
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)

    def extra_repr(self) -> str:
        return (f"d={self.d}, sigma={self.sigma}, hard={self.hard}, open_rate={self.open_rate}, "
                f"enabled={self.enabled}")
