"""Matsuoka exploration options scaled from the body: one rule, one default, every arm.

:data:`torch_aif.sim.DEFAULT_ARM_EXPLORATION` holds numbers in N m tuned by a sweep on the default
2-DOF arm. On another body they are wrong in size (a weaker or heavier arm barely moves, a
lighter one slams into its stops) and in length (2 entries for 2 joints). :func:`scaled_exploration`
derives the same kind of options, per joint, from what the URDF says about the body: joint
ranges, effort limits, the joint-space inertia ``M(q)`` and the gravity torques ``G(q)`` sampled
over the joint ranges. The oscillator stays model-free at run time (a signal generator plus an
encoder-only spring, see :mod:`torch_aif.sim.matsuoka`); the body model only sets its constants,
once, before exploring. The learners still learn ``g_v`` and ``h`` from the data.

Scheme (as in :data:`DEFAULT_ARM_EXPLORATION`): torque = ``gain (y1 - y2) + bias(t) +
kp (center - q) - kd qd``, i.e. a spring about ``center`` whose equilibrium the oscillator swings
by ``gain (y1 - y2) / kp``; amplitude (``mod_depth``) and offset (``bias_mod``) are modulated slowly
to fill the interior of the range.

THE RULE, per joint ``j`` of ``n`` (``S``: ``samples`` configurations drawn uniformly in the
explored box; ``I_j = mean_S M_jj``; ``|M|_jk = mean_S |M_jk|``; ``beta_j`` the URDF damping)

1. Window ``[lo_j, hi_j]`` (:func:`exploration_ranges`): the URDF limits; a continuous joint gets
   ``[-pi, pi]``; a window wider than ``max_span`` (``2 pi``; the UR5's ``+-2 pi``) is cut to
   ``max_span`` about its middle: ``q`` and ``q + 2 pi`` are one pose, one turn is what a learned
   model needs. ``center_j`` = middle, ``r_j`` = half-range.
2. Feed-forward ``bias_j = gravity_bias * mean_S G_j`` (1.0: the whole mean gravity load; the
   hand-tuned shoulder bias -4.5 N m is of this kind); the residual ``Gres_j = max_S |G_j - bias_j|``
   is the spring's to carry; the budget for motion is ``T_j = max(effort_j - Gres_j, 0.2 effort_j)``.
3. Excursions, as fractions of ``r_j``: the fast swing ``swing`` at the mean modulation,
   ``A_j = (1 + mod_depth) swing r_j`` at its peak, the slow offset ``offset``: peak
   ``(1.5 * 0.57 + 0.25) r = 1.1 r`` for the defaults, which the stops, the lag and the gravity
   sag trim. The time spent near *some* stop adds up over the joints that have stops (``n_stops``:
   windows that end on a finite limit): beyond ``stops_ref = 3`` of them ``swing`` and ``offset``
   shrink by ``(stops_ref / n_stops)**0.235`` (the Panda's 7: x0.82; the UR5, whose windows are cut
   inside its limits, has 1).
4. Tempo: default frequencies ``w0_j = 2 pi / (P tau0_j)``, ``tau0_j = 0.1 golden**(j / (n-1))`` s
   (the default arm's two time constants; for any ``n`` spread over the same interval with
   irrational ratios), ``P = 7.56`` (period / ``tau_r`` of the half-centre at b = 2.5, w = 2,
   tau_a = 2 tau_r; measured). Swinging ``A`` at ``w`` takes a torque ``~ I w**2 A`` whatever the
   spring, so ``w_j = min(w0_j, sqrt(effort_fraction T_j / (I_j A_j)))``; and since a light joint
   also feels the others' swing, ``load_j = sum_k |M|_jk w_k**2 A_k``, the whole arm slows by
   ``min(1, min_j sqrt(effort_fraction T_j / load_j))`` (a heavy shoulder shakes a 28 N m wrist:
   the UR5 and the Panda run ~2x slower). ``effort_fraction = 1.5`` (an in-phase worst case; the
   simulator clips the torque). ``tau_r_j = 2 pi / (P w_j)``, ``tau_a_j = 2 tau_r_j``.
5. Stiffness ``kp_j = max(I_j (w_j / rho)**2, (Gres_j + C_j) / (sag r_j))``, at most
   ``effort_j / (sag r_j)``, with ``C_j = coupling_gain sum_{k != j} |M|_jk w_k**2 A_k`` the
   inertial push of the other joints: the spring's natural frequency is ``1 / rho`` (1 / 1.4) of
   the drive (driven above resonance, as the hand-tuned shoulder, ``kp = 6``), but stiff enough
   that gravity and the others' push sag the joint by at most ``sag = 0.25`` of its half-range.
6. Damping ``kd_j = max(0, 2 zeta sqrt(kp_j I_j) - beta_j)``, ``zeta = 0.3``.
7. Gain: the joint follows the virtual equilibrium through a 2nd-order filter,
   ``|H| = 1 / sqrt((1 - p**2)**2 + (2 zeta p)**2)``, ``p = w_j / sqrt(kp_j / I_j)``; ``y1 - y2``
   peaks at ``Y = 0.46`` for ``u = 1`` (measured), so ``gain_j = swing r_j kp_j / (Y |H|)``, at most
   ``r_j kp_j / Y`` (a virtual equilibrium beyond the range is useless).
8. Offset modulation ``bias_mod_j = offset r_j kp_j`` (slow: ``|H| ~ 1``), at most
   ``effort_j - |bias_j|``; periods ``mod_period_j = 13 (17/13)**(j/(n-1))`` s and
   ``bias_mod_period_j = 23 (29/23)**(j/(n-1))`` s (the default arm's for ``n = 2``).

Torque limits: ``|bias| + |bias_mod| <= effort``; the oscillator term ``gain Y`` and the spring
may each exceed the effort limit where the spring is stiff, since they cancel while the joint
follows; what the arm gets is their sum, clipped to ``+-effort`` by the :class:`Simulator` (and
by a real drive).

For the default arm (``n_stops = 2``): ``gain [12.4, 15.9], bias [-3.03, -0.02], kp [11.3, 10.4],
kd [0.70, 0.20], bias_mod [4.2, 3.4]``, ``tau_r [0.1, 0.162]`` (hand-tuned: ``[12, 4.5], [-4.5, 0],
[6, 2], [0.5, 0.2], [1.5, 0.5]``): the shoulder's virtual swing ``gain Y / kp`` is nearly the
hand-tuned one, the elbow is stiffer (it carries the shoulder's push) with a gain to match. The
measured coverage (60 s at 1 ms, mean of 4 arms): grid 96.5 % vs 87 % hand-tuned, 2.5 % vs 5.5 %
of the time within 0.05 rad of a limit. Other bodies (same 60 s): the 3-DOF skew arm 84 % of the
pair grids / 0.9 % near a limit, the Panda 83 % / 3.9 %, the UR5 96 % / 0.4 % (its windows cut to one
turn; 24 % of the time some joint is outside that window), the default arm with +-2.6 rad and
8 / 3 N m 97.5 % / 4.0 % (hand-tuned: 50 %), planar2link 91 % / 0.9 % (hand-tuned: 20 %).
"""
from __future__ import annotations

