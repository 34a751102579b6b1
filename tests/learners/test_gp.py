"""Tests of the online Gaussian-process predictor (``torch_aif.learners.gp``)."""
import copy
import math

import gpytorch
import pytest
import torch

from torch_aif.learners.gp import GPPredictor, gpytorch_exact_reference

BATCH_SHAPES = [(), (1,), (3,), (7,), (2, 3)]
KERNELS = ["rbf", "matern52"]


def target(x):
    """Smooth 2-D test function ``(..., 2) -> (..., 2)``."""
    return torch.stack([torch.sin(x[..., 0]) * torch.cos(x[..., 1]),
                        0.5 * x[..., 0] - 0.3 * x[..., 1] ** 2], -1)


def uniform(n, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return (2 * torch.rand(n, 2, generator=g, dtype=dtype) - 1) * math.pi


def nmse(pred, y):
    return (((pred - y) ** 2).mean(0) / y.var(0)).max().item()


def stream(p, n, seed, batch=50, noise=0.0, dtype=torch.float64):
    x = uniform(n, seed, dtype)
    y = target(x)
    if noise:
        y = y + noise * torch.randn(y.shape, generator=torch.Generator().manual_seed(seed + 1),
                                    dtype=dtype)
    for i in range(0, n, batch):
        p.update(x[i:i + batch], y[i:i + batch])
    return p


@pytest.fixture(scope="module")
def trained():
    """A float64 RBF model after 600 streamed samples (shared, not modified by tests)."""
    return stream(GPPredictor(2, 2, max_support=120).double(), 600, seed=0)


def test_learns_smooth_2d_function():
    p = GPPredictor(2, 2).double()
    curve = {}
    xt = uniform(2000, 99)
    for n in (500, 1000, 2000):
        stream(p, 500 if n == 500 else n // 2, seed=n, noise=0.01)
        with torch.no_grad():
            curve[n] = nmse(p(xt), target(xt))
    print(f"\nGP held-out nMSE after streamed samples (noise std 0.01): {curve}, "
          f"support {int(p.n_support)}, refits {int(p.n_refits)}")
    assert curve[2000] < 1e-2
    assert int(p.n_support) <= p.max_support


@pytest.mark.parametrize("kernel", KERNELS)
def test_first_and_second_derivatives_vs_finite_differences(kernel):
    p = stream(GPPredictor(2, 2, kernel=kernel, max_support=40).double(), 300, seed=1)
    x = uniform(4, 5).requires_grad_(True)  # random points, not support points
    assert torch.autograd.gradcheck(p, (x,), eps=1e-6, atol=1e-6)
    assert torch.autograd.gradgradcheck(p, (x,), eps=1e-6, atol=1e-5)


def test_jacobian_matches_closed_form_rbf(trained):
    """d mean / dx = -sum_i c_i k_i (x - z_i) / l^2 (chain rule through the normalisation)."""
    p = trained
    x = uniform(1, 11)[0]
    J = torch.autograd.functional.jacobian(p, x)  # (d_out, d_in)
    m = int(p.n_support)
    ls = p.lengthscale.detach()
    xn = (x - p.x_norm.mean) / p.x_norm.std
    zn = (p.support_x[:m] - p.x_norm.mean) / p.x_norm.std
    alpha = p._alpha64()
    ref = torch.empty(2, 2, dtype=torch.float64)
    for j in range(2):
        k = p.outputscale[j].detach() * torch.exp(-0.5 * (((xn - zn) / ls[j]) ** 2).sum(-1))
        g = -(alpha[j][:, None] * k[:, None] * (xn - zn) / ls[j] ** 2).sum(0)
        ref[j] = g * p.y_norm.std[j] / p.x_norm.std
    torch.testing.assert_close(J, ref, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("kernel", KERNELS)
def test_cached_mean_matches_gpytorch_exact_gp(kernel):
    """Independent reference: a fresh GPyTorch ExactGP on the same (normalised) support set with
    the same hyper-parameters, evaluated by GPyTorch's own predictive path."""
    p = stream(GPPredictor(2, 2, kernel=kernel, max_support=80).double(), 400, seed=2)
    ref, _ = gpytorch_exact_reference(p)
    xt = uniform(50, 3)
    with torch.no_grad(), gpytorch.settings.fast_pred_var(False), \
            gpytorch.settings.max_cholesky_size(10 ** 6):
        post = ref(((xt - p.x_norm.mean) / p.x_norm.std).expand(2, 50, 2))
        mean_ref = post.mean.T * p.y_norm.std + p.y_norm.mean
        var_ref = post.variance.T * p.y_norm.std ** 2
    with torch.no_grad():
        torch.testing.assert_close(p(xt), mean_ref, rtol=1e-7, atol=1e-7)
    torch.testing.assert_close(p.predict_var(xt), var_ref, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("shape", BATCH_SHAPES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_batch_shapes_and_dtypes(trained, shape, dtype):
    p = GPPredictor(2, 2, max_support=120).double()
    p.load_state_dict(trained.state_dict())
    p = p.to(dtype)
    x = (2 * torch.rand(*shape, 2, generator=torch.Generator().manual_seed(4), dtype=dtype) - 1)
    y = p(x)
    assert y.shape == (*shape, 2) and y.dtype == dtype
    assert p.predict_var(x).shape == (*shape, 2)
    flat = x.reshape(-1, 2)
    loop = torch.stack([p(r) for r in flat]).reshape(*shape, 2)
    torch.testing.assert_close(y, loop)
    # float32 predictions agree with the float64 model to float32 accuracy
    with torch.no_grad():
        torch.testing.assert_close(y.double(), trained(x.double()), rtol=1e-4, atol=1e-4)


def test_float32_model_learns():
    p = stream(GPPredictor(2, 2, max_support=100), 600, seed=6, dtype=torch.float32)
    assert p.support_x.dtype == torch.float32 and p.L.dtype == torch.float64
    xt = uniform(500, 7, torch.float32)
    with torch.no_grad():
        e = nmse(p(xt), target(xt))
    assert e < 1e-2


@pytest.mark.slow
def test_bounded_support_after_many_updates():
    """20k noisy samples into a 50-point budget: the set churns (the target is not describable
    to the noise level by 50 points, so "wrong" points keep arriving) but never grows."""
    n = 20_000
    p = GPPredictor(2, 2, max_support=50, evict_batch=5, refit_every=100, refit_steps=10).double()
    sizes = {k: v.shape for k, v in p.state_dict().items()}
    x = uniform(n, 8)
    y = target(x) + 0.01 * torch.randn(n, 2, generator=torch.Generator().manual_seed(9),
                                       dtype=torch.float64)
    max_m = 0
    for i in range(0, n, 2_000):
        p.update(x[i:i + 2_000], y[i:i + 2_000])
        max_m = max(max_m, int(p.n_support))
    assert max_m <= 50
    assert int(p.n_evicted) > 0 and int(p.n_seen) == n
    assert {k: v.shape for k, v in p.state_dict().items()} == sizes
    xt = uniform(500, 10)
    with torch.no_grad():
        assert nmse(p(xt), target(xt)) < 0.05  # 50 points still describe the function


def test_state_dict_round_trip_restores_predictions_and_future_updates(trained):
    q = GPPredictor(2, 2, max_support=120).double()
    q.load_state_dict(trained.state_dict())
    xt = uniform(100, 12)
    with torch.no_grad():
        assert torch.equal(q(xt), trained(xt))
    assert torch.equal(q.predict_var(xt), trained.predict_var(xt))
    # both continue identically (support buffers, L, v and schedules are all in the state)
    a = GPPredictor(2, 2, max_support=120).double()
    a.load_state_dict(trained.state_dict())
    stream(a, 200, seed=13)
    stream(q, 200, seed=13)
    with torch.no_grad():
        assert torch.equal(a(xt), q(xt))


def test_non_finite_rows_are_rejected(trained):
    p = GPPredictor(2, 2, max_support=120).double()
    p.load_state_dict(trained.state_dict())
    x = uniform(6, 14)
    y = target(x)
    x[1, 0] = float("nan")
    y[3, 1] = float("inf")
    x[4, 1] = -float("inf")
    support = p.support_x[:int(p.n_support)].clone()
    stats = p.update(x, y)
    assert stats["rejected"] == 3 and stats["n"] == 3
    m = int(p.n_support)
    assert torch.isfinite(p.support_x[:m]).all() and torch.isfinite(p.support_y[:m]).all()
    assert torch.isfinite(p.L).all() and torch.isfinite(p.v).all()
    assert m - support.shape[0] <= 3
    with torch.no_grad():
        assert torch.isfinite(p(uniform(20, 15))).all()


def test_insertion_rule():
    p = stream(GPPredictor(2, 2, max_support=200, refit_every=0, init_noise=1e-4).double(),
               300, seed=16)
    m = int(p.n_support)
    x_known = p.support_x[:1].clone()
    p.update(x_known, p.support_y[:1].clone())  # already in the set, predicted right
    assert int(p.n_support) == m
    p.update(x_known, p.support_y[:1] + 1.0)  # same input, wrong by 1: inserted
    assert int(p.n_support) == m + 1


def test_loo_eviction_removes_the_point_the_others_predict_best():
    """Brute force: predict each support point from the others with the same hyper-parameters."""
    p = stream(GPPredictor(2, 2, max_support=25, refit_every=0).double(), 25, seed=17)
    m = int(p.n_support)
    xs, ys = p.support_x[:m].clone(), p.support_y[:m].clone()
    errs = []
    for i in range(m):
        keep = torch.arange(m) != i
        q = GPPredictor(2, 2, max_support=25, refit_every=0).double()
        q.load_state_dict(p.state_dict())
        q.support_x.zero_()
        q.support_y.zero_()
        q.support_x[:m - 1] = xs[keep]
        q.support_y[:m - 1] = ys[keep]
        q.n_support.fill_(m - 1)
        q.recompute()
        with torch.no_grad():
            e = (q(xs[i]) - ys[i]) / p.y_norm.std
        errs.append(float(e.square().sum()))
    p._prune(1)
    kept = {tuple(r.tolist()) for r in p.support_x[:m - 1]}
    dropped = [i for i in range(m) if tuple(xs[i].tolist()) not in kept]
    assert dropped == [min(range(m), key=errs.__getitem__)]


def test_fifo_eviction_keeps_the_newest():
    p = GPPredictor(2, 2, max_support=20, eviction="fifo", evict_batch=1, refit_every=0,
                    err_threshold=0.0, var_threshold=0.0).double()
    x = uniform(100, 18)
    p.update(x, target(x))
    m = int(p.n_support)
    assert m == 20
    kept = {tuple(r.tolist()) for r in p.support_x[:m]}
    assert kept == {tuple(r.tolist()) for r in x[-20:]}


def test_no_data_predicts_prior_mean_and_stays_differentiable():
    p = GPPredictor(3, 2).double()
    x = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    y = p(x)
    assert torch.equal(y.detach(), torch.zeros(2, dtype=torch.float64))
    (g,) = torch.autograd.grad(y.sum(), x)
    assert torch.equal(g, torch.zeros(3, dtype=torch.float64))


def test_dtype_cast_and_reload_keep_predictions(trained):
    p = GPPredictor(2, 2, max_support=120).double()
    p.load_state_dict(trained.state_dict())
    x = uniform(10, 19)
    with torch.no_grad():
        ref = p(x)
        p.float().double()  # L, v stay float64; the cache is rebuilt
        torch.testing.assert_close(p(x), ref, rtol=1e-5, atol=1e-5)
        assert p.L.dtype == torch.float64


@pytest.mark.parametrize("bad, err", [
    (dict(kernel="linear"), ValueError), (dict(max_support=0), ValueError),
    (dict(max_support=2.5), TypeError), (dict(eviction="random"), ValueError),
    (dict(var_threshold=-1.0), ValueError), (dict(min_noise=0.0), ValueError),
    (dict(init_noise=1e-9), ValueError), (dict(refit_steps="10"), TypeError),
])
def test_bad_options_raise_clear_errors(bad, err):
    with pytest.raises(err, match=next(iter(bad))):
        GPPredictor(2, 2, **bad)


def test_bad_shapes_raise():
    p = GPPredictor(2, 2)
    with pytest.raises(ValueError, match="x must have shape"):
        p(torch.zeros(3))
    with pytest.raises(ValueError, match="y must have shape"):
        p.update(torch.zeros(4, 2), torch.zeros(4, 3))
    with pytest.raises(TypeError, match="unexpected keyword argument 'unknown_option'"):
        GPPredictor(2, 2, unknown_option=1)


@pytest.mark.slow
def test_forgetting_replaces_contradicted_stale_points():
    """After forget_samples, samples of a changed function that the GP gets wrong remove the
    correlated old support points: on the changed function the forgetting GP ends far closer
    than the same GP without forgetting, whose old points conflict with the new ones."""
    gen = torch.Generator().manual_seed(0)
    f_old = lambda x: torch.stack([torch.sin(2 * x[:, 0]) * x[:, 1], torch.cos(x[:, 0] + x[:, 1])], -1)  # noqa: E731
    f_new = lambda x: 1.4 * f_old(x) + 0.3  # noqa: E731
    x0 = 2 * torch.rand(600, 2, generator=gen, dtype=torch.float64) - 1
    base = GPPredictor(2, 2, max_support=150, warmup=200, refit_first=100).double()
    for i in range(0, 600, 20):
        base.update(x0[i:i + 20], f_old(x0[i:i + 20]))
    keep, forget = copy.deepcopy(base), copy.deepcopy(base)
    assert forget.forget_samples() == int(forget.n_support)
    x1 = 2 * torch.rand(400, 2, generator=gen, dtype=torch.float64) - 1
    for i in range(0, 400, 5):
        for p in (keep, forget):
            p.update(x1[i:i + 5], f_new(x1[i:i + 5]))
    xt = 2 * torch.rand(300, 2, generator=gen, dtype=torch.float64) - 1
    with torch.no_grad():
        err = {name: float(((p(xt) - f_new(xt)) ** 2).mean()) for name, p in
               (("keep", keep), ("forget", forget))}
    stale_left = int(forget._stale().sum())
    assert stale_left < int(base.n_support) // 2          # most old points were replaced
    assert err["forget"] < 0.2 * err["keep"], err
    # a checkpoint written before the buffer existed loads (nothing stale)
    sd = {k: v for k, v in base.state_dict().items() if k != "stale_before"}
    fresh = GPPredictor(2, 2, max_support=150, warmup=200, refit_first=100).double()
    fresh.load_state_dict(sd)
    assert int(fresh.stale_before) == 0
    with pytest.raises(ValueError, match="forget_corr"):
        GPPredictor(2, 2, forget_corr=1.5)


def test_refit_failures_are_numerical_only_counted_and_harmless(monkeypatch):
    # a numerical failure of the marginal likelihood (non-PD kernel matrix) is caught, counted in
    # update()'s refit_failures and leaves the hyper-parameters as they were; any other exception
    # (a bug) propagates instead of silently turning refits off
    from linear_operator.utils.errors import NotPSDError
    p = GPPredictor(2, 2, refit_every=0).double()   # no scheduled refits: only the calls below
    stream(p, 200, 0)
    before = {k: v.clone() for k, v in p.covar_module.state_dict().items()}

    def not_psd(self, *a, **k):
        raise NotPSDError("simulated: matrix not positive definite")
    monkeypatch.setattr(gpytorch.mlls.ExactMarginalLogLikelihood, "forward", not_psd)
    assert math.isnan(p.refit())
    assert int(p.n_refit_failures) == 1
    for k, v in p.covar_module.state_dict().items():
        torch.testing.assert_close(v, before[k])
    x = uniform(5, 9)
    assert p.update(x, target(x))["refit_failures"] == 1.0

    # a checkpoint written before the counter existed still loads (as no failures)
    old = {k: v for k, v in p.state_dict().items() if k != "n_refit_failures"}
    q = GPPredictor(2, 2, refit_every=0).double()
    q.load_state_dict(old)
    assert int(q.n_refit_failures) == 0

    def bug(self, *a, **k):
        raise TypeError("simulated bug")
    monkeypatch.setattr(gpytorch.mlls.ExactMarginalLogLikelihood, "forward", bug)
    with pytest.raises(TypeError, match="simulated bug"):
        p.refit()
