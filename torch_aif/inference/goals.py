"""Goals as terms of the free energy (DESIGN.md section 5).

A goal is one more Gaussian term of ``F``, so it composes with the sensory and dynamics terms, is
differentiated by the same autograd call, and can be swapped during a run (``agent.set_goal``).
Two target spaces and two forms are provided:

* :class:`JointGoal` (``q*``, come to rest there) and :class:`ImageGoal` (``v*``, the pixel the
  end-effector should reach, through ``g_v``).
* ``form="attractor"`` (the default): a second-order attractor prior on the acceleration belief,

      F_goal = 1/2 P_att |mu2 - (Kp dir(mu) - Kd mu1)|^2,

  with ``dir = q* - mu`` (joint goal) or ``dir = J^T (J J^T + lambda I)^-1 (v* - g_v(mu))``
  (image goal; ``J = d g_v / d mu`` by autograd, a damped pseudo-inverse; on a redundant arm,
  ``n > d_v``, plus the null-space pull ``g_null (I - J^+ J) (q_rest - mu)`` toward a rest posture
  when one is given, see :class:`ImageGoal`). The belief then
  *expects* a critically-damped-like motion toward the goal, and the direct action path (the
  Gauss-Newton step through ``h``) turns that expected acceleration into torque. This is the form
  that reaches goals when the dynamics term ``h`` is part of ``F``.
* ``form="static"``: the paper's reading, a static prior on the angle belief,
  ``F_goal = 1/2 P* |mu - q*|^2`` (joint) or ``1/2 P* |v* - g_v(mu)|^2`` (image). It is kept to
  measure against: with an accurate ``h`` in ``F`` the belief predicts the passive motion under the
  current torque, so this prior mostly fights the dynamics term (DESIGN.md section 5); it works
  with the sensory action path when the ``h`` term is switched off.

Targets are tensors broadcastable to the batch: ``q* (..., n)``, ``v* (..., d_v)``.
"""
from __future__ import annotations

from typing import Optional

import torch

from .epoch import CountsChanges
from .free_energy import Belief, model_jacobian
from .linalg import spd_solve

Tensor = torch.Tensor

GOAL_FORMS = ("attractor", "static")


def damped_pseudo_inverse_direction(J: Tensor, err: Tensor, damping: float,
                                    weights: Optional[Tensor] = None) -> Tensor:
    """``W J^T (J W J^T + lambda I)^-1 err``: ``J (..., m, n)``, ``err (..., m)`` -> ``(..., n)``.

    ``lambda = damping * trace(J W J^T) / m`` (relative, so the damping means the same for a
    pixel-scale or metre-scale ``g_v``) plus a tiny absolute floor against a zero Jacobian.
    ``weights`` (``w (..., n)`` in ``(0, 1]``, ``W = diag(w)``; None = all 1, the plain damped
    pseudo-inverse): the weighted least-norm solution, ``min sum_j dq_j^2 / w_j``, so a joint
    with a small weight barely moves for the task (:meth:`ImageGoal.limit_weights`).
    """
    m = J.shape[-2]
    Jw = J if weights is None else J * weights.unsqueeze(-2)               # J W
    JJt = Jw @ J.transpose(-1, -2)                                          # (..., m, m)
    lam = damping * JJt.diagonal(dim1=-2, dim2=-1).sum(-1) / m + 1e-12      # (...)
    eye = torch.eye(m, dtype=J.dtype, device=J.device)
    w = spd_solve(JJt + lam[..., None, None] * eye, err)                  # (..., m)
    return (Jw.transpose(-1, -2) @ w.unsqueeze(-1)).squeeze(-1)


def _caps(name: str, values) -> Optional[tuple]:
    """A per-joint cap as a tuple of floats (``None`` = none), each > 0 (``inf`` = that joint uncapped)."""
    if values is None:
        return None
    vals = tuple(float(x) for x in values)
    if len(vals) == 0 or not all(x > 0 for x in vals):
        raise ValueError(f"goal {name} must be None or a non-empty list of numbers > 0 (inf = no cap), "
                         f"got {list(values)}")
    return vals


