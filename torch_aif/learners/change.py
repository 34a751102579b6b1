"""Detecting an abrupt change of the body from a learned model's own errors (prequential).

When the body changes (a payload is grasped, a link is bent) the samples a learner has stored
(an MLP's replay buffer, a GP's support set) describe the old body and now conflict with the
new stream: replaying them keeps pulling the model back (measured in ``train/adapt.py``: with the
pre-payload replay buffer the MLP's ``h`` error stayed at ~1 (nMSE) after a 0.5 kg payload; with
it cleared at the change, it fell below its pre-payload level within ~2 s). The learner cannot
tell a change from a hard region of its input space by itself; its *prequential* error can: the
error on each new sample before the learner has seen it jumps by orders of magnitude at a
change and stays up.

:class:`ChangeDetector` is fed one number per learner update, the mean normalised error of that
update's new samples (scored before the update). It compares the short-term level ``s`` (mean of
the last ``window`` updates) with the baseline ``b`` (mean of the earlier updates since the last
restart, at least ``min_baseline`` of them) and declares a change when ``s > factor * b``. After a
change it ignores ``holdoff`` updates (the learner is re-learning; errors are expected to be
high), then restarts its baseline from the new errors. A test of this kind is a simplified
Page-Hinkley / CUSUM-type mean-shift detector; it needs no model of the change.

``statistic="median"`` uses the medians of the two instead of their means (the baseline's over its
last ``max_baseline`` updates). A mean reads a burst of one or two updates as a change: on the
3-DOF skew arm the GP's recent error went from ~1e-3 while a goal was held to ~1e3 after a new
goal, and the mean over 0.5 s declared a "change" there, after which the learner forgot its samples
(``results/any_robot/arm3dof/adapt_gp_g_v_online_h_err.json``). A median moves only when more than
half of the window's updates do, as after a payload, whose error is in every sample. (On that
3-DOF run it fired at the same move too, 0.1 s later: those errors lasted longer.) Measured
on ``adapt``'s seed sweep it is worse at the same ``factor`` (``results/sweep/adapt_seeds_median/``:
the median baseline is lower than the mean one, so the test is more sensitive; false alarms
before the payload), so the mean is the default.
"""
from __future__ import annotations

import math
from statistics import median


class ChangeDetector:
    """Mean-shift test on a stream of per-update errors (see the module docstring).

    Args:
        factor: a change is declared when the short-term mean exceeds ``factor`` x the baseline
            (``> 1``).
        window: updates in the short-term mean.
        min_baseline: updates the baseline needs before any test.
        holdoff: updates ignored after a change, before the baseline restarts.
        statistic: ``"mean"`` (default) or ``"median"`` of the short-term window and the baseline.
        max_baseline: the median baseline keeps the last this many updates.
    """

    def __init__(self, factor: float, window: int, min_baseline: int, holdoff: int,
                 statistic: str = "mean", max_baseline: int = 2000):
        if not (isinstance(factor, (int, float)) and factor > 1 and math.isfinite(factor)):
            raise ValueError(f"ChangeDetector: factor must be a finite number > 1, got {factor!r}")
        for name, val in (("window", window), ("min_baseline", min_baseline), ("holdoff", holdoff)):
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"ChangeDetector: {name} must be an int >= 1, got {val!r}")
        if statistic not in ("mean", "median"):
            raise ValueError(f"ChangeDetector: statistic must be 'mean' or 'median', got {statistic!r}")
        if isinstance(max_baseline, bool) or not isinstance(max_baseline, int) or max_baseline < min_baseline:
            raise ValueError(f"ChangeDetector: max_baseline must be an int >= min_baseline, got {max_baseline!r}")
        self.statistic, self.max_baseline = statistic, max_baseline
        self.base_vals: list = []    # the median baseline's updates (the last max_baseline)
        self.factor, self.window = float(factor), window
        self.min_baseline, self.holdoff = min_baseline, holdoff
        self.recent: list = []       # the last `window` errors
        self.base_sum, self.base_n = 0.0, 0
        self.wait = 0                # updates still ignored after a change
        self.n_changes = 0

    def update(self, err: float) -> bool:
        """Feed one update's mean error; ``True`` when a change is declared at this update."""
        if not math.isfinite(err):
            err = math.inf
        if self.wait > 0:
            self.wait -= 1
            return False
        self.recent.append(err)
        if len(self.recent) > self.window:
            old = self.recent.pop(0)
            if math.isfinite(old):
                self.base_sum += old
                self.base_n += 1
                if self.statistic == "median":
                    self.base_vals.append(old)
                    if len(self.base_vals) > self.max_baseline:
                        self.base_vals.pop(0)
        if self.base_n < self.min_baseline or len(self.recent) < self.window:
            return False
        if self.statistic == "median":
            short, base = median(self.recent), median(self.base_vals)
        else:
            short, base = sum(self.recent) / len(self.recent), self.base_sum / self.base_n
        if short > self.factor * base:
            self.n_changes += 1
            self.recent, self.base_sum, self.base_n, self.base_vals = [], 0.0, 0, []
            self.wait = self.holdoff
            return True
        return False

    def state_dict(self) -> dict:
        return {"recent": list(self.recent), "base_sum": self.base_sum, "base_n": self.base_n,
                "wait": self.wait, "n_changes": self.n_changes, "base_vals": list(self.base_vals)}

    def load_state_dict(self, d: dict) -> None:
        self.recent = list(d["recent"])
        self.base_vals = list(d.get("base_vals", []))
        self.base_sum, self.base_n = float(d["base_sum"]), int(d["base_n"])
        self.wait, self.n_changes = int(d["wait"]), int(d["n_changes"])
