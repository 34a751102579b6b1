"""Belief (perception) and action updates: gradient descent on the free energy.

Pure tensor functions (no host syncs, no data-dependent Python branching; branching only on static
configuration), differentiated with ``torch.func`` so they also run under ``vmap`` / compile.

* :func:`belief_update` -- paper Eq. 16, ``mu~ <- mu~ + dt (D mu~ - K dF/dmu~)`` with
  ``D (mu, mu1, mu2) = (mu1, mu2, 0)`` and one rate per order ``K = (k0, k1, k2)``; its
  ``scheme="implicit"`` takes the descent part linearly implicit in the Gauss-Newton curvature of
  :func:`belief_curvature`.
* :func:`sensory_action_gradient` -- paper Eq. 21, ``(ds/da)^T dF/ds`` with ``dF/ds = P_k e_k``.
* :func:`direct_action_step` -- the dynamics path ``dF/da = -P_h (dh/da)^T e_h`` taken as a
  damped Gauss-Newton step (DESIGN.md section 5).
* :func:`saturate` -- torque limits with anti-windup.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch

from .free_energy import (Belief, SensorSample, free_energy_residuals, free_energy_terms,
                          h_and_action_jacobian, h_input, visual_prediction, vjp_rows)
from .linalg import spd_solve

Tensor = torch.Tensor


def _total(terms: dict, like: Tensor) -> Tensor:
    F = like.new_zeros(like.shape[:-1])
    for e in terms.values():
        F = F + e
    return F


def belief_gradient(belief: Belief, action: Tensor, sample: SensorSample, g_v, h, prec: dict,
                    goals: Sequence = (), jvp_mode: str = "reverse", huber: float = 0.0,
                    vd_window: float = 0.0):
    """``(dF/dmu~ as a Belief, F (...), terms)`` by one reverse-mode pass (``torch.func``).

    The batch elements are independent, so the gradient of ``sum(F)`` is the per-element gradient.

    A dynamics model that gives its input VJP with its value (``h.value_and_input_vjp``,
    :class:`~torch_aif.learners.base.KnownInputVJP`: the analytic ``h`` and the inertial learner)
    is evaluated once, outside the reverse pass, and the dynamics term's part through ``h`` is
    added from that product: with ``x = cat([a, mu, mu1])``, ``e_h = mu2 - h(x)`` and
    ``r = P_h e_h (..., n)``,

        dF_h/dmu = -(r^T dh/dx)[n:2n],   dF_h/dmu1 = -(r^T dh/dx)[2n:]

    (``dF_h/dmu2 = r`` stays the reverse pass's, ``h(x)`` a constant there). The same numbers as
    autograd through ``h`` (to rounding), without running the model's derivatives inside
    ``torch.func.grad`` (for the inertial learner on the Panda at batch 1 most of the step's
    time, ``bench/bench_agent.py --variants eager,eager_autograd_belief``). Every other model,
    and any call whose ``action``, ``mu``, ``mu1`` differ in shape, takes autograd's route.
    """
    mu, mu1, mu2 = belief
    known = getattr(h, "value_and_input_vjp", None) if prec.get("h") is not None else None
    if known is not None and not (action.shape == mu.shape == mu1.shape):
        known = None
    h_pred = vjp = None
    if known is not None:
        h_pred, vjp = known(h_input(action, mu, mu1))

    def total(b):
        terms = free_energy_terms(Belief(*b), action, sample, g_v, h, prec, goals, jvp_mode, huber,
                                  h_pred=h_pred, vd_window=vd_window)
        F = _total(terms, b[0])
        return F.sum(), (F, terms)

    grads, (F, terms) = torch.func.grad(total, has_aux=True)(tuple(belief))
    if vjp is None:
        return Belief(*grads), F, terms
    n = mu.shape[-1]
    gx = vjp(prec["h"] * (mu2 - h_pred))                                    # r^T dh/dx (..., 3n)
    return Belief(grads[0] - gx[..., n:2 * n], grads[1] - gx[..., 2 * n:], grads[2]), F, terms


SCHEMES = ("predict_correct", "euler", "implicit")

#: the sensory terms, whose Huber energies weight the Gauss-Newton curvature (IRLS weights)
_SENSORY = ("q", "qd", "v", "vd")


def belief_curvature(belief: Belief, action: Tensor, sample: SensorSample, g_v, h, prec: dict,
                     goals: Sequence = (), jvp_mode: str = "reverse", huber: float = 0.0,
                     vd_window: float = 0.0) -> Tensor:
    """Gauss-Newton curvature ``H (..., 3n, 3n)`` of ``F`` in the belief ``x = cat(mu, mu1, mu2)``.

    With the standardised errors ``z(x)`` of every term (:func:`free_energy_residuals`,
    ``F = 1/2 |z|^2`` for quadratic energies) and their Jacobian ``J_z = dz/dx (..., m, 3n)``
    (``m`` reverse-mode rows, :func:`torch.func.vmap` over the VJP),

        H = J_z^T W J_z,

    ``W = I`` for quadratic energies; with ``huber = c > 0`` a sensory row gets the Huber
    energy's IRLS weight ``w_i = min(1, c / |z_i|)`` (its curvature is 0 beyond ``c`` and the
    weight is the secant's). ``H`` is the Hessian of ``F`` where every residual is 0 (for
    example the true state with exact models and noise-free sensors) and positive semi-definite
    everywhere. Every term differentiates through its model by autograd here (a model's known
    VJP is not used). Shapes: ``belief`` ``(..., n)`` each.
    """
    mu = belief.mu
    n = mu.shape[-1]
    x = torch.cat(torch.broadcast_tensors(*belief), -1)

    def residuals(x):
        b = Belief(x[..., :n], x[..., n:2 * n], x[..., 2 * n:])
        zs = free_energy_residuals(b, action, sample, g_v, h, prec, goals, jvp_mode, vd_window)
        return torch.cat(list(zs.values()), -1), zs

    z, vjp_fn, zs = torch.func.vjp(residuals, x, has_aux=True)
    J = vjp_rows(vjp_fn, z)                                                 # (..., m, 3n)
    if huber > 0.0:
        w = [torch.clamp(huber / zk.abs().clamp_min(1e-30), max=1.0) if key in _SENSORY
             else torch.ones_like(zk) for key, zk in zs.items()]
        J = J * torch.cat(w, -1).sqrt().unsqueeze(-1)
    return J.transpose(-1, -2) @ J


def implicit_descent(g: Belief, H: Tensor, rates: tuple, dts: float) -> Belief:
    """The linearly implicit (Rosenbrock-Euler) step of the gradient flow ``x' = -K dF/dx``:

        (I + dt' K H) delta = -dt' K g,

    ``x = cat(mu, mu1, mu2)``, ``K = diag(k0, k1, k2)`` per order, ``g = dF/dx`` and ``H`` its
    Gauss-Newton curvature (:func:`belief_curvature`). Solved in the symmetric form
    ``delta = S y``, ``(I + dt' S H S) y = -dt' S g`` with ``S = K^(1/2)`` (SPD, a Cholesky
    solve). For ``dt' |K H| << 1`` it is the explicit step ``-dt' K g``; along a direction of
    large curvature it moves at most to the minimum of the local quadratic model, whatever the
    step, where the explicit step overshoots once ``dt' k lambda > 2``. Returns ``delta`` as a
    Belief of ``(..., n)`` parts.
    """
    n = g.mu.shape[-1]
    s = torch.cat([torch.full_like(g.mu, float(k) ** 0.5) for k in rates], -1)     # (..., 3n)
    gx = torch.cat(tuple(g), -1)
    eye = torch.eye(3 * n, dtype=H.dtype, device=H.device)
    A = eye + dts * (s.unsqueeze(-1) * H * s.unsqueeze(-2))
    d = s * spd_solve(A, -dts * s * gx)
    return Belief(d[..., :n], d[..., n:2 * n], d[..., 2 * n:])


def belief_update(belief: Belief, action: Tensor, sample: SensorSample, g_v, h, prec: dict,
                  rates: tuple, dt: float, n_iter: int = 1, goals: Sequence = (),
                  jvp_mode: str = "reverse", shift: bool = True, scheme: str = "predict_correct",
                  huber: float = 0.0, vd_window: float = 0.0, predict_jerk: bool = False,
                  previous_action: Optional[Tensor] = None):
    """Paper Eq. 16, ``mu~' = D mu~ - K dF/dmu~``, over ``dt`` in ``n_iter`` sub-steps of ``dt/n_iter``.

    ``scheme="predict_correct"`` (default): each sub-step first moves the belief along its own
    generalized motion, ``mu~ <- mu~ + dt' D mu~`` (to the time of the new sample), then descends
    the free energy evaluated there, ``mu~ <- mu~ - dt' K dF/dmu~``. ``scheme="euler"``: the
    explicit Euler step of Eq. 16, both parts evaluated at the old belief,

        mu  <- mu  + dt' (mu1 - k0 dF/dmu)
        mu1 <- mu1 + dt' (mu2 - k1 dF/dmu1)
        mu2 <- mu2 + dt' (    - k2 dF/dmu2).

    Why the default: the sample ``s_k`` is taken at the *end* of the interval, so explicit Euler
    compares it with a belief that is ``dt`` old and settles at a lag of about ``dt`` times the
    rate of change (measured on the default arm: RMSE ``mu - q`` ~3e-3 rad, ``mu1 - qd`` ~1.5e-2
    rad/s); predicting first removes that lag. Both are consistent discretizations of Eq. 16.

    ``scheme="implicit"``: the belief is first predicted to the sample's time in one move, to its
    own order (``mu += dt mu1 + dt^2/2 mu2``, ``mu1 += dt mu2``), not sub-step by sub-step: the
    sample is at the end of the interval, and comparing it with beliefs of earlier sub-steps is
    a lag of up to ``dt (n_iter - 1) / n_iter`` times the speed. Then ``n_iter`` descents of
    ``dt'`` each, taken linearly implicit,
    ``(I + dt' K H) delta = -dt' K dF/dmu~`` with ``H`` the Gauss-Newton curvature of
    ``F`` at the current belief (:func:`belief_curvature`, :func:`implicit_descent`). The
    explicit descent is stable only while ``dt' k lambda_max(H) < 2``, and the curvature of the
    ``h`` and ``vd`` terms in ``mu`` grows with the joint speeds (Coriolis terms, the image
    Jacobian's derivative): sized at rest, the rate is unstable at speed (the UR5 exploring at
    ~25 rad/s). The implicit step is stable at any curvature and equals the explicit one where
    the curvature is small; it costs one Jacobian of all standardised errors (``m`` reverse
    passes) and a ``3n x 3n`` Cholesky solve per sub-step.

    ``predict_jerk`` (``predict_correct`` and ``implicit``): the prediction moves ``mu2`` too, by
    the model's own change of acceleration along the predicted motion,
    ``mu2 <- mu2 + h(a, mu+, mu1+) - h(a_prev, mu, mu1)`` (``D mu2 = dh/dt`` instead of 0; ``mu2``'s
    offset from ``h``, which the goals and sensors set, is kept). ``a_prev`` (``previous_action``,
    default ``action``) is the torque the belief's ``mu2`` was consistent with before this
    interval: the agent passes its state's action (when perceiving, the last interval's efference
    copy, so the step of the torque is predicted too; when acting, the action it chose, which its
    Gauss-Newton step made ``h`` agree with ``mu2``). Without it the prediction holds
    ``mu2``, so after every sub-step ``e_h`` carries the arm's jerk times ``dt'``, and where
    ``dh/dmu`` is large (at speed) the cheapest way for the descent to remove it is to move
    ``mu`` away from the encoders (README, "the belief step at speed"). Two more evaluations of
    ``h`` per prediction (per sub-step with ``predict_correct``, once per step with ``implicit``).

    ``action`` is the torque applied over this interval (efference copy, fed to ``h``).
    All sub-steps see the same sensor sample. ``shift=False`` drops the ``D mu~`` term (pure
    gradient descent on ``F``, for static inference and tests). Returns ``(belief, F, terms)``
    with ``F`` and ``terms`` those of the last sub-step's evaluation (before its descent step).
    ``huber``: robust sensory energies (``free_energy.gaussian_energy``); ``vd_window``: what the
    camera's ``vd`` is (``free_energy.visual_prediction``). Shapes ``(..., n)``.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if predict_jerk and scheme == "euler":
        raise ValueError("predict_jerk needs a predicting scheme ('predict_correct' or 'implicit'), "
                         "got scheme='euler'")
    jerk = predict_jerk and shift and prec.get("h") is not None
    k0, k1, k2 = rates
    dts = dt / n_iter
    F, terms = None, None
    a_prev = action if previous_action is None else previous_action

    def predict(b: Belief, step: float, second_order: bool, a_base: Tensor) -> Belief:
        """``b`` moved along its own motion over ``step`` (``dt^2/2 mu2`` in ``mu`` too with
        ``second_order``), and ``mu2`` by the model's jerk from ``h(a_base, mu, mu1)``."""
        mu, mu1, mu2 = b
        mu_p = mu + step * mu1
        if second_order:
            mu_p = mu_p + (0.5 * step * step) * mu2
        mu1_p = mu1 + step * mu2
        if jerk:
            mu2 = mu2 + (h(h_input(action, mu_p, mu1_p)) - h(h_input(a_base, mu, mu1)))
        return Belief(mu_p, mu1_p, mu2)

    for i in range(n_iter):
        if shift and scheme == "predict_correct":
            belief = predict(belief, dts, False, a_prev if i == 0 else action)
        elif shift and scheme == "implicit" and i == 0:
            belief = predict(belief, dt, True, a_prev)      # to the sample's time in one move
        mu, mu1, mu2 = belief
        g, F, terms = belief_gradient(belief, action, sample, g_v, h, prec, goals, jvp_mode, huber,
                                      vd_window)
        if scheme == "implicit":
            H = belief_curvature(belief, action, sample, g_v, h, prec, goals, jvp_mode, huber,
                                 vd_window)
            d = implicit_descent(g, H, rates, dts)
            belief = Belief(mu + d.mu, mu1 + d.mu1, mu2 + d.mu2)
        elif shift and scheme == "euler":
            belief = Belief(mu + dts * (mu1 - k0 * g.mu), mu1 + dts * (mu2 - k1 * g.mu1),
                            mu2 - dts * k2 * g.mu2)
        else:
            belief = Belief(mu - dts * k0 * g.mu, mu1 - dts * k1 * g.mu1, mu2 - dts * k2 * g.mu2)
    return belief, F, terms


def sensory_action_gradient(belief: Belief, action: Tensor, sample: SensorSample, g_v, h,
                            prec: dict, mode: str, c: float = 1.0, dt_a: float = 0.05,
                            jvp_mode: str = "reverse", huber: float = 0.0,
                            vd_window: float = 0.0) -> Tensor:
    """Paper Eq. 21: ``(ds/da)^T dF/ds`` with ``dF/ds_k = P_k e_k``, ``e_k = s_k - prediction_k``.

    ``mode="identity"``: the simplification ``dq/da = dqd/da = c I`` of robot active-inference
    controllers (joint sensors only): ``c (P_q e_q + P_qd e_qd)``.
    ``mode="forward"``: ``ds/da`` by autograd through a one-step sensor prediction with the agent's
    own models, from the belief state over the horizon ``dt_a``:
    ``qd+ = mu1 + dt_a h(a, mu, mu1)``, ``q+ = mu + dt_a qd+``, ``v+ = g_v(q+)``,
    ``vd+ = J_gv(q+) qd+`` (one VJP; with ``vd_window = T > 0`` the backward difference of
    ``free_energy.visual_prediction`` at ``(q+, qd+, h(a, mu, mu1))``). Missing / masked sensor
    samples contribute nothing.
    ``huber > 0``: ``dF/ds_k`` of the Huber energy, ``sqrt(P_k) clip(sqrt(P_k) e_k, +-huber)``.
    Returns ``(..., n)``; the action moves by ``-dt k_a`` times it.
    """
    mu, mu1, mu2 = belief
    zero = torch.zeros_like(mu)

    def p_err(key, pred):
        s, m, P = getattr(sample, key), getattr(sample, "m_" + key), prec.get(key)
        if s is None or P is None:
            return None
        if huber > 0.0:
            r = P.sqrt()
            e = r * (r * (s - pred)).clamp(-huber, huber)
        else:
            e = P * (s - pred)
        return torch.where(m.unsqueeze(-1), e, torch.zeros_like(e))

    if mode == "identity":
        out = zero
        for key, pred in (("q", mu), ("qd", mu1)):
            e = p_err(key, pred)
            if e is not None:
                out = out + c * e
        return out
    if mode != "forward":
        raise ValueError(f"sensory action mode must be 'identity', 'forward' or 'none', got {mode!r}")

    use_v = sample.v is not None and prec.get("v") is not None
    use_vd = sample.vd is not None and prec.get("vd") is not None
    cots = [p_err("q", mu), p_err("qd", mu1)]
    if use_v or use_vd:
        v_pred, vd_pred = visual_prediction(g_v, mu, mu1, mu2, jvp_mode, vd_window)
        cots += [p_err("v", v_pred) if use_v else None, p_err("vd", vd_pred) if use_vd else None]
    keep = [i for i, e in enumerate(cots) if e is not None]
    if not keep:
        return zero

    def predict(a):
        qdd_p = h(h_input(a, mu, mu1))
        qd_p = mu1 + dt_a * qdd_p
        q_p = mu + dt_a * qd_p
        outs = [q_p, qd_p]
        if use_v or use_vd:
            outs += list(visual_prediction(g_v, q_p, qd_p, qdd_p, jvp_mode, vd_window))
        return tuple(outs[i] for i in keep)

    _, vjp_fn = torch.func.vjp(predict, action)
    return vjp_fn(tuple(cots[i] for i in keep))[0]


def direct_action_step(belief: Belief, action: Tensor, h, p_h: Tensor, damping: float,
                       jvp_mode: str = "reverse"):
    """Damped Gauss-Newton step on the dynamics term through the agent's model ``h``.

    ``dF/da = -(dh/da)^T P_h e_h`` with ``e_h = mu2 - h(a, mu, mu1)`` and ``dh/da (..., n, n)``
    from the model if it knows it, else from autograd (:func:`h_and_action_jacobian`); the
    returned step is

        delta = -((dh/da)^T (dh/da) + lambda I)^-1 dF/da,

    ``lambda = damping * trace((dh/da)^T dh/da) / n`` (relative) plus a tiny floor. For the true
    model ``dh/da = M^-1`` and ``delta = M P_h e_h`` (for small damping): the torque change that
    realizes the believed acceleration. Returns ``(delta (..., n), dF/da (..., n))``.
    """
    mu, mu1, mu2 = belief
    n = action.shape[-1]
    h_val, J = h_and_action_jacobian(h, action, mu, mu1, jvp_mode)
    r = p_h * (mu2 - h_val)                                                 # (..., n)
    JT = J.transpose(-1, -2)
    dF_da = -(JT @ r.unsqueeze(-1)).squeeze(-1)
    JtJ = JT @ J
    lam = damping * JtJ.diagonal(dim1=-2, dim2=-1).sum(-1) / n + 1e-12
    eye = torch.eye(n, dtype=J.dtype, device=J.device)
    delta = spd_solve(JtJ + lam[..., None, None] * eye, -dF_da)
    return delta, dF_da


def saturate(action: Tensor, limit: Optional[Tensor]) -> Tensor:
    """Clamp ``a`` to ``[-limit, limit]`` (``limit (n,)`` or ``None`` = unlimited).

    The action is itself the integrator state of the gradient flow ``a' = -dF/da``; clamping that
    state after every update is conditional integration, i.e. anti-windup: the action never
    integrates past the limit, so it leaves saturation as soon as the gradient reverses.
    """
    if limit is None:
        return action
    return torch.maximum(torch.minimum(action, limit), -limit)
