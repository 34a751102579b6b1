"""Batched Matsuoka oscillator: one half-centre (two mutually inhibiting neurons) per joint.

For joint ``j`` and neuron ``i in {1, 2}`` (``k`` is the other neuron), DESIGN.md section 2:

    tau_r x_i' = -x_i - b v_i - w y_k + u(t)
    tau_a v_i' = -v_i + y_i
    y_i        = max(0, x_i)
    torque     = gain * (y_1 - y_2) + bias(t) [+ kp (center - q) - kd qd]

``x`` is the membrane state, ``v`` the adaptation (self-inhibition). The neurons oscillate when
``1 + tau_r / tau_a < w < 1 + b`` (Matsuoka 1985); the period scales with ``tau_r, tau_a``, and
since the equations are homogeneous of degree one in ``(x, v, u)`` the amplitude of ``y`` is
proportional to ``u``. Different time constants per joint give incommensurate frequencies, hence
quasi-periodic (non-repeating) coverage of joint space (the paper's Fig. 3).

Optional slow modulation, for coverage of the interior of the workspace and not only of its rim:
    u(t)    = u * (1 + mod_depth * sin(2 pi t / mod_period + phi_u))          (amplitude)
    bias(t) = bias + bias_mod * sin(2 pi t / bias_mod_period + phi_b)          (offset)
with seeded random phases ``phi`` per joint and batch element.

Optional joint feedback (off by default, ``kp = kd = 0``): a joint-space spring-damper about
``center`` that uses only the joint encoders (no body model). Open-loop torque cannot hold a
gravity-loaded link above its unstable balance point, so without it the arm spends much of its
time on the joint stops; with it the oscillator output acts as the swing of a virtual
equilibrium ``center + gain (y_1 - y_2) / kp`` (the CPG + impedance scheme of Williamson 1998).
With feedback on, :meth:`step` needs the measured ``q`` and ``qd``. Integration: explicit Euler at
``dt`` (``dt << tau_r``; the oscillator is a signal generator, not physics).

Shapes: every parameter is a float, a per-joint sequence/tensor of shape ``(n,)``, or anything
that broadcasts to ``(*B, n)`` (a different oscillator per arm, e.g. for a parameter sweep in one
batch); the state is ``(*B, n, 2)``; ``step()`` returns the torque ``(*B, n)``.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import torch
from torch import Tensor

from .simulator import _as_batch_shape

_GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0


class MatsuokaOscillator:
    """``n_joints`` Matsuoka half-centre oscillators for each of ``batch_shape`` arms.

    Args:
        n_joints: number of joints ``n``.
        batch_shape: leading dims ``B``.
        dt: integration step [s].
        tau_r, tau_a: rise and adaptation time constants [s], float or ``(n,)``. Default
            ``tau_r = 0.1 * golden**j`` (incommensurate across joints), ``tau_a = 2 tau_r``.
        b: adaptation weight; w: mutual inhibition weight; u: tonic input (amplitude scale).
        gain: output gain [N m per unit of y], bias: constant feed-forward torque [N m].
        mod_depth: relative depth of the slow amplitude modulation of ``u`` (0 = off, < 1).
        mod_period: its period [s] (float or ``(n,)``).
        bias_mod: amplitude of the slow offset modulation of the torque [N m] (0 = off).
        bias_mod_period: its period [s].
        kp, kd, center: joint feedback ``kp (center - q) - kd qd`` [N m / rad, N m s / rad, rad];
            0 = open loop (then ``step()`` takes no arguments).
        speed_limit, speed_gain: a speed governor, ``- speed_gain (qd - clamp(qd, +-speed_limit))``
            [rad/s, N m s / rad]: a damper that acts only above the limit (a drive's speed
            limiter; ``speed_limit = None`` or ``speed_gain = 0``, the defaults: off). Joint feedback.
        seed: seeds the random initial state and the modulation phases.
        dtype, device: of the state and the returned torque.
    """

    def __init__(
        self,
        n_joints: int,
        batch_shape: Sequence[int] | int = (),
        dt: float = 1e-3,
        tau_r=None,
        tau_a=None,
        b=2.5,
        w=2.0,
        u=1.0,
        gain=1.0,
        bias=0.0,
        mod_depth=0.0,
        mod_period=20.0,
        bias_mod=0.0,
        bias_mod_period=30.0,
        kp=0.0,
        kd=0.0,
        center=0.0,
        speed_limit=None,
        speed_gain=0.0,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        device="cpu",
    ):
        if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
            raise ValueError(f"n_joints must be a positive int, got {n_joints!r}")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive finite float, got {dt!r}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"seed must be an int, got {type(seed).__name__}")
        self.n = n_joints
        self.batch_shape = _as_batch_shape(batch_shape)
        self.dt = float(dt)
        self.dtype, self.device = dtype, torch.device(device)
        j = torch.arange(n_joints, dtype=dtype, device=self.device)
        if tau_r is None:
            tau_r = 0.1 * _GOLDEN ** j
        self.tau_r = self._param(tau_r, "tau_r", positive=True)
        self.tau_a = self._param(2.0 * self.tau_r if tau_a is None else tau_a, "tau_a", positive=True)
        self.b = self._param(b, "b", positive=True)
        self.w = self._param(w, "w", positive=True)
        self.u = self._param(u, "u", positive=True)
        self.gain = self._param(gain, "gain")
        self.bias = self._param(bias, "bias")
        self.mod_depth = self._param(mod_depth, "mod_depth")
        if ((self.mod_depth < 0) | (self.mod_depth >= 1)).any():
            raise ValueError(f"mod_depth must be in [0, 1), got {self.mod_depth.tolist()}")
        self.mod_period = self._param(mod_period, "mod_period", positive=True)
        self.bias_mod = self._param(bias_mod, "bias_mod")
        self.bias_mod_period = self._param(bias_mod_period, "bias_mod_period", positive=True)
        self.kp = self._param(kp, "kp")
        self.kd = self._param(kd, "kd")
        self.center = self._param(center, "center")
        if bool((self.kp < 0).any()) or bool((self.kd < 0).any()):
            raise ValueError(f"kp and kd must be >= 0, got kp={self.kp.tolist()}, kd={self.kd.tolist()}")
        self.speed_gain = self._param(speed_gain, "speed_gain")
        if bool((self.speed_gain < 0).any()):
            raise ValueError(f"speed_gain must be >= 0, got {self.speed_gain.tolist()}")
        self.speed_limit = None if speed_limit is None else self._param(speed_limit, "speed_limit", positive=True)
        self._governor = self.speed_limit is not None and bool((self.speed_gain > 0).any())
        self.feedback = bool((self.kp != 0).any() or (self.kd != 0).any()) or self._governor
        ok = torch.broadcast_to((1.0 + self.tau_r / self.tau_a < self.w) & (self.w < 1.0 + self.b), self.batch_shape + (self.n,))
        if not bool(ok.all()):
            bad = int((~ok).nonzero()[0, -1])
            raise ValueError(
                f"joint {bad}: no oscillation unless 1 + tau_r/tau_a < w < 1 + b (got tau_r={self.tau_r[..., bad].tolist()}, "
                f"tau_a={self.tau_a[..., bad].tolist()}, w={self.w[..., bad].tolist()}, b={self.b[..., bad].tolist()})")
        # flags so that step() skips the modulation arithmetic when it is off
        self._mod_u = bool((self.mod_depth != 0).any())
        self._mod_b = bool((self.bias_mod != 0).any())
        self.generator = torch.Generator(device=self.device)
        self.reset(seed)

    def _param(self, value, name: str, positive: bool = False) -> Tensor:
        t = torch.as_tensor(value, dtype=self.dtype, device=self.device)
        full = self.batch_shape + (self.n,)
        try:
            if torch.broadcast_shapes(t.shape, full) != full:
                raise RuntimeError
        except RuntimeError:
            raise ValueError(f"{name} must be a float or broadcast to (*batch_shape, n) = {full}, "
                             f"got shape {tuple(t.shape)}") from None
        if t.dim() == 0:
            t = t.expand(self.n)
        t = t.clone()
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} must be finite, got {t.tolist()}")
        if positive and bool((t <= 0).any()):
            raise ValueError(f"{name} must be > 0, got {t.tolist()}")
        return t

    def reset(self, seed: Optional[int] = None) -> None:
        """Random initial neuron states (seeded), time 0, new modulation phases."""
        if seed is not None:
            self.seed = seed
            self.generator.manual_seed(seed)
        shape = self.batch_shape + (self.n, 2)
        rand = lambda *s: torch.rand(s, generator=self.generator, dtype=self.dtype, device=self.device)  # noqa: E731
        # x in [0, u), v in [0, u/2): asymmetric, so the half-centre does not sit on its
        # (unstable) symmetric equilibrium
        self.x = rand(*shape) * self.u[..., None]
        self.v = 0.5 * rand(*shape) * self.u[..., None]
        self.phase_u = 2.0 * math.pi * rand(*self.batch_shape, self.n)
        self.phase_b = 2.0 * math.pi * rand(*self.batch_shape, self.n)
        self.steps = 0

    @property
    def t(self) -> float:
        return self.steps * self.dt

    def torque(self, q: Optional[Tensor] = None, qd: Optional[Tensor] = None) -> Tensor:
        """Current output ``gain (y_1 - y_2) + bias(t) [+ kp (center - q) - kd qd]``, ``(*B, n)``."""
        y = self.x.clamp(min=0.0)
        out = self.gain * (y[..., 0] - y[..., 1]) + self.bias
        if self._mod_b:
            out = out + self.bias_mod * torch.sin(2.0 * math.pi * self.t / self.bias_mod_period + self.phase_b)
        if self.feedback:
            if q is None or qd is None:
                raise ValueError("this oscillator has joint feedback (kp or kd > 0): pass the measured q and qd, "
                                 "e.g. osc.step(obs.q, obs.qd)")
            full = self.batch_shape + (self.n,)
            for name, x in (("q", q), ("qd", qd)):
                try:  # (the exact-shape test first: broadcast_shapes costs tens of us per call)
                    ok = isinstance(x, Tensor) and (x.shape == full or torch.broadcast_shapes(x.shape, full) == full)
                except RuntimeError:
                    ok = False
                if not ok:
                    raise ValueError(f"{name} must be a tensor broadcasting to (*batch_shape, n) = {full}, "
                                     f"got {tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__}")
            out = out + self.kp * (self.center - q.to(out)) - self.kd * qd.to(out)
            if self._governor:
                qd_ = qd.to(out)
                out = out - self.speed_gain * (qd_ - torch.maximum(torch.minimum(qd_, self.speed_limit), -self.speed_limit))
        return out

    def step(self, q: Optional[Tensor] = None, qd: Optional[Tensor] = None) -> Tensor:
        """Advance by ``dt`` (explicit Euler) and return the torque ``(*B, n)``.

        ``q, qd`` (*B, n): the measured joint state, needed only with joint feedback.
        """
        u = self.u
        if self._mod_u:
            u = u * (1.0 + self.mod_depth * torch.sin(2.0 * math.pi * self.t / self.mod_period + self.phase_u))
        u = u[..., None]                                           # (*B, n, 1) or (n, 1)
        y = self.x.clamp(min=0.0)                                  # (*B, n, 2)
        y_other = y.flip(-1)
        dx = (-self.x - self.b[..., None] * self.v - self.w[..., None] * y_other + u) / self.tau_r[..., None]
        dv = (-self.v + y) / self.tau_a[..., None]
        self.x = self.x + self.dt * dx
        self.v = self.v + self.dt * dv
        self.steps += 1
        return self.torque(q, qd)

    def rollout(self, steps: int) -> Tensor:
        """``steps`` calls of :meth:`step`, stacked: ``(steps, *B, n)`` (open loop only)."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ValueError(f"steps must be an int >= 0, got {steps!r}")
        if self.feedback:
            raise ValueError("rollout() is open loop; this oscillator has joint feedback (kp or kd > 0)")
        out = self.x.new_empty((steps,) + self.batch_shape + (self.n,))
        for k in range(steps):
            out[k] = self.step()
        return out

    def get_state(self) -> dict:
        return {"x": self.x.clone(), "v": self.v.clone(), "phase_u": self.phase_u.clone(),
                "phase_b": self.phase_b.clone(), "steps": self.steps, "generator": self.generator.get_state()}

    def set_state(self, state: dict) -> None:
        for k in ("x", "v", "phase_u", "phase_b"):
            if tuple(state[k].shape) != tuple(getattr(self, k).shape):
                raise ValueError(f"state[{k!r}] has shape {tuple(state[k].shape)}, expected {tuple(getattr(self, k).shape)}")
            setattr(self, k, state[k].to(dtype=self.dtype, device=self.device).clone())
        self.steps = int(state["steps"])
        self.generator.set_state(state["generator"])


#: Oscillator options tuned for ``torch_aif.robot.DEFAULT_URDF`` (shoulder, elbow) by a batched
#: sweep (semi-implicit Euler, 4 ms, 20-30 s, coverage on a 10x10 joint grid): the per-joint
#: feed-forward ``bias`` holds the shoulder near horizontal on average, the encoder-only spring
#: ``kp, kd`` keeps it off the stops (open loop, the best setting found spent >= 34 % of the time
#: on a stop), amplitude and offset modulation fill the interior. Default ``tau_r, tau_a``.
#: ``configs/explore.yaml`` uses exactly these values; with feedback on, call ``step(q, qd)``.
DEFAULT_ARM_EXPLORATION = dict(
    gain=[12.0, 4.5], bias=[-4.5, 0.0], kp=[6.0, 2.0], kd=[0.5, 0.2],
    mod_depth=0.5, mod_period=[13.0, 17.0], bias_mod=[1.5, 0.5], bias_mod_period=[23.0, 29.0],
)
