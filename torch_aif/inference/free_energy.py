"""Variational free energy of the agent's generative model as a sum of Gaussian terms (paper Eq. 11).

CONVENTIONS
-----------
* Beliefs are generalized coordinates of order 3: ``Belief(mu, mu1, mu2)``, each ``(..., n)``
  (angle, velocity, acceleration); ``action`` is the torque ``a (..., n)``.
* Every term is one Gaussian prediction error ``e = observation - prediction`` with a precision
  ``P`` (the inverse of the paper's variance sigma), contributing ``1/2 sum_i P_i e_i^2`` (constants
  dropped, Laplace approximation). Precisions are scalars or per-component vectors that broadcast
  against ``e``.
* A term whose sample is missing (modality ``None``), invalid (camera ``visible=False``) or
  non-finite (a NaN/inf anywhere in that modality's sample of that batch element) drops out for
  that batch element: its energy is exactly 0 and it contributes no gradient. The non-finite sample
  is replaced by a finite value before any arithmetic, so the belief stays finite.
* A precision of 0 (or ``None``) turns a term off. Negative or non-finite precisions are errors.
* ``g_v`` maps ``(..., n) -> (..., d_v)`` (pixels, ``d_v = 2``); ``h`` maps
  ``cat([a, mu, mu1], -1) (..., 3n) -> (..., n)`` (accelerations). Both are any differentiable
  callables (``nn.Module``); the free energy differentiates through the Jacobian of ``g_v``, so
  ``g_v`` must be twice differentiable.
* Everything here is a pure function of tensors (and the two model callables), usable with
  ``torch.autograd`` and with ``torch.func`` (``grad``, ``jvp``, ``vjp``, ``vmap``).

The paper's closed-form gradients (Eqs. 13-15) coincide with autograd except in one place: Eq. 13
drops the dependence of the visual-velocity error ``e_vd = vd - J_gv(mu) mu1`` on ``mu`` through
the Jacobian ``J_gv(mu)`` (the term ``-P_vd (d(J_gv(mu) mu1)/dmu)^T e_vd``, a second derivative of
``g_v``). Autograd keeps it; it vanishes only for a linear ``g_v`` or ``P_vd = 0``.

What ``vd`` measures (``vd_window``): the built-in camera reports the instantaneous image velocity
``J_gv(q) qd``, predicted by ``J_gv(mu) mu1`` (the paper's term). A camera whose ``vd`` is the
difference of two frames ``T`` seconds apart, ``(v(t) - v(t - T)) / T`` (the MuJoCo world's
detector), measures the image velocity *averaged over the last frame period*, i.e. about
``T / 2`` late. With ``vd_window = T > 0`` the prediction is the same difference of the model,
``(g_v(mu) - g_v(mu_b)) / T`` with ``mu_b = mu - T mu1 + T^2 / 2 mu2`` (the belief's own
second-order extrapolation back to ``t - T``): exact for a trajectory of constant joint
acceleration, and ``J_gv(mu) mu1 + O(T)`` (:func:`visual_prediction`).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Callable, NamedTuple, Optional

import torch
from torch import nn

Tensor = torch.Tensor

#: the sensory and dynamics modalities of the free energy, in order
MODALITIES = ("q", "qd", "v", "vd", "h")


class Belief(NamedTuple):
    """Generalized-coordinate belief ``mu~ = (mu, mu1, mu2)``, each ``(..., n)``."""

    mu: Tensor
    mu1: Tensor
    mu2: Tensor


class SensorSample(NamedTuple):
    """Cleaned sensor sample: values (``None`` when the modality is absent) and validity masks.

    ``q, qd (..., n)``; ``v, vd (..., d_v)``; ``m_q, m_qd, m_v, m_vd (...)`` bool. Values are
    finite everywhere (invalid entries are replaced by 0 and masked out).
    """

    q: Optional[Tensor]
    qd: Optional[Tensor]
    v: Optional[Tensor]
    vd: Optional[Tensor]
    m_q: Optional[Tensor]
    m_qd: Optional[Tensor]
    m_v: Optional[Tensor]
    m_vd: Optional[Tensor]


# ---------------------------------------------------------------------------------------------
# precisions
# ---------------------------------------------------------------------------------------------
def _precision_tensor(name: str, value) -> Optional[Tensor]:
    """Validate one precision; ``None`` / all-zero -> ``None`` (term off)."""
    if value is None:
        return None
    t = torch.as_tensor(value, dtype=torch.float64).detach().clone()
    if t.dim() > 1:
        raise ValueError(f"precision '{name}' must be a scalar or a 1-D per-component vector, "
                         f"got shape {tuple(t.shape)}")
    if t.numel() == 0:
        raise ValueError(f"precision '{name}' is empty")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"precision '{name}' must be finite, got {t.tolist()}")
    if bool((t == 0).all()):
        return None
    if not bool((t > 0).all()):
        raise ValueError(
            f"precision '{name}' must be > 0 (use 0 or None for the whole modality to turn the "
            f"term off), got {t.tolist()}")
    return t


class Precisions(nn.Module):
    """Precisions ``P_k = 1 / sigma_k`` of the terms ``q, qd, v, vd, h`` (paper Eq. 11).

    Each is a positive scalar or a per-component vector (``(n,)`` for ``q, qd, h``, ``(d_v,)`` for
    ``v, vd``), stored as ``log_<name>`` (a ``nn.Parameter``, ``requires_grad=learnable``) so it
    stays positive under any update; read it through :meth:`get`. ``0`` or ``None`` turns the term
    off (``enabled[name] is False``; the term is then not even computed). A negative, NaN or
    partly-zero vector raises ``ValueError`` naming the modality.

    Defaults are the noise-free values tuned on the default arm (see ``AgentConfig``).
    """

    def __init__(self, q=400.0, qd=200.0, v=2e-3, vd=1e-3, h=0.02, learnable: bool = False):
        super().__init__()
        self.enabled: dict[str, bool] = {}
        for name, value in zip(MODALITIES, (q, qd, v, vd, h)):
            t = _precision_tensor(name, value)
            self.enabled[name] = t is not None
            # float64 storage so float64 runs see the exact value; values() casts per use
            log = torch.zeros((), dtype=torch.float64) if t is None else t.log()
            self.register_parameter(f"log_{name}", nn.Parameter(log, requires_grad=learnable))

    def get(self, name: str) -> Optional[Tensor]:
        """Precision of modality ``name`` (``()`` or ``(k,)``), or ``None`` when off."""
        if name not in self.enabled:
            raise ValueError(f"unknown modality '{name}', expected one of {MODALITIES}")
        if not self.enabled[name]:
            return None
        return getattr(self, f"log_{name}").exp()

    def values(self, like: Optional[Tensor] = None) -> dict:
        """``dict name -> precision tensor or None``, cast to ``like``'s dtype/device."""
        out = {}
        for name in MODALITIES:
            p = self.get(name)
            if p is not None and like is not None:
                p = p.to(dtype=like.dtype, device=like.device)
            out[name] = p
        return out

    def forward(self, like: Optional[Tensor] = None) -> dict:
        """Same as :meth:`values` (so ``torch.func.functional_call`` can swap the parameters)."""
        return self.values(like)

    def extra_repr(self) -> str:
        parts = []
        for name in MODALITIES:
            p = self.get(name)
            parts.append(f"{name}={'off' if p is None else p.detach().cpu().tolist()}")
        return ", ".join(parts)


