"""The active-inference agent: a pure step function and a small stateful facade.

``agent_step(state, sample, g_v, h, prec, goals, cfg, limit)`` is the whole control-loop step
(perception by Eq. 16, then action by Eqs. 20-21 and the direct Gauss-Newton path) as a pure
tensor function: no host syncs, no allocation of modules, Python branching only on the static
configuration. :class:`ActiveInferenceAgent` holds the state and calls it.

Divergence: every step computes a per-batch-element flag ``bad = F not finite or F > f_max or a
non-finite belief/action`` (with ``sensor_huber > 0``, ``f_max`` tests F without its sensory
terms: there a huge energy is a glitching reading); flagged elements are frozen (belief and action keep their last finite
values) and stay flagged (``agent.diverged (...)`` bool). With ``AgentConfig.divergence="raise"``
the agent checks the flags every ``check_every`` steps (one host sync each time) and raises
:class:`DivergenceError` naming the batch elements.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import List, NamedTuple, Optional, Sequence

import torch
from torch import nn

from .epoch import CountsChanges
from .free_energy import Belief, Precisions, SensorSample, as_sensor_sample
from .goals import GOAL_FORMS, ImageGoal, JointGoal, _Goal
from .updates import SCHEMES, belief_update, direct_action_step, saturate, sensory_action_gradient

Tensor = torch.Tensor


class DivergenceError(RuntimeError):
    """The belief or action of some batch elements diverged (F exploded or became non-finite)."""


@dataclass
class AgentConfig(CountsChanges):
    """Configuration of :class:`ActiveInferenceAgent` (plain dataclass: embeds in OmegaConf).

    Precisions ``p_*`` (inverse variances of paper Eq. 11; ``0`` turns a term off):
    ``p_q`` encoders [1/rad^2], ``p_qd`` encoder velocities [1/(rad/s)^2], ``p_v`` camera
    [1/px^2], ``p_vd`` optical flow [1/(px/s)^2], ``p_h`` dynamics model [1/(rad/s^2)^2].
    Per-joint precisions: pass a :class:`Precisions` to the agent.

    Defaults: the values of the feasibility study (DESIGN.md section 5) for noise-free sensors,
    checked unchanged on the default arm with the analytic models (no sweep was run): perception
    RMSE ``mu - q`` 2.4e-4 rad, 20/20 random joint goals within 0.01 rad and 10/10 image goals
    within 2 px in <= 1.5 s. :meth:`for_noise` is the study's preset for noisy sensors (0.01 rad,
    0.05 rad/s, 1 px): same reach results in <= 1.6 s. Additions of this implementation:
    ``gn_damping`` (relative Tikhonov damping of the Gauss-Newton step), ``scheme``.

    Belief update (Eq. 16): ``dt`` [s], ``n_iter`` sub-steps per sensor sample, ``scheme`` in
    ``predict_correct | euler | implicit`` (see ``updates.belief_update``; ``implicit``: the
    descent linearly implicit in the free energy's Gauss-Newton curvature, stable at any speed),
    rates ``k0, k1, k2`` per order (``k2`` large because the ``h`` term is stiff, DESIGN.md
    section 5). ``predict_jerk``: the prediction also moves ``mu2`` by the model's change of
    ``h`` along the predicted motion (``D mu2 = dh/dt`` instead of 0).

    Action: ``act`` (False = perception only; the agent then returns the applied torque),
    ``action_direct`` (damped Gauss-Newton step through ``h``, gain ``gn_gain``, relative damping
    ``gn_damping``), ``action_sensory`` in ``none | identity | forward`` (Eq. 21, gain ``k_a``;
    ``sensory_c`` is the ``c`` of ``ds/da = c I``; ``dt_a`` [s] the horizon of the one-step sensor
    prediction), ``torque_limit`` (per joint [N m], ``None`` = unlimited; anti-windup clamp).

    Goals (``goals.py``): ``goal_form`` in ``attractor | static``; attractor ``goal_precision``
    (``P_att``), ``goal_kp`` [1/s^2], ``goal_kd`` [1/s]; static ``static_goal_precision`` (``P*``,
    per rad^2 for joint goals, per px^2 for image goals); ``image_damping`` relative damping of the
    pseudo-inverse of ``J_gv``; ``image_null_gain`` the null-space pull toward a rest posture of an
    image goal on a redundant arm (``set_goal(v_star=..., rest=...)``; 1 = the joint attractor's
    dynamics in the null space; no effect without ``rest`` or when ``n <= d_v``);
    ``image_limit_margin`` [rad] (0 = off): on a redundant arm, with the joint limits given to
    ``set_goal(..., limits=...)``, joints within this distance of a limit are weighted down in the
    image goal's pseudo-inverse (:class:`ImageGoal`). Integral action
    of a joint goal (:class:`JointGoal`): ``goal_ki`` [1/s] (0 = off), ``goal_i_band`` [rad] (only
    joints that close to their goal integrate), ``goal_i_max`` [rad] (clamp of the offset): it
    removes the steady-state error ``b / goal_kp`` a biased learned ``h`` leaves. Caps of the
    attractor (``goals.attractor_acceleration``; ``None`` = uncapped, the default): ``goal_max_speed``
    per joint [rad/s] (the reference velocity ``Kp/Kd dir`` is clamped to it: a cruise at that speed
    far from the goal), ``goal_max_accel`` per joint [rad/s^2] (the desired acceleration is clamped
    to it). ``goal_speed_fraction`` / ``goal_accel_fraction`` (0 = off) let the experiments fill
    them from the body: that fraction of the URDF velocity limits / of the acceleration the effort
    limits leave after holding the arm (``experiments.build.agent_config``).

    Glitching sensors: ``sensor_huber`` (0 = off, the paper's quadratic energies): the sensory
    terms use the Huber energy with this threshold in standard deviations ``1/sqrt(P)``
    (``free_energy.gaussian_energy``), so a finite outlier of any size moves the belief no more
    than an error of ``sensor_huber`` standard deviations would; ``configs/agent/noisy.yaml``
    sets it.

    Camera velocity: ``vd_window`` [s] says what the camera's ``vd`` is: 0 (default, the paper's)
    the instantaneous image velocity ``J_gv(q) qd``; ``T > 0`` the difference of two frames ``T``
    apart, predicted by the same difference of ``g_v`` over the belief's extrapolation
    (``free_energy.visual_prediction``). ``None`` (the experiments' config) is filled from the
    world by ``experiments.build.agent_config`` (0 in the built-in simulator, the frame period in
    the MuJoCo world), and read as 0 by an agent given no world.

    Numerics: ``jvp`` in ``forward | reverse`` (see ``model_jvp``); ``divergence`` in
    ``flag | raise``, ``f_max`` threshold on F, ``check_every`` steps between checks when raising.
    """

    dt: float = 1e-3
    n_iter: int = 1
    scheme: str = "predict_correct"
    predict_jerk: bool = False
    k0: float = 1.0
    k1: float = 1.0
    k2: float = 2e4
    p_q: float = 400.0
    p_qd: float = 200.0
    p_v: float = 2e-3
    p_vd: float = 1e-3
    p_h: float = 0.02
    act: bool = True
    action_direct: bool = True
    gn_gain: float = 1e4
    gn_damping: float = 1e-4
    action_sensory: str = "none"
    k_a: float = 1.0
    sensory_c: float = 1.0
    dt_a: float = 0.05
    torque_limit: Optional[List[float]] = None
    goal_form: str = "attractor"
    goal_precision: float = 0.01
    goal_kp: float = 25.0
    goal_kd: float = 10.0
    static_goal_precision: float = 1.0
    goal_ki: float = 1.0
    goal_i_band: float = 0.15
    goal_i_max: float = 0.2
    goal_max_speed: Optional[List[float]] = None
    goal_max_accel: Optional[List[float]] = None
    goal_speed_fraction: float = 0.0
    goal_accel_fraction: float = 0.0
    image_damping: float = 1e-3
    image_null_gain: float = 1.0
    image_limit_margin: float = 0.0
    sensor_huber: float = 0.0
    vd_window: Optional[float] = 0.0
    jvp: str = "reverse"
    divergence: str = "flag"
    f_max: float = 1e10
    check_every: int = 100

    @classmethod
    def for_noise(cls, **overrides) -> "AgentConfig":
        """Preset for noisy sensors (about 0.01 rad, 0.05 rad/s, 1 px): lower sensor precisions,
        Huber sensory energies, and the goal's cruise at the URDF velocity limits
        (``goal_speed_fraction=1``: filled in by the experiments, which know the arm; give
        ``goal_max_speed`` when using the agent directly)."""
        base = dict(p_q=20.0, p_qd=20.0, p_v=3e-3, p_vd=2e-4, sensor_huber=1.0, goal_speed_fraction=1.0)
        base.update(overrides)
        return cls(**base)

    def check(self, prefix: str = "") -> "AgentConfig":
        """Validate ranges; raise ``ValueError`` naming ``prefix + field``. Returns self."""
        def bad(name, msg):
            raise ValueError(f"{prefix}{name}: {msg}, got {getattr(self, name)!r}")

        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            if f.type in ("float", float) and (isinstance(val, bool) or not isinstance(val, (int, float))):
                bad(f.name, "must be a number")
            if f.type in ("int", int) and (isinstance(val, bool) or not isinstance(val, int)):
                bad(f.name, "must be an integer")
            if f.type in ("bool", bool) and not isinstance(val, bool):
                bad(f.name, "must be a bool")
        for name in ("dt", "k0", "k1", "k2", "f_max"):
            if not (getattr(self, name) > 0):
                bad(name, "must be > 0")
        for name in ("p_q", "p_qd", "p_v", "p_vd", "p_h", "gn_gain", "gn_damping", "k_a",
                     "sensory_c", "dt_a", "image_damping", "image_null_gain", "image_limit_margin",
                     "goal_ki", "goal_i_band",
                     "goal_i_max", "sensor_huber", "goal_speed_fraction", "goal_accel_fraction"):
            v = getattr(self, name)
            if not (v >= 0) or v == float("inf"):
                bad(name, "must be finite and >= 0 (0 turns it off)")
        for name in ("goal_precision", "goal_kp", "goal_kd", "static_goal_precision"):
            if not (getattr(self, name) > 0):
                bad(name, "must be > 0")
        for name in ("n_iter", "check_every"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        if self.vd_window is not None and (
                isinstance(self.vd_window, bool) or not isinstance(self.vd_window, (int, float))
                or not (self.vd_window >= 0) or self.vd_window == float("inf")):
            bad("vd_window", "must be None or finite and >= 0 seconds")
        if self.action_sensory not in ("none", "identity", "forward"):
            bad("action_sensory", "must be 'none', 'identity' or 'forward'")
        if self.goal_form not in GOAL_FORMS:
            bad("goal_form", f"must be one of {GOAL_FORMS}")
        if self.predict_jerk and self.scheme == "euler":
            bad("predict_jerk", "needs scheme 'predict_correct' or 'implicit' (euler does not predict)")
        if self.scheme not in SCHEMES:
            bad("scheme", "must be one of " + ", ".join(repr(x) for x in SCHEMES))
        if self.jvp not in ("forward", "reverse"):
            bad("jvp", "must be 'forward' or 'reverse'")
        if self.divergence not in ("flag", "raise"):
            bad("divergence", "must be 'flag' or 'raise'")
        for name in PER_JOINT_LIMITS:
            lim = getattr(self, name)
            if lim is not None and (len(lim) == 0 or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 for x in lim)):
                bad(name, "must be None or a non-empty list of numbers > 0"
                    + ("" if name == "torque_limit" else " (inf = that joint uncapped)"))
        return self


_SENSORY = ("q", "qd", "v", "vd")
#: the AgentConfig fields that hold one value per joint (or one for all), None = no limit
PER_JOINT_LIMITS = ("torque_limit", "goal_max_speed", "goal_max_accel")


class AgentState(NamedTuple):
    """State of the agent's loop: belief ``mu, mu1, mu2 (..., n)``, action ``a (..., n)``,
    sticky divergence flag ``diverged (...)`` bool."""

    mu: Tensor
    mu1: Tensor
    mu2: Tensor
    a: Tensor
    diverged: Tensor


def agent_step(state: AgentState, sample: SensorSample, g_v, h, prec: dict, goals: Sequence,
               cfg: AgentConfig, limit: Optional[Tensor] = None,
               applied: Optional[Tensor] = None):
    """One control-loop step, pure: ``(state, sample) -> (new_state, F (...), terms)``.

    1. Perception (Eq. 16) over ``cfg.dt`` with the torque applied during it, ``applied`` (or
       ``state.a``, the agent's own last action) fed to ``h`` as efference copy.
    2. Action (if ``cfg.act``): ``a <- a + dt gn_gain delta_GN`` (direct path through ``h``)
       ``- dt k_a (ds/da)^T dF/ds`` (sensory path, Eq. 21), then saturation with anti-windup.
    3. Divergence flags; flagged elements keep their previous state.

    ``F``/``terms`` are the free energy of the belief before its (last) update against ``sample``.
    A non-finite entry of ``applied`` (a glitching torque sensor) is dropped the way a
    non-finite sensor value is: that joint's efference copy is the agent's own last action.
    """
    a_eff = state.a if applied is None else torch.where(torch.isfinite(applied), applied, state.a)
    vd_window = float(cfg.vd_window or 0.0)   # None (no world given) reads as 0
    belief, F, terms = belief_update(
        Belief(state.mu, state.mu1, state.mu2), a_eff, sample, g_v, h, prec,
        (cfg.k0, cfg.k1, cfg.k2), cfg.dt, cfg.n_iter, goals, cfg.jvp, scheme=cfg.scheme,
        huber=float(cfg.sensor_huber), vd_window=vd_window, predict_jerk=cfg.predict_jerk,
        previous_action=state.a)
    a = a_eff
    if cfg.act:
        if cfg.action_direct and cfg.gn_gain > 0 and prec.get("h") is not None:
            delta, _ = direct_action_step(belief, a_eff, h, prec["h"], cfg.gn_damping, cfg.jvp)
            a = a + cfg.dt * cfg.gn_gain * delta
        if cfg.action_sensory != "none" and cfg.k_a > 0:
            a = a - cfg.dt * cfg.k_a * sensory_action_gradient(
                belief, a_eff, sample, g_v, h, prec, cfg.action_sensory, cfg.sensory_c, cfg.dt_a,
                cfg.jvp, float(cfg.sensor_huber), vd_window)
        a = saturate(a, limit)
    finite = (torch.isfinite(belief.mu) & torch.isfinite(belief.mu1) & torch.isfinite(belief.mu2)
              & torch.isfinite(a)).all(-1)
    F_chk = F
    if cfg.sensor_huber > 0:
        # robust sensory terms: a huge value there is a glitching reading (whose pull on the
        # belief is bounded), not a diverging belief; f_max tests the other terms
        F_chk = torch.zeros_like(F)
        for name, e in terms.items():
            if name not in _SENSORY:
                F_chk = F_chk + e
    bad = ~torch.isfinite(F) | (F_chk > cfg.f_max) | ~finite
    diverged = state.diverged | bad
    keep = diverged.unsqueeze(-1)
    new = AgentState(torch.where(keep, state.mu, belief.mu),
                     torch.where(keep, state.mu1, belief.mu1),
                     torch.where(keep, state.mu2, belief.mu2),
                     torch.where(keep, state.a, a),
                     diverged)
    return new, F, terms


class ActiveInferenceAgent(nn.Module):
    """Perceives and acts by gradient descent on one free energy (paper Eqs. 11-21).

    Args:
        g_v: model ``(..., n) -> (..., d_v)`` of the end-effector pixel (any differentiable module).
        h: model ``cat([a, mu, mu1]) (..., 3n) -> (..., n)`` of the joint accelerations.
        config: :class:`AgentConfig` (validated with ``check()``).
        precisions: optional :class:`Precisions` overriding the config's scalar ``p_*``
            (use it for per-joint precisions or learnable ones).

    Usage::

        agent = ActiveInferenceAgent(g_v=g_v, h=h, config=AgentConfig(torque_limit=[5., 5.]))
        agent.reset(mu0)                      # mu0 (..., n): batch shape and dtype/device
        agent.set_goal(q_star=torch.tensor([0.1, -0.1]))
        for _ in range(steps):
            a = agent.step(obs)               # obs: q, qd, v, vd, visible -> a (..., n)
            obs = sim.step(a)
        agent.belief, agent.free_energy, agent.diverged
    """

    #: per-step bookkeeping attributes: plain Python values (never modules, parameters or
    #: buffers), so they bypass ``nn.Module.__setattr__``'s registration checks (~5 us each,
    #: a sizeable part of a compiled batch-1 step)
    _PLAIN_ATTRS = frozenset({"state", "_last_F", "_last_terms", "_steps"})

    def __setattr__(self, name, value):
        if name in self._PLAIN_ATTRS:
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def __init__(self, g_v: nn.Module, h: nn.Module, config: Optional[AgentConfig] = None,
                 precisions: Optional[Precisions] = None):
        super().__init__()
        self.config = (config if config is not None else AgentConfig()).check()
        if not callable(g_v) or not callable(h):
            raise TypeError("g_v and h must be callables (nn.Module)")
        self.g_v = g_v
        self.h = h
        c = self.config
        self.precisions = precisions if precisions is not None else Precisions(
            q=c.p_q, qd=c.p_qd, v=c.p_v, vd=c.p_vd, h=c.p_h)
        if not isinstance(self.precisions, Precisions):
            raise TypeError(f"precisions must be a Precisions module, got {type(self.precisions).__name__}")
        self.state: Optional[AgentState] = None
        self.goals: tuple = ()
        self._last_F: Optional[Tensor] = None
        self._last_terms: dict = {}
        self._limit: Optional[Tensor] = None
        self._steps = 0

    # --------------------------------------------------------------------- state
    def reset(self, mu0: Tensor, mu1: Optional[Tensor] = None, mu2: Optional[Tensor] = None,
              a0: Optional[Tensor] = None) -> None:
        """Start a run: belief ``mu0 (..., n)`` (``mu1, mu2, a0`` default to zeros).

        The batch shape, dtype and device of every later step follow ``mu0``. Goals are kept
        (re-cast to ``mu0``'s dtype/device); clear them with ``set_goal(None)``.
        """
        if not torch.is_tensor(mu0) or mu0.dim() == 0 or not mu0.is_floating_point():
            raise ValueError(f"mu0 must be a floating tensor of shape (..., n), got "
                             f"{tuple(mu0.shape) if torch.is_tensor(mu0) else type(mu0).__name__}")
        n = mu0.shape[-1]
        parts = []
        for name, x in (("mu1", mu1), ("mu2", mu2), ("a0", a0)):
            if x is None:
                x = torch.zeros_like(mu0)
            elif not torch.is_tensor(x) or x.shape != mu0.shape:
                raise ValueError(f"{name} must have mu0's shape {tuple(mu0.shape)}, got "
                                 f"{tuple(x.shape) if torch.is_tensor(x) else type(x).__name__}")
            parts.append(x.to(mu0).detach().clone())
        for mname, model in (("g_v", self.g_v), ("h", self.h)):
            for p in model.parameters() if isinstance(model, nn.Module) else ():
                if p.is_floating_point() and p.dtype != mu0.dtype:
                    raise TypeError(f"{mname} has {p.dtype} parameters but mu0 is {mu0.dtype}; "
                                    f"cast the model with .to({mu0.dtype})")
                break
        for name in PER_JOINT_LIMITS:
            lim = getattr(self.config, name)
            if lim is not None and len(lim) not in (1, n):
                raise ValueError(f"config.{name} has {len(lim)} entries, the arm has {n} joints")
        lim = self.config.torque_limit
        if lim is not None:
            self._limit = mu0.new_tensor(lim).expand(n).clone()
        else:
            self._limit = None
        self.state = AgentState(mu0.detach().clone(), *parts,
                                torch.zeros(mu0.shape[:-1], dtype=torch.bool, device=mu0.device))
        self.goals = tuple(g.to(mu0).prepare(mu0) for g in self.goals)
        self._last_F, self._last_terms, self._steps = None, {}, 0

    def _require_state(self) -> AgentState:
        if self.state is None:
            raise RuntimeError("call agent.reset(mu0) before step()")
        return self.state

    # --------------------------------------------------------------------- goals
    def set_goal(self, goal: Optional[_Goal] = None, *, q_star: Optional[Tensor] = None,
                 v_star: Optional[Tensor] = None, form: Optional[str] = None,
                 rest: Optional[Tensor] = None, limits=None) -> None:
        """Replace the goal (may be called at any time during a run).

        ``set_goal(q_star=...)`` a joint goal ``(..., n)``; ``set_goal(v_star=...)`` an image goal
        ``(..., d_v)``, both with the config's form and gains (``form`` overrides the config);
        ``rest (..., n)``: with an image goal on a redundant arm, the posture its null space is
        pulled toward (gain ``config.image_null_gain``, see :class:`ImageGoal`);
        ``limits = (q_lower, q_upper)`` (sequences of ``n`` floats): with an image goal, the joint
        limits its pseudo-inverse keeps away from (``config.image_limit_margin``);
        ``set_goal(goal_obj)`` any goal term; ``set_goal(None)`` clears the goals.
        """
        given = sum(x is not None for x in (goal, q_star, v_star))
        if given > 1:
            raise ValueError("set_goal: give one of goal, q_star, v_star")
        if rest is not None and v_star is None:
            raise ValueError("set_goal: rest goes with an image goal (v_star=...)")
        if limits is not None and v_star is None:
            raise ValueError("set_goal: limits go with an image goal (v_star=...)")
        c = self.config
        form = c.goal_form if form is None else form
        if form not in GOAL_FORMS:
            raise ValueError(f"set_goal: form must be one of {GOAL_FORMS}, got {form!r}")
        prec = c.goal_precision if form == "attractor" else c.static_goal_precision
        state = self.state
        if q_star is not None:
            q_star = torch.as_tensor(q_star)
            if state is not None:
                self._check_target("q_star", q_star, state.mu.shape[-1])
            goal = JointGoal(q_star, form, prec, c.goal_kp, c.goal_kd, ki=c.goal_ki, band=c.goal_i_band,
                             limit=c.goal_i_max, max_speed=c.goal_max_speed, max_accel=c.goal_max_accel)
        elif v_star is not None:
            v_star = torch.as_tensor(v_star)
            if state is not None:
                self._check_target("v_star", v_star, None)
            if rest is not None:
                rest = torch.as_tensor(rest)
                if state is not None:
                    self._check_target("rest", rest, state.mu.shape[-1])
            goal = ImageGoal(v_star, form, prec, c.goal_kp, c.goal_kd, c.image_damping,
                             rest=rest, null_gain=c.image_null_gain, max_speed=c.goal_max_speed,
                             max_accel=c.goal_max_accel, limits=limits, limit_margin=c.image_limit_margin)
        if goal is None:
            self.goals = ()
            return
        if not isinstance(goal, _Goal):
            raise TypeError(f"set_goal: goal must be a JointGoal/ImageGoal, got {type(goal).__name__}")
        if state is not None:
            goal.to(state.mu).prepare(state.mu)
        self.goals = (goal,)

    def _check_target(self, name, x, n):
        batch = tuple(self.state.mu.shape[:-1])
        if x.dim() == 0 or (n is not None and x.shape[-1] != n):
            raise ValueError(f"set_goal: {name} must have shape (..., {n or 'd_v'}), got {tuple(x.shape)}")
        try:
            out = torch.broadcast_shapes(tuple(x.shape[:-1]), batch)
        except RuntimeError:
            out = None
        if out != batch:
            raise ValueError(f"set_goal: {name} of shape {tuple(x.shape)} does not broadcast to the "
                             f"batch shape {batch}")

    # --------------------------------------------------------------------- step
    def step(self, observation, applied_action: Optional[Tensor] = None) -> Tensor:
        """Perceive ``observation`` and return the next action ``a (..., n)``.

        ``observation``: attributes or keys ``q, qd (..., n)``, ``v, vd (..., d_v)``,
        ``visible (...)`` (any may be missing/None). ``applied_action (..., n)``: the torque that
        was actually applied over the last interval (efference copy for ``h``) when it differs from
        the agent's own last action, e.g. exploration torques in a perception-only run or a
        saturated actuator. Non-finite sensor samples are dropped (per modality and batch element).
        """
        state = self._require_state()
        mu = state.mu
        sample = as_sensor_sample(observation, mu.shape[-1], mu.shape[:-1], mu)
        if applied_action is not None:
            self._check_applied_action(applied_action, mu)
            applied_action = applied_action.to(mu)
        prec = self.precisions.values(mu)
        with torch.no_grad():
            # torch.func computes the gradients it needs; no outer autograd graph is wanted here
            new, F, terms = agent_step(state, sample, self.g_v, self.h, prec, self.goals,
                                       self.config, self._limit, applied_action)
        return self._commit(new, F, terms)

    @staticmethod
    def _check_applied_action(applied_action, mu: Tensor) -> None:
        if not torch.is_tensor(applied_action) or applied_action.shape != mu.shape:
            raise ValueError(f"applied_action must have shape {tuple(mu.shape)}, got "
                             f"{tuple(applied_action.shape) if torch.is_tensor(applied_action) else type(applied_action).__name__}")

    def _commit(self, new: AgentState, F: Tensor, terms: dict) -> Tensor:
        """Store the result of one step (state, F breakdown, counter, divergence check); return ``a``."""
        self.state = new
        for g in self.goals:                      # the goals' own state (a joint goal's integral)
            g.integrate(self.config.dt, new.mu)
        self._last_F, self._last_terms = F, terms
        self._steps += 1
        if self.config.divergence == "raise" and self._steps % self.config.check_every == 0:
            self.check_divergence()
        return new.a

    def check_divergence(self) -> None:
        """Raise :class:`DivergenceError` if any batch element has diverged (one host sync)."""
        state = self._require_state()
        if bool(state.diverged.any()):
            idx = torch.nonzero(state.diverged).tolist()
            raise DivergenceError(
                f"belief diverged (F > {self.config.f_max:g} or non-finite) for batch elements "
                f"{idx[:10]}{' ...' if len(idx) > 10 else ''}; lower the rates k0/k1/k2 or the "
                f"precisions, or check the models g_v/h")

    # --------------------------------------------------------------------- read-outs
    @property
    def belief(self) -> Belief:
        """Current belief ``Belief(mu, mu1, mu2)``, each ``(..., n)``."""
        s = self._require_state()
        return Belief(s.mu, s.mu1, s.mu2)

    @property
    def action(self) -> Tensor:
        """Last action ``a (..., n)``."""
        return self._require_state().a

    @property
    def diverged(self) -> Tensor:
        """Sticky per-element divergence flag ``(...)`` bool."""
        return self._require_state().diverged

    @property
    def free_energy(self) -> dict:
        """Last step's free energy: ``{"total": F (...), <term name>: (...), ...}``."""
        if self._last_F is None:
            return {}
        return {"total": self._last_F, **self._last_terms}
