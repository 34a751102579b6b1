"""LWPR (torch_aif.learners.lwpr): published benchmarks, derivatives, state, bounds, bad input."""
from __future__ import annotations

import copy
import math

import pytest
import torch

from torch_aif.learners import make_predictor
from torch_aif.learners.lwpr import LWPRPredictor

F64 = torch.float64


def _sincos(x):
    return torch.sin(x[..., :1]) * torch.cos(x[..., 1:2])


def _cross(x):
    """The 'cross' function of Vijayakumar et al. 2005 (Fig. 4), on [-1, 1]^2."""
    x1, x2 = x[..., 0], x[..., 1]
    return torch.stack([torch.exp(-10 * x1 ** 2), torch.exp(-50 * x2 ** 2),
                        1.25 * torch.exp(-5 * (x1 ** 2 + x2 ** 2))], -1).amax(-1, keepdim=True)


def _grid(lo, hi, n):
    g = torch.linspace(lo, hi, n, dtype=F64)
    return torch.cartesian_prod(g, g)


def _stream(p, x, y, batch=10):
    for xb, yb in zip(x.split(batch), y.split(batch)):
        p.update(xb, yb)


def _nmse(p, x, y):
    with torch.no_grad():
        return float(((p(x) - y) ** 2).mean() / y.var())


# ------------------------------------------------------------------------ published benchmarks
@pytest.mark.slow
def test_sincos_benchmark_reaches_c_library_range():
    """y = sin(x1) cos(x2) on [-pi, pi]^2, 5000 streamed samples with noise std 0.05.

    Fixed normalisation (norm_in = 1) and init_D = 25, as one would configure the C library.
    """
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(5000, 2, generator=g, dtype=F64) * 2 - 1) * math.pi
    y = _sincos(x) + 0.05 * torch.randn(5000, 1, generator=g, dtype=F64)
    p = LWPRPredictor(2, 1, init_D=25.0, norm_in=1.0, norm_out=1.0).double()
    _stream(p, x, y, batch=50)
    xt = _grid(-math.pi, math.pi, 41)             # clean test grid
    nmse = _nmse(p, xt, _sincos(xt))
    print(f"sin*cos: nMSE {nmse:.3g} with {p.num_rfs} receptive fields")
    assert nmse < 5e-3, f"nMSE {nmse:.3g} ({p.num_rfs} RFs)"
    assert 20 < p.num_rfs < 400


def test_cross_function():
    """The 2-D 'cross' (VDS05 Fig. 4): 500 noisy training points (std 0.1), 3 passes."""
    g = torch.Generator().manual_seed(1)
    x = torch.rand(500, 2, generator=g, dtype=F64) * 2 - 1
    y = _cross(x) + 0.1 * torch.randn(500, 1, generator=g, dtype=F64)
    p = LWPRPredictor(2, 1, init_D=100.0, init_alpha=250.0, w_gen=0.2, norm_in=1.0, norm_out=1.0).double()
    for _ in range(3):
        perm = torch.randperm(500, generator=g)
        _stream(p, x[perm], y[perm], batch=50)
    xt = _grid(-1, 1, 41)
    nmse = _nmse(p, xt, _cross(xt))
    print(f"cross: nMSE {nmse:.3g} with {p.num_rfs} receptive fields")
    assert nmse < 0.05, f"nMSE {nmse:.3g} ({p.num_rfs} RFs)"


@pytest.mark.slow
def test_distance_metric_adapts_to_curvature():
    """From too-wide fields the leave-one-out gradient narrows them (D grows); off: D fixed."""
    g = torch.Generator().manual_seed(2)
    x = (torch.rand(600, 2, generator=g, dtype=F64) * 2 - 1) * math.pi
    y = _sincos(x) + 0.05 * torch.randn(600, 1, generator=g, dtype=F64)
    res = {}
    for upd in (True, False):
        p = LWPRPredictor(2, 1, init_D=4.0, init_alpha=250.0, norm_in=1.0, norm_out=1.0,
                          update_D=upd).double()
        _stream(p, x, y, batch=100)
        n = p.num_rfs
        res[upd] = torch.diagonal(p.M[:n], dim1=-2, dim2=-1).pow(2).median()
    assert res[False] == pytest.approx(4.0)
    assert res[True] > 1.3 * 4.0