def attractor_acceleration(direction: Tensor, mu1: Tensor, kp: float, kd: float,
                           max_speed: Optional[tuple] = None, max_accel: Optional[tuple] = None) -> Tensor:
    """The attractor's desired acceleration ``(..., n)``.

    Uncapped: ``Kp dir - Kd mu1``. With ``max_speed`` (``v_max (n,)`` [rad/s], or one value for
    all joints), that is ``Kd (v_ref - mu1)`` with the reference velocity ``v_ref = Kp/Kd dir``,
    and the joints where ``|v_ref| > v_max`` get ``Kd (+-v_max - mu1)`` instead: far from the goal
    a cruise at ``v_max`` rather than a demanded speed that grows with the distance; below the cap
    the value is the uncapped one bit for bit. With ``max_accel`` (``a_max (n,)``
    [rad/s^2]) the result is clamped to ``+-a_max``. Why: an arm cannot follow an attractor that
    asks for more speed or acceleration than its joints and effort limits allow; the belief then
    runs ahead of the arm, held back only by the sensory terms, which noisy-sensor precisions
    (and Huber energies) make weak (issue 10: the UR5 and the Panda under ``agent=noisy``).
    """
    desired = kp * direction - kd * mu1
    if max_speed is not None:
        v_max = mu1.new_tensor(max_speed)
        v_ref = direction * (kp / kd)
        capped = kd * (torch.maximum(torch.minimum(v_ref, v_max), -v_max) - mu1)
        desired = torch.where(v_ref.abs() > v_max, capped, desired)     # below the cap: bit for bit
    if max_accel is not None:
        a_max = mu1.new_tensor(max_accel)
        desired = torch.maximum(torch.minimum(desired, a_max), -a_max)
    return desired


class _Goal(CountsChanges):
    """Base of goal terms: ``energy(belief, g_v, jvp_mode) -> (...)``.

    ``max_speed``, ``max_accel``: optional per-joint caps of the attractor form
    (:func:`attractor_acceleration`); ``None`` = uncapped (the paper's attractor)."""

    space = "none"

    def __init__(self, target: Tensor, form: str = "attractor", precision: float = 0.01,
                 kp: float = 25.0, kd: float = 10.0, name: str = "goal",
                 max_speed=None, max_accel=None):
        if form not in GOAL_FORMS:
            raise ValueError(f"goal form must be one of {GOAL_FORMS}, got {form!r}")
        if not torch.is_tensor(target):
            raise TypeError(f"goal target must be a torch.Tensor, got {type(target).__name__}")
        if not target.is_floating_point() or not bool(torch.isfinite(target).all()):
            raise ValueError("goal target must be a finite floating-point tensor")
        for k, val in (("precision", precision), ("kp", kp), ("kd", kd)):
            if not (float(val) > 0):
                raise ValueError(f"goal {k} must be > 0, got {val}")
        self.target = target
        self.form = form
        self.precision = float(precision)
        self.kp = float(kp)
        self.kd = float(kd)
        self.name = name
        self.max_speed = _caps("max_speed", max_speed)
        self.max_accel = _caps("max_accel", max_accel)

    def direction(self, mu: Tensor, g_v, jvp_mode: str) -> Tensor:
        raise NotImplementedError

    def error(self, belief: Belief, g_v, jvp_mode: str = "reverse") -> Tensor:
        """The goal's prediction error ``e (..., n)`` (attractor) or ``(..., n | d_v)`` (static):
        the term is ``1/2 P |e|^2``."""
        mu, mu1, mu2 = belief
        if self.form == "attractor":
            desired = attractor_acceleration(self.direction(mu, g_v, jvp_mode), mu1, self.kp, self.kd,
                                             self.max_speed, self.max_accel)
            return mu2 - desired
        return self.static_error(mu, g_v)

    def energy(self, belief: Belief, g_v, jvp_mode: str = "reverse") -> Tensor:
        """The goal term ``(...)`` (see the module docstring for the two forms)."""
        e = self.error(belief, g_v, jvp_mode)
        return 0.5 * self.precision * (e * e).sum(-1)

    def residual(self, belief: Belief, g_v, jvp_mode: str = "reverse") -> Tensor:
        """The standardised error ``sqrt(P) e``, so that the term is ``1/2 |residual|^2``
        (what the Gauss-Newton curvature of ``updates.belief_curvature`` differentiates)."""
        return (self.precision ** 0.5) * self.error(belief, g_v, jvp_mode)

    def prepare(self, mu: Tensor) -> "_Goal":
        """Reset the goal's own state for a belief ``mu (..., n)`` (none here; see JointGoal)."""
        return self

    def integrate(self, dt: float, mu: Tensor) -> None:
        """Advance the goal's own state after an agent step (nothing here; see JointGoal)."""

    def to(self, like: Tensor) -> "_Goal":
        """Move the goal's tensors to ``like``'s dtype/device (in place; returns self)."""
        return self._set_tensors([t.to(dtype=like.dtype, device=like.device) for t in self.tensors()])

    #: the name of a second, optional tensor of the goal (JointGoal: its offset, ImageGoal: the rest posture)
    _second: Optional[str] = None

    def tensors(self) -> tuple:
        """The goal's tensor data, in a fixed order (what a compiled step takes as inputs): the
        target, then the optional second tensor when it is set."""
        extra = getattr(self, self._second) if self._second else None
        return (self.target,) if extra is None else (self.target, extra)

    def _set_tensors(self, ts) -> "_Goal":
        self.target = ts[0]
        if self._second:
            setattr(self, self._second, ts[1] if len(ts) > 1 else None)
        return self

    def with_tensors(self, ts) -> "_Goal":
        """A shallow copy of this goal holding the tensors ``ts`` (as ordered by :meth:`tensors`)."""
        import copy
        return copy.copy(self)._set_tensors(list(ts))

    def __repr__(self):
        return (f"{type(self).__name__}(target={tuple(self.target.shape)}, form={self.form!r}, "
                f"precision={self.precision}, kp={self.kp}, kd={self.kd}, name={self.name!r})")


