"""Contract every Predictor implementation passes (learned: mlp, gp, lwpr; analytic where it applies).

A kind whose module cannot be imported (another helper's file missing or broken) is skipped
with the import error as the reason, never silently passed.
"""
from __future__ import annotations

import pytest
import torch


from torch_aif.learners import PREDICTOR_KINDS, Predictor, ReplayBuffer, make_predictor

# Small, fast options per learned kind (for the contract, not the recommended options: those are
# in bench/bench_learning.py). `learn` options are used for the learning test.
FAST_OPTIONS = {
    "mlp": dict(hidden=(32, 32), steps_per_update=8, lr=1e-2, warmup=500, buffer_capacity=4000),
    "gp": dict(max_support=150, refit_steps=10),
    "lwpr": dict(max_rfs=200),
}
LEARNED = list(PREDICTOR_KINDS)
ANALYTIC = ["analytic_g_v", "analytic_h"]
BATCH_SHAPES = [(), (1,), (7,)]


def _slow(kinds, *slow):
    """``kinds`` as parameters, those in ``slow`` marked slow (their runs take seconds each)."""
    return [pytest.param(k, marks=pytest.mark.slow) if k in slow else k for k in kinds]


def _target(x: torch.Tensor) -> torch.Tensor:
    """A smooth test function ``(..., 2) -> (..., 1)``: ``sin(x1) cos(x2)`` on ``[-pi, pi]^2``."""
    return torch.sin(x[..., :1]) * torch.cos(x[..., 1:2])


def _target3(x: torch.Tensor) -> torch.Tensor:
    """A smooth ``(..., 3) -> (..., 2)`` function for the shape tests."""
    return torch.stack([torch.sin(x[..., 0]) + 0.5 * x[..., 1] * x[..., 2],
                        torch.cos(x[..., 1]) * x[..., 0]], -1)


def _inputs(n, d, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(n, d, generator=g, dtype=torch.float64) * 2 - 1) * torch.pi).to(dtype)


def _learned(kind, d_in, d_out, dtype=torch.float64, seed=0, **extra):
    opts = dict(FAST_OPTIONS[kind])
    opts.update(extra)
    try:
        p = make_predictor(kind, d_in, d_out, seed=seed, **opts)
    except TypeError:  # a learner without a seed option
        p = make_predictor(kind, d_in, d_out, **opts)
    return p.to(dtype)


def _trained(kind, dtype=torch.float64, n=600, seed=0):
    """A learned ``(3 -> 2)`` predictor after ``n`` streamed samples of ``_target3``."""
    p = _learned(kind, 3, 2, dtype, seed)
    x = _inputs(n, 3, seed=10 + seed, dtype=dtype)
    for xb in x.split(100):
        p.update(xb, _target3(xb))
    return p


def _analytic(kind, dtype=torch.float64):
    import torch_aif.robot as robot
    from torch_aif.learners import analytic_g_v, analytic_h
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=dtype)
    if kind == "analytic_g_v":
        return analytic_g_v(arm, robot.default_camera(arm)), arm
    return analytic_h(arm), arm


def _analytic_inputs(arm, n, seed, dtype):
    """Joint angles well inside the limits (and velocities/torques of a typical size)."""
    g = torch.Generator().manual_seed(seed)
    nd = arm.n_dof
    lo = torch.where(torch.isfinite(arm.q_lower), arm.q_lower, torch.full_like(arm.q_lower, -3.0))
    hi = torch.where(torch.isfinite(arm.q_upper), arm.q_upper, torch.full_like(arm.q_upper, 3.0))
    q = lo + (hi - lo) * (0.25 + 0.5 * torch.rand(n, nd, generator=g, dtype=torch.float64).to(lo))
    qd = torch.randn(n, nd, generator=g, dtype=torch.float64).to(lo)
    a = torch.randn(n, nd, generator=g, dtype=torch.float64).to(lo)
    return q.to(dtype), torch.cat([a, q, qd], -1).to(dtype)