def precision_values(precisions, like: Tensor) -> dict:
    """Normalize ``precisions`` (``Precisions`` or a mapping name -> value) to a dict of tensors.

    A mapping is validated like :class:`Precisions` (missing names = off).
    """
    if isinstance(precisions, Precisions):
        return precisions.values(like)
    if isinstance(precisions, Mapping):
        unknown = set(precisions) - set(MODALITIES)
        if unknown:
            raise ValueError(f"precisions: unknown modality {sorted(unknown)}, expected {MODALITIES}")
        out = {}
        for name in MODALITIES:
            val = precisions.get(name)
            if torch.is_tensor(val) and val.requires_grad:
                # a differentiable user tensor: keep the graph; it must still be positive or 0
                if not bool((val >= 0).all()):
                    raise ValueError(f"precision '{name}' must be >= 0, got {val.detach().tolist()}")
                out[name] = val.to(dtype=like.dtype, device=like.device)
                continue
            t = _precision_tensor(name, val)
            out[name] = None if t is None else t.to(dtype=like.dtype, device=like.device)
        return out
    raise TypeError(f"precisions must be a Precisions module or a mapping, got {type(precisions).__name__}")


# ---------------------------------------------------------------------------------------------
# observations
# ---------------------------------------------------------------------------------------------
def _field(obs, name):
    if isinstance(obs, Mapping):
        return obs.get(name)
    return getattr(obs, name, None)


