"""Batched rigid-body simulator: integrators, torque and joint limits, sensor noise, camera rate.

CONVENTIONS
    * ``B = batch_shape`` (any tuple, ``()`` for one arm); ``n = arm.n_dof``.
    * State ``q, qd``: ``(*B, n)``; torque ``tau``: ``(*B, n)``; pixels ``v, vd``: ``(*B, 2)``.
    * One ``step`` advances every arm by ``dt`` with the torque held constant (zero-order hold).
    * dtype and device follow the arm (``arm.q_lower``) at construction time.

The dynamics are the paper's Eq. 22, ``qdd = M(q)^-1 (tau - C(q, qd) qd - G(q) - beta qd)``,
evaluated by ``arm.forward_dynamics``. The simulator needs only this duck-typed interface of the
arm: ``n_dof, q_lower, q_upper, effort_limit, forward_dynamics`` (and, for the camera,
whatever ``camera.ee_pixels(arm, q)`` / ``camera.ee_pixel_velocity(arm, q, qd)`` need).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Optional, Sequence

import torch
from torch import Tensor

INTEGRATORS = ("semi_implicit_euler", "rk4")
JOINT_LIMIT_MODES = ("clamp", "none")


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the additive Gaussian sensor noise, one per modality.

    ``q`` [rad or m], ``qd`` [rad/s or m/s], ``v`` [px], ``vd`` [px/s]. Zero means noiseless.
    Each observed value is ``true + std * N(0, 1)``, drawn independently per element from the
    simulator's seeded generator.

    Glitches (finite outliers, what a glitching encoder or a mis-detected marker sends): with
    probability ``glitch_rate`` per element and sample, in every modality, the reading (noise
    included) is multiplied by ``glitch_scale`` (default 1e3: a wrong unit, a mis-read register).
    ``glitch_rate = 0`` (the default) draws nothing, so noise-only runs reproduce exactly.
    """

    q: float = 0.0
    qd: float = 0.0
    v: float = 0.0
    vd: float = 0.0
    glitch_rate: float = 0.0
    glitch_scale: float = 1e3

    def __post_init__(self):
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise TypeError(f"SensorNoise.{f.name} must be a float, got {type(val).__name__}")
            if not math.isfinite(val) or val < 0:
                raise ValueError(f"SensorNoise.{f.name} must be finite and >= 0, got {val}")
        if self.glitch_rate > 1:
            raise ValueError(f"SensorNoise.glitch_rate must be in [0, 1], got {self.glitch_rate}")


@dataclass
class Observation:
    """What the sensors report after a ``reset`` or ``step`` (shapes for ``B = batch_shape``).

    Sensor values (what an agent may use):
        q        (*B, n)  joint encoders (noisy)
        qd       (*B, n)  joint velocities (noisy)
        v        (*B, 2)  end-effector pixel position (noisy); finite always
        vd       (*B, 2)  end-effector pixel velocity ``(dv/dq) qd`` (noisy); finite always
        visible  (*B,)    bool: ``v`` and ``vd`` hold a valid camera sample *this step*. False when
                          the end-effector projects outside the image or behind the camera, and
                          False for every arm on steps without a camera sample (``camera_period``);
                          then ``v, vd`` repeat the last sample and must not be used.
        tau      (*B, n)  the torque actually applied during the last step (after the torque limit;
                          zeros after ``reset``)
        t        float    simulated time [s] (``steps * dt``, shared by the whole batch)

    Tensors may be shared with the simulator's state (it never modifies them in place): do not
    modify an observation in place; ``clone()`` it first.

    Ground truth (for evaluation only; an agent must not read these):
        q_true, qd_true  (*B, n)  clean state
        v_true, vd_true  (*B, 2)  clean projection (as of the last camera sample)
        qdd_true         (*B, n)  ``forward_dynamics(q_true, qd_true, tau)``: the acceleration of the
                                  observed state under the torque just applied, i.e. exactly what a
                                  model ``h(a=tau, q, qd)`` should predict for this observation
                                  (``None`` if the simulator has ``true_acceleration=False``)
    """

    q: Tensor
    qd: Tensor
    v: Tensor
    vd: Tensor
    visible: Tensor
    t: float
    qdd_true: Optional[Tensor]
    q_true: Tensor
    qd_true: Tensor
    v_true: Tensor
    vd_true: Tensor
    tau: Tensor