import math

import torch

_GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0
#: Period of the half-centre in units of ``tau_r`` (b = 2.5, w = 2, tau_a = 2 tau_r; measured).
PERIOD_PER_TAU_R = 7.56
#: Peak of ``y1 - y2`` for ``u = 1`` (same parameters; measured).
OUTPUT_PEAK = 0.46
#: The speed governor's gains (``max_speed``): ``GOVERNOR_DT lambda_max(M^-1 K)`` is kept at or
#: below ``GOVERNOR_STABILITY`` (1: deadbeat; the explicit step's bound is 2; the step is 1 ms).
GOVERNOR_DT = 1e-3
GOVERNOR_STABILITY = 1.0


def exploration_ranges(arm, max_span: float = 2.0 * math.pi) -> tuple[torch.Tensor, torch.Tensor]:
    """The window ``(lo, hi)``, each ``(n,)`` float64, that :func:`scaled_exploration` explores.

    The URDF limits; an infinite limit (continuous joint) becomes ``-pi`` / ``pi``; a window wider
    than ``max_span`` is cut to ``max_span`` about its middle.
    """
    lo = arm.q_lower.detach().double().cpu()
    hi = arm.q_upper.detach().double().cpu()
    lo = torch.where(torch.isfinite(lo), lo, torch.full_like(lo, -math.pi))
    hi = torch.where(torch.isfinite(hi), hi, torch.full_like(hi, math.pi))
    mid, half = (lo + hi) / 2, ((hi - lo) / 2).clamp(max=max_span / 2)
    return mid - half, mid + half


