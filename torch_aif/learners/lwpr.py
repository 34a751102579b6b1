"""Locally weighted projection regression (LWPR), vectorised over receptive fields in torch.

Written from the published equations: Vijayakumar & Schaal, ICML 2000, "Locally weighted
projection regression: an O(n) algorithm for incremental real time learning in high dimensional
space", and Vijayakumar, D'Souza & Schaal 2005, "Incremental online learning in high dimensions",
Neural Computation 17 (abbreviated VDS05 below), with the distance-metric derivatives of Schaal &
Atkeson 1998 (RFWR, Neural Computation 10) applied per PLS projection as in VDS05.

CONVENTIONS
-----------
* All learning happens in a normalised space ``xn = (x - mean_in) / norm_in``,
  ``yn = (y - mean_out) / norm_out``. As in the LWPR C library, the normalisation is *fixed*
  (receptive-field centres live in normalised space, so a drifting normalisation would move every
  field): give ``norm_in`` / ``norm_out`` (and optionally ``mean_in`` / ``mean_out``) as options,
  or leave them ``None`` and they are estimated (mean and standard deviation) from the first
  ``auto_norm`` accepted samples. Those samples are held back until the estimate is made and then
  learned in stream order; until then the model predicts ``mean_out`` (0 in normalised space).
* Each output dimension has its own set of receptive fields (as in the C library). All fields of
  all outputs live in the same capacity-sized buffers ``(cap, ...)``; the first ``n_rf`` rows are
  active and ``out_idx (cap,)`` says which output a field serves.
* Receptive field ``k``: centre ``c_k``, distance metric ``D_k = M_k^T M_k`` with ``M_k`` upper
  triangular, activation ``w_k(x) = exp(-1/2 (x - c_k)^T D_k (x - c_k))`` and a local linear
  model spanned by ``n_reg_k <= d_in`` PLS projections ``u_{k,r}`` with regression coefficients
  ``beta_{k,r} = SR_{k,r} / SS_{k,r}`` and input loadings ``p_{k,r} = SZ_{k,r} / SS_{k,r}``.
* Prediction (VDS05 eq. 2.1): ``y_hat = sum_k w_k y_k(x) / sum_k w_k`` over the fields of that
  output, where ``y_k(x) = beta0_k + sum_r beta_{k,r} s_{k,r}``, ``s_{k,r} = z_r . u_hat_{k,r}``,
  ``z_1 = x - x0_k``, ``z_{r+1} = z_r - s_r p_{k,r}`` (unit ``u_hat``).
  By default no activation cutoff is used in the prediction path, so ``forward`` is smooth to
  any order; ``cutoff > 0`` reproduces the C library's hard cutoff (a discontinuity of size about
  ``cutoff`` that finite differences can see). Where every activation underflows to zero the
  prediction is ``mean_out``, with zero (finite) derivatives.
* Samples are learned strictly one at a time, in order (LWPR is incremental); each sample costs
  a fixed number of tensor operations over all fields (O(n_rf) work, no Python loop over fields;
  a Python loop over the <= d_in projections).

CHOICES WHERE THE PAPERS LEAVE ROOM (or that differ from the C library)
-----------------------------------------------------------------------
* The leave-one-out cost summed over projections (VDS05 eq. 3.4) drives ``D``. Its statistics
  ``E, H, R`` (RFWR: ``E = sum w e_cv^2``, ``H = sum w s e_cv/(1-h)``, ``R = sum w^2 s^2
  e_cv^2/(1-h)``) start once a field holds more than ``2 d_in`` weighted samples, and ``M`` moves
  once they hold ``2 d_in`` more: the LOO errors of a field with a handful of points are huge and,
  slowly forgotten, pushed new fields to grow without bound (measured: a few fields ended with ``D``
  1e4 times smaller than ``init_D`` and ruined the fit). ``1/(1-h)`` is bounded by 10.
* The step on ``M`` is skipped (and that field's rates halved) when it would move an element of
  ``M`` by more than 10% of the field's largest diagonal element.
* ``meta=True``: IDBD on ``log alpha`` with the curvature ``dJ1/dw d2w/dM2 + w/W d2J2/dM2``; the
  ``(dw/dM)^2 d2J1/dw2`` term is dropped.
* A new projection is added when ``mse_R / mse_{R-1} < add_threshold``, the last projection has
  seen 99% of the field's weighted data and the field holds more than ``2 d_in`` samples.
* ``max_rfs`` (not in the C library) bounds memory: at the bound a new field replaces the field
  of the same output with the smallest weighted data count ``W``.

Recommended options for the robot models (see ``bench/bench_lwpr.py``; inputs normalised by the
first 200 samples, or better by fixed ``norm_in`` from the joint ranges): ``g_v`` (q -> pixels)
``init_D=25, init_alpha=100``; ``h`` ((a, q, qd) -> qdd) ``init_D=3, max_rfs=500`` (close to the
defaults, which give ``init_D`` 25 and 2.8 there).
"""
from __future__ import annotations

import math
import warnings
from typing import Optional, Sequence, Union

import torch

from .base import Predictor

Number = Union[float, int]
_TINY = 1e-30  # guards 0/0 where a quantity is exactly zero (empty statistics)