def _clean(x: Tensor, valid: Optional[Tensor]):
    """Replace a non-finite sample by 0 and return (value, mask (...))."""
    ok = torch.isfinite(x).all(-1)
    if valid is not None:
        ok = ok & valid
    return torch.where(ok.unsqueeze(-1), x, torch.zeros_like(x)), ok


def as_sensor_sample(obs, n: int, batch_shape: torch.Size, like: Tensor,
                     check: bool = True) -> SensorSample:
    """Read ``q, qd (..., n)``, ``v, vd (..., d_v)``, ``visible (...)`` from ``obs``.

    ``obs`` is anything with these attributes or a mapping with these keys; a missing or ``None``
    modality drops out. ``visible`` (bool, default all true) says whether ``v`` and ``vd`` hold a
    valid sample this step. A sample with any non-finite entry is dropped for that batch element
    (its mask is False). With ``check`` the shapes are validated (``ValueError`` naming the field).
    """
    if obs is None:
        raise TypeError("observation is None")
    if isinstance(obs, SensorSample):
        return obs
    vals = {k: _field(obs, k) for k in ("q", "qd", "v", "vd", "visible")}
    visible = vals["visible"]
    if visible is not None:
        visible = torch.as_tensor(visible, device=like.device)
        if check:
            if visible.dtype != torch.bool:
                raise TypeError(f"observation.visible must be a bool tensor, got {visible.dtype}")
            try:
                ok = torch.broadcast_shapes(tuple(visible.shape), tuple(batch_shape)) == tuple(batch_shape)
            except RuntimeError:
                ok = False
            if not ok:
                raise ValueError(f"observation.visible must have the batch shape "
                                 f"{tuple(batch_shape)}, got {tuple(visible.shape)}")
        visible = visible.expand(batch_shape)
    out = {}
    d_v = None
    for k in ("q", "qd", "v", "vd"):
        x = vals[k]
        if x is None:
            out[k], out["m_" + k] = None, None
            continue
        if not torch.is_tensor(x):
            raise TypeError(f"observation.{k} must be a torch.Tensor or None, got {type(x).__name__}")
        if check:
            if k in ("q", "qd"):
                want = (*batch_shape, n)
                if tuple(x.shape) != want:
                    raise ValueError(f"observation.{k} must have shape {want} (batch, n_joints), "
                                     f"got {tuple(x.shape)}")
            else:
                if x.dim() != len(batch_shape) + 1 or tuple(x.shape[:-1]) != tuple(batch_shape):
                    raise ValueError(f"observation.{k} must have shape {(*batch_shape, 'd_v')}, "
                                     f"got {tuple(x.shape)}")
                if d_v is not None and x.shape[-1] != d_v:
                    raise ValueError(f"observation.v and observation.vd disagree in size: "
                                     f"{d_v} vs {x.shape[-1]}")
                d_v = x.shape[-1]
        x = x.to(dtype=like.dtype, device=like.device)
        out[k], out["m_" + k] = _clean(x, visible if k in ("v", "vd") else None)
    return SensorSample(**out)


