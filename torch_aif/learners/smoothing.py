"""Noise-aware ``h`` samples from a sensed stream: a local-regression (Savitzky-Golay) estimate.

A real arm's only acceleration signal is the change of its sensed velocity. The plain central
difference ``(qd[k+1] - qd[k-1]) / (2 dt)`` multiplies the velocity noise by ``1 / (sqrt(2) dt)``
(sensor noise 0.05 rad/s at 1 kHz: 35 rad/s^2, more than the spread of the arm's accelerations), so
a learner fed those targets while acting learns the noise (issue 14).

:class:`WindowedAcceleration` keeps the last ``N = 2m + 1`` sensed steps (``t_i = i dt``, centre
``c = m``) and, for the centre step, fits a straight line to the sensed velocity by least squares:

    qdd_hat = sum_i w_i qd_i,          w_i = (i - m) / (dt S),   S = sum_i (i - m)^2

(the slope of the fit; exact for a velocity linear in time, and, the window being symmetric, its
bias is second order in the window: ``(d^2 qdd / dt^2) T^2 / 40`` with ``T = (N - 1) dt``). Written with the
velocity increments ``qd_{j+1} - qd_j = dt * a_j`` (``a_j`` the mean acceleration over step j),
the slope is a weighted mean of the accelerations over the window,

    qdd_hat = sum_j K_j a_j,           K_j = dt sum_{i > j} w_i  >= 0,  sum_j K_j = 1,

so the torque paired with the sample is averaged with the *same* kernel,
``tau_bar = sum_j K_j tau_j`` (``tau_j`` the torque applied over step j); since ``h`` is affine in
the torque this keeps target and input consistent to second order. The state is the centre of
the fit: ``qd_c = mean_i qd_i`` (the intercept of the same line) and
``q_c = mean_i q_i - qdd_hat Var(t) / 2`` (the mean of a parabola through the centre, corrected
by its curvature).

Noise: with white velocity noise of standard deviation ``sigma_qd`` the target's noise is
``sigma_qd * sqrt(sum_i w_i^2) = sigma_qd / (dt sqrt(S))`` (:attr:`noise_gain`; 50 ms at 1 kHz:
9.5 /s, i.e. 0.48 rad/s^2 for 0.05 rad/s, 74x less than the central difference) and the inputs'
noise is divided by ``sqrt(N)``. The price is a delay of ``m dt`` (the sample describes the
centre of the window) and the smoothing bias above. A sample whose window touches a joint stop
(sensed ``q`` within ``margin`` of a limit at any step of it) is dropped: the stop is an impact,
not the smooth dynamics ``h`` models.

Glitches: one glitching reading (a finite outlier, ``sim.noise.glitch_rate``) would corrupt every
sample whose window holds it, ``N`` samples in a row, far more than the learner's outlier gate
takes for isolated outliers. So a sample is also dropped when a sensed ``q`` or ``qd`` in its window
lies more than ``hampel`` robust standard deviations from the window's median (the Hampel
identifier: scale ``1.4826 MAD`` of the window; a smooth signal over 50 ms, a ramp plus noise,
stays within ~2 of them; default ``hampel = 8``, 0 = off). With ``glitch = "replace"`` the sample
is kept instead and only the flagged readings are replaced by their window's median (the Hampel
filter proper): at 0.1 % glitches per element and 1 kHz, a 51-step window of 2 joints holds one in
~19 % of the samples, all of which ``"drop"`` (the default) throws away. A replaced reading moves
the slope by at most ``|w_i| |qd_i - median|``, within the noise of the target for a smooth signal.
"""
from __future__ import annotations

import math

import torch