def test_projections_grow_in_higher_dimension():
    """n_reg starts at 2 and grows (up to d_in) where more PLS directions pay off."""
    g = torch.Generator().manual_seed(3)
    a = torch.tensor([1.0, -0.7, 0.5, 0.3, -1.2], dtype=F64)
    x = torch.randn(600, 5, generator=g, dtype=F64)
    y = (x @ a + 0.1 * x[:, 0] ** 2).unsqueeze(-1)
    p = LWPRPredictor(5, 1, init_D=0.05, norm_in=1.0, norm_out=1.0).double()
    _stream(p, x, y, batch=100)
    n_reg = p.n_reg[:p.num_rfs]
    assert int(n_reg.max()) > 2 and int(n_reg.max()) <= 5


# ------------------------------------------------------------------------ derivatives
_TRAINED = {}


def _trained(dtype=F64):
    """A (3 -> 2) model after 600 streamed samples (built once per dtype, copied per test)."""
    if dtype not in _TRAINED:
        _TRAINED[dtype] = _train(dtype)
    return copy.deepcopy(_TRAINED[dtype])


def _train(dtype):
    g = torch.Generator().manual_seed(4)
    x = (torch.rand(600, 3, generator=g, dtype=F64) * 2 - 1) * 2
    y = torch.stack([torch.sin(x[:, 0]) * x[:, 1], torch.cos(x[:, 2]) + x[:, 0]], -1)
    p = LWPRPredictor(3, 2, init_D=2.0, auto_norm=100).to(dtype)
    _stream(p, x.to(dtype), y.to(dtype), batch=60)
    return p


def test_first_and_second_derivatives_vs_finite_differences():
    p = _trained()
    eye = torch.eye(3, dtype=F64)
    for x0 in (torch.tensor([0.3, -0.5, 1.1], dtype=F64), torch.tensor([-1.7, 1.2, 0.0], dtype=F64)):
        jac = torch.autograd.functional.jacobian(p, x0)                    # (2, 3)
        eps = 1e-6
        with torch.no_grad():
            fd = torch.stack([(p(x0 + eps * eye[i]) - p(x0 - eps * eye[i])) / (2 * eps)
                              for i in range(3)], -1)
        torch.testing.assert_close(jac, fd, rtol=1e-6, atol=1e-8)
        for o in range(2):
            hess = torch.autograd.functional.hessian(lambda z: p(z)[o], x0)  # (3, 3)

            def grad(z):
                z = z.clone().requires_grad_(True)
                return torch.autograd.grad(p(z)[o], z)[0]
            eps2 = 1e-5
            fd2 = torch.stack([(grad(x0 + eps2 * eye[i]) - grad(x0 - eps2 * eye[i])) / (2 * eps2)
                               for i in range(3)], -1)
            torch.testing.assert_close(hess, fd2, rtol=1e-5, atol=1e-7)
            assert hess.abs().max() > 1e-3


def test_derivatives_finite_far_from_data_and_untrained():
    p = _trained()
    for x0 in (torch.tensor([50.0, -80.0, 30.0], dtype=F64), torch.zeros(3, dtype=F64)):
        x0 = x0.requires_grad_(True)
        y = p(x0)
        (g,) = torch.autograd.grad(y.sum(), x0, create_graph=True)
        (h,) = torch.autograd.grad(g.sum(), x0)
        assert torch.isfinite(y).all() and torch.isfinite(g).all() and torch.isfinite(h).all()
    fresh = LWPRPredictor(3, 2).double()
    x0 = torch.ones(3, dtype=F64, requires_grad=True)
    (g,) = torch.autograd.grad(fresh(x0).sum(), x0)
    assert torch.equal(g, torch.zeros(3, dtype=F64))