# ---------------------------------------------------------------------------------------------
# Jacobian-vector products through a model (autograd)
# ---------------------------------------------------------------------------------------------
def model_jvp(fn: Callable[[Tensor], Tensor], x: Tensor, v: Tensor, mode: str = "reverse"):
    """``(fn(x), J_fn(x) v)`` by autograd; differentiable again in ``x`` and ``v``.

    ``mode="reverse"`` (default): the double-VJP trick (``J v = d/du [(J^T u) . v]``,
    ``torch.func.vjp`` twice); it works for every model that supports double backward and was
    measured faster here. ``mode="forward"``: forward-mode AD (``torch.func.jvp``); in torch 2.13
    many element-wise ops go through Python decompositions in forward mode (about 3x slower for
    the analytic models). Both compose with ``torch.func.grad`` and with ``torch.autograd``.
    """
    if mode == "forward":
        return torch.func.jvp(fn, (x,), (v,))
    if mode == "reverse":
        y, vjp_fn = torch.func.vjp(fn, x)
        _, vjp2 = torch.func.vjp(lambda u: vjp_fn(u)[0], torch.zeros_like(y))
        return y, vjp2(v)[0]
    raise ValueError(f"jvp mode must be 'forward' or 'reverse', got {mode!r}")


def vjp_rows(vjp_fn, y: Tensor) -> Tensor:
    """The Jacobian ``(..., m, k)`` of a row-wise function from its VJP ``vjp_fn`` at the output
    ``y (..., m)`` (``torch.func.vjp``; one input ``(..., k)``): the ``m`` basis cotangents,
    broadcast over the batch, pulled back together by :func:`torch.func.vmap`."""
    m = y.shape[-1]
    eye = torch.eye(m, dtype=y.dtype, device=y.device)
    cot = eye.reshape(m, *([1] * (y.dim() - 1)), m).expand(m, *y.shape)   # (m, ..., m)
    rows = torch.func.vmap(vjp_fn)(cot)[0]                                # (m, ..., k)
    return torch.movedim(rows, 0, -2)


def model_jacobian(fn: Callable[[Tensor], Tensor], x: Tensor, mode: str = "reverse"):
    """``(fn(x) (..., m), J (..., m, k))`` with ``J = d fn / d x`` of a row-wise model, ``x (..., k)``.

    ``mode="reverse"``: one forward pass and the ``m`` basis cotangents pulled back together
    (``torch.func.vmap`` over the VJP). ``mode="forward"``: one batched JVP with the ``k`` basis
    tangents stacked on a new leading dimension (``k`` copies of the batch); ``fn`` must then
    accept that extra leading dimension (row-wise models do; closures over other tensors should
    broadcast them, as :func:`h_input` does). Either way any leading batch shape works, no Python
    loop over the batch, and the result is differentiable again.
    """
    if mode == "reverse":
        y, vjp_fn = torch.func.vjp(fn, x)
        return y, vjp_rows(vjp_fn, y)
    if mode != "forward":
        raise ValueError(f"jvp mode must be 'forward' or 'reverse', got {mode!r}")
    k = x.shape[-1]
    eye = torch.eye(k, dtype=x.dtype, device=x.device)
    # contiguous copies: forward-mode AD refuses tangents that alias memory (expand)
    xs = x.unsqueeze(0).expand(k, *x.shape).contiguous()                    # (k, ..., k)
    ts = eye.reshape(k, *([1] * (x.dim() - 1)), k).expand(k, *x.shape).contiguous()
    ys, cols = model_jvp(fn, xs, ts, mode)                                   # (k, ..., m)
    return ys[0], torch.movedim(cols, 0, -1)                                 # (..., m), (..., m, k)