def _as_vector(value, n: int, name: str) -> torch.Tensor:
    """Scalar or length-``n`` sequence/tensor -> float64 tensor ``(n,)`` (validated)."""
    t = torch.as_tensor(value, dtype=torch.float64).flatten()
    if t.numel() == 1:
        t = t.expand(n).clone()
    if t.numel() != n:
        raise ValueError(f"LWPRPredictor: {name} must be a scalar or have {n} elements, got {t.numel()}")
    if not torch.isfinite(t).all():
        raise ValueError(f"LWPRPredictor: {name} must be finite, got {t.tolist()}")
    return t


_WARNED_FUNCTORCH = [False]


def _inside_functorch_transform() -> bool:
    """True inside a ``torch.func`` transform (``torch._C._functorch.maybe_current_level()``,
    torch 2.13). Where that internal is missing (another torch) the answer is a conservative
    True, with one warning: the prediction cache is then rebuilt on every call (same numbers,
    slower)."""
    try:
        return torch._C._functorch.maybe_current_level() is not None
    except AttributeError:
        if not _WARNED_FUNCTORCH[0]:
            _WARNED_FUNCTORCH[0] = True
            warnings.warn("LWPRPredictor: torch._C._functorch.maybe_current_level is missing in torch "
                          f"{torch.__version__}; the prediction cache is rebuilt on every call "
                          "(same numbers, slower)", RuntimeWarning, stacklevel=3)
        return True