def _any(kind, dtype=torch.float64, seed=0):
    """(predictor, inputs (16, d_in)) for any kind, trained if it learns."""
    if kind in ANALYTIC:
        p, arm = _analytic(kind, dtype)
        q, xh = _analytic_inputs(arm, 16, seed, dtype)
        return p, (q if kind == "analytic_g_v" else xh)
    return _trained(kind, dtype, seed=seed), _inputs(16, 3, seed=99, dtype=dtype)


# --------------------------------------------------------------------------- shapes and dtypes
@pytest.mark.parametrize("kind", LEARNED + ANALYTIC)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shapes_batches_dtypes(kind, dtype):
    p, x = _any(kind, dtype)
    assert isinstance(p, Predictor)
    for shape in BATCH_SHAPES:
        n = 1
        for s in shape:
            n *= s
        xb = x[:n].reshape(*shape, p.in_features)
        with torch.no_grad():
            y = p(xb)
        assert y.shape == (*shape, p.out_features) and y.dtype == dtype
        assert torch.isfinite(y).all()
    # a batch gives the same as a loop over its rows
    with torch.no_grad():
        yb = p(x[:7])
        yl = torch.stack([p(xi) for xi in x[:7]])
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(yb, yl, rtol=tol, atol=tol * float(yb.abs().max().clamp_min(1)))
    with pytest.raises(ValueError, match=rf"\(\.\.\., {p.in_features}\)"):
        p(x[:, :-1])
    with pytest.raises(ValueError, match=rf"\(\.\.\., {p.out_features}\)"):
        p.update(x, torch.zeros(x.shape[0], p.out_features + 1, dtype=dtype))


# --------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("kind", _slow(LEARNED + ANALYTIC, "lwpr"))
def test_first_and_second_derivatives_match_finite_differences(kind):
    p, x = _any(kind, torch.float64)
    x0 = x[3].clone()
    d = p.in_features
    w = torch.linspace(0.5, 1.5, p.out_features, dtype=torch.float64)  # scalar s = w . y

    def scalar(z):
        return (p(z) * w).sum(-1)

    # first derivative: Jacobian of y (d_out, d_in) against central differences
    jac = torch.autograd.functional.jacobian(p, x0)
    eps = 1e-4  # truncation error ~eps^2 f'''/6 ~ 1e-9; smaller steps only add round-off
    eye = torch.eye(d, dtype=torch.float64)
    with torch.no_grad():
        fd = torch.stack([(p(x0 + eps * eye[i]) - p(x0 - eps * eye[i])) / (2 * eps) for i in range(d)], -1)
    scale = float(jac.abs().max().clamp_min(1e-3))
    torch.testing.assert_close(jac, fd, rtol=1e-5, atol=1e-6 * scale)

    # second derivative: Hessian of s (autograd, double backward) against central differences
    # of the autograd gradient
    hess = torch.autograd.functional.hessian(scalar, x0)

    def grad(z):
        z = z.clone().requires_grad_(True)
        return torch.autograd.grad(scalar(z), z)[0]

    eps2 = 1e-4
    fd2 = torch.stack([(grad(x0 + eps2 * eye[i]) - grad(x0 - eps2 * eye[i])) / (2 * eps2) for i in range(d)], -1)
    scale2 = float(hess.abs().max().clamp_min(1e-3))
    torch.testing.assert_close(hess, fd2, rtol=1e-4, atol=1e-5 * scale2)
    assert hess.abs().max() > 0, "second derivative identically zero (non-smooth model?)"


# --------------------------------------------------------------------------- learning
@pytest.mark.parametrize("kind", _slow(LEARNED, "mlp", "lwpr"))
def test_learns_smooth_2d_function(kind):
    p = _learned(kind, 2, 1, torch.float64, seed=0)
    x = _inputs(3000, 2, seed=1)
    for xb in x.split(10):                       # streamed, 10 samples per update
        stats = p.update(xb, _target(xb))
        assert stats["n"] == xb.shape[0] and stats["rejected"] == 0
    assert stats["n_seen"] == 3000
    xt = _inputs(2000, 2, seed=2)                # held-out points
    with torch.no_grad():
        yt = _target(xt)
        nmse = float(((p(xt) - yt) ** 2).mean() / yt.var())
    assert nmse < 1e-2, f"{kind}: held-out nMSE {nmse:.3g} after 3000 samples"