# ---------------------------------------------------------------------------------------------
# the terms
# ---------------------------------------------------------------------------------------------
def gaussian_energy(error: Tensor, precision: Tensor, mask: Optional[Tensor] = None,
                    huber: float = 0.0) -> Tensor:
    """``1/2 sum_i P_i e_i^2`` over the last dimension, ``(..., k) -> (...)``; 0 where ``~mask``.

    ``huber = c > 0``: the Huber energy of the standardised error ``z_i = sqrt(P_i) e_i``,
    ``rho(z) = z^2 / 2`` for ``|z| <= c`` and ``c |z| - c^2 / 2`` beyond (a Gaussian sensor model
    with Laplace tails): the same energy and gradient as the quadratic within ``c`` standard
    deviations, a gradient bounded by ``sqrt(P_i) c`` beyond, so one glitching reading (a finite
    outlier of any size) moves the belief no more than an error of ``c`` standard deviations.
    """
    if huber > 0.0:
        z = precision.sqrt() * error
        a = z.abs()
        rho = torch.where(a <= huber, 0.5 * z * z, huber * a - 0.5 * huber * huber)
        energy = rho.sum(-1)
    else:
        energy = 0.5 * (precision * error * error).sum(-1)
    if mask is not None:
        energy = torch.where(mask, energy, torch.zeros_like(energy))
    return energy


def joint_position_term(mu: Tensor, q: Tensor, precision: Tensor, mask=None,
                        huber: float = 0.0) -> Tensor:
    """Encoder term ``1/2 P_q |q - mu|^2`` (paper Eq. 11 with ``g_q(mu) = mu``).

    Its gradient is the first line of Eq. 13: ``dF/dmu = -P_q (q - mu)``. Shapes ``(..., n) -> (...)``.
    """
    return gaussian_energy(q - mu, precision, mask, huber)


def joint_velocity_term(mu1: Tensor, qd: Tensor, precision: Tensor, mask=None,
                        huber: float = 0.0) -> Tensor:
    """Encoder-velocity term ``1/2 P_qd |qd - mu1|^2`` (paper Eq. 11).

    Gradient: first line of Eq. 14, ``dF/dmu1 = -P_qd (qd - mu1)``. Shapes ``(..., n) -> (...)``.
    """
    return gaussian_energy(qd - mu1, precision, mask, huber)


def visual_position_term(v_pred: Tensor, v: Tensor, precision: Tensor, mask=None,
                         huber: float = 0.0) -> Tensor:
    """Camera term ``1/2 P_v |v - g_v(mu)|^2`` (paper Eq. 11), ``v_pred = g_v(mu)``.

    Gradient: second line of Eq. 13, ``dF/dmu = -P_v J_gv(mu)^T (v - g_v(mu))``.
    Shapes ``(..., d_v) -> (...)``.
    """
    return gaussian_energy(v - v_pred, precision, mask, huber)


def visual_prediction(g_v, mu: Tensor, mu1: Tensor, mu2: Optional[Tensor] = None,
                      jvp_mode: str = "reverse", vd_window: float = 0.0):
    """The camera's predicted ``(v, vd)``, each ``(..., d_v)``, from a belief ``(..., n)``.

    ``vd_window = 0``: ``(g_v(mu), J_gv(mu) mu1)``, the instantaneous image velocity (paper
    Eq. 11; a Jacobian-vector product by :func:`model_jvp`).
    ``vd_window = T > 0``: ``vd`` is a backward difference over ``T`` seconds, as a camera that
    differences two frames measures it: ``(g_v(mu) - g_v(mu_b)) / T`` with
    ``mu_b = mu - T mu1 + T^2 / 2 mu2`` (``mu2 = None`` reads as 0). Exact when the joints move
    at constant acceleration over the window; ``J_gv(mu) mu1 + O(T)`` otherwise.
    """
    if vd_window > 0.0:
        back = mu - vd_window * mu1
        if mu2 is not None:
            back = back + (0.5 * vd_window * vd_window) * mu2
        v_pred = g_v(mu)
        return v_pred, (v_pred - g_v(back)) / vd_window
    return model_jvp(g_v, mu, mu1, jvp_mode)