# ------------------------------------------------------------------------ shapes and dtypes
@pytest.mark.parametrize("batch", [(), (1,), (3,), (7,), (2, 5)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_batch_shapes_and_dtypes(batch, dtype):
    p = _trained(dtype)
    x = torch.randn(*batch, 3, dtype=dtype)
    y = p(x)
    assert y.shape == (*batch, 2) and y.dtype == dtype and torch.isfinite(y).all()
    flat = p(x.reshape(-1, 3)).reshape(*batch, 2)
    torch.testing.assert_close(y, flat)
    stats = p.update(x, torch.randn(*batch, 2, dtype=dtype))
    assert stats["n"] == float(math.prod(batch))


def test_large_batches_are_chunked_consistently():
    p = _trained()
    chunk = 2_000_000 // (p.num_rfs * 3)
    x = torch.randn(chunk + 7, 3, dtype=F64)
    with torch.no_grad():
        big = p(x)                                          # chunked path
        small = torch.cat([p(xc) for xc in x.split(500)])   # single-chunk path
    torch.testing.assert_close(big, small, rtol=0, atol=0)
    assert p(x[:3].float()).dtype == torch.float32          # returned in the input's dtype


# ------------------------------------------------------------------------ state
def test_state_dict_round_trip_variable_number_of_fields():
    p = _trained()
    q = LWPRPredictor(3, 2, init_D=2.0, auto_norm=100).double()   # empty, capacity 16
    assert p.num_rfs > 16
    q.load_state_dict(p.state_dict())
    x = torch.randn(50, 3, dtype=F64)
    with torch.no_grad():
        assert torch.equal(q(x), p(x))
    # learning continues identically from the restored state
    xs, ys = torch.randn(30, 3, dtype=F64), torch.randn(30, 2, dtype=F64)
    with torch.no_grad():
        before = p(x)
    p.update(xs, ys)
    q.update(xs, ys)
    r = LWPRPredictor(3, 2).double()
    r.load_state_dict(p.state_dict())
    with torch.no_grad():
        assert torch.equal(q(x), p(x))
        assert torch.equal(r(x), p(x)) and not torch.equal(p(x), before)   # no stale prediction cache
    assert q.num_rfs == p.num_rfs
    # a bigger model into a smaller one shrinks the buffers, too
    small = LWPRPredictor(3, 2, init_D=2.0, auto_norm=100).double()
    small.update(xs[:1], ys[:1])
    q.load_state_dict(small.state_dict())
    assert q.num_rfs == small.num_rfs and int(q.n_hold) == 1


def test_auto_normalisation_holds_then_learns_in_order():
    p = LWPRPredictor(2, 1, auto_norm=50).double()
    g = torch.Generator().manual_seed(5)
    x = torch.randn(80, 2, generator=g, dtype=F64) * torch.tensor([10.0, 0.1], dtype=F64) + 3.0
    y = _sincos(x) * 4 + 1
    stats = p.update(x[:30], y[:30])
    assert p.num_rfs == 0 and stats["holding"] == 30
    with torch.no_grad():
        assert torch.equal(p(x[:3]), torch.zeros(3, 1, dtype=F64))   # mean_out before learning
    p.update(x[30:], y[30:])
    assert p.num_rfs > 0 and bool(p.norm_ready)
    torch.testing.assert_close(p.norm_in, x[:50].std(0))
    torch.testing.assert_close(p.mean_out, y[:50].mean(0))
    # the same stream with these fixed norms learns exactly the same model
    q = LWPRPredictor(2, 1, norm_in=x[:50].std(0), mean_in=x[:50].mean(0),
                      norm_out=y[:50].std(0), mean_out=y[:50].mean(0)).double()
    q.update(x, y)
    with torch.no_grad():
        torch.testing.assert_close(q(x), p(x), rtol=1e-5, atol=1e-5)   # same up to rounding


# ------------------------------------------------------------------------ bounds and pruning
@pytest.mark.slow
def test_receptive_fields_bounded_with_max_rfs():
    p = LWPRPredictor(3, 2, init_D=50.0, max_rfs=25, norm_in=1.0, norm_out=1.0)
    g = torch.Generator().manual_seed(6)
    sizes = []
    for _ in range(3):
        x = torch.rand(150, 3, generator=g) * 10 - 5     # wide domain: wants thousands of fields
        p.update(x, torch.stack([x.sin().sum(-1), x.cos().prod(-1)], -1))
        sizes.append(sum(t.numel() for t in p.state_dict().values()))
    assert p.rfs_per_output() == [25, 25]
    assert p.c.shape[0] <= 64                                # capacity stops at the bound
    assert sizes[-1] == sizes[1]
    assert torch.isfinite(p(torch.randn(4, 3))).all()


@pytest.mark.slow
def test_pruning_removes_overlapping_fields():
    g = torch.Generator().manual_seed(7)
    x = (torch.rand(400, 2, generator=g, dtype=F64) * 2 - 1) * math.pi
    y = _sincos(x)
    n = {}
    for wp in (1.0, 0.3):
        p = LWPRPredictor(2, 1, init_D=25.0, w_prune=wp, w_gen=0.4, norm_in=1.0,
                          norm_out=1.0).double()
        pruned = 0
        for xb, yb in zip(x.split(100), y.split(100)):
            pruned += p.update(xb, yb)["pruned"]
        n[wp] = (p.num_rfs, pruned)
    assert n[1.0][1] == 0 and n[0.3][1] > 0 and n[0.3][0] < n[1.0][0]


@pytest.mark.slow
def test_meta_learning_runs_and_learns():
    g = torch.Generator().manual_seed(8)
    x = (torch.rand(700, 2, generator=g, dtype=F64) * 2 - 1) * math.pi
    y = _sincos(x) + 0.05 * torch.randn(700, 1, generator=g, dtype=F64)
    p = LWPRPredictor(2, 1, init_D=10.0, meta=True, norm_in=1.0, norm_out=1.0).double()
    _stream(p, x, y, batch=100)
    n = p.num_rfs
    assert torch.isfinite(p.alpha[:n]).all() and (p.alpha[:n] > 0).all()
    assert not torch.allclose(p.alpha[:n], torch.full_like(p.alpha[:n], 50.0))   # rates adapted
    xt = _grid(-math.pi, math.pi, 21)
    assert _nmse(p, xt, _sincos(xt)) < 2e-2


# ------------------------------------------------------------------------ bad input
def test_nonfinite_rows_rejected_and_never_learned():
    p, ref = _trained(), _trained()
    x = torch.randn(20, 3, dtype=F64)
    y = torch.randn(20, 2, dtype=F64)
    bx, by = x.clone(), y.clone()
    bx[2, 1] = float("nan")
    by[5, 0] = float("inf")
    stats = p.update(bx, by)
    assert stats["rejected"] == 2 and stats["n"] == 18
    keep = torch.ones(20, dtype=torch.bool)
    keep[[2, 5]] = False
    ref.update(x[keep], y[keep])
    xt = torch.randn(10, 3, dtype=F64)
    with torch.no_grad():
        assert torch.equal(p(xt), ref(xt))
    assert all(torch.isfinite(t).all() for t in p.state_dict().values() if t.is_floating_point())


def test_bad_options_and_shapes_raise_clear_errors():
    with pytest.raises(TypeError, match="unknown option.*'bogus'"):
        make_predictor("lwpr", 2, 1, bogus=3)
    with pytest.raises(ValueError, match="init_D"):
        LWPRPredictor(2, 1, init_D=[[1.0, 2.0], [2.0, 1.0]])          # not positive definite
    with pytest.raises(ValueError, match="init_D"):
        LWPRPredictor(2, 1, init_D=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="w_gen"):
        LWPRPredictor(2, 1, w_gen=1.5)
    with pytest.raises(ValueError, match="norm_in"):
        LWPRPredictor(2, 1, norm_in=[1.0, 0.0])
    with pytest.raises(ValueError, match="norm_out must be a scalar or have 1"):
        LWPRPredictor(2, 1, norm_out=[1.0, 2.0])
    with pytest.raises(ValueError, match="max_rfs"):
        LWPRPredictor(2, 1, max_rfs=0)
    p = LWPRPredictor(2, 1)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        p(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="y must have shape"):
        p.update(torch.zeros(4, 2), torch.zeros(4, 2))


def test_factory_builds_lwpr_with_defaults():
    p = make_predictor("lwpr", 6, 2)
    assert isinstance(p, LWPRPredictor) and p.kind == "lwpr"
    y = p(torch.zeros(5, 6))
    assert y.shape == (5, 2) and torch.isfinite(y).all()


def test_replaced_fields_restart_clean():
    """At max_rfs a replaced field restarts from scratch: its extra projections stay empty."""
    g = torch.Generator().manual_seed(9)
    p = LWPRPredictor(3, 1, init_D=0.01, max_rfs=1, n_reg_init=1, update_D=False,
                      norm_in=1.0, norm_out=1.0).double()
    p.set_gate(enabled=False)    # the far samples below are exactly what the outlier gate drops
    x = torch.randn(300, 3, generator=g, dtype=F64)
    a = torch.tensor([[1.0], [-0.5], [2.0]], dtype=F64)
    p.update(x, x @ a)
    assert p.num_rfs == 1 and int(p.n_reg[0]) >= 2          # one wide field, grown projections
    far = x[:4] + 100.0          # no activation there: replace it (4 samples: too few to grow)
    p.update(far, far @ a)
    assert p.num_rfs == 1 and int(p.n_reg[0]) == 1
    assert torch.allclose(p.c[0], far[0])
    assert (p.SR[0, 1:] == 0).all() and (p.U[0, 1:] == 0).all()


@pytest.mark.parametrize("fresh", ["load_state_dict", "to"])
def test_transforms_without_a_prediction_cache_keep_nothing(fresh):
    """After ``load_state_dict`` / ``.to()`` the prediction cache is gone; the first calls are then
    inside nested ``torch.func`` transforms (as in the agent), which must recompute the local
    models per call and store nothing made under a transform (the old cache kept such tensors:
    the next transform hit functorch's ``level <= current_level`` internal assert)."""
    p = _trained()
    if fresh == "load_state_dict":
        q = LWPRPredictor(3, 2, init_D=2.0, auto_norm=100).double()
        q.load_state_dict(p.state_dict())
    else:
        q = copy.deepcopy(p).to(F64)
    assert q._pred is None
    x0 = torch.tensor([0.3, -0.7, 0.5], dtype=F64)
    vt = torch.tensor([1.0, 2.0, -0.5], dtype=F64)
    one = torch.ones(2, dtype=F64)
    nested = torch.func.grad(lambda z: (torch.func.vjp(q, z)[1](one)[0] ** 2).sum())(x0)
    assert q._pred is None, "a cache was stored inside a transform"
    jac = torch.func.jacrev(q)(x0)
    jvp = torch.func.jvp(q, (x0,), (vt,))[1]
    jac_b = torch.func.vmap(torch.func.jacrev(q))(torch.stack([x0, -x0]))
    z = x0.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(p(z).sum(), z, create_graph=True)
    (nested_ref,) = torch.autograd.grad((g ** 2).sum(), z)
    torch.testing.assert_close(nested, nested_ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(jac.sum(0), g.detach(), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(jvp, jac @ vt, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(jac_b[0], jac, rtol=1e-10, atol=1e-12)
    with torch.no_grad():
        torch.testing.assert_close(q(x0), p(x0), rtol=0, atol=0)
    assert q._pred is not None  # built by the plain call, outside any transform


@pytest.mark.slow
def test_float32_learns_like_float64():
    """Regression: in float32 the leave-one-out term divided by WE^2 with WE clamped to 1e-30,
    which underflows to 0 (0/0 = NaN): every field's metric M became NaN on its first update
    and the model stopped learning (nMSE stuck at the initial value)."""
    out = {}
    for dt in (torch.float64, torch.float32):
        g = torch.Generator().manual_seed(0)
        x = (torch.rand(600, 2, generator=g) * 4 - 2).to(dt)
        y = torch.sin(x[:, :1]) * torch.cos(x[:, 1:])
        p = LWPRPredictor(2, 1).to(dt)
        for s in range(0, 600, 50):
            p.update(x[s:s + 50], y[s:s + 50])
        assert bool(torch.isfinite(p.M[:p.num_rfs]).all())
        out[dt] = (p.num_rfs, p(x).double(), y.double())
    assert out[torch.float32][0] == out[torch.float64][0]
    torch.testing.assert_close(out[torch.float32][1], out[torch.float64][1], rtol=0, atol=1e-4)
    mse = float(((out[torch.float32][1] - out[torch.float32][2]) ** 2).mean())
    assert mse < 1e-3


def test_prediction_without_the_functorch_internal_falls_back_with_the_same_numbers(monkeypatch):
    """``torch._C._functorch.maybe_current_level`` missing (another torch): a warning, the
    prediction cache is rebuilt every call, and predictions equal the cached path's."""
    from torch_aif.learners import lwpr as lwpr_mod
    from torch_aif.learners import make_predictor
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, generator=g, dtype=torch.float64) * 2 - 1
    y = torch.sin(3 * x[:, :1]) * x[:, 1:]
    p = make_predictor("lwpr", 2, 1).double()
    p.update(x, y)
    ref = p(x[:20])
    monkeypatch.delattr(torch._C._functorch, "maybe_current_level")
    monkeypatch.setattr(lwpr_mod, "_WARNED_FUNCTORCH", [False])
    p._pred = None
    with pytest.warns(RuntimeWarning, match="maybe_current_level is missing"):
        got = p(x[:20])
    torch.testing.assert_close(got, ref, rtol=0, atol=0)
    assert p._pred is None      # nothing cached