class LWPRPredictor(Predictor):
    """LWPR: incremental locally weighted PLS regression, ``x (..., d_in) -> y (..., d_out)``.

    Options (keyword only; defaults are the C library's unless marked *):

    * ``init_D`` (None *): initial distance metric of a new field, in normalised input units; a
      scalar (``init_D * I``), a length-``d_in`` diagonal, or a full SPD ``(d_in, d_in)`` matrix.
      ``None``: ``25 (2/d_in)^2`` (a heuristic: 25 for 2-D inputs, as in the C library's examples,
      and wider fields in higher dimension so their number stays manageable: 2.8 for the 6-D
      ``h``, where 25 fills ``max_rfs`` and learns worse, see the report of bench_lwpr.py).
    * ``w_gen`` (0.1): a new field is created for an output when no field of that output is
      activated above ``w_gen`` by the sample. The new field is centred on the sample and copies
      the distance metric of the most activated field of that output (``init_D`` if none).
    * ``w_prune`` (1.0, i.e. off): if two fields of one output are both activated above ``w_prune``,
      the one with the larger ``trace(D)`` (the narrower) is removed.
    * ``update_D`` (True), ``diag_only`` (True): adapt ``M`` by gradient descent on the penalised
      leave-one-out cost (VDS05 Table 3), only its diagonal if ``diag_only``.
    * ``init_alpha`` (50.0): learning rate of ``M`` (per element). ``meta`` (False) adapts the
      per-element rates with the IDBD rule of VDS05 (``log alpha`` step ``meta_rate`` (250.0)).
    * ``penalty`` (1e-6): ``gamma`` of the cost's penalty ``gamma/d_in * sum_ij D_ij^2``.
    * ``init_lambda`` (0.999), ``final_lambda`` (0.99999), ``tau_lambda`` (0.9999): forgetting
      factor schedule ``lambda <- tau*lambda + (1 - tau)*final_lambda`` (per field and projection,
      advanced each time the projection is updated).
    * ``n_reg_init`` (2, capped at ``d_in``): initial number of PLS projections; a projection is
      added (up to ``d_in``) when the last one reduced the weighted mean squared residual by more
      than ``add_threshold`` (0.5): ``mse_R / mse_{R-1} < add_threshold``, once the last
      projection has seen at least 99% of the field's (forgetting-weighted) data.
    * ``w_cutoff`` (0.001): fields activated below it are not updated by a sample.
    * ``cutoff`` (0.0 *): activation cutoff in the prediction (the C library uses 0.001; 0 keeps
      ``forward`` smooth).
    * ``max_rfs`` (1000 * per output): bound on the number of fields of each output; at the bound a
      new field replaces the field of that output with the least (forgetting-weighted) data, so
      memory stays bounded forever. ``None`` removes the bound (the C library has none).
    * ``norm_in``, ``norm_out``, ``mean_in``, ``mean_out`` (None): fixed normalisation (scalar or
      per dimension). Where a scale is ``None`` it is estimated with its mean from the first
      ``auto_norm`` (200 *) accepted samples (``auto_norm=0``: unit scale and zero mean).

    State lives in buffers whose leading dimension is a capacity that grows by doubling;
    ``state_dict`` carries them at their current size and ``load_state_dict`` resizes them.
    """

    kind = "lwpr"

    # per-field buffers: name -> trailing shape as a function of (d_in,)
    def __init__(self, in_features: int, out_features: int, *,
                 init_D: Optional[Union[Number, Sequence, torch.Tensor]] = None,
                 w_gen: float = 0.1,
                 w_prune: float = 1.0,
                 init_alpha: float = 50.0,
                 meta: bool = False,
                 meta_rate: float = 250.0,
                 penalty: float = 1e-6,
                 init_lambda: float = 0.999,
                 final_lambda: float = 0.99999,
                 tau_lambda: float = 0.9999,
                 n_reg_init: int = 2,
                 add_threshold: float = 0.5,
                 max_rfs: Optional[int] = 1000,
                 diag_only: bool = True,
                 update_D: bool = True,
                 w_cutoff: float = 0.001,
                 cutoff: float = 0.0,
                 norm_in: Optional[Union[Number, Sequence, torch.Tensor]] = None,
                 norm_out: Optional[Union[Number, Sequence, torch.Tensor]] = None,
                 mean_in: Optional[Union[Number, Sequence, torch.Tensor]] = None,
                 mean_out: Optional[Union[Number, Sequence, torch.Tensor]] = None,
                 auto_norm: int = 200,
                 init_capacity: int = 16):
        super().__init__(in_features, out_features)
        d, m = self.in_features, self.out_features
        # ---------------------------------------------------------- validate scalar options
        def _in_range(name, v, lo, hi, lo_open=False, hi_open=False):
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"LWPRPredictor: {name} must be a number, got {type(v).__name__}") from None
            ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok or not math.isfinite(v):
                raise ValueError(f"LWPRPredictor: {name} must be in {'(' if lo_open else '['}{lo}, {hi}"
                                 f"{')' if hi_open else ']'}, got {v}")
            return v
        self.w_gen = _in_range("w_gen", w_gen, 0.0, 1.0, lo_open=True, hi_open=True)
        self.w_prune = _in_range("w_prune", w_prune, 0.0, 1.0, lo_open=True)
        self.init_alpha = _in_range("init_alpha", init_alpha, 0.0, math.inf, lo_open=True, hi_open=True)
        self.meta_rate = _in_range("meta_rate", meta_rate, 0.0, math.inf, hi_open=True)
        self.penalty = _in_range("penalty", penalty, 0.0, math.inf, hi_open=True)
        self.init_lambda = _in_range("init_lambda", init_lambda, 0.0, 1.0, lo_open=True)
        self.final_lambda = _in_range("final_lambda", final_lambda, 0.0, 1.0, lo_open=True)
        self.tau_lambda = _in_range("tau_lambda", tau_lambda, 0.0, 1.0)
        self.add_threshold = _in_range("add_threshold", add_threshold, 0.0, math.inf, hi_open=True)
        self.w_cutoff = _in_range("w_cutoff", w_cutoff, 0.0, 1.0, hi_open=True)
        self.cutoff = _in_range("cutoff", cutoff, 0.0, 1.0, hi_open=True)
        if int(n_reg_init) < 1:
            raise ValueError(f"LWPRPredictor: n_reg_init must be >= 1, got {n_reg_init}")
        self.n_reg_init = min(int(n_reg_init), d)
        if max_rfs is not None and int(max_rfs) < 1:
            raise ValueError(f"LWPRPredictor: max_rfs must be >= 1 or None, got {max_rfs}")
        self.max_rfs = None if max_rfs is None else int(max_rfs)
        if int(auto_norm) < 0:
            raise ValueError(f"LWPRPredictor: auto_norm must be >= 0, got {auto_norm}")
        self.auto_norm = int(auto_norm)
        self.meta, self.diag_only, self.update_D = bool(meta), bool(diag_only), bool(update_D)

        # ---------------------------------------------------------- initial distance metric
        if init_D is None:
            init_D = 25.0 * (2.0 / d) ** 2
        D0 = torch.as_tensor(init_D, dtype=torch.float64)
        if D0.numel() == 1:
            D0 = D0.reshape(()) * torch.eye(d, dtype=torch.float64)
        elif D0.dim() == 1 and D0.numel() == d:
            D0 = torch.diag(D0)
        elif D0.shape != (d, d):
            raise ValueError(f"LWPRPredictor: init_D must be a scalar, ({d},) or ({d}, {d}), "
                             f"got shape {tuple(D0.shape)}")
        D0 = 0.5 * (D0 + D0.T)
        try:
            # D = M^T M with M upper triangular: M = L^T where D = L L^T (Cholesky)
            M0 = torch.linalg.cholesky(D0).T.contiguous()
        except RuntimeError:
            raise ValueError("LWPRPredictor: init_D must be symmetric positive definite") from None
        if not torch.isfinite(M0).all():
            raise ValueError("LWPRPredictor: init_D must be finite")
        self.register_buffer("init_M", M0.to(torch.get_default_dtype()))

        # ---------------------------------------------------------- normalisation (fixed)
        fixed = {}
        for name, val, n in (("norm_in", norm_in, d), ("norm_out", norm_out, m),
                             ("mean_in", mean_in, d), ("mean_out", mean_out, m)):
            fixed[name] = None if val is None else _as_vector(val, n, name)
        for name in ("norm_in", "norm_out"):
            if fixed[name] is not None and not (fixed[name] > 0).all():
                raise ValueError(f"LWPRPredictor: {name} must be > 0, got {fixed[name].tolist()}")
        self._estimate = {k: fixed[k] is None for k in fixed}
        # a mean is estimated only together with its (estimated) scale
        self._estimate["mean_in"] = fixed["mean_in"] is None and fixed["norm_in"] is None
        self._estimate["mean_out"] = fixed["mean_out"] is None and fixed["norm_out"] is None
        dflt = torch.get_default_dtype()
        self.register_buffer("norm_in", (fixed["norm_in"] if fixed["norm_in"] is not None else torch.ones(d, dtype=torch.float64)).to(dflt))
        self.register_buffer("norm_out", (fixed["norm_out"] if fixed["norm_out"] is not None else torch.ones(m, dtype=torch.float64)).to(dflt))
        self.register_buffer("mean_in", (fixed["mean_in"] if fixed["mean_in"] is not None else torch.zeros(d, dtype=torch.float64)).to(dflt))
        self.register_buffer("mean_out", (fixed["mean_out"] if fixed["mean_out"] is not None else torch.zeros(m, dtype=torch.float64)).to(dflt))
        need = any(self._estimate[k] for k in ("norm_in", "norm_out")) and self.auto_norm > 0
        self.register_buffer("norm_ready", torch.tensor(not need))
        n_hold = self.auto_norm if need else 0
        self.register_buffer("hold_x", torch.zeros(n_hold, d))
        self.register_buffer("hold_y", torch.zeros(n_hold, m))
        self.register_buffer("n_hold", torch.zeros((), dtype=torch.long))

        # ---------------------------------------------------------- receptive fields
        self.register_buffer("n_rf", torch.zeros((), dtype=torch.long))
        cap = max(1, int(init_capacity))
        for name, shape, dtype in self._rf_specs():
            self.register_buffer(name, torch.zeros((cap,) + shape, dtype=dtype or dflt))
        self._views = None   # cached views of the active fields for learning
        self._pred = None    # cached local models for prediction

    # ================================================================== layout
    def _rf_specs(self):
        """(name, trailing shape, dtype or None=float) of every per-field buffer."""
        d = self.in_features
        return (
            ("out_idx", (), torch.long),       # output dimension served
            ("n_reg", (), torch.long),         # active projections
            ("c", (d,), None),                 # centre
            ("M", (d, d), None),               # D = M^T M, M upper triangular
            ("alpha", (d, d), None),           # per-element learning rates of M
            ("meta_h", (d, d), None),          # IDBD memory trace
            ("W", (), None),                   # forgetting-weighted sum of w (mean statistics)
            ("x0", (d,), None),                # weighted input mean
            ("beta0", (), None),               # weighted output mean
            ("lam", (d,), None),               # forgetting factor per projection
            ("U", (d, d), None),               # projection directions u_r (rows), unnormalised
            ("SS", (d,), None),                # sum w s^2
            ("SR", (d,), None),                # sum w s res
            ("SZ", (d, d), None),              # sum w z s  (rows)
            ("Nr", (d,), None),                # sum w per projection
            ("SSE", (d + 1,), None),           # sum w res_r^2, r = 0 (mean only) .. d
            ("WE", (), None),                  # sum w since the leave-one-out statistics started
            ("E", (d,), None),                 # sum w e_cv^2          (leave-one-out cost)
            ("H", (d,), None),                 # sum w s e_cv / (1-h)
            ("R", (d,), None),                 # sum w^2 s^2 e_cv^2 / (1-h)
        )

    def _rf_names(self):
        return [s[0] for s in self._rf_specs()]

    @property
    def num_rfs(self) -> int:
        """Number of receptive fields, all outputs together."""
        return int(self.n_rf)

    def rfs_per_output(self) -> list:
        """Number of receptive fields of each output dimension."""
        n = int(self.n_rf)
        return torch.bincount(self.out_idx[:n], minlength=self.out_features).tolist()

    def _ensure_capacity(self, need: int) -> None:
        cap = self.c.shape[0]
        if need <= cap:
            return
        new_cap = max(need, 2 * cap)
        for name in self._rf_names():
            old = getattr(self, name)
            new = old.new_zeros((new_cap,) + tuple(old.shape[1:]))
            new[:cap] = old
            setattr(self, name, new)  # replaces the registered buffer
        self._views = None

    # ================================================================== state dict
    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):
        # per-field buffers and the auto-normalisation hold buffers change size: resize ours to
        # the incoming shapes before the default (shape-checking) copy.
        for name in self._rf_names() + ["hold_x", "hold_y"]:
            key = prefix + name
            if key in state_dict:
                src = state_dict[key]
                own = getattr(self, name)
                if tuple(src.shape) != tuple(own.shape):
                    setattr(self, name, own.new_zeros(src.shape))
        self._views = self._pred = None
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)

    def _apply(self, fn, *args, **kwargs):  # .to() / .double() replace buffers: drop cached views
        self._views = self._pred = None
        return super()._apply(fn, *args, **kwargs)

    # ================================================================== normalisation
    def _normalize_x(self, x):
        return (x - self.mean_in) / self.norm_in

    # ================================================================== prediction
    def _local_models(self, n: int):
        """Unit projections, coefficients and loadings of the first ``n`` fields.

        Returns ``uhat (n, R, d)``, ``beta (n, R)``, ``p (n, R, d)`` with ``R`` the largest
        active number of projections (inactive projections have zero statistics, hence zero
        ``beta`` and ``p``).
        """
        R = int(self.n_reg[:n].max()) if n else 0
        U = self.U[:n, :R]
        uhat = U / U.norm(dim=-1, keepdim=True).clamp_min(_TINY)
        SS = self.SS[:n, :R]
        beta = self.SR[:n, :R] / SS
        p = self.SZ[:n, :R] / SS.unsqueeze(-1)
        return uhat, beta, p

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (N, d_in) -> y (N, d_out)``: activation-weighted mean of the local models (VDS05 eq. 2.1).

        Computed in the model's dtype and returned in ``x``'s; large batches are processed in
        chunks so the ``(N, n_rf, d_in)`` intermediates stay below about 2M elements.
        """
        in_dtype = x.dtype
        x = x.to(self.c.dtype)
        N = x.shape[0]
        n = int(self.n_rf)
        if n == 0:
            # keep the graph connected so derivatives are defined (and zero)
            return (self.mean_out.expand(N, -1) + 0.0 * x.sum(-1, keepdim=True)).to(in_dtype)
        P = self._prediction_cache()
        chunk = max(1, 2_000_000 // (n * self.in_features))
        if N > chunk:
            return torch.cat([self._forward_rfs(xc, P) for xc in x.split(chunk)]).to(in_dtype)
        return self._forward_rfs(x, P).to(in_dtype)

    def _prediction_cache(self) -> dict:
        """What the prediction needs from the state (local models of the active fields).

        The state changes only in ``update``, ``load_state_dict`` and ``.to()``, which drop the
        cache. The cache is built and stored only outside any ``torch.func`` transform: tensors
        made inside a transform (even from plain buffers, even under ``no_grad``) can belong to
        that transform's level, and reusing them after it has exited, or at another level, breaks
        functorch (``level <= current_level`` internal assert). Inside a transform with no cache
        yet, the local models are recomputed from the buffers for this call and not kept, so
        ``forward`` stays a pure function of its input and the buffers.
        """
        if self._pred is not None:
            return self._pred
        if _inside_functorch_transform():
            return self._build_prediction_cache()
        with torch.no_grad():
            self._pred = self._build_prediction_cache()
        return self._pred

    def _build_prediction_cache(self) -> dict:
        n = int(self.n_rf)
        uhat, beta, p = self._local_models(n)
        return dict(c=self.c[:n], M=self.M[:n], x0=self.x0[:n], beta0=self.beta0[:n],
                    uhat=uhat, beta=beta, p=p,
                    onehot=torch.nn.functional.one_hot(self.out_idx[:n], self.out_features).to(self.c.dtype))

    def _forward_rfs(self, x: torch.Tensor, P: dict) -> torch.Tensor:
        dtype = self.c.dtype
        N, n = x.shape[0], P["c"].shape[0]
        xn = self._normalize_x(x)                                      # (N, d)
        zc = xn.unsqueeze(1) - P["c"]                                  # (N, n, d)
        Mz = torch.einsum("kij,nkj->nki", P["M"], zc)                  # (N, n, d)
        w = torch.exp(-0.5 * (Mz * Mz).sum(-1))                        # (N, n)
        if self.cutoff > 0:
            w = w * (w > self.cutoff).to(dtype)
        uhat, beta, p = P["uhat"], P["beta"], P["p"]
        z = xn.unsqueeze(1) - P["x0"]                                  # (N, n, d)
        yk = P["beta0"].expand(N, n)
        for r in range(beta.shape[1]):
            s = (z * uhat[:, r]).sum(-1)                               # (N, n)
            yk = yk + beta[:, r] * s
            z = z - s.unsqueeze(-1) * p[:, r]
        onehot = P["onehot"]                                           # (n, d_out)
        num = (w * yk) @ onehot                                        # (N, d_out)
        den = w @ onehot
        ok = den > _TINY
        yn = torch.where(ok, num / torch.where(ok, den, torch.ones_like(den)), torch.zeros_like(num))
        return yn * self.norm_out + self.mean_out

    @torch.no_grad()
    def activations(self, x: torch.Tensor) -> torch.Tensor:
        """Activations ``w (..., n_rf)`` of every field for ``x (..., d_in)`` (diagnostics)."""
        self._check_x(x)
        n = int(self.n_rf)
        xn = self._normalize_x(x.to(self.c.dtype))
        zc = xn.unsqueeze(-2) - self.c[:n]
        Mz = torch.einsum("kij,...kj->...ki", self.M[:n], zc)
        return torch.exp(-0.5 * (Mz * Mz).sum(-1))

    # ================================================================== learning
    @torch.no_grad()
    def _update(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        self._pred = None
        x = x.to(self.c.dtype)
        y = y.to(self.c.dtype)
        n_created = n_pruned = 0
        if not bool(self.norm_ready):
            k = int(self.n_hold)
            take = min(self.auto_norm - k, x.shape[0])
            self.hold_x[k:k + take] = x[:take]
            self.hold_y[k:k + take] = y[:take]
            self.n_hold += take
            x, y = x[take:], y[take:]
            if int(self.n_hold) < self.auto_norm:
                return {"n_rf": float(self.n_rf), "created": 0.0, "pruned": 0.0,
                        "holding": float(self.n_hold)}
            self._estimate_norms()
            x = torch.cat([self.hold_x, x])
            y = torch.cat([self.hold_y, y])
            self.n_hold.zero_()
        xn = self._normalize_x(x)
        yn = (y - self.mean_out) / self.norm_out
        for i in range(xn.shape[0]):
            c, p = self._update_one(xn[i], yn[i])
            n_created += c
            n_pruned += p
        # rebuild the prediction cache now, outside any transform (the agent calls forward only
        # inside torch.func transforms, where a missing cache is recomputed on every call)
        self._prediction_cache()
        return {"n_rf": float(self.n_rf), "created": float(n_created), "pruned": float(n_pruned)}

    def _estimate_norms(self) -> None:
        """Fix mean/std from the held samples (std floored so constant inputs stay finite)."""
        hx, hy = self.hold_x, self.hold_y
        if self._estimate["norm_in"]:
            self.norm_in.copy_(hx.std(0).clamp_min(1e-6) if hx.shape[0] > 1 else torch.ones_like(self.norm_in))
        if self._estimate["mean_in"]:
            self.mean_in.copy_(hx.mean(0))
        if self._estimate["norm_out"]:
            self.norm_out.copy_(hy.std(0).clamp_min(1e-6) if hy.shape[0] > 1 else torch.ones_like(self.norm_out))
        if self._estimate["mean_out"]:
            self.mean_out.copy_(hy.mean(0))
        self.norm_ready.fill_(True)

    def _get_views(self):
        if self._views is None:
            n = int(self.n_rf)
            self._views = {name: getattr(self, name)[:n] for name in self._rf_names()}
            self._views["_n"] = n
            d = self.in_features
            tri = torch.ones(d, d, dtype=torch.bool, device=self.c.device)
            self._views["_mask"] = (torch.eye(d, dtype=torch.bool, device=self.c.device)
                                    if self.diag_only else torch.triu(tri)).to(self.c.dtype)
            self._set_structure(self._views)
        return self._views

    def _set_structure(self, V) -> None:
        """Cache what changes only when fields or projections are added: active-projection mask
        ``act (n, d_in)``, output one-hot ``(n, d_out)`` and the largest ``n_reg``."""
        d = self.in_features
        n_reg = V["n_reg"]
        V["_act"] = (torch.arange(d, device=n_reg.device) < n_reg.unsqueeze(-1)).to(self.c.dtype)
        V["_onehot"] = torch.nn.functional.one_hot(V["out_idx"], self.out_features).to(self.c.dtype)
        V["_Rmax"] = int(n_reg.max()) if n_reg.numel() else 0

    def _update_one(self, x: torch.Tensor, y: torch.Tensor):
        """Learn one normalised sample ``x (d_in,)``, ``y (d_out,)``. Returns (created, pruned)."""
        V = self._get_views()
        n = V["_n"]
        created = pruned = 0
        if n > 0:
            w = self._learn(V, x, y)
            # w (n,): activations before this sample's update, per output: largest one
            if self.out_features == 1:
                wo = w.unsqueeze(-1)
                w_max, k_max = w.max(0)
                w_max, k_max = [float(w_max)], [int(k_max)]
            else:
                wo = w.unsqueeze(-1) * V["_onehot"]                       # (n, d_out)
                w_max, k_max = wo.max(0)
                w_max, k_max = w_max.tolist(), k_max.tolist()
            if self.w_prune < 1.0 and n >= 2:
                top, ktop = wo.topk(2, dim=0)
                top, ktop = top.tolist(), ktop.tolist()
        else:
            w_max, k_max = [0.0] * self.out_features, [-1] * self.out_features
        for o in range(self.out_features):
            if w_max[o] <= self.w_gen:
                parent = k_max[o] if w_max[o] > 0.0 else -1
                self._add_rf(o, x, y[o], parent)
                created += 1
        if n > 0 and self.w_prune < 1.0 and n >= 2:
            doomed = []
            for o in range(self.out_features):
                if top[1][o] > self.w_prune:
                    a, b = ktop[0][o], ktop[1][o]
                    tr_a = float((self.M[a] ** 2).sum())  # trace(M^T M)
                    tr_b = float((self.M[b] ** 2).sum())
                    doomed.append(a if tr_a > tr_b else b)
            for k in sorted(set(doomed), reverse=True):
                self._remove_rf(k)
                pruned += 1
        return created, pruned

    def _learn(self, V, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """One incremental LWPR step of every field (VDS05 Tables 1 and 3), vectorised.

        Fields activated below ``w_cutoff`` get ``w = 0`` and ``lambda = 1``, which makes every
        update below the identity for them. Returns the activations ``w (n,)``.
        """
        d = self.in_features
        M, c = V["M"], V["c"]
        zc = x - c                                                         # (n, d)
        Mz = torch.einsum("kij,kj->ki", M, zc)                             # (n, d)
        # q clamped: activations below exp(-40) are treated alike, and subnormal floats (which
        # make CPU arithmetic ~100x slower) never appear in the learning path
        w_all = torch.exp(-0.5 * (Mz * Mz).sum(-1).clamp(max=80.0))        # (n,)
        upd = w_all > self.w_cutoff
        if not bool(upd.any()):
            return w_all
        w = torch.where(upd, w_all, torch.zeros_like(w_all))
        yk = y[V["out_idx"]] if self.out_features > 1 else y.expand(w.shape[0])   # (n,)
        act = V["_act"]                                                    # (n, d) active projections
        ua = act * upd.unsqueeze(-1)                                       # updated projections
        lam = 1.0 + ua * (V["lam"] - 1.0)                                  # lambda, 1 where not updated
        wr_all = w.unsqueeze(-1) * act                                     # (n, d)

        # ---- weighted means (VDS05 Table 1): W, x0, beta0; forgetting with the first lambda
        W = V["W"]
        l0 = lam[:, 0]
        W_new = l0 * W + w
        W_safe = W_new.clamp_min(_TINY)
        x0 = V["x0"]
        x0.copy_((l0 * W).unsqueeze(-1) * x0 + w.unsqueeze(-1) * x).div_(W_safe.unsqueeze(-1))
        V["beta0"].copy_((l0 * W * V["beta0"] + w * yk) / W_safe)
        W.copy_(W_new)
        z = x - x0                                                         # (n, d)
        res = yk - V["beta0"]                                              # (n,)
        SSE = V["SSE"]
        SSE[:, 0] = l0 * SSE[:, 0] + w * res * res

        # ---- incremental PLS, one projection at a time (VDS05 Table 1). Only what the next
        # projection needs is updated inside the loop; the rest is done for all projections at once.
        U, SS, SR, SZ = V["U"], V["SS"], V["SR"], V["SZ"]
        Rm = V["_Rmax"]
        s_l, ecv_l, res_l = [], [], []
        for r in range(Rm):
            wr, lr = wr_all[:, r], lam[:, r]
            u = U[:, r]
            u.mul_(lr.unsqueeze(-1)).add_(z * (wr * res).unsqueeze(-1))
            s = (z * u).sum(-1) / u.norm(dim=-1).clamp_min(_TINY)          # (n,) projection of z
            ss, sr, sz = SS[:, r], SR[:, r], SZ[:, r]
            e_cv = res - s * (sr / ss)                                     # leave-one-out residual
            ws = wr * s
            ss.mul_(lr).add_(ws * s)
            sr.mul_(lr).add_(ws * res)
            sz.mul_(lr.unsqueeze(-1)).add_(z * ws.unsqueeze(-1))
            inv_ss = 1.0 / ss
            res = res - s * (sr * inv_ss)                                  # residual after projection r
            z = z - sz * (s * inv_ss).unsqueeze(-1)
            s_l.append(s), ecv_l.append(e_cv), res_l.append(res)
        S, ECV, RES = torch.stack(s_l, -1), torch.stack(ecv_l, -1), torch.stack(res_l, -1)   # (n, Rm)
        lr, wr = lam[:, :Rm], wr_all[:, :Rm]
        Nr = V["Nr"]
        Nr[:, :Rm] = lr * Nr[:, :Rm] + wr
        SSE[:, 1:Rm + 1] = lr * SSE[:, 1:Rm + 1] + wr * RES * RES
        if self.update_D:
            # leave-one-out derivative (RFWR eqs. per projection, VDS05 Table 3), with P = 1/SS
            # and the hat value h = w s^2 P of this sample. The leave-one-out statistics E, H, R
            # start once the field holds more than 2 d_in (weighted) samples: before that the LOO
            # errors are meaningless and, kept in E, would bias dJ/dw towards widening the field
            # for a long time (E is forgotten slowly).
            loo = (W > 2.0 * d).to(w.dtype)                                # (n,) LOO stats active
            WE = V["WE"]
            WE.copy_(l0 * WE + w * loo)
            WE_safe = WE.clamp_min(_TINY).unsqueeze(-1)
            E, H, R = V["E"][:, :Rm], V["H"][:, :Rm], V["R"][:, :Rm]
            wl = wr * loo.unsqueeze(-1)
            P = 1.0 / SS[:, :Rm]
            S2, E2 = S * S, ECV * ECV
            ihm = 1.0 / (1.0 - (wl * S2 * P).clamp(max=0.9))   # 1/(1-h), bounded for the first samples
            E.mul_(lr).add_(wl * E2)
            # E / WE / WE, not E / WE^2: in float32 _TINY^2 underflows to 0 and 0/0 was NaN
            term = -E / WE_safe / WE_safe + (E2 - 2.0 * P * S * RES * H - 2.0 * P * P * S2 * R) / WE_safe
            dJ1dw = (term * act[:, :Rm]).sum(-1)
            H.mul_(lr).add_(wl * S * ECV * ihm)
            R.mul_(lr).add_(wl * wl * S2 * E2 * ihm)

        # ---- distance metric: M <- M - alpha * dJ/dM (VDS05 Table 3)
        if self.update_D:
            self._update_metric(V, w * loo, zc, Mz, dJ1dw, W_safe, upd & (WE > 2.0 * d))

        # ---- add a projection where the last one paid off (VDS05 sec. 3.2)
        n_reg = V["n_reg"]
        idx = (n_reg - 1).unsqueeze(-1)
        mse_last = SSE.gather(1, idx + 1).squeeze(-1) / Nr.gather(1, idx).squeeze(-1).clamp_min(_TINY)
        mse_prev_den = torch.where(n_reg > 1, Nr.gather(1, (idx - 1).clamp_min(0)).squeeze(-1), W)
        mse_prev = SSE.gather(1, idx).squeeze(-1) / mse_prev_den.clamp_min(_TINY)
        grow = (upd & (n_reg < d) & (mse_last < self.add_threshold * mse_prev)
                & (Nr.gather(1, idx).squeeze(-1) > 0.99 * W) & (W > 2.0 * d))
        # ---- forgetting schedule, advanced for the projections just updated
        lam_all = V["lam"]
        lam_all.add_(ua * ((1.0 - self.tau_lambda) * (self.final_lambda - lam_all)))
        if bool(grow.any()):
            n_reg.add_(grow.long())
            self._set_structure(V)
        return w_all

    def _update_metric(self, V, w, zc, Mz, dJ1dw, W, trusted):
        """Gradient step on ``M`` for the penalised leave-one-out cost (VDS05 Table 3).

        ``dJ/dM = dJ1/dw * dw/dM + (w/W) dJ2/dM`` with ``dw/dM = -w (M z) z^T`` (``z = x - c``)
        and ``dJ2/dM = 4 gamma/d_in M D`` (``J2 = gamma/d_in sum D_ij^2``), restricted to the
        upper triangle (or diagonal) of ``M``. A step that would change an element of ``M`` by more
        than 10% of the field's largest diagonal element is not taken and halves that field's
        learning rates (a safeguard, as in the C library's step-size reduction).
        """
        d = self.in_features
        M, alpha, mask = V["M"], V["alpha"], V["_mask"]
        if not bool(trusted.any()):
            return
        gam = self.penalty / d
        D = M.transpose(-1, -2) @ M
        dwdM = -w[:, None, None] * Mz.unsqueeze(-1) * zc.unsqueeze(-2)         # (n, d, d)
        dJ2dM = 4.0 * gam * (M @ D)
        g = (dJ1dw[:, None, None] * dwdM + (w / W)[:, None, None] * dJ2dM) * mask
        if self.meta:
            # IDBD (VDS05 Table 3): log alpha <- log alpha - mu g h ; h <- h (1 - alpha g2)^+ - alpha g
            # with the curvature g2 ~ dJ1/dw d2w/dM2 + (w/W) d2J2/dM2 (the (dw/dM)^2 d2J1/dw2 term
            # is dropped: no cheap incremental estimate of d2J1/dw2 is kept).
            h = V["meta_h"]
            log_a = alpha.log() - self.meta_rate * g * h
            a_new = torch.where(trusted[:, None, None], log_a.exp(), alpha)
            d2w = w[:, None, None] * zc.unsqueeze(-2) ** 2 * (Mz.unsqueeze(-1) ** 2 - 1.0)
            rown = (M * M).sum(-1, keepdim=True)
            d2J2 = 4.0 * gam * (torch.diagonal(D, dim1=-2, dim2=-1).unsqueeze(-2) + rown + M * M)
            g2 = dJ1dw[:, None, None] * d2w + (w / W)[:, None, None] * d2J2
            h_new = h * (1.0 - a_new * g2).clamp_min(0.0) - a_new * g
            h.copy_(torch.where(trusted[:, None, None], h_new * mask, h))
            alpha.copy_(a_new)
        step = alpha * g
        diag_max = torch.diagonal(M, dim1=-2, dim2=-1).abs().amax(-1)          # (n,)
        too_big = step.abs().flatten(1).amax(-1) > 0.1 * diag_max
        ok = trusted & ~too_big
        M.sub_(step * ok[:, None, None].to(step.dtype))
        shrink = trusted & too_big
        alpha.mul_((1.0 - 0.5 * shrink.to(alpha.dtype))[:, None, None])

    def _add_rf(self, out: int, x: torch.Tensor, y: torch.Tensor, parent: int) -> None:
        """New field for output ``out`` centred on the normalised sample ``x``, learned from it."""
        n = int(self.n_rf)
        M_init = self.M[parent].clone() if parent >= 0 else self.init_M.to(self.c.dtype)
        if self.max_rfs is not None:
            of_out = (self.out_idx[:n] == out)
            if int(of_out.sum()) >= self.max_rfs:
                # replace the field of this output with the least (forgetting-weighted) data
                cand = torch.where(of_out, self.W[:n], torch.full_like(self.W[:n], math.inf))
                k = int(cand.argmin())
                self._init_rf(k, out, x, M_init)
                self._learn_single(k, x, y)
                return
        self._ensure_capacity(n + 1)
        self._init_rf(n, out, x, M_init)
        self.n_rf += 1
        self._views = None
        self._learn_single(n, x, y)

    def _learn_single(self, k: int, x: torch.Tensor, y: torch.Tensor) -> None:
        """Fold the creating sample into the new field ``k`` only (its activation is 1)."""
        sub = {name: getattr(self, name)[k:k + 1] for name in self._rf_names()}
        sub["_n"] = 1
        sub["_mask"] = self._get_views()["_mask"]
        self._set_structure(sub)
        yy = y.new_zeros(self.out_features)
        yy[int(self.out_idx[k])] = y
        self._learn(sub, x, yy)

    def _init_rf(self, k: int, out: int, x: torch.Tensor, M_init: torch.Tensor) -> None:
        for name in self._rf_names():
            getattr(self, name)[k].zero_()
        self.out_idx[k] = out
        self.n_reg[k] = self.n_reg_init
        self.c[k] = x
        self.M[k] = M_init
        self.alpha[k] = self.init_alpha
        self.x0[k] = x
        self.lam[k] = self.init_lambda
        self.SS[k] = 1e-10  # the C library's tiny initial SS: beta = SR/SS = 0 before any data
        self._views = None  # cached structure (active projections, output one-hot) changed

    def _remove_rf(self, k: int) -> None:
        """Remove field ``k`` by moving the last active field into its slot."""
        last = int(self.n_rf) - 1
        if k != last:
            for name in self._rf_names():
                buf = getattr(self, name)
                buf[k] = buf[last]
        self.n_rf -= 1
        self._views = None

    def extra_repr(self) -> str:
        return (f"in_features={self.in_features}, out_features={self.out_features}, "
                f"n_rf={int(self.n_rf)}, max_rfs={self.max_rfs}")