def visual_velocity_term(vd_pred: Tensor, vd: Tensor, precision: Tensor, mask=None,
                         huber: float = 0.0) -> Tensor:
    """Optical-flow term ``1/2 P_vd |vd - J_gv(mu) mu1|^2`` (paper Eq. 11), ``vd_pred = J_gv(mu) mu1``.

    ``vd_pred`` is a Jacobian-vector product by autograd (:func:`model_jvp`). Gradients: Eq. 14
    (``dF/dmu1 = -P_vd J_gv^T e_vd``) and a term the paper's Eq. 13 drops,
    ``dF/dmu = -P_vd (d(J_gv(mu) mu1)/dmu)^T e_vd`` (zero only for a linear ``g_v``).
    Shapes ``(..., d_v) -> (...)``.
    """
    return gaussian_energy(vd - vd_pred, precision, mask, huber)


def dynamics_term(mu2: Tensor, h_pred: Tensor, precision: Tensor) -> Tensor:
    """Dynamics prior ``1/2 P_h |mu2 - h(a, mu, mu1)|^2`` (paper Eq. 11 with ``df/dmu -> h``).

    ``a`` is the torque actually applied (efference copy). Gradients: last lines of Eqs. 13 and 14
    (``-P_h (dh/dmu)^T e_h``, ``-P_h (dh/dmu1)^T e_h``), Eq. 15 (``dF/dmu2 = P_h e_h``) and the
    direct action gradient ``dF/da = -P_h (dh/da)^T e_h``. Shapes ``(..., n) -> (...)``.
    """
    return gaussian_energy(mu2 - h_pred, precision)


def h_input(action: Tensor, mu: Tensor, mu1: Tensor) -> Tensor:
    """The dynamics model's input layout ``cat([a, mu, mu1], -1)``, ``(..., 3n)`` (broadcast)."""
    return torch.cat(torch.broadcast_tensors(action, mu, mu1), dim=-1)


def h_and_action_jacobian(h, action: Tensor, mu: Tensor, mu1: Tensor, mode: str = "reverse"):
    """``(h(x) (..., n), dh/da (..., n, n))`` at ``x = h_input(a, mu, mu1)``.

    A model that knows ``dh/da`` (a method ``value_and_action_jacobian(x)``, e.g.
    :class:`~torch_aif.learners.base.KnownActionJacobian`: the analytic ``h`` and the inertial
    learner, ``dh/da = M(q)^-1``) gives it; for every other model it is autograd's,
    :func:`model_jacobian` of ``a -> h(h_input(a, mu, mu1))`` in ``mode``. Either way the result
    is differentiable again (in ``a``, ``mu``, ``mu1``).
    """
    known = getattr(h, "value_and_action_jacobian", None)
    if known is not None:
        return known(h_input(action, mu, mu1))
    return model_jacobian(lambda a: h(h_input(a, mu, mu1)), action, mode)


