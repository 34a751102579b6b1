"""Online Gaussian-process regression on a bounded, curated support set.

MODEL
-----
One independent GP per output dimension ``j = 1..d_out`` (batched), in normalised units
``x_n = (x - mean_x) / std_x``, ``y_n = (y - mean_y) / std_y``, zero prior mean and an ARD kernel

    RBF:        k_j(x, z) = s_j^2 exp(-r^2 / 2)
    Matern-5/2: k_j(x, z) = s_j^2 (1 + sqrt(5) r + 5/3 r^2) exp(-sqrt(5) r),
                r^2 = sum_i (x_i - z_i)^2 / l_ji^2,

with positive lengthscales ``l_j (d_in,)``, outputscale ``s_j^2`` and noise ``sigma_j^2``
(GPyTorch ``ScaleKernel`` / ``RBFKernel`` | ``MaternKernel`` / ``GaussianLikelihood`` modules: raw
parameters behind a softplus). On the support set ``X (m, d_in)``, ``Y (m, d_out)``:

    mean_j(x) = k_j(x, X) alpha_j,          alpha_j = (K_j + sigma_j^2 I)^-1 y_j     (R&W eq. 2.25)
    var_j(x)  = s_j^2 - k_j(x, X) Q_j k_j(X, x),   Q_j = (K_j + sigma_j^2 I)^-1     (R&W eq. 2.26)

FAST PATH
---------
``forward`` is the cached posterior mean only: ``alpha`` and the lengthscale-scaled support points
are cached after every change of the support set, hyper-parameters or normalisers, and the
kernel is evaluated with plain torch ops (no GPyTorch call, no linear solve). The cache is a set
of buffers of the full capacity ``max_support`` (weight 0 in the unused slots), written in place,
so nothing in ``forward`` depends on the value of ``n_support``: ``FastAgent``'s traced
(inductor) step takes the buffers as graph inputs and stays valid while the set changes. A
forward +
Jacobian at batch 1 costs under a millisecond (see ``bench/bench_gp.py``) instead of GPyTorch's
default predictive path (~100 ms at m = 1000). It is evaluated in float64 whatever the input
dtype (output cast back): with a small noise ``alpha`` is large with both signs and a float32
``k^T alpha`` loses ~1e-2 (measured). The RBF path is differentiable to any order in ``x``; the
Matern-5/2 path is twice differentiable except exactly at a support point (``r = 0``), where the
``sqrt`` is clamped and the second derivative misses the ``-5/3 s^2 / l^2`` term.

ONLINE SUPPORT SET
------------------
The support set is kept as ``L = chol(K + sigma^2 I)`` and ``v = L^-1 y`` (float64 whatever the
module dtype, preallocated for ``max_support`` points, batched over outputs). Everything needed
online comes from ``l = L^-1 k(X, x)``: ``mean = l^T v``, ``var = s^2 - |l|^2``. (An explicit
inverse ``(K + sigma^2 I)^-1`` updated by block formulas was tried first and blew up: with noise
at 1e-6 of the outputscale its round-off exceeds the noise.)

* **insertion** of a streamed point ``(x*, y*)`` when the model is uncertain *or* wrong there, for
  any output ``j``:  ``var_j(x*) > max(var_threshold * sigma_j^2, var_floor_j)``  (information
  gain ``0.5 log(1 + var/sigma^2)`` above ``0.5 log(1 + var_threshold)``) or
  ``(y*_j - mean_j(x*))^2 > err_threshold^2 (var_j(x*) + sigma_j^2)`` (a standardised error above
  ``err_threshold``). ``var_floor`` is 0 until the set is full; then it is the smallest
  leave-one-out latent variance of a member (``1 / Q_ii - sigma^2``): a merely uncertain point
  must be less redundant than the most redundant member to get in. Without this gate a budget
  too small for the data made nearly every sample an insertion + eviction (measured: 75% of a
  noisy stream at m = 30). The bordering update of ``L`` and ``v`` (one triangular solve) is O(m^2)
  and exact (it is the next row of the Cholesky factorisation), so nothing drifts.
* **eviction** when a point must be inserted into a full set: ``evict_batch`` points are removed
  at once, then ``L`` is recomputed (O(m^3), amortised over ``evict_batch`` insertions).
  ``"loo"`` (default) removes greedily the point with the smallest leave-one-out error summed over
  outputs, ``sum_j (alpha_ji / Q_jii)^2`` (R&W eq. 5.12: the point the others predict best, the
  least information), downdating ``diag(Q)`` and ``alpha`` after each pick so that two redundant
  neighbours are not both dropped; ``"fifo"`` removes the oldest points (for drifting dynamics).
  The point being inserted is not a removal candidate.
* **refit** of the hyper-parameters: L-BFGS (``refit_steps`` iterations, strong-Wolfe line search)
  on GPyTorch's exact marginal likelihood of the support set (a random subset of at most
  ``refit_points`` of it), after ``refit_first`` insertions, then at doubling intervals up to
  every ``refit_every`` insertions, and also at the end of the normaliser warm-up and at each
  doubling of the number of samples seen, if anything was inserted since the last refit; ``L``
  is then recomputed. Refits follow insertions: once the model stops being surprised, its
  hyper-parameters stop moving.

FORGETTING
----------
After a change of the function (the body changed: :meth:`GPPredictor.forget_samples`, called by
the experiments' change detector), the support points inserted before it are *stale*: they
still define the predictions, but they conflict with the new data, and with a small noise two
nearby points with different targets make the posterior oscillate wildly. So from then on
(i) a streamed sample that the model gets wrong (standardised error above ``err_threshold``)
first removes every stale support point whose kernel correlation with it exceeds
``forget_corr`` for some output (then ``L`` is recomputed), and is then screened and inserted as
usual; (ii) a full set evicts stale points first. The old body is thus replaced locally, where
new data contradict it, and kept elsewhere until evicted.

NORMALISATION
-------------
The base class's :class:`RunningNormalizer` instances observe the first ``warmup`` streamed samples and are
then frozen. The support set is stored in raw units, and while the normalisers still move the
whole cache (``L``, ``v``, prediction cache) is recomputed from the raw support after every
``update`` call, so the cached posterior never silently refers to stale normalisation. After the
warm-up nothing changes the normalisers any more.

STATE
-----
Support buffers (capacity ``max_support`` rows plus a count ``n_support``), ``L`` and ``v``
(float64, whatever the module dtype) are buffers, so ``state_dict`` round-trips restore exactly the
same predictions and the same future updates. The prediction cache is rebuilt on load and after
``.to()``; call :meth:`GPPredictor.recompute` after editing hyper-parameters by hand.
"""
from __future__ import annotations