# --------------------------------------------------------------------------- state
@pytest.mark.parametrize("kind", _slow(LEARNED, "lwpr"))
def test_state_dict_round_trip_restores_predictions(kind):
    p, x = _any(kind, torch.float64, seed=0)
    fresh = _learned(kind, 3, 2, torch.float64, seed=7)  # different init
    with torch.no_grad():
        assert not torch.equal(fresh(x), p(x)), "the fresh predictor already predicts like the source"
    fresh.load_state_dict(p.state_dict())
    with torch.no_grad():
        assert torch.equal(fresh(x), p(x))


def _changed_body(kind, dtype=torch.float64):
    """An analytic predictor of ``kind`` whose body state differs from a fresh default one in
    every persistent quantity a run changes: a payload (mass, first moment, inertia), gravity,
    damping, and for ``g_v`` a camera with other intrinsics and another pose."""
    p, arm = _analytic(kind, dtype)
    arm.add_payload(0.4, com_offset=[0.05, 0.0, 0.02])
    arm.set_gravity([0.5, 0.0, -7.0])
    arm.damping.mul_(3.0)
    if kind == "analytic_g_v":
        cam = p.models["camera"]
        cam.K.mul_(torch.tensor([1.3, 0.8, 1.0, 1.1], dtype=dtype))
        cam.T_world_cam[:3, 3] += torch.tensor([0.05, -0.1, 0.2], dtype=dtype)
    return p


@pytest.mark.parametrize("kind", ANALYTIC)
def test_analytic_state_dict_carries_body_and_camera(kind):
    """An analytic predictor learns nothing, but its state is not empty: it is the body (and
    camera) it was built from, as registered buffers (``models.arm.*``, ``models.camera.*``).
    Those change during a run (``adapt`` attaches a payload; gravity, damping and the camera
    are settable), and a checkpoint of an analytic model is only useful if loading it brings
    them back. So the meaningful round trip is: a fresh predictor built from the *default*
    body predicts differently from a source whose payload/gravity/damping/camera were changed,
    and after ``load_state_dict`` predicts exactly like it (which also checks that the arm's
    cached dynamics constants are rebuilt after an in-place load). A state with a wrong shape
    or a missing key must raise instead of loading silently."""
    src = _changed_body(kind)
    fresh, arm = _analytic(kind, torch.float64)
    q, xh = _analytic_inputs(arm, 16, 0, torch.float64)
    x = q if kind == "analytic_g_v" else xh
    with torch.no_grad():
        fresh(x)                                   # fill the fresh arm's caches first
        assert not torch.allclose(fresh(x), src(x)), "the changed body predicts like the default one"
    state = src.state_dict()
    prefixes = {k.split(".")[0] + "." + k.split(".")[1] for k in state if k.startswith("models.")}
    assert prefixes == ({"models.arm", "models.camera"} if kind == "analytic_g_v" else {"models.arm"})
    fresh.load_state_dict(state)
    with torch.no_grad():
        assert torch.equal(fresh(x), src(x))

    bad = dict(state)
    bad["models.arm.body_mass"] = torch.ones(arm.n_dof + 1, dtype=torch.float64)
    with pytest.raises(RuntimeError, match=r"size mismatch for models\.arm\.body_mass"):
        _analytic(kind)[0].load_state_dict(bad)
    missing = {k: v for k, v in state.items() if k != "models.arm.gravity"}
    with pytest.raises(RuntimeError, match=r"Missing key\(s\).*models\.arm\.gravity"):
        _analytic(kind)[0].load_state_dict(missing)


# --------------------------------------------------------------------------- memory
def _state_numel(p):
    return sum(t.numel() for t in p.state_dict().values() if torch.is_tensor(t))


# LWPR learns strictly one sample at a time (~2 ms each here), so 100k samples would cost minutes:
# it streams 6k samples with a small field bound that the stream is made to reach (narrow
# fields), which exercises the same replacement rule that bounds it after any number of samples.
MEMORY = {"mlp": (100_000, {}), "gp": (100_000, {}), "lwpr": (6_000, dict(max_rfs=12, init_D=400.0))}