def free_energy_terms(belief: Belief, action: Tensor, sample: SensorSample, g_v, h,
                      prec: dict, goals: Sequence = (), jvp_mode: str = "reverse",
                      huber: float = 0.0, h_pred: Optional[Tensor] = None,
                      vd_window: float = 0.0) -> dict:
    """The per-term energies ``dict name -> (...)`` for an already-cleaned :class:`SensorSample`.

    ``h_pred (..., n)``: the dynamics model's prediction ``h(h_input(action, mu, mu1))`` when the
    caller already has it (the dynamics term then reads it instead of calling ``h``: a gradient of
    the terms has no part through ``h``; :func:`~torch_aif.inference.updates.belief_gradient`
    adds that part itself).

    ``huber > 0``: the sensory terms (``q, qd, v, vd``) use the Huber energy of
    :func:`gaussian_energy` (robust to glitching sensors); the dynamics and goal terms stay
    quadratic.

    ``vd_window``: what the camera's ``vd`` is (0: the instantaneous image velocity; ``T > 0``:
    the difference of two frames ``T`` seconds apart), see :func:`visual_prediction`.

    Pure tensor function (no validation, no host syncs): this is what the agent's step
    differentiates. Terms that are off (precision ``None``) or whose modality is absent are not
    present in the dict.
    """
    mu, mu1, mu2 = belief
    terms = {}
    for key, pred in sensory_predictions(belief, sample, g_v, prec, jvp_mode, vd_window):
        terms[key] = _SENSORY_TERMS[key](pred, getattr(sample, key), prec[key],
                                         getattr(sample, "m_" + key), huber)
    if prec.get("h") is not None:
        if h_pred is None:
            h_pred = h(h_input(action, mu, mu1))
        terms["h"] = dynamics_term(mu2, h_pred, prec["h"])
    for goal in goals:
        terms[goal.name] = goal.energy(belief, g_v, jvp_mode)
    return terms


#: the energy function of each sensory term, ``fn(prediction, observation, P, mask, huber)``
_SENSORY_TERMS = {"q": joint_position_term, "qd": joint_velocity_term,
                  "vd": visual_velocity_term, "v": visual_position_term}


def sensory_predictions(belief: Belief, sample: SensorSample, g_v, prec: dict,
                        jvp_mode: str = "reverse", vd_window: float = 0.0):
    """The predictions of the sensory terms that are on, yielded as ``(name, (..., k))`` in the
    order ``q, qd, vd, v``: ``mu``, ``mu1``, the camera's ``vd`` and ``v``
    (:func:`visual_prediction`, one evaluation of ``g_v`` serving both). A term is on when its
    precision is not ``None`` and its modality is in the sample. Shared by
    :func:`free_energy_terms` and :func:`free_energy_residuals`, so both always see the same
    terms. A generator, so that a caller's work on one term runs before the next prediction
    (the order of operations, hence the rounding of the gradients, is that of the terms)."""
    mu, mu1, mu2 = belief
    if prec.get("q") is not None and sample.q is not None:
        yield "q", mu
    if prec.get("qd") is not None and sample.qd is not None:
        yield "qd", mu1
    use_v = prec.get("v") is not None and sample.v is not None
    use_vd = prec.get("vd") is not None and sample.vd is not None
    if use_vd:
        v_pred, vd_pred = visual_prediction(g_v, mu, mu1, mu2, jvp_mode, vd_window)
        yield "vd", vd_pred
    elif use_v:
        v_pred = g_v(mu)
    if use_v:
        yield "v", v_pred


def free_energy_residuals(belief: Belief, action: Tensor, sample: SensorSample, g_v, h,
                          prec: dict, goals: Sequence = (), jvp_mode: str = "reverse",
                          vd_window: float = 0.0) -> dict:
    """The standardised prediction errors ``dict name -> z (..., k)``, ``z = sqrt(P) e``.

    The same terms, in the same order, as :func:`free_energy_terms` (``huber = 0``), with
    ``1/2 |z|^2`` equal to each term's energy: ``q, qd`` ``(..., n)``, ``v, vd`` ``(..., d_v)``,
    ``h`` ``(..., n)`` (``z_h = sqrt(P_h) (mu2 - h(a, mu, mu1))``), one entry per goal
    (:meth:`~torch_aif.inference.goals._Goal.residual`). A masked-out sample's residual is 0.
    What the Gauss-Newton curvature ``J_z^T J_z`` of the belief step is built from
    (:func:`~torch_aif.inference.updates.belief_curvature`). Pure tensor function.
    """
    mu, mu1, mu2 = belief
    out = {}
    for key, pred in sensory_predictions(belief, sample, g_v, prec, jvp_mode, vd_window):
        e = prec[key].sqrt() * (getattr(sample, key) - pred)
        m = getattr(sample, "m_" + key)
        out[key] = e if m is None else torch.where(m.unsqueeze(-1), e, torch.zeros_like(e))
    if prec.get("h") is not None:
        out["h"] = prec["h"].sqrt() * (mu2 - h(h_input(action, mu, mu1)))
    for goal in goals:
        out[goal.name] = goal.residual(belief, g_v, jvp_mode)
    return out