import copy
import math
import warnings

import gpytorch
import torch

from linear_operator.utils.errors import NanError, NotPSDError
from linear_operator.utils.warnings import NumericalWarning

from torch_aif.learners.base import Predictor, RunningNormalizer

#: the numerical failures a hyper-parameter refit can meet (a kernel matrix that is not positive
#: definite or has NaNs, a failed Cholesky); anything else is a bug and propagates
REFIT_ERRORS = (NotPSDError, NanError, torch.linalg.LinAlgError)

_KERNELS = ("rbf", "matern52")
_EVICTIONS = ("loo", "fifo")
#: max. elements of one (d_out, rows, m, d_in) difference tensor in the kernel evaluation
_CHUNK_ELEMENTS = 1 << 22


def ard_kernel(xs: torch.Tensor, zs: torch.Tensor, kind: str) -> torch.Tensor:
    """Unit-outputscale ARD kernel on lengthscale-scaled inputs.

    ``xs (B, N, d)``, ``zs (B, m, d)`` (already divided by the lengthscales) ->
    ``k (B, N, m)`` with ``r^2 = |xs - zs|^2``; ``exp(-r^2/2)`` (RBF) or
    ``(1 + sqrt5 r + 5/3 r^2) exp(-sqrt5 r)`` (Matern-5/2). Differences are formed explicitly
    (no ``|x|^2 + |z|^2 - 2 x.z`` cancellation), chunked over ``N`` to bound memory.
    """
    B, N, d = xs.shape
    m = zs.shape[1]
    rows = max(1, _CHUNK_ELEMENTS // max(1, B * m * d))
    out = []
    for s in range(0, max(N, 1), rows):
        diff = xs[:, s:s + rows, None, :] - zs[:, None, :, :]  # (B, n, m, d)
        r2 = diff.square().sum(-1)  # (B, n, m)
        if kind == "rbf":
            out.append(torch.exp(-0.5 * r2))
        else:
            # clamp: sqrt is not differentiable at 0 (where dk/dr = 0 anyway)
            r = r2.clamp_min(1e-30).sqrt()
            out.append((1.0 + math.sqrt(5.0) * r + (5.0 / 3.0) * r2) * torch.exp(-math.sqrt(5.0) * r))
    return torch.cat(out, dim=1) if len(out) > 1 else out[0]


def _gram(z: torch.Tensor, kind: str) -> torch.Tensor:
    """Gram matrix ``k(z, z) (B, m, m)`` of scaled points ``z (B, m, d)`` (no gradients needed):
    ``r^2 = |z_i|^2 + |z_j|^2 - 2 z_i.z_j`` by one matmul (in float64 the cancellation error is
    ~1e-15 relative), exactly 0 on the diagonal."""
    sq = z.square().sum(-1)
    r2 = (sq[:, :, None] + sq[:, None, :] - 2.0 * z @ z.mT).clamp_min_(0.0)
    r2.diagonal(dim1=-2, dim2=-1).zero_()
    if kind == "rbf":
        return torch.exp(-0.5 * r2)
    r = r2.sqrt()
    return (1.0 + math.sqrt(5.0) * r + (5.0 / 3.0) * r2) * torch.exp(-math.sqrt(5.0) * r)


class _BatchExactGP(gpytorch.models.ExactGP):
    """Batched (one GP per output) ExactGP used only to evaluate GPyTorch's exact MLL in refits."""

    def __init__(self, train_x, train_y, likelihood, covar_module, batch_shape):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch_shape)
        self.covar_module = covar_module

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def gpytorch_exact_reference(p: "GPPredictor"):
    """A fresh GPyTorch ExactGP (one per output, float64, eval mode) on ``p``'s support set.

    Built from new GPyTorch kernel and likelihood modules carrying ``p``'s hyper-parameter
    values, on the normalised support set ``(x_n, y_n)``; returns ``(model, likelihood)``. Its
    predictive distribution (GPyTorch's own path) is an independent reference for ``p``'s
    cached fast path (tests, ``bench/bench_gp.py``). Call the model on normalised inputs expanded
    to ``(d_out, N, d_in)``; outputs are in normalised units.
    """
    m, d, k = int(p.n_support), p.in_features, p.out_features
    xn = ((p.support_x[:m] - p.x_norm.mean) / p.x_norm.std).double()
    yn = ((p.support_y[:m] - p.y_norm.mean) / p.y_norm.std).T.contiguous().double()  # (k, m)
    bs = torch.Size([k])
    base = (gpytorch.kernels.RBFKernel(ard_num_dims=d, batch_shape=bs) if p.kernel == "rbf" else
            gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=d, batch_shape=bs))
    cov = gpytorch.kernels.ScaleKernel(base, batch_shape=bs).double()
    lik = gpytorch.likelihoods.GaussianLikelihood(
        batch_shape=bs, noise_constraint=gpytorch.constraints.GreaterThan(1e-8)).double()
    cov.base_kernel.lengthscale = p.lengthscale.detach().double()[:, None, :]
    cov.outputscale = p.outputscale.detach().double()
    lik.noise = p.noise.detach().double()[:, None]
    model = _BatchExactGP(xn.expand(k, m, d), yn, lik, cov, bs).eval()
    lik.eval()
    return model, lik