class JointGoal(_Goal):
    """Reach joint angles ``q* (..., n)`` and come to rest there.

    attractor: ``1/2 P_att |mu2 - (Kp (q* + z - mu) - Kd mu1)|^2``; static: ``1/2 P* |mu - q*|^2``.

    Integral action (``ki > 0``, attractor form): at rest the attractor asks the action for
    ``h(a, mu, mu1) = mu2 = Kp (q* - mu)``, so a learned ``h`` whose acceleration at the goal is off
    by ``b`` leaves the arm at ``q* - q ~ b / Kp`` (a proportional controller; 0.3 rad/s^2 / 25 =
    0.012 rad, what learned models leave). The goal therefore carries a reference offset
    ``z (..., n)`` (a state of the goal, zero at :meth:`prepare`), moved after every agent step by
    :meth:`integrate`: ``z += dt ki (q* - mu)`` for the joints within ``band`` rad of their goal
    (integrator separation: the approach itself winds nothing up), clamped to ``+-limit`` rad (a
    larger bias is a model failure, not an offset to hide). At equilibrium ``mu = q*`` and
    ``Kp z = b``: the offset absorbs the model's bias. On a 1-D double integrator with the default
    gains (``Kp 25, Kd 10, ki 1 /s, band 0.15, limit 0.2``) and a 1 rad step, a bias of 0.3-2.5
    rad/s^2 leaves < 6e-4 rad after 5 s (0.012-0.1 without), an exact model 2.4e-4 rad (4e-10
    without), overshoot < 0.025 rad (a bias up to ``Kp band`` = 3.75 rad/s^2 is caught; with a
    band of 0.05 a bias of 2.5 rad/s^2 leaves its 0.1 rad error outside the band for good).
    """

    space = "joint"
    _second = "offset"

    def __init__(self, target, form="attractor", precision=0.01, kp=25.0, kd=10.0, name: str = "goal",
                 ki: float = 0.0, band: float = 0.15, limit: float = 0.2, max_speed=None, max_accel=None):
        super().__init__(target, form, precision, kp, kd, name, max_speed, max_accel)
        for k, val in (("ki", ki), ("band", band), ("limit", limit)):
            if not (float(val) >= 0) or float(val) == float("inf"):
                raise ValueError(f"joint goal {k} must be finite and >= 0, got {val}")
        self.ki, self.band, self.limit = float(ki), float(band), float(limit)
        self.offset: Optional[Tensor] = None

    @property
    def integrating(self) -> bool:
        return self.form == "attractor" and self.ki > 0 and self.limit > 0

    def prepare(self, mu: Tensor) -> "JointGoal":
        """Zero the offset ``z`` for a belief ``mu (..., n)`` (its batch shape, dtype, device)."""
        if self.integrating:
            shape = torch.broadcast_shapes(tuple(self.target.shape), tuple(mu.shape))
            self.offset = torch.zeros(shape, dtype=mu.dtype, device=mu.device)
        return self

    def integrate(self, dt: float, mu: Tensor) -> None:
        """``z += dt ki (q* - mu)`` where ``|q* - mu| < band``, clamped to ``+-limit`` (in place).

        Runs after every agent step, outside the compiled graph: few eager ops, all in place on
        tensors that need no grad (``mu`` is the committed belief)."""
        if self.offset is None:
            return
        e = self.target - mu
        step = torch.where(e.abs() < self.band, e, 0.0).mul_(dt * self.ki)
        self.offset.add_(step).clamp_(-self.limit, self.limit)

    def direction(self, mu, g_v, jvp_mode):
        return self.target - mu if self.offset is None else self.target + self.offset - mu

    def static_error(self, mu, g_v):
        return mu - self.target