def _check_belief(belief, action):
    if not isinstance(belief, Belief):
        if isinstance(belief, Sequence) and len(belief) == 3:
            belief = Belief(*belief)
        else:
            raise TypeError("belief must be a Belief(mu, mu1, mu2) or a 3-sequence of tensors")
    for name, x in zip(Belief._fields, belief):
        if not torch.is_tensor(x):
            raise TypeError(f"belief.{name} must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() == 0:
            raise ValueError(f"belief.{name} must have shape (..., n), got a scalar")
        if x.shape != belief.mu.shape:
            raise ValueError(f"belief.{name} has shape {tuple(x.shape)}, belief.mu has "
                             f"{tuple(belief.mu.shape)}; all orders must match")
    if not torch.is_tensor(action) or action.shape != belief.mu.shape:
        raise ValueError(f"action must have the belief's shape {tuple(belief.mu.shape)}, got "
                         f"{tuple(action.shape) if torch.is_tensor(action) else type(action).__name__}")
    if not belief.mu.is_floating_point():
        raise TypeError(f"belief must be floating point, got {belief.mu.dtype}")
    return belief


def free_energy(belief, action: Tensor, obs, g_v, h, precisions, goals: Sequence = (),
                goal=None, jvp_mode: str = "reverse", huber: float = 0.0, vd_window: float = 0.0):
    """Free energy ``F`` of paper Eq. 11 (plus goal terms) and its breakdown.

    Args:
        belief: ``Belief(mu, mu1, mu2)``, each ``(..., n)``.
        action: applied torque ``a (..., n)`` (the efference copy fed to ``h``).
        obs: anything with ``q, qd (..., n)``, ``v, vd (..., d_v)``, ``visible (...)`` attributes
            or keys (see :func:`as_sensor_sample`; missing modalities drop out, non-finite samples
            are dropped per batch element).
        g_v: ``(..., n) -> (..., d_v)``; h: ``(..., 3n) -> (..., n)`` on ``cat([a, mu, mu1])``.
        precisions: :class:`Precisions` or mapping ``name -> value`` (0/None = off).
        goals: sequence of goal terms (``torch_aif.inference.goals``); ``goal`` is a single one.
        jvp_mode: ``"forward"`` or ``"reverse"`` (see :func:`model_jvp`).
        huber: ``> 0``: Huber sensory energies with this threshold in standard deviations
            (:func:`gaussian_energy`); 0 (default): the paper's quadratic energies.
        vd_window: ``T >= 0`` [s]: 0 (default) when ``vd`` is the instantaneous image velocity,
            ``T`` when it is the difference of two camera frames ``T`` apart
            (:func:`visual_prediction`).

    Returns:
        ``(F (...), terms)`` with ``terms: dict name -> (...)`` and ``F = sum(terms)``.

    Pure: differentiate it with ``torch.autograd.grad`` or ``torch.func.grad`` as you like.
    """
    belief = _check_belief(belief, action)
    mu = belief.mu
    n = mu.shape[-1]
    sample = as_sensor_sample(obs, n, mu.shape[:-1], mu)
    prec = precision_values(precisions, mu)
    goals = tuple(goals) + ((goal,) if goal is not None else ())
    vd_window = float(vd_window)
    if not (vd_window >= 0.0) or vd_window == float("inf"):
        raise ValueError(f"vd_window must be finite and >= 0 (seconds), got {vd_window!r}")
    terms = free_energy_terms(belief, action, sample, g_v, h, prec, goals, jvp_mode, float(huber),
                              vd_window=vd_window)
    F = mu.new_zeros(mu.shape[:-1])
    for e in terms.values():
        F = F + e
    return F, terms