class GPPredictor(Predictor):
    """Online sparse-support GP regression ``x (..., d_in) -> y (..., d_out)`` (see module doc).

    Options (keyword only):

    * ``kernel``: ``"rbf"`` (default) or ``"matern52"``.
    * ``max_support``: support-set capacity ``m_max`` (default 500). Memory O(d_out m_max^2),
      update O(d_out m^2) per streamed sample, forward O(d_out m d_in).
    * ``var_threshold``: insert if posterior variance > ``var_threshold * noise`` (default 1.0;
      once the set is full, also > the admission floor ``var_floor``).
    * ``err_threshold``: insert if the standardised error exceeds it (default 3.0).
    * ``eviction``: ``"loo"`` (default) or ``"fifo"``.
    * ``warmup``: samples observed by the normalisers before they freeze (default 1000; 0 = no
      normalisation).
    * ``refit_first``, ``refit_every``, ``refit_steps``: hyper-parameter refit schedule and
      L-BFGS iterations (defaults 300, 200, 30); ``refit_every=0`` disables refits. A first refit
      on few, correlated points can land in the "everything is noise" optimum of the MLL, after
      which nothing qualifies for insertion and nothing is refitted again (measured on the
      simulator's ``h`` stream with ``refit_first=32``: noise 0.85, nMSE 0.65 for good).
    * ``refit_points``: the MLL of a refit uses a random subset of at most that many support
      points (default 300; the MLL costs O(m^3) per evaluation).
    * ``evict_batch``: points removed at once when the set is full (default ``max_support // 10``).
    * ``min_noise``: lower bound of the noise variance in normalised units (default 1e-6).
    * ``init_lengthscale``, ``init_outputscale``, ``init_noise``: initial hyper-parameters in
      normalised units (defaults 1.0, 1.0, 1e-2).
    * ``forget_corr``: after :meth:`forget_samples`, a wrongly predicted sample removes the stale
      support points correlated with it above this (default 0.1, i.e. within ~2.1 lengthscales
      for the RBF kernel; 0.5 left conflicting neighbours in ``adapt`` and the posterior blew up,
      see the README's adaptation table).

    ``update`` returns, besides the base's ``n``, ``rejected``, ``n_seen``: ``inserted``,
    ``evicted``, ``refits`` (this call), ``support`` (size now), ``refit_failures`` (refits so far
    in which an evaluation failed numerically, :data:`REFIT_ERRORS`), and the mean ``noise``,
    ``lengthscale``, ``outputscale`` over outputs (normalised units). Also:
    :meth:`predict_var` (posterior variance), :meth:`refit`, :meth:`recompute`.
    """

    kind = "gp"
    #: the factor and the prediction cache stay float64 whatever the module dtype
    FLOAT64_BUFFERS = ("L", "v", "pred_mu_x", "pred_w", "pred_z", "pred_c", "pred_mu_y")

    def __init__(self, in_features: int, out_features: int, *, kernel: str = "rbf",
                 max_support: int = 500, var_threshold: float = 1.0, err_threshold: float = 3.0,
                 eviction: str = "loo", warmup: int = 1000, refit_first: int = 300,
                 refit_every: int = 200, refit_steps: int = 30, refit_points: int = 300,
                 evict_batch: int | None = None, min_noise: float = 1e-6,
                 init_lengthscale: float = 1.0, init_outputscale: float = 1.0,
                 init_noise: float = 1e-2, forget_corr: float = 0.1):
        super().__init__(in_features, out_features)
        name = type(self).__name__
        if not isinstance(kernel, str) or kernel not in _KERNELS:
            raise ValueError(f"{name}: kernel must be one of {_KERNELS}, got {kernel!r}")
        if not isinstance(eviction, str) or eviction not in _EVICTIONS:
            raise ValueError(f"{name}: eviction must be one of {_EVICTIONS}, got {eviction!r}")
        if evict_batch is None:
            evict_batch = max(1, max_support // 10)
        ints = dict(max_support=max_support, warmup=warmup, refit_first=refit_first,
                    refit_every=refit_every, refit_steps=refit_steps, refit_points=refit_points,
                    evict_batch=evict_batch)
        for key, val in ints.items():
            if isinstance(val, bool) or not isinstance(val, int):
                raise TypeError(f"{name}: {key} must be an int, got {type(val).__name__}")
        floats = dict(var_threshold=var_threshold, err_threshold=err_threshold,
                      min_noise=min_noise, init_lengthscale=init_lengthscale,
                      init_outputscale=init_outputscale, init_noise=init_noise)
        for key, val in floats.items():
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise TypeError(f"{name}: {key} must be a number, got {type(val).__name__}")
        if max_support < 1:
            raise ValueError(f"{name}: max_support must be >= 1, got {max_support}")
        for key in ("warmup", "refit_every", "refit_steps"):
            if ints[key] < 0:
                raise ValueError(f"{name}: {key} must be >= 0, got {ints[key]}")
        for key in ("refit_first", "evict_batch", "refit_points"):
            if ints[key] < 1:
                raise ValueError(f"{name}: {key} must be >= 1, got {ints[key]}")
        for key in ("var_threshold", "err_threshold"):
            if not floats[key] >= 0:
                raise ValueError(f"{name}: {key} must be >= 0, got {floats[key]}")
        for key in ("min_noise", "init_lengthscale", "init_outputscale"):
            if not floats[key] > 0 or not math.isfinite(floats[key]):
                raise ValueError(f"{name}: {key} must be a finite number > 0, got {floats[key]}")
        if not (init_noise > min_noise and math.isfinite(init_noise)):
            raise ValueError(f"{name}: init_noise must be finite and > min_noise={min_noise}, "
                             f"got {init_noise}")

        self.kernel = kernel
        self.max_support = max_support
        self.var_threshold = float(var_threshold)
        self.err_threshold = float(err_threshold)
        self.eviction = eviction
        self.warmup = warmup
        self.refit_first = refit_first
        self.refit_every = refit_every
        self.refit_steps = refit_steps
        self.refit_points = refit_points
        self.evict_batch = min(ints["evict_batch"], max_support)
        self.min_noise = float(min_noise)
        if isinstance(forget_corr, bool) or not isinstance(forget_corr, (int, float)) \
                or not 0.0 < forget_corr < 1.0:
            raise ValueError(f"{name}: forget_corr must be in (0, 1), got {forget_corr!r}")
        self.forget_corr = float(forget_corr)

        d_in, d_out = self.in_features, self.out_features
        bs = torch.Size([d_out])
        if kernel == "rbf":
            base = gpytorch.kernels.RBFKernel(ard_num_dims=d_in, batch_shape=bs)
        else:
            base = gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=d_in, batch_shape=bs)
        self.covar_module = gpytorch.kernels.ScaleKernel(base, batch_shape=bs)
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=bs, noise_constraint=gpytorch.constraints.GreaterThan(min_noise))
        self.covar_module.base_kernel.lengthscale = float(init_lengthscale)
        self.covar_module.outputscale = float(init_outputscale)
        self.likelihood.noise = float(init_noise)

        self.x_norm = RunningNormalizer(d_in)
        self.y_norm = RunningNormalizer(d_out)
        if warmup == 0:
            self.x_norm.freeze()
            self.y_norm.freeze()

        cap = max_support
        self.register_buffer("support_x", torch.zeros(cap, d_in))
        self.register_buffer("support_y", torch.zeros(cap, d_out))
        self.register_buffer("support_t", torch.zeros(cap, dtype=torch.long))  # insertion index
        self.register_buffer("n_support", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_inserted", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_evicted", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_refits", torch.zeros((), dtype=torch.long))
        # refits in which some MLL evaluation failed numerically (REFIT_ERRORS; the best values
        # seen were kept); returned by update() as refit_failures
        self.register_buffer("n_refit_failures", torch.zeros((), dtype=torch.long))
        self.register_buffer("next_refit", torch.tensor(refit_first, dtype=torch.long))
        self.register_buffer("next_refit_seen", torch.tensor(max(warmup, 1), dtype=torch.long))
        self.register_buffer("inserted_at_refit", torch.zeros((), dtype=torch.long))
        # float64 whatever the module dtype (kept by _apply): L = chol(K + s^2 I), v = L^-1 y
        self.register_buffer("L", torch.eye(cap, dtype=torch.float64).repeat(d_out, 1, 1))
        self.register_buffer("v", torch.zeros(d_out, cap, dtype=torch.float64))
        # prediction cache of the fast path (_build_pred_cache): fixed capacity, zero weights
        # beyond the support, so the forward has no value-dependent shape and traces (FastAgent)
        f64 = torch.float64
        self.register_buffer("pred_mu_x", torch.zeros(d_in, dtype=f64), persistent=False)
        self.register_buffer("pred_w", torch.ones(d_out, d_in, dtype=f64), persistent=False)
        self.register_buffer("pred_z", torch.zeros(d_out, cap, d_in, dtype=f64), persistent=False)
        self.register_buffer("pred_c", torch.zeros(d_out, cap, 1, dtype=f64), persistent=False)
        self.register_buffer("pred_mu_y", torch.zeros(d_out, dtype=f64), persistent=False)
        # smallest leave-one-out variance of a member when the set is full (admission floor)
        self.register_buffer("var_floor", torch.zeros(d_out))
        # support points inserted before this insertion index are stale (forget_samples)
        self.register_buffer("stale_before", torch.zeros((), dtype=torch.long))
        self.register_load_state_dict_post_hook(lambda module, _keys: module._sync())
        self._sync()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints written before forget_samples existed: nothing stale
        state_dict.setdefault(prefix + "stale_before", torch.zeros((), dtype=torch.long))
        # ... and before refit failures were counted: none counted
        state_dict.setdefault(prefix + "n_refit_failures", torch.zeros((), dtype=torch.long))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ hyper-parameters
    @property
    def lengthscale(self) -> torch.Tensor:
        """ARD lengthscales ``(d_out, d_in)`` in normalised input units."""
        return self.covar_module.base_kernel.lengthscale.reshape(self.out_features, self.in_features)

    @property
    def outputscale(self) -> torch.Tensor:
        """Prior variances ``s^2 (d_out,)`` in normalised output units."""
        return self.covar_module.outputscale.reshape(self.out_features)

    @property
    def noise(self) -> torch.Tensor:
        """Noise variances ``sigma^2 (d_out,)`` in normalised output units."""
        return self.likelihood.noise.reshape(self.out_features)

    def _hypers64(self):
        with torch.no_grad():
            return (self.lengthscale.detach().to(torch.float64),
                    self.outputscale.detach().to(torch.float64),
                    self.noise.detach().to(torch.float64))

    # ------------------------------------------------------------------ float64 core
    def _sync(self) -> None:
        """Rebuild the derived float64 work state from the buffers and parameters (no
        factorisation): hyper-parameters, normaliser statistics and the lengthscale-scaled
        normalised support ``z (d_out, max_support, d_in)``, then the prediction cache."""
        with torch.no_grad():
            ls, s2, noise = self._hypers64()
            f64 = torch.float64
            w = dict(ls=ls, s2=s2, noise=noise,
                     x_mu=self.x_norm.mean.to(f64).clone(), x_std=self.x_norm.std.to(f64),
                     y_mu=self.y_norm.mean.to(f64).clone(), y_std=self.y_norm.std.to(f64))
            xn = (self.support_x.to(f64) - w["x_mu"]) / w["x_std"]  # (cap, d_in)
            w["z"] = xn[None] / ls[:, None, :]  # (d_out, cap, d_in)
            self._w = w
        self._build_pred_cache()

    def _norm64(self, x: torch.Tensor, y: torch.Tensor | None = None):
        """Normalise ``x (N, d_in)`` (and ``y (N, d_out)``, returned transposed ``(d_out, N)``)
        with the normaliser statistics of the work state, in float64."""
        w = self._w
        xn = (x.to(torch.float64) - w["x_mu"]) / w["x_std"]
        if y is None:
            return xn
        return xn, ((y.to(torch.float64) - w["y_mu"]) / w["y_std"]).T

    def _support_n64(self):
        m = int(self.n_support)
        return self._norm64(self.support_x[:m], self.support_y[:m])

    def _factorize(self, floor: bool = True) -> None:
        """``L = chol(K + sigma^2 I)``, ``v = L^-1 y`` from the support set (float64, O(d_out m^3)),
        and (``floor``), when the set is (nearly) full, the admission floor ``var_floor_j = min_i (1 / Q_jii -
        sigma_j^2)``: the smallest leave-one-out latent variance of a member (R&W eq. 5.12)."""
        self._sync()
        w = self._w
        m = int(self.n_support)
        self._reset_factor()
        self.var_floor.zero_()
        if m == 0:
            return
        K = w["s2"][:, None, None] * _gram(w["z"][:, :m], self.kernel)
        K.diagonal(dim1=-2, dim2=-1).add_(w["noise"][:, None])
        L, info = torch.linalg.cholesky_ex(K)
        jitter = 1e-10
        while bool((info > 0).any()):
            if jitter > 1e-2:
                raise RuntimeError(f"{type(self).__name__}: support kernel matrix is not "
                                   f"positive definite even with jitter {jitter:g}")
            K.diagonal(dim1=-2, dim2=-1).add_(jitter * w["s2"][:, None])
            L, info = torch.linalg.cholesky_ex(K)
            jitter *= 10
        self.L[:, :m, :m] = L
        yn = self._support_n64()[1]
        self.v[:, :m] = torch.linalg.solve_triangular(L, yn[..., None], upper=False)[..., 0]
        if floor and m >= self.max_support - self.evict_batch:
            diag = torch.cholesky_inverse(self.L).diagonal(dim1=-2, dim2=-1)[:, :m]
            floor = (1.0 / diag - w["noise"][:, None]).amin(-1).clamp_min(0.0)
            self.var_floor.copy_(floor.to(self.var_floor.dtype))

    @torch.no_grad()
    def recompute(self) -> None:
        """Recompute ``L``, ``v`` and the prediction cache from the support set, the
        hyper-parameters and the normalisers (call it after editing any of them by hand)."""
        self._factorize()
        self._build_pred_cache()

    def _reset_factor(self) -> None:
        """Empty factor: ``L = I``, ``v = 0``. Unused slots keep a unit diagonal and zero
        off-diagonal, so triangular solves run on the whole (contiguous) capacity block and give
        exact zeros beyond the ``m`` support points: slicing ``L[:, :m, :m]`` would copy it on every
        solve (measured 15x slower at m = 1000)."""
        self.L.zero_()
        self.L.diagonal(dim1=-2, dim2=-1).fill_(1.0)
        self.v.zero_()

    def _alpha64(self) -> torch.Tensor:
        """``alpha = L^-T v = (K + sigma^2 I)^-1 y``, ``(d_out, m)``."""
        m = int(self.n_support)
        mb = self._block(m)
        return torch.linalg.solve_triangular(self.L[:, :mb, :mb].mT, self.v[:, :mb, None],
                                             upper=True)[:, :m, 0]

    def _block(self, m: int) -> int:
        """Size of the leading block of ``L`` to solve with: ``m`` while a copy of the
        ``m x m`` slice is cheaper than a solve on the full padded capacity, else all of it."""
        return m if 2 * m <= self.max_support else self.max_support

    def _build_pred_cache(self) -> None:
        """Snapshot for the fast path: ``mean(x) = sum_i c_i k((x - mu_x) * w, z_i) + mu_y`` with
        ``w = 1 / (std_x l)`` (d_out, d_in), ``z = X_n / l`` (d_out, max_support, d_in),
        ``c = s^2 std_y alpha`` (d_out, max_support, 1), ``c_i = 0`` for the unused slots
        ``i >= m``. Written in place into the ``pred_*`` buffers: the forward reads the whole
        capacity whatever ``m`` is, so a traced agent step (FastAgent's inductor backend, where
        buffers are graph inputs) stays valid as the support set changes online."""
        with torch.no_grad():
            m = int(self.n_support)
            w = self._w
            self.pred_mu_x.copy_(w["x_mu"])
            self.pred_w.copy_(1.0 / (w["x_std"][None, :] * w["ls"]))
            self.pred_z.copy_(w["z"])
            self.pred_c.zero_()
            self.pred_c[:, :m, 0] = w["s2"][:, None] * w["y_std"][:, None] * self._alpha64()
            self.pred_mu_y.copy_(w["y_mu"])

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        """Cached posterior mean, ``x (N, d_in) -> (N, d_out)`` in ``x``'s dtype.

        Evaluated in float64 whatever the input dtype: with a small noise the weights ``c`` are
        large and of both signs, and a float32 sum ``k^T c`` loses ~1e-2 (measured); the casts are
        differentiable, so derivatives flow as usual. The kernel runs over all ``max_support``
        slots (the unused ones have weight 0): no branch or shape depends on ``n_support``."""
        x64 = x.to(torch.float64)
        xs = (x64 - self.pred_mu_x)[None] * self.pred_w[:, None, :]  # (d_out, N, d_in)
        k = ard_kernel(xs, self.pred_z, self.kernel)  # (d_out, N, max_support)
        y = torch.bmm(k, self.pred_c)[..., 0].T + self.pred_mu_y  # (N, d_out)
        return y.to(x.dtype)

    def _predict64(self, xn: torch.Tensor):
        """Latent mean ``l^T v`` and variance ``s^2 - |l|^2`` ``(d_out, N)`` each, normalised units,
        at ``xn (N, d)``, with ``l = L^-1 k(X, x)``; also returns ``l (d_out, mb, N)``
        (``mb >= m`` from :meth:`_block`, zero beyond the ``m`` support points)."""
        m = int(self.n_support)
        mb = self._block(m)
        w = self._w
        ls, s2 = w["ls"], w["s2"]
        k = s2[:, None, None] * ard_kernel(w["z"][:, :mb], xn[None] / ls[:, None, :], self.kernel)
        k[:, m:] = 0.0  # unused slots (see _reset_factor)
        l = torch.linalg.solve_triangular(self.L[:, :mb, :mb], k, upper=False)  # (d_out, mb, N)
        mean = (l * self.v[:, :mb, None]).sum(1)
        var = (s2[:, None] - l.square().sum(1)).clamp_min(0.0)
        return mean, var, l

    @torch.no_grad()
    def predict_var(self, x: torch.Tensor, observation_noise: bool = False) -> torch.Tensor:
        """Posterior variance of ``f`` (plus the noise if ``observation_noise``) in output units,
        ``x (..., d_in) -> (..., d_out)``: ``std_y^2 (s^2 - |L^-1 k(X, x)|^2 [+ sigma^2])``."""
        self._check_x(x)
        lead = x.shape[:-1]
        xn = self._norm64(x.reshape(-1, self.in_features))
        _, var, _ = self._predict64(xn)
        if observation_noise:
            var = var + self._w["noise"][:, None]
        var = var.T * self._w["y_std"] ** 2
        return var.to(x.dtype).reshape(*lead, self.out_features)

    # ------------------------------------------------------------------ support-set edits
    def _wrong(self, mean, var, yn) -> torch.Tensor:
        """Standardised error above ``err_threshold`` for some output: ``(d_out, N)`` each -> ``(N,)``."""
        noise = self._w["noise"]
        return ((yn - mean).square() > self.err_threshold ** 2 * (var + noise[:, None])).any(0)

    def _wants(self, mean, var, yn) -> torch.Tensor:
        """Insertion test (module doc): uncertain or wrong, ``(d_out, N)`` each -> ``(N,)`` bool."""
        noise = self._w["noise"]
        floor = torch.maximum(self.var_threshold * noise, self.var_floor.to(noise.dtype))
        return (var > floor[:, None]).any(0) | self._wrong(mean, var, yn)

    def _insert(self, x_raw, y_raw, xn, yn, l, mean, var) -> None:
        """Bordering Cholesky update: ``L' = [[L, 0], [l^T, d]]``, ``d = sqrt(var + sigma^2)``,
        ``v' = [v, (y - mean) / d]``. ``l (d_out, m)``, ``yn, mean, var (d_out,)``."""
        m = int(self.n_support)
        w = self._w
        d = (var + w["noise"]).clamp_min(self.min_noise).sqrt()  # >= sigma in exact arithmetic
        self.L[:, m, :m] = l
        self.L[:, m, m] = d
        self.v[:, m] = (yn - mean) / d
        self.support_x[m] = x_raw
        w["z"][:, m] = xn / w["ls"]
        self.support_y[m] = y_raw
        self.support_t[m] = self.n_inserted
        self.n_support += 1
        self.n_inserted += 1

    # ------------------------------------------------------------------ forgetting
    def forget_samples(self) -> int:
        """Mark the whole support set stale (the body changed; see ``learners.change``).

        The GP's support set *is* its model, so nothing is dropped at once (the predictions stay
        those of the old body until data arrive). From now on (module doc, "forgetting"): a
        streamed sample the model gets *wrong* (standardised error above ``err_threshold``)
        removes the stale support points correlated with it above ``forget_corr`` before it is
        inserted, and a full set evicts stale points first. Returns the number marked stale.
        """
        self.stale_before.copy_(self.n_inserted)
        return int(self.n_support)

    def _stale(self) -> torch.Tensor:
        """``(m,)`` bool: support points inserted before the last ``forget_samples``."""
        m = int(self.n_support)
        return self.support_t[:m] < self.stale_before

    def _compact(self, idx: torch.Tensor) -> int:
        """Keep only the support points ``idx`` (in order), counting the rest as evicted; no
        refactorisation. Returns how many were removed."""
        m, n = int(self.n_support), idx.numel()
        for buf in (self.support_x, self.support_y, self.support_t):
            buf[:n] = buf[:m][idx]
            buf[n:m] = 0
        self.n_support.fill_(n)
        self.n_evicted += m - n
        return m - n

    def _remove(self, drop: torch.Tensor) -> int:
        """Remove the support points where ``drop (m,)`` is True, then refactorise."""
        if not bool(drop.any()):
            return 0
        removed = self._compact(torch.nonzero(~drop).flatten())
        self._factorize()
        return removed

    def _drop_conflicts(self, xn_wrong: torch.Tensor) -> int:
        """Remove stale support points whose kernel correlation with any of ``xn_wrong (N, d)``
        (normalised inputs the model got wrong) exceeds ``forget_corr`` for some output."""
        stale = self._stale()
        if xn_wrong.shape[0] == 0 or not bool(stale.any()):
            return 0
        m = int(self.n_support)
        w = self._w
        corr = ard_kernel(w["z"][:, :m], xn_wrong[None] / w["ls"][:, None, :], self.kernel)
        return self._remove((corr > self.forget_corr).any(-1).any(0) & stale)   # (m,)

    def _prune(self, count: int) -> None:
        """Remove ``count`` points (``eviction`` rule), then refactorise.

        ``"loo"``: greedily, the point with the smallest leave-one-out error summed over outputs,
        ``e_i^2 = sum_j (alpha_ji / Q_jii)^2`` with ``Q = (K + sigma^2 I)^-1`` (R&W eq. 5.12),
        is removed, and ``diag(Q)``, ``alpha`` are downdated as if it had never been there
        (``Q' = Q - b b^T / c`` with ``b = Q' e_i`` of the current set, ``c = b_i``;
        ``alpha' = alpha - b alpha_i / c``) before the next pick, so two redundant neighbours are
        not both dropped. Only the picked columns of ``Q'`` are formed: O(m^3) for ``Q`` once, then
        O(m count^2). ``"fifo"``: the oldest points. The admission floor is the smallest
        leave-one-out latent variance ``1 / Q'_ii - sigma^2`` of the remaining points.
        """
        m = int(self.n_support)
        count = min(count, m)
        keep = torch.ones(m, dtype=torch.bool, device=self.L.device)
        Q = torch.cholesky_inverse(self.L)[:, :m, :m]  # (d_out, m, m)
        diag = Q.diagonal(dim1=-2, dim2=-1).clone()  # (d_out, m)
        alpha = self._alpha64()  # (d_out, m)
        stale_first = self._stale()  # stale points go first (forget_samples), then the rule
        if self.eviction == "fifo":
            picks = torch.argsort(self.support_t[:m])[:count].tolist()
        else:
            picks = None
        cols = []  # (b, c) of the points removed so far
        for p in range(count):
            if picks is None:
                score = (alpha / diag).square().sum(0).masked_fill(stale_first & keep, -math.inf)
                score = score.masked_fill(~keep, math.inf)
                i = int(torch.argmin(score))
            else:
                i = picks[p]
            b = Q[:, :, i].clone()
            for bp, cp in cols:  # column i of the downdated Q
                b -= bp * (bp[:, i] / cp)[:, None]
            c = b[:, i].clone()
            diag -= b.square() / c[:, None]
            alpha = alpha - b * (alpha[:, i] / c)[:, None]
            cols.append((b, c))
            keep[i] = False
        idx = torch.nonzero(keep).flatten()
        n = idx.numel()
        floor = (1.0 / diag[:, idx] - self._w["noise"][:, None]).amin(-1).clamp_min(0.0) \
            if n > 0 else torch.zeros_like(diag[:, 0])
        self._compact(idx)
        self._factorize(floor=False)
        self.var_floor.copy_(floor.to(self.var_floor.dtype))

    @torch.no_grad()
    def refit(self, steps: int | None = None) -> float:
        """Public refit (see :meth:`_refit`), followed by a rebuild of the prediction cache."""
        value = self._refit(steps)
        self._build_pred_cache()
        return value

    def _refit(self, steps: int | None = None) -> float:
        """``steps`` (default ``refit_steps``) L-BFGS iterations on GPyTorch's exact marginal likelihood
        ``log p(Y | X, theta)`` of the support set (in float64 copies of the hyper-parameter
        modules), then refactorises. Returns the best MLL per point (nan if skipped); the
        best hyper-parameters seen are kept, so a failing step (non-PD matrix) never harms."""
        steps = self.refit_steps if steps is None else int(steps)
        m = int(self.n_support)
        value = float("nan")
        if steps > 0 and m >= 2:
            with torch.no_grad():
                xn, yn = self._support_n64()
                if m > self.refit_points:  # MLL cost is O(m^3) per evaluation: use a subset
                    gen = torch.Generator().manual_seed(int(self.n_refits))
                    sub = torch.randperm(m, generator=gen)[:self.refit_points].to(xn.device)
                    xn, yn, m = xn[sub], yn[:, sub], self.refit_points
            cov = copy.deepcopy(self.covar_module).double()
            lik = copy.deepcopy(self.likelihood).double()
            tx = xn.expand(self.out_features, m, self.in_features)
            gp = _BatchExactGP(tx, yn, lik, cov, torch.Size([self.out_features]))
            gp.train()
            mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)
            opt = torch.optim.LBFGS(gp.parameters(), lr=1.0, max_iter=steps,
                                    line_search_fn="strong_wolfe")
            good = {k: v.clone() for k, v in gp.state_dict().items()}
            best, failed = [math.inf], [0]

            def closure():
                opt.zero_grad()
                try:
                    loss = -mll(gp(tx), yn).sum()
                except REFIT_ERRORS:  # a non-PD / NaN kernel matrix: make the line search back off
                    failed[0] += 1
                    return torch.tensor(math.inf, dtype=torch.float64)
                if torch.isfinite(loss):
                    loss.backward()
                    lv = float(loss.detach())
                    if lv < best[0]:
                        best[0] = lv
                        good.update({k: v.detach().clone() for k, v in gp.state_dict().items()})
                return loss

            with torch.enable_grad(), gpytorch.settings.max_cholesky_size(10 ** 7), \
                    warnings.catch_warnings():
                warnings.simplefilter("ignore", NumericalWarning)  # added jitter; failures counted below
                try:
                    opt.step(closure)
                except REFIT_ERRORS:
                    failed[0] += 1  # a failed line search keeps the best values seen
            if failed[0]:
                self.n_refit_failures += 1
            value = -best[0] / self.out_features if math.isfinite(best[0]) else float("nan")  # nan: all failed
            gp.load_state_dict(good)
            with torch.no_grad():
                self.covar_module.load_state_dict(cov.state_dict())
                self.likelihood.load_state_dict(lik.state_dict())
            self.n_refits += 1
            self.inserted_at_refit.copy_(self.n_inserted)
        self._factorize()
        return value

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def _update(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        """Stream ``x (N, d_in)``, ``y (N, d_out)``: screen all rows against the current support
        set, then insert the candidates one by one (re-testing each after earlier insertions),
        evicting, refitting and recomputing as scheduled (module doc)."""
        moving = not bool(self.x_norm.frozen)
        if moving:
            self.x_norm.observe(x)
            self.y_norm.observe(y)
            if int(self.n_seen) + x.shape[0] >= self.warmup:
                self.x_norm.freeze()
                self.y_norm.freeze()
            self._factorize()  # normalisation moved: the cached posterior is stale
        xn, yn = self._norm64(x, y)  # (N, d), (d_out, N)
        n = xn.shape[0]
        keep_l = n == 1  # a single streamed sample (the agent's loop): reuse the screen's l
        wants, wrongs, l_1 = [], [], None
        for s in range(0, n, 1024):  # chunks bound the (d_out, cap, rows) temporaries
            mean, var, l = self._predict64(xn[s:s + 1024])
            wants.append(self._wants(mean, var, yn[:, s:s + 1024]))
            wrongs.append(self._wrong(mean, var, yn[:, s:s + 1024]))
            if keep_l:
                l_1 = (mean, var, l)
        cand = torch.nonzero(torch.cat(wants)).flatten().tolist()
        m0 = int(self.n_evicted)
        inserted = refits = 0
        fresh = True  # the batch screen is still valid for the next candidate
        if int(self.stale_before) > 0 and self._drop_conflicts(xn[torch.cat(wrongs)]):
            fresh = False  # the support set changed under the screen
        for i in cand:
            if int(self.n_support) >= self.max_support:
                self._prune(self.evict_batch)
                fresh = False
            if fresh and l_1 is not None:
                mean_i, var_i, l_i = l_1
            else:
                mean_i, var_i, l_i = self._predict64(xn[i:i + 1])
            if not fresh and not bool(self._wants(mean_i, var_i, yn[:, i:i + 1])[0]):
                continue
            m = int(self.n_support)
            self._insert(x[i], y[i], xn[i], yn[:, i], l_i[:, :m, 0], mean_i[:, 0], var_i[:, 0])
            inserted += 1
            fresh = False
            if self.refit_every > 0 and int(self.n_inserted) >= int(self.next_refit):
                self._refit()
                refits += 1
                n_ins = int(self.n_inserted)
                self.next_refit.fill_(n_ins + min(self.refit_every, n_ins))
        if (self.refit_every > 0 and bool(self.x_norm.frozen) and int(self.n_support) >= 2
                and int(self.n_seen) + n >= int(self.next_refit_seen)
                and int(self.n_inserted) > int(self.inserted_at_refit)):
            # sample-count schedule (end of warm-up, then each doubling of the samples seen, if
            # anything was inserted since): an easy function may never reach refit_first
            # insertions, and the first refit then sees only part of the input space
            self._refit()
            refits += 1
            self.next_refit_seen.fill_(2 * (int(self.n_seen) + n))
        evicted = int(self.n_evicted) - m0
        if inserted or evicted or refits or moving:
            self._build_pred_cache()
        ls, s2, noise = self._w["ls"], self._w["s2"], self._w["noise"]
        return dict(inserted=float(inserted), evicted=float(evicted), refits=float(refits),
                    support=float(self.n_support), refit_failures=float(self.n_refit_failures),
                    noise=float(noise.mean()),
                    lengthscale=float(ls.mean()), outputscale=float(s2.mean()))

    # ------------------------------------------------------------------ module plumbing
    def _apply(self, fn, *args, **kwargs):
        super()._apply(fn, *args, **kwargs)
        if self._restore_float64():  # e.g. .float(): the float64 state was cast, recompute it
            self.recompute()
        else:
            self._sync()
        return self

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, kernel={self.kernel}, max_support={self.max_support}, "
                f"support={int(self.n_support)}, eviction={self.eviction}")