class WindowedAcceleration:
    """Ring buffer of the last ``N`` sensed steps and the local-regression ``h`` sample (module doc).

    Args:
        dt: step of the sensed stream [s].
        window: length of the fit ``T = (N - 1) dt`` [s]; rounded to an even number of steps, at
            least 2 (``N = 3``: the fit is then the central difference).
        q_lower, q_upper: joint limits ``(n,)`` (or ``None``) for dropping samples at a stop.
        margin: distance to a limit that counts as "at the stop" [rad].
        hampel: drop a sample whose window holds a sensed ``q``/``qd`` this many robust standard
            deviations from the window's median (module doc; 0 = off).
        glitch: ``"drop"`` such a sample (counted in ``n_glitch_dropped``) or ``"replace"`` the
            flagged readings by the window's median and keep it (``n_glitch_replaced``: readings
            replaced, a glitch counted once in each window that holds it).

    ``push(q, qd, tau)`` once per step with the sensed ``q, qd (*B, n)`` of that step and the torque
    ``tau (*B, n)`` applied over the step that led to it; ``sample()`` returns
    ``(x (B', 3n) = cat[tau_bar, q_c, qd_c], y (B', n) = qdd_hat)`` for the centre of the current
    window (``B'`` = arms not at a stop), or ``None`` until the window is full.
    """

    def __init__(self, dt: float, window: float = 0.05, q_lower=None, q_upper=None, margin: float = 1e-3,
                 hampel: float = 8.0, glitch: str = "drop"):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"WindowedAcceleration: dt must be > 0, got {dt!r}")
        if not (math.isfinite(window) and window >= 0):
            raise ValueError(f"WindowedAcceleration: window must be >= 0 s, got {window!r}")
        self.dt = float(dt)
        self.m = max(1, int(round(window / (2.0 * dt))))
        self.N = 2 * self.m + 1
        self.q_lower, self.q_upper, self.margin = q_lower, q_upper, float(margin)
        if not (math.isfinite(hampel) and hampel >= 0):
            raise ValueError(f"WindowedAcceleration: hampel must be >= 0, got {hampel!r}")
        self.hampel = float(hampel)
        if glitch not in ("drop", "replace"):
            raise ValueError(f"WindowedAcceleration: glitch must be 'drop' or 'replace', got {glitch!r}")
        self.glitch = glitch
        self.n_glitch_dropped = 0                                     # samples dropped by it
        self.n_glitch_replaced = 0                                    # readings replaced by it
        i = torch.arange(self.N, dtype=torch.float64) - self.m
        S = float((i ** 2).sum())
        self._w = i / (self.dt * S)                                   # slope weights (N,)
        self._K = self.dt * torch.flip(torch.cumsum(torch.flip(self._w, [0]), 0), [0])[1:]  # (N-1,)
        self._var_t = self.dt ** 2 * S / self.N                       # Var(t) over the window
        self.noise_gain = 1.0 / (self.dt * math.sqrt(S))              # sigma_qdd / sigma_qd
        self._buf = None                                              # (N, *B, 3, n): q, qd, tau
        self.count = 0                                                # steps pushed
        self.head = 0                                                 # next slot to write

    @property
    def delay(self) -> float:
        """How old the sample's state is when it is produced [s] (``m dt``)."""
        return self.m * self.dt

    def push(self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor) -> None:
        x = torch.stack([q, qd, tau], -2).detach()
        if self._buf is None or self._buf.shape[1:] != x.shape or self._buf.dtype != x.dtype:
            self._buf = x.new_zeros((self.N,) + tuple(x.shape))
            self.count, self.head = 0, 0
        self._buf[self.head].copy_(x)
        self.head = (self.head + 1) % self.N
        self.count += 1

    def sample(self):
        if self._buf is None or self.count < self.N:
            return None
        order = (torch.arange(self.N) + self.head) % self.N          # oldest first
        buf = self._buf[order]                                       # (N, *B, 3, n)
        q, qd, tau = buf[..., 0, :], buf[..., 1, :], buf[..., 2, :]
        if self.hampel > 0 and self.glitch == "replace":
            q, qd = self._replace_outliers(q), self._replace_outliers(qd)
        shape = (-1,) + (1,) * (q.dim() - 1)
        w, K = self._w.to(q).reshape(shape), self._K.to(q).reshape(shape)
        qdd = (w * qd).sum(0)
        tau_bar = (K * tau[1:]).sum(0)                              # tau_j acts over step j -> j+1
        qd_c = qd.mean(0)
        q_c = q.mean(0) - 0.5 * self._var_t * qdd
        n = q.shape[-1]
        keep = torch.ones(q.shape[1:-1], dtype=torch.bool, device=q.device)
        if self.q_lower is not None:
            lo, hi = self.q_lower.to(q), self.q_upper.to(q)
            keep = ((q > lo + self.margin) & (q < hi - self.margin)).all(-1).all(0)
        if self.hampel > 0 and self.glitch == "drop":
            glitch = torch.zeros_like(keep)
            for sig in (q, qd):                                      # (N, *B, n)
                glitch = glitch | self._hampel_outliers(sig)[1].any(0).any(-1)
            self.n_glitch_dropped += int((glitch & keep).sum())
            keep = keep & ~glitch
        keep = keep.reshape(-1)
        x = torch.cat([tau_bar, q_c, qd_c], -1).reshape(-1, 3 * n)[keep]
        return x, qdd.reshape(-1, n)[keep]

    def _hampel_outliers(self, sig: torch.Tensor):
        """The Hampel identifier on ``sig (N, *B, n)``: ``(median (*B, n), bad (N, *B, n))``, a
        reading bad when it lies more than ``hampel`` robust sigmas (``1.4826 MAD``) from the
        window's median."""
        med = sig.median(0).values
        dev = (sig - med).abs()
        scale = 1.4826 * dev.median(0).values
        return med, dev > self.hampel * scale + 1e-12

    def _replace_outliers(self, sig: torch.Tensor) -> torch.Tensor:
        """``sig (N, *B, n)`` with each reading the Hampel identifier flags replaced by its
        window's median (the Hampel filter)."""
        med, bad = self._hampel_outliers(sig)
        self.n_glitch_replaced += int(bad.sum())
        return torch.where(bad, med.expand_as(sig), sig)

    def state_dict(self) -> dict:
        return {"buf": None if self._buf is None else self._buf.clone(), "count": self.count,
                "head": self.head, "m": self.m}

    def load_state_dict(self, d) -> None:
        if int(d["m"]) != self.m:
            raise ValueError(f"WindowedAcceleration: the saved window has m={d['m']} steps each side, "
                             f"this one m={self.m} (same online.qdd_window needed to resume)")
        self._buf = None if d["buf"] is None else d["buf"].clone()
        self.count, self.head = int(d["count"]), int(d["head"])
