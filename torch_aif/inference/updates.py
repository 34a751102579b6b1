"""Belief (perception) and action updates: gradient descent on the free energy.

Pure tensor functions (no host syncs, no data-dependent Python branching; branching only on static
configuration), differentiated with ``torch.func`` so they also run under ``vmap`` / compile.

* :func:`belief_update` -- paper Eq. 16, ``mu~ <- mu~ + dt (D mu~ - K dF/dmu~)`` with
  ``D (mu, mu1, mu2) = (mu1, mu2, 0)`` and one rate per order ``K = (k0, k1, k2)``.
* :func:`sensory_action_gradient` -- paper Eq. 21, ``(ds/da)^T dF/ds`` with ``dF/ds = P_k e_k``.
* :func:`direct_action_step` -- the dynamics path ``dF/da = -P_h (dh/da)^T e_h`` taken as a
  damped Gauss-Newton step (DESIGN.md section 5).
* :func:`saturate` -- torque limits with anti-windup.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch

from .free_energy import (Belief, SensorSample, free_energy_terms, h_and_action_jacobian, h_input,
                          visual_prediction)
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


def belief_update(belief: Belief, action: Tensor, sample: SensorSample, g_v, h, prec: dict,
                  rates: tuple, dt: float, n_iter: int = 1, goals: Sequence = (),
                  jvp_mode: str = "reverse", shift: bool = True, scheme: str = "predict_correct",
                  huber: float = 0.0, vd_window: float = 0.0):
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

    ``action`` is the torque applied over this interval (efference copy, fed to ``h``).
    All sub-steps see the same sensor sample. ``shift=False`` drops the ``D mu~`` term (pure
    gradient descent on ``F``, for static inference and tests). Returns ``(belief, F, terms)``
    with ``F`` and ``terms`` those of the last sub-step's evaluation (before its descent step).
    ``huber``: robust sensory energies (``free_energy.gaussian_energy``); ``vd_window``: what the
    camera's ``vd`` is (``free_energy.visual_prediction``). Shapes ``(..., n)``.
    """
    if scheme not in ("predict_correct", "euler"):
        raise ValueError(f"scheme must be 'predict_correct' or 'euler', got {scheme!r}")
    k0, k1, k2 = rates
    dts = dt / n_iter
    F, terms = None, None
    for _ in range(n_iter):
        mu, mu1, mu2 = belief
        if shift and scheme == "predict_correct":
            belief = Belief(mu + dts * mu1, mu1 + dts * mu2, mu2)
            mu, mu1, mu2 = belief
        g, F, terms = belief_gradient(belief, action, sample, g_v, h, prec, goals, jvp_mode, huber,
                                      vd_window)
        if shift and scheme == "euler":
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