def _as_batch_shape(batch_shape) -> tuple[int, ...]:
    if isinstance(batch_shape, int) and not isinstance(batch_shape, bool):
        batch_shape = (batch_shape,)
    try:
        shape = tuple(batch_shape)
    except TypeError:
        raise TypeError(f"batch_shape must be a tuple of ints, got {batch_shape!r}") from None
    for s in shape:
        if isinstance(s, bool) or not isinstance(s, int) or s < 1:
            raise ValueError(f"batch_shape must hold positive ints, got {batch_shape!r}")
    return shape


class Simulator:
    """``B`` arms integrated at a fixed ``dt``; observations with noise and a camera rate.

    Args:
        arm: a :class:`torch_aif.robot.Arm` (or anything with its dynamics interface).
        camera: a :class:`torch_aif.robot.PinholeCamera`, or ``None`` (no vision: ``v, vd`` are
            zeros and ``visible`` is False).
        batch_shape: leading dims of the state, e.g. ``()``, ``(B,)``, ``(S, B)``.
        dt: step [s], default 1 ms.
        integrator: ``"semi_implicit_euler"`` (``qd += dt qdd; q += dt qd``: 1st order, one
            dynamics call per step; symplectic only for a constant mass matrix) or ``"rk4"``
            (classic 4th-order Runge-Kutta on ``(q, qd)``, four calls, torque held).
        noise: :class:`SensorNoise` (standard deviations per modality).
        camera_period: the camera samples every ``camera_period`` steps (1 = every step), at
            steps ``k`` with ``k % camera_period == 0`` (``reset`` is step 0).
        torque_limit: ``|tau| <= torque_limit`` by clamping; a float or ``(n,)``; default
            ``arm.effort_limit`` (inf = no limit).
        joint_limits: ``"clamp"``: after each step a joint past a limit is put back on it and
            the velocity component pointing further out is zeroed (a perfectly inelastic end
            stop; the inward component is kept, so the joint can leave the stop). ``"none"``:
            limits are ignored (e.g. for energy tests).
        seed: seed of the ``torch.Generator`` that draws all sensor noise (runs reproduce exactly).
        true_acceleration: compute ``Observation.qdd_true`` (one extra ``forward_dynamics`` call
            per step); ``False`` leaves it ``None`` (for long data-collection runs that do not
            need it: halves the cost of a semi-implicit Euler step).

    Noise: every observation draws fresh Gaussian noise for ``q`` and ``qd``; ``v`` and ``vd``
    are drawn once per camera sample (the held values between samples repeat it). Draws happen
    only for modalities with a non-zero standard deviation, always in the same order, so the same
    seed, settings and torques reproduce a run bit for bit.

    Raises ``ValueError`` / ``TypeError`` for bad arguments; ``step`` raises ``ValueError`` for a
    torque of the wrong shape or with NaN/inf entries and leaves the state untouched.
    """

    def __init__(
        self,
        arm,
        camera=None,
        batch_shape: Sequence[int] | int = (),
        dt: float = 1e-3,
        integrator: str = "rk4",
        noise: Optional[SensorNoise] = None,
        camera_period: int = 1,
        torque_limit=None,
        joint_limits: str = "clamp",
        seed: int = 0,
        true_acceleration: bool = True,
    ):
        for attr in ("n_dof", "q_lower", "q_upper", "forward_dynamics"):
            if not hasattr(arm, attr):
                raise TypeError(f"arm has no attribute {attr!r}; expected a torch_aif.robot.Arm")
        if camera is not None:
            for attr in ("ee_pixels", "ee_pixel_velocity"):
                if not hasattr(camera, attr):
                    raise TypeError(f"camera has no method {attr!r}; expected a PinholeCamera or None")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive finite float, got {dt!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
        if joint_limits not in JOINT_LIMIT_MODES:
            raise ValueError(f"joint_limits must be one of {JOINT_LIMIT_MODES}, got {joint_limits!r}")
        if isinstance(camera_period, bool) or not isinstance(camera_period, int) or camera_period < 1:
            raise ValueError(f"camera_period must be an int >= 1, got {camera_period!r}")
        noise = SensorNoise() if noise is None else noise
        if not isinstance(noise, SensorNoise):
            raise TypeError(f"noise must be a SensorNoise, got {type(noise).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"seed must be an int, got {type(seed).__name__}")

        self.arm = arm
        self.camera = camera
        self.batch_shape = _as_batch_shape(batch_shape)
        self.n = int(arm.n_dof)
        self.dt = float(dt)
        self.integrator = integrator
        self.noise = noise
        self.camera_period = camera_period
        self.joint_limits = joint_limits
        self.seed = seed
        self.true_acceleration = bool(true_acceleration)

        ref = arm.q_lower
        self.dtype, self.device = ref.dtype, ref.device
        self.q_lower = arm.q_lower.detach().to(self.dtype).clone()
        self.q_upper = arm.q_upper.detach().to(self.dtype).clone()
        self._has_limits = joint_limits == "clamp" and bool(
            torch.isfinite(self.q_lower).any() or torch.isfinite(self.q_upper).any()
        )
        self.torque_limit = self._make_torque_limit(torque_limit)
        self._has_torque_limit = bool(torch.isfinite(self.torque_limit).any())

        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.reset()

    # ------------------------------------------------------------------ construction helpers
    def _make_torque_limit(self, torque_limit) -> Tensor:
        if torque_limit is None:
            if not hasattr(self.arm, "effort_limit"):
                lim = self.q_lower.new_full((self.n,), math.inf)
            else:
                lim = self.arm.effort_limit.detach().to(self.dtype)
        else:
            lim = torch.as_tensor(torque_limit, dtype=self.dtype, device=self.device)
        try:
            lim = torch.broadcast_to(lim, (self.n,)).clone()
        except RuntimeError:
            raise ValueError(f"torque_limit must be a float or of shape ({self.n},), got shape {tuple(lim.shape)}") from None
        if torch.isnan(lim).any() or (lim <= 0).any():
            raise ValueError(f"torque_limit must be > 0 (inf = unlimited), got {lim.tolist()}")
        return lim

    def _state_tensor(self, x, name: str) -> Tensor:
        """Broadcast a user tensor/float to ``(*B, n)`` in the simulator's dtype/device."""
        full = self.batch_shape + (self.n,)
        if isinstance(x, Tensor):
            x = x.detach()
        x = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        try:
            if torch.broadcast_shapes(x.shape, full) != full:
                raise RuntimeError
        except RuntimeError:
            raise ValueError(f"{name} of shape {tuple(x.shape)} does not broadcast to (*batch_shape, n) = {full}") from None
        if not torch.isfinite(x).all():
            raise ValueError(f"{name} contains NaN or inf")
        return x.expand(full).clone()

    # ------------------------------------------------------------------ public API
    def reset(self, q0=None, qd0=None, seed: Optional[int] = None) -> Observation:
        """Put every arm at ``(q0, qd0)`` (broadcastable to ``(*B, n)``), time 0; observe.

        Defaults: ``q0`` = zeros clipped into the joint limits, ``qd0`` = zeros. With
        ``joint_limits="clamp"`` a ``q0`` outside the limits raises ``ValueError`` (naming the
        joint). ``seed`` re-seeds the noise generator (otherwise it continues its stream).
        """
        full = self.batch_shape + (self.n,)
        if q0 is None:
            q = torch.clamp(self.q_lower.new_zeros(full), self.q_lower, self.q_upper)
        else:
            q = self._state_tensor(q0, "q0")
            if self.joint_limits == "clamp":
                bad = (q < self.q_lower) | (q > self.q_upper)
                if bool(bad.any()):
                    j = int(bad.nonzero()[0, -1])
                    name = self._joint_name(j)
                    raise ValueError(
                        f"q0 outside the joint limits at joint {name}: limits "
                        f"[{float(self.q_lower[j]):.4g}, {float(self.q_upper[j]):.4g}]")
        qd = self.q_lower.new_zeros(full) if qd0 is None else self._state_tensor(qd0, "qd0")
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int):
                raise TypeError(f"seed must be an int, got {type(seed).__name__}")
            self.seed = seed
            self.generator.manual_seed(seed)
        self._q, self._qd = q, qd
        self._steps = 0
        self._tau = q.new_zeros(full)
        self._qdd = self.arm.forward_dynamics(q, qd, self._tau) if self.true_acceleration else None
        pix = self.batch_shape + (2,)
        self._v_true, self._vd_true = q.new_zeros(pix), q.new_zeros(pix)
        self._v, self._vd = q.new_zeros(pix), q.new_zeros(pix)
        self._cam_visible = torch.zeros(self.batch_shape, dtype=torch.bool, device=self.device)
        self._sample_camera(q, qd)
        return self._observe(camera_sampled=True)

    def step(self, tau) -> Observation:
        """Advance all arms by ``dt`` under torque ``tau`` (broadcastable to ``(*B, n)``).

        Order: validate ``tau``; clamp to ``+-torque_limit``; integrate Eq. 22 (torque held
        over the step); apply the joint-limit rule; sample the sensors. Raises ``ValueError`` for
        a wrong shape or NaN/inf entries (state untouched), ``FloatingPointError`` if the
        integration itself produced NaN/inf (state untouched).
        """
        tau = self._check_tau(tau)
        if self._has_torque_limit:
            tau = torch.clamp(tau, -self.torque_limit, self.torque_limit)
        q, qd = self._integrate(self._q, self._qd, tau)
        if self._has_limits:
            q, qd = self._apply_joint_limits(q, qd)
        qdd = self.arm.forward_dynamics(q, qd, tau) if self.true_acceleration else None
        if not bool(torch.isfinite(torch.stack((q, qd) if qdd is None else (q, qd, qdd))).all()):
            raise FloatingPointError(
                f"the integration produced NaN/inf at t={self.t + self.dt:.6g} s (dt={self.dt} too large "
                "for this torque?); the state was left untouched")
        self._q, self._qd, self._qdd, self._tau = q, qd, qdd, tau
        self._steps += 1
        sampled = self._steps % self.camera_period == 0
        if sampled:
            self._sample_camera(q, qd)
        return self._observe(camera_sampled=sampled)

    @property
    def vd_window(self) -> float:
        """What this world's ``vd`` is, in seconds: 0, the instantaneous image velocity
        ``J_gv(q) qd`` of the pinhole projection (``AgentConfig.vd_window``)."""
        return 0.0

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._steps * self.dt

    @property
    def steps(self) -> int:
        """Number of steps since the last reset."""
        return self._steps

    @property
    def q(self) -> Tensor:
        """True joint positions ``(*B, n)`` (a copy)."""
        return self._q.clone()

    @property
    def qd(self) -> Tensor:
        """True joint velocities ``(*B, n)`` (a copy)."""
        return self._qd.clone()

    def get_state(self) -> dict:
        """Everything needed to resume exactly: true state, time, held torque and camera sample,
        and the noise generator's state. Tensors are copies."""
        return {
            "q": self._q.clone(), "qd": self._qd.clone(), "tau": self._tau.clone(),
            "qdd": self._qdd.clone() if self._qdd is not None else torch.full_like(self._q, math.nan),
            "steps": self._steps, "dt": self.dt,
            "v_true": self._v_true.clone(), "vd_true": self._vd_true.clone(),
            "v": self._v.clone(), "vd": self._vd.clone(), "cam_visible": self._cam_visible.clone(),
            "generator": self.generator.get_state(),
        }

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`get_state` dict (same batch shape, ``n`` and ``dt``)."""
        need = ("q", "qd", "qdd", "tau", "steps", "dt", "v_true", "vd_true", "v", "vd", "cam_visible", "generator")
        missing = [k for k in need if k not in state]
        if missing:
            raise ValueError(f"state dict is missing keys {missing}")
        if float(state["dt"]) != self.dt:
            raise ValueError(f"state was saved with dt={state['dt']}, this simulator has dt={self.dt}")
        full, pix = self.batch_shape + (self.n,), self.batch_shape + (2,)
        for k, shape in (("q", full), ("qd", full), ("qdd", full), ("tau", full), ("v_true", pix),
                         ("vd_true", pix), ("v", pix), ("vd", pix), ("cam_visible", self.batch_shape)):
            if tuple(state[k].shape) != shape:
                raise ValueError(f"state[{k!r}] has shape {tuple(state[k].shape)}, expected {shape}")
        as_t = lambda k: state[k].detach().to(dtype=self.dtype, device=self.device).clone()  # noqa: E731
        self._q, self._qd, self._tau = as_t("q"), as_t("qd"), as_t("tau")
        self._qdd = as_t("qdd") if self.true_acceleration else None
        self._v_true, self._vd_true, self._v, self._vd = as_t("v_true"), as_t("vd_true"), as_t("v"), as_t("vd")
        self._cam_visible = state["cam_visible"].to(dtype=torch.bool, device=self.device).clone()
        self._steps = int(state["steps"])
        self.generator.set_state(state["generator"])

    # ------------------------------------------------------------------ internals
    def _joint_name(self, j: int) -> str:
        names = getattr(self.arm, "joint_names", None)
        return f"{j} ({names[j]!r})" if names is not None and j < len(names) else str(j)

    def _check_tau(self, tau) -> Tensor:
        if not isinstance(tau, Tensor):
            if isinstance(tau, (int, float, list, tuple)):
                tau = torch.as_tensor(tau, dtype=self.dtype, device=self.device)
            else:
                raise TypeError(f"tau must be a torch.Tensor, got {type(tau).__name__}")
        full = self.batch_shape + (self.n,)
        if tau.shape != full:
            try:
                ok = torch.broadcast_shapes(tau.shape, full) == full
            except RuntimeError:
                ok = False
            if not ok:
                raise ValueError(f"tau has shape {tuple(tau.shape)}, expected (*batch_shape, n) = {full}")
            tau = tau.expand(full)
        if tau.dtype != self.dtype or tau.device != self.device:
            tau = tau.to(dtype=self.dtype, device=self.device)
        finite = torch.isfinite(tau)
        if not bool(finite.all()):
            idx = tuple(int(i) for i in (~finite).nonzero()[0])
            raise ValueError(
                f"tau contains NaN/inf (first at index {idx}, joint {self._joint_name(idx[-1])}); "
                "the simulator state was left untouched")
        return tau.detach()

    def _integrate(self, q: Tensor, qd: Tensor, tau: Tensor) -> tuple[Tensor, Tensor]:
        f = self.arm.forward_dynamics
        dt = self.dt
        if self.integrator == "semi_implicit_euler":
            qd1 = qd + dt * f(q, qd, tau)
            return q + dt * qd1, qd1
        # RK4 on x = (q, qd), x' = (qd, f(q, qd, tau))
        a1 = f(q, qd, tau)
        q2, qd2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
        a2 = f(q2, qd2, tau)
        q3, qd3 = q + 0.5 * dt * qd2, qd + 0.5 * dt * a2
        a3 = f(q3, qd3, tau)
        q4, qd4 = q + dt * qd3, qd + dt * a3
        a4 = f(q4, qd4, tau)
        q_new = q + (dt / 6.0) * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4)
        qd_new = qd + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return q_new, qd_new

    def _apply_joint_limits(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor]:
        """Inelastic end stop: clamp ``q`` into ``[lower, upper]``; zero the outward velocity."""
        low, high = q < self.q_lower, q > self.q_upper
        q = torch.clamp(q, self.q_lower, self.q_upper)
        qd = torch.where(low, qd.clamp(min=0.0), torch.where(high, qd.clamp(max=0.0), qd))
        return q, qd

    def _sample_camera(self, q: Tensor, qd: Tensor) -> None:
        if self.camera is None:
            return
        v, vis = self.camera.ee_pixels(self.arm, q)
        vd = self.camera.ee_pixel_velocity(self.arm, q, qd)
        v, vd = v.detach(), vd.detach()
        # a projection must never be NaN; if it is, treat the sample as invisible and hold zeros
        ok = torch.isfinite(v).all(-1) & torch.isfinite(vd).all(-1)
        self._v_true = torch.where(ok[..., None], v, torch.zeros_like(v))
        self._vd_true = torch.where(ok[..., None], vd, torch.zeros_like(vd))
        self._cam_visible = vis.to(torch.bool) & ok
        self._v = self._noisy(self._v_true, self.noise.v)
        self._vd = self._noisy(self._vd_true, self.noise.vd)

    def _noisy(self, x: Tensor, std: float) -> Tensor:
        if std != 0.0:
            x = x + std * torch.randn(x.shape, generator=self.generator, dtype=x.dtype, device=x.device)
        rate = self.noise.glitch_rate
        if rate > 0.0:
            hit = torch.rand(x.shape, generator=self.generator, dtype=x.dtype, device=x.device) < rate
            x = torch.where(hit, x * self.noise.glitch_scale, x)
        return x

    def _observe(self, camera_sampled: bool) -> Observation:
        q, qd = self._q, self._qd
        visible = self._cam_visible if camera_sampled else torch.zeros_like(self._cam_visible)
        return Observation(
            q=self._noisy(q, self.noise.q), qd=self._noisy(qd, self.noise.qd),
            v=self._v, vd=self._vd, visible=visible, t=self.t, qdd_true=self._qdd,
            q_true=q, qd_true=qd, v_true=self._v_true, vd_true=self._vd_true, tau=self._tau,
        )