@pytest.mark.parametrize("kind", _slow(LEARNED, "gp", "lwpr"))
def test_memory_bounded_after_many_samples(kind):
    n_total, extra = MEMORY[kind]
    p = _learned(kind, 2, 1, torch.float32, seed=0, **extra)
    sizes = []
    g = torch.Generator().manual_seed(3)
    for _ in range(20):                          # in 20 big batches
        xb = (torch.rand(n_total // 20, 2, generator=g) * 2 - 1) * torch.pi
        p.update(xb, _target(xb))
        sizes.append(_state_numel(p))
    # every row is learned or counted by the outlier gate (a few clean rows of the uniform
    # stream fail its prediction-error test: heavy-tailed residuals), never silently lost
    assert int(p.n_seen) + int(p.gate.n_gated) == n_total
    assert int(p.gate.n_gated) <= n_total // 1000
    # state stops growing: no growth over the last 40% of the stream, and no tensor of the
    # state scales with the number of samples seen
    assert sizes[-1] <= sizes[11], f"{kind}: state still growing: {sizes}"
    assert sizes[-1] < n_total * 3 / 2, f"{kind}: state of {sizes[-1]} numbers after {n_total} samples"
    if kind == "lwpr":                           # the bound was reached, so the test is not vacuous
        assert int(p.n_rf) == 12, int(p.n_rf)
    if kind == "mlp":
        assert len(p.buffer) == p.buffer.capacity


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kind", _slow(LEARNED + ANALYTIC, "lwpr"))
def test_nonfinite_samples_rejected_and_never_learned(kind):
    p, x = _any(kind, torch.float64, seed=0)
    ref, _ = _any(kind, torch.float64, seed=0)
    xs = _inputs(40, p.in_features, seed=5) if kind not in ANALYTIC else x.repeat(3, 1)[:40]
    ys = p(xs).detach() + 0.1
    bad_x, bad_y = xs.clone(), ys.clone()
    bad_x[3, 0] = float("nan")
    bad_y[7, -1] = float("inf")
    bad_x[11, -1] = -float("inf")
    ok = torch.ones(40, dtype=torch.bool)
    ok[[3, 7, 11]] = False
    n_seen = int(p.n_seen)
    stats = p.update(bad_x, bad_y)
    assert stats["rejected"] == 3 and stats["n"] == 37
    assert int(p.n_rejected) == 3 and int(p.n_seen) == n_seen + 37
    ref.update(xs[ok], ys[ok])                   # the same stream without the bad rows
    with torch.no_grad():
        out = p(x)
        assert torch.isfinite(out).all()
        assert torch.equal(out, ref(x)), "non-finite rows influenced the model"
    # the whole state equals that of the model that never saw the bad rows (but the counter)
    ref_state = ref.state_dict()
    for key, t in p.state_dict().items():
        if torch.is_tensor(t) and not key.endswith("n_rejected"):
            torch.testing.assert_close(t, ref_state[key], rtol=0, atol=0, equal_nan=True,
                                       msg=lambda m, key=key: f"state {key!r} differs: {m}")
    # an all-bad (or empty) batch is a no-op, not an error
    stats = p.update(bad_x[[3, 11]], bad_y[[3, 11]])
    assert stats["n"] == 0 and stats["rejected"] == 2
    stats = p.update(xs[:0], ys[:0])
    assert stats["n"] == 0 and stats["rejected"] == 0


@pytest.mark.parametrize("kind", LEARNED)
def test_untrained_predictor_is_finite(kind):
    # documented behaviour before any data: a finite prediction (prior / initial network)
    p = _learned(kind, 3, 2, torch.float64)
    with torch.no_grad():
        y = p(_inputs(5, 3, seed=0))
    assert y.shape == (5, 2) and torch.isfinite(y).all()


def test_empty_buffer_error():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(10, 3, 2).sample(1)


def test_unknown_kind_error():
    with pytest.raises(ValueError, match="unknown predictor kind 'svm'.*mlp, gp, lwpr"):
        make_predictor("svm", 3, 2)
    with pytest.raises(ValueError, match="analytic_g_v"):
        make_predictor("analytic", 3, 2)


@pytest.mark.parametrize("kind", LEARNED)
def test_unknown_option_error(kind):
    with pytest.raises((TypeError, ValueError), match="no_such_option"):
        make_predictor(kind, 3, 2, no_such_option=1)


# --------------------------------------------------------------------------- torch.func transforms
@pytest.mark.parametrize("kind", _slow(LEARNED + ANALYTIC, "lwpr"))
def test_torch_func_transforms_match_autograd(kind):
    """``forward`` is a pure function of its input under ``torch.func`` (the agent nests them).

    The first calls after training are made *inside* transforms, the outermost a ``grad`` over a
    ``vjp`` as in the agent, so a predictor that keeps tensors created under a transform (a
    prediction cache, say) and reuses them later fails here. Every result is compared with plain
    autograd in float64, and ``forward`` afterwards with a twin trained identically that never
    went through a transform.
    """
    p, x = _any(kind, torch.float64, seed=0)
    twin, _ = _any(kind, torch.float64, seed=0)
    xb, x0 = x[:4].clone(), x[3].clone()
    d_in, d_out = p.in_features, p.out_features
    w = torch.linspace(0.5, 1.5, d_out, dtype=torch.float64)
    v = torch.linspace(-1.0, 1.0, d_in, dtype=torch.float64)

    def scalar(z):
        return (p(z) * w).sum(-1)

    # transforms first (nothing has called forward since the last update)
    nested = torch.func.grad(lambda z: (torch.func.vjp(p, z)[1](w)[0] ** 2).sum())(x0)
    jac = torch.func.jacrev(p)(x0)
    grad = torch.func.grad(scalar)(x0)
    y_jvp, t_jvp = torch.func.jvp(p, (x0,), (v,))
    y_after = p(xb).detach()

    # plain autograd references
    jac_ref = torch.autograd.functional.jacobian(p, x0)
    z = x0.clone().requires_grad_(True)
    (g_ref,) = torch.autograd.grad(scalar(z), z, create_graph=True)
    (nested_ref,) = torch.autograd.grad((g_ref ** 2).sum(), z)   # grad |J^T w|^2
    tol = dict(rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(jac, jac_ref, **tol)
    torch.testing.assert_close(grad, g_ref.detach(), **tol)
    torch.testing.assert_close(t_jvp, jac_ref @ v, **tol)
    torch.testing.assert_close(nested, nested_ref, **tol)
    assert jac_ref.abs().max() > 0 and nested_ref.abs().max() > 0, "vacuous: zero derivatives"
    # forward after the transforms: same values as before them and as the untransformed twin
    with torch.no_grad():
        torch.testing.assert_close(y_jvp, p(x0), **tol)
        torch.testing.assert_close(y_after, twin(xb), **tol)
        torch.testing.assert_close(p(xb), y_after, rtol=0, atol=0)


_VMAP_KINDS = [_slow([k], "lwpr")[0] if k != "analytic_g_v" else pytest.param(k, marks=pytest.mark.xfail(
    strict=True, raises=RuntimeError,
    reason="pytorch_kinematics' forward_kinematics_tensor writes a batched rotation into an "
           "unbatched torch.zeros in place (rotation_conversions.py), which vmap over the "
           "input q refuses; the agent only vmaps over cotangents, which works"))
    for k in LEARNED + ANALYTIC]


@pytest.mark.parametrize("kind", _VMAP_KINDS)
def test_torch_func_vmap_jacrev_matches_autograd(kind):
    """``vmap(jacrev(forward))`` over a batch of inputs equals per-row autograd Jacobians, as the
    first call after training, and leaves ``forward`` unchanged."""
    p, x = _any(kind, torch.float64, seed=0)
    twin, _ = _any(kind, torch.float64, seed=0)
    xb = x[:4].clone()
    jac_b = torch.func.vmap(torch.func.jacrev(p))(xb)
    jac_b_ref = torch.stack([torch.autograd.functional.jacobian(p, xi) for xi in xb])
    torch.testing.assert_close(jac_b, jac_b_ref, rtol=1e-10, atol=1e-10)
    assert jac_b_ref.abs().max() > 0
    with torch.no_grad():
        torch.testing.assert_close(p(xb), twin(xb), rtol=1e-10, atol=1e-10)