class ImageGoal(_Goal):
    """Bring the end-effector's image ``g_v(mu)`` to the pixel ``v* (..., d_v)`` and stop.

    attractor: ``1/2 P_att |mu2 - (Kp dir - Kd mu1)|^2`` with ``dir = J^+ (v* - g_v(mu))``,
    ``J^+`` the damped pseudo-inverse of ``J = d g_v / d mu`` (autograd,
    :func:`damped_pseudo_inverse_direction`); static: ``1/2 P* |v* - g_v(mu)|^2``. Precisions of
    the static form are per pixel^2.

    The null space of a redundant arm (``n > d_v``: a 2-D pixel goal for 7 joints): ``J^+ e`` is
    the least-norm joint motion, so without a rest posture the belief (and with it the arm) only
    keeps its null-space coordinates where they are (``Kd mu1`` damps their velocity) and can
    drift onto a joint stop on the way. With ``rest`` (``q_rest (..., n)``) and ``null_gain > 0``,
    ``dir += null_gain (I - J^+ J)(q_rest - mu)``: the attractor also pulls the posture toward
    ``q_rest`` inside the null space (with the same ``Kp, Kd``: a second-order attractor of the
    posture that leaves the pixel error, to first order, alone). It applies only when
    ``n > d_v`` (a static, shape-based choice), so a non-redundant arm's goal is unchanged.

    Joint limits of a redundant arm (``limits = (q_lower, q_upper)``, sequences of ``n`` floats,
    and ``limit_margin > 0`` [rad]): the pseudo-inverse is weighted,
    ``w_j = clamp(d_j / limit_margin, 1e-3, 1)`` with ``d_j`` the belief's distance to joint
    ``j``'s nearer limit (:func:`damped_pseudo_inverse_direction`). The least-norm motion can drive
    a joint onto its stop, where it stays, and the pixel error with it (the Panda, analytic
    models: 2 of 10 image goals, 3.0 and 13.7 px, the elbow at its limit). With the weight a
    joint inside the margin leaves the task to the others, and the null-space pull (which then
    holds it) takes it back toward the rest posture. Beyond the margin of every limit the weights
    are 1 and the direction is the unweighted one bit for bit; off (``limit_margin = 0``) by default.
    """

    space = "image"
    _second = "rest"

    def __init__(self, target, form="attractor", precision=0.01, kp=25.0, kd=10.0,
                 damping: float = 1e-3, name: str = "goal", rest: Optional[Tensor] = None,
                 null_gain: float = 0.0, max_speed=None, max_accel=None, limits=None,
                 limit_margin: float = 0.0):
        super().__init__(target, form, precision, kp, kd, name, max_speed, max_accel)
        if not (float(limit_margin) >= 0) or float(limit_margin) == float("inf"):
            raise ValueError(f"image goal limit_margin must be finite and >= 0, got {limit_margin}")
        if limits is not None:          # sequences or 1-D tensors: kept as exact Python floats
            lo, hi = (tuple(float(x) for x in side) for side in limits)
            if len(lo) != len(hi) or not all(a < b for a, b in zip(lo, hi)):
                raise ValueError("image goal limits must be (q_lower, q_upper) of equal length with "
                                 f"lower < upper, got {limits}")
            limits = (lo, hi)
        self.limits = limits
        self.limit_margin = float(limit_margin)
        if not (float(damping) >= 0):
            raise ValueError(f"image goal damping must be >= 0, got {damping}")
        if not (float(null_gain) >= 0):
            raise ValueError(f"image goal null_gain must be >= 0, got {null_gain}")
        if rest is not None and (not torch.is_tensor(rest) or not rest.is_floating_point()
                                 or not bool(torch.isfinite(rest).all())):
            raise ValueError("image goal rest posture must be a finite floating-point tensor (..., n)")
        self.damping = float(damping)
        self.rest = rest
        self.null_gain = float(null_gain)

    def limit_weights(self, mu: Tensor) -> Optional[Tensor]:
        """``w (..., n)``: ``clamp(d_j / limit_margin, 1e-3, 1)``, ``d_j`` the distance of ``mu_j``
        to its nearer limit; None when off (no limits or ``limit_margin = 0``)."""
        if self.limits is None or self.limit_margin <= 0:
            return None
        if len(self.limits[0]) != mu.shape[-1]:
            raise ValueError(f"image goal limits have {len(self.limits[0])} joints, the belief {mu.shape[-1]}")
        lo, hi = mu.new_tensor(self.limits[0]), mu.new_tensor(self.limits[1])
        d = torch.minimum(mu - lo, hi - mu)
        return torch.clamp(d / self.limit_margin, min=1e-3, max=1.0)

    def direction(self, mu, g_v, jvp_mode):
        v, J = model_jacobian(g_v, mu, jvp_mode)           # (..., d_v), (..., d_v, n)
        redundant = J.shape[-1] > J.shape[-2]
        w = self.limit_weights(mu) if redundant else None
        d = damped_pseudo_inverse_direction(J, self.target - v, self.damping, w)
        if self.rest is not None and self.null_gain > 0 and redundant:
            r = self.rest - mu                                             # (..., n)
            Jr = (J @ r.unsqueeze(-1)).squeeze(-1)                         # (..., d_v)
            d = d + self.null_gain * (r - damped_pseudo_inverse_direction(J, Jr, self.damping, w))
        return d

    def static_error(self, mu, g_v):
        return self.target - g_v(mu)


def make_goal(space: str, target: Tensor, form: str, precision: float, kp: float, kd: float,
              damping: float = 1e-3, name: str = "goal", rest: Optional[Tensor] = None,
              null_gain: float = 0.0, integral: Optional[dict] = None, max_speed=None,
              max_accel=None, limits=None, limit_margin: float = 0.0) -> Optional[_Goal]:
    """Factory: ``space in ("joint", "image")``; ``integral``: ``ki, band, limit`` of a joint goal;
    ``max_speed``, ``max_accel``: the attractor's per-joint caps."""
    if space == "joint":
        return JointGoal(target, form, precision, kp, kd, name, **(integral or {}),
                         max_speed=max_speed, max_accel=max_accel)
    if space == "image":
        return ImageGoal(target, form, precision, kp, kd, damping, name, rest, null_gain,
                         max_speed=max_speed, max_accel=max_accel, limits=limits,
                         limit_margin=limit_margin)
    raise ValueError(f"goal space must be 'joint' or 'image', got {space!r}")