def scaled_exploration(arm, seed: int = 0, *, swing: float = 0.57, offset: float = 0.25,
                       mod_depth: float = 0.5, zeta: float = 0.3, rho: float = 1.4, sag: float = 0.25,
                       gravity_bias: float = 1.0, coupling_gain: float = 1.0, effort_fraction: float = 1.5,
                       stops_ref: int = 3, stops_exponent: float = 0.235, tempo: float | None = None,
                       max_speed: float | None = None, samples: int = 256,
                       max_span: float = 2.0 * math.pi) -> dict:
    """:class:`MatsuokaOscillator` options (per-joint lists of length ``arm.n_dof``) for ``arm``.

    The rule and the meaning of every argument are in the module docstring; ``tempo`` (default
    None = 1) multiplies every frequency after the rule. ``max_speed`` (default None = off) adds
    the oscillator's speed governor at ``speed_limit_j = max_speed v_j`` (``v_j`` the URDF velocity
    limit; joints without one get none) with ``speed_gain_j = effort_j / (0.25 speed_limit_j)``
    (full effort at 25 % over the limit), all scaled down together until
    ``dt max_S lambda_max(M^-1 K) <= GOVERNOR_STABILITY`` (1; ``dt`` = 1 ms, ``K = diag(gain)``):
    at the stiffest sampled pose the explicit damper removes the excess speed in one step
    (deadbeat), half its stability bound (2). ``seed`` seeds the
    ``samples`` configurations over which ``M(q)`` and ``G(q)`` are averaged (not the
    oscillator: pass the oscillator its own ``seed``). Returns a dict with keys ``tau_r, tau_a,
    gain, bias, kp, kd, center, mod_depth, mod_period, bias_mod, bias_mod_period`` (and
    ``speed_limit, speed_gain`` with ``max_speed``); use it as
    ``MatsuokaOscillator(n, ..., **scaled_exploration(arm))`` (the spring is on, so call
    ``step(q, qd)``). Needs the arm's ``n_dof, q_lower, q_upper, effort_limit, damping,
    mass_matrix, gravity_torques``.
    """
    for name, v in (("swing", swing), ("offset", offset), ("zeta", zeta), ("rho", rho), ("sag", sag),
                    ("effort_fraction", effort_fraction), ("max_span", max_span)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a positive finite float, got {v!r}")
    if not 0.0 <= mod_depth < 1.0:
        raise ValueError(f"mod_depth must be in [0, 1), got {mod_depth!r}")
    for name, v in (("samples", samples), ("stops_ref", stops_ref)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    for name, v in (("gravity_bias", gravity_bias), ("coupling_gain", coupling_gain),
                    ("stops_exponent", stops_exponent)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{name} must be a finite float >= 0, got {v!r}")
    for name, v in (("tempo", tempo), ("max_speed", max_speed)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                              or not math.isfinite(v) or v <= 0):
            raise ValueError(f"{name} must be None or a positive finite float, got {v!r}")
    n = int(arm.n_dof)
    lo, hi = exploration_ranges(arm, max_span)
    center, r = (lo + hi) / 2, (hi - lo) / 2
    dtype, device = arm.q_lower.dtype, arm.q_lower.device
    gen = torch.Generator().manual_seed(int(seed))
    q = lo + (hi - lo) * torch.rand(samples, n, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        qa = q.to(dtype=dtype, device=device)
        M = arm.mass_matrix(qa).double().cpu()
        G = arm.gravity_torques(qa).double().cpu()
    inertia = torch.diagonal(M, dim1=-2, dim2=-1).mean(0)                       # (n,)
    effort = arm.effort_limit.detach().double().cpu()
    effort = torch.where(torch.isfinite(effort), effort, (G.abs().max(0).values * 4).clamp(min=1.0))
    beta = arm.damping.detach().double().cpu() if hasattr(arm, "damping") else torch.zeros(n, dtype=torch.float64)

    bias = (gravity_bias * G.mean(0)).clamp(-0.5 * effort, 0.5 * effort)
    g_res = (G - bias).abs().max(0).values
    budget = torch.maximum(effort - g_res, 0.2 * effort)
    # joints whose window ends on a finite limit (a stop); the time near "any" stop adds up over
    # them, so beyond stops_ref such joints every excursion shrinks by (stops_ref / n_stops)**exponent
    fin_lo = torch.isfinite(arm.q_lower.detach().double().cpu()) & (lo <= arm.q_lower.detach().double().cpu() + 1e-9)
    fin_hi = torch.isfinite(arm.q_upper.detach().double().cpu()) & (hi >= arm.q_upper.detach().double().cpu() - 1e-9)
    n_stops = int((fin_lo | fin_hi).sum())
    shrink = min(1.0, (stops_ref / max(n_stops, 1)) ** stops_exponent)
    swing, offset = swing * shrink, offset * shrink
    amp = (1.0 + mod_depth) * swing * r                                          # peak fast swing
    frac = torch.arange(n, dtype=torch.float64) / max(n - 1, 1)
    tau0 = 0.1 * _GOLDEN ** frac
    w0 = 2.0 * math.pi / (PERIOD_PER_TAU_R * tau0)
    w = torch.minimum(w0, torch.sqrt(effort_fraction * budget / (inertia * amp)))
    # inertial torque on joint j when every joint swings: sum_k |M_jk| w_k^2 A_k. Where a row
    # exceeds its budget (a light wrist shaken by a heavy shoulder), the whole arm slows down
    Mabs = M.abs().mean(0)
    load = (Mabs * (w ** 2 * amp)[None, :]).sum(-1)
    w = w * float(torch.clamp(torch.sqrt(effort_fraction * budget / load).min(), max=1.0))
    if tempo is not None:
        w = w * float(tempo)
    tau_r = 2.0 * math.pi / (PERIOD_PER_TAU_R * w)
    offdiag = Mabs * (1.0 - torch.eye(n, dtype=torch.float64))
    coupling = coupling_gain * (offdiag * (w ** 2 * amp)[None, :]).sum(-1)
    kp = torch.maximum(inertia * (w / rho) ** 2, (g_res + coupling) / (sag * r))
    kp = torch.minimum(kp, effort / (sag * r))
    kd = (2.0 * zeta * torch.sqrt(kp * inertia) - beta).clamp(min=0.0)
    wn = torch.sqrt(kp / inertia)
    p = w / wn
    H = 1.0 / torch.sqrt((1.0 - p ** 2) ** 2 + (2.0 * zeta * p) ** 2)
    gain = torch.minimum(swing * r * kp / (OUTPUT_PEAK * H), r * kp / OUTPUT_PEAK)
    bias_mod = torch.minimum(offset * r * kp, effort - bias.abs())
    mod_period = 13.0 * (17.0 / 13.0) ** frac
    bias_mod_period = 23.0 * (29.0 / 23.0) ** frac
    lst = lambda t: [float(x) for x in t]  # noqa: E731
    governor = {}
    if max_speed is not None:
        vlim = arm.velocity_limit.detach().double().cpu() * float(max_speed)
        lim = torch.isfinite(vlim) & (vlim > 0)
        vlim = torch.where(lim, vlim, torch.full_like(vlim, 1e6))      # no URDF limit: no governor (gain 0)
        sg = torch.where(lim, effort / (0.25 * vlim), torch.zeros_like(vlim))
        # the damper is explicit (the oscillator reads qd once per step): stable while
        # dt lambda_max(M^-1 K) < 2 at every pose; the coupled light links of a 7-joint arm make
        # that product far larger than a joint's own 1 / M_jj says, so bound it over the samples
        lam = torch.linalg.eigvals(torch.linalg.solve(M, torch.diag_embed(sg.expand(M.shape[:-1])))).real
        stiff = float(GOVERNOR_DT * lam.max())
        if stiff > GOVERNOR_STABILITY:
            sg = sg * (GOVERNOR_STABILITY / stiff)
        governor = dict(speed_limit=lst(vlim), speed_gain=lst(sg))
    return dict(**governor, tau_r=lst(tau_r), tau_a=lst(2.0 * tau_r), gain=lst(gain), bias=lst(bias), kp=lst(kp),
                kd=lst(kd), center=lst(center), mod_depth=float(mod_depth), mod_period=lst(mod_period),
                bias_mod=lst(bias_mod), bias_mod_period=lst(bias_mod_period))
