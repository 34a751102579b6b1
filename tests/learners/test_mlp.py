"""MLPPredictor specifics: options, frozen normalisation, replay mixing, continued training."""
import copy
import math
import pytest
import torch

from torch_aif.learners import MLPPredictor, make_predictor


def _data(n, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(n, 3, generator=g, dtype=torch.float64) * 4 - 2).to(dtype)
    y = torch.stack([torch.sin(x[:, 0]) * 50 + 100, x[:, 1] * x[:, 2]], -1)  # offset/scale: needs normalising
    return x, y


def test_factory_builds_mlp_and_names_bad_options():
    p = make_predictor("mlp", 3, 2, hidden=(16,), activation="silu")
    assert isinstance(p, MLPPredictor) and p.kind == "mlp"
    with pytest.raises(ValueError, match="relu"):
        MLPPredictor(3, 2, activation="relu")
    with pytest.raises(TypeError, match="'hiden'"):
        make_predictor("mlp", 3, 2, hiden=(16,))
    for bad in (dict(lr=-1.0), dict(steps_per_update=0), dict(new_fraction=1.5), dict(hidden=())):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MLPPredictor(3, 2, **bad)


def test_normalisers_freeze_after_warmup():
    p = MLPPredictor(3, 2, warmup=300, steps_per_update=1).double()
    x, y = _data(1000)
    p.update(x[:200], y[:200])
    assert not bool(p.norm_x.frozen)
    p.update(x[200:500], y[200:500])            # crosses the warm-up inside the batch
    assert bool(p.norm_x.frozen) and bool(p.norm_y.frozen)
    assert float(p.norm_x.count) == 300
    torch.testing.assert_close(p.norm_y.mean, y[:300].mean(0))
    torch.testing.assert_close(p.norm_y.std, y[:300].std(0))
    mean = p.norm_y.mean.clone()
    p.update(x[500:] + 10, y[500:] + 10)
    assert torch.equal(p.norm_y.mean, mean)


def test_update_fills_bounded_buffer_and_reports_stats():
    p = MLPPredictor(3, 2, buffer_capacity=500, steps_per_update=3).double()
    x, y = _data(2000)
    for xb, yb in zip(x.split(100), y.split(100)):
        stats = p.update(xb, yb)
    assert len(p.buffer) == 500
    assert stats["steps"] == 3 and int(p.n_steps) == 60
    for k in ("loss", "loss_mean", "lr", "buffer", "n", "rejected", "n_seen"):
        assert k in stats
    assert stats["n_seen"] == 2000


def test_training_reduces_error():
    p = MLPPredictor(3, 2, steps_per_update=4, lr=1e-2, warmup=500).double()
    x, y = _data(4000)
    xt, yt = _data(1000, seed=1)
    with torch.no_grad():
        before = ((p(xt) - yt) ** 2).mean() / yt.var(0).mean()
    for xb, yb in zip(x.split(20), y.split(20)):
        p.update(xb, yb)
    with torch.no_grad():
        after = ((p(xt) - yt) ** 2).mean(0) / yt.var(0)
    assert before > 1 and (after < 2e-2).all(), (float(before), after)


@pytest.mark.parametrize("policy", ["fifo", "reservoir"])
def test_round_trip_continues_training_identically(policy):
    x, y = _data(600)
    p = MLPPredictor(3, 2, steps_per_update=2, buffer_policy=policy, seed=1).double()
    p.update(x[:300], y[:300])
    q = MLPPredictor(3, 2, steps_per_update=2, buffer_policy=policy, seed=2).double()
    q.load_state_dict(p.state_dict())
    p.update(x[300:], y[300:])
    q.update(x[300:], y[300:])                   # same buffer, generator and Adam moments
    with torch.no_grad():
        assert torch.equal(p(x), q(x))


def test_dtype_move_keeps_training():
    x, y = _data(400, dtype=torch.float32)
    p = MLPPredictor(3, 2, steps_per_update=2)
    p.update(x[:200], y[:200])
    p = p.double()
    w0 = [t.detach().clone() for t in p.parameters()]
    stats = p.update(x[200:].double(), y[200:].double())
    assert p(x.double()).dtype == torch.float64 and math.isfinite(stats["loss"])
    # the moved model did train: its weights, now float64, changed
    assert all(t.dtype == torch.float64 for t in p.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(w0, p.parameters()))


def test_new_fraction_one_trains_on_newest_only():
    # with new_fraction=1 the replayed samples play no part: a predictor whose buffer holds
    # different data trains exactly like one whose buffer holds the same data
    x, y = _data(400)
    a = MLPPredictor(3, 2, new_fraction=1.0, seed=0).double()
    b = MLPPredictor(3, 2, new_fraction=1.0, seed=0).double()
    a.buffer.add(x[:200], y[:200])
    b.buffer.add(x[:200] * 0, y[:200] * 0)
    a.update(x[200:], y[200:])
    b.update(x[200:], y[200:])
    with torch.no_grad():
        assert torch.equal(a(x), b(x))


# ---------------------------------------------------------------------------------------------
# readout adaptation (learning while acting)
# ---------------------------------------------------------------------------------------------
def _trained(seed=0):
    torch.manual_seed(seed)
    h = MLPPredictor(3, 2, hidden=(16, 16), warmup=200, steps_per_update=4, seed=seed)
    x = torch.randn(600, 3, dtype=torch.float64).float()
    y = torch.stack([torch.sin(x[:, 0]) + x[:, 1], torch.cos(x[:, 2]) * x[:, 0]], -1)
    for i in range(0, 600, 50):
        h.update(x[i:i + 50], y[i:i + 50])
    return h, x, y


def test_readout_fit_equals_an_independent_ridge_solution():
    h, x, y = _trained()
    h.enable_readout_adaptation(window=40, ridge=0.5)
    lin = h.net[-1]
    theta0 = torch.cat([lin.weight, lin.bias[:, None]], 1).detach().double().numpy()
    hidden = [m.weight.detach().clone() for m in h.net[:-1] if hasattr(m, "weight")]
    y2 = 1.5 * y + 0.3                                     # the body changed
    for i in range(0, 60, 5):                              # 60 samples through a 40-sample window
        h.update(x[i:i + 5], y2[i:i + 5])
    # reference: numpy ridge regression on the last 40 samples' features, towards theta0
    import numpy as np
    with torch.no_grad():
        z = h.net[:-1](h.norm_x.normalize(x[20:60])).double().numpy()
        t = h.norm_y.normalize(y2[20:60]).double().numpy()
    P = np.concatenate([z, np.ones((40, 1))], 1)
    A = P.T @ P + 0.5 * np.eye(P.shape[1])
    theta = np.linalg.solve(A, P.T @ t + 0.5 * theta0.T).T
    np.testing.assert_allclose(lin.weight.detach().double().numpy(), theta[:, :-1], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(lin.bias.detach().double().numpy(), theta[:, -1], rtol=1e-4, atol=1e-5)
    for m, w in zip([m for m in h.net[:-1] if hasattr(m, "weight")], hidden):
        assert torch.equal(m.weight, w)                    # hidden layers frozen


def test_readout_adaptation_reaches_the_models_own_floor():
    # y -> 1.5 y + 0.3 is linear in the outputs, so a refit readout can represent it exactly on
    # top of the trained features: after 200 samples the error on other samples of the same
    # distribution is back at the trained model's own error (scaled by 1.5^2), from ~4x above it
    h_ro, x, y = _trained()
    h_sgd, _, _ = _trained()
    held_x, held_y = x[200:400], y[200:400]
    with torch.no_grad():
        floor = 1.5 ** 2 * float(((h_ro(held_x) - held_y) ** 2).mean())
        before = float(((h_ro(held_x) - (1.5 * held_y + 0.3)) ** 2).mean())
    h_ro.enable_readout_adaptation(window=200, ridge=1.0)
    y2 = 1.5 * y + 0.3
    for i in range(0, 200, 5):
        for hh in (h_ro, h_sgd):
            hh.update(x[i:i + 5], y2[i:i + 5])
    with torch.no_grad():
        err = {name: float(((hh(held_x) - 1.5 * held_y - 0.3) ** 2).mean())
               for name, hh in (("ro", h_ro), ("sgd", h_sgd))}
    assert before > 2 * floor
    assert err["ro"] < 1.1 * floor, (err, floor)
    assert err["ro"] < err["sgd"], err


def test_readout_mode_round_trips_and_old_checkpoints_load():
    h, x, y = _trained()
    h.enable_readout_adaptation(window=30, ridge=2.0)
    h.update(x[:7], 2 * y[:7])
    sd = h.state_dict()
    h2 = MLPPredictor(3, 2, hidden=(16, 16), warmup=200, seed=0)
    h2.load_state_dict(sd)                                 # mode restored from the checkpoint
    assert h2.readout_window == 30 and float(h2.ro_ridge) == 2.0
    for hh in (h, h2):
        hh.update(x[7:20], 2 * y[7:20])
    assert torch.equal(h(x[:50]), h2(x[:50]))
    old = {k: v for k, v in sd.items() if not k.startswith("ro_")}   # written before the mode
    h3 = MLPPredictor(3, 2, hidden=(16, 16), warmup=200, seed=0)
    h3.load_state_dict(old)
    assert h3.readout_window == 0
    with pytest.raises(ValueError, match="window"):
        h3.enable_readout_adaptation(window=-1)
    with pytest.raises(ValueError, match="ridge"):
        h3.enable_readout_adaptation(window=10, ridge=0.0)


# ---------------------------------------------------------------------------------------------
# the replay-ratio rule, the written-out backpropagation, clipping and rollback (issues 13, 14)
# ---------------------------------------------------------------------------------------------
DTYPES = [torch.float32, torch.float64]


def test_new_options_are_checked():
    for bad in (dict(replay_ratio=0.0), dict(replay_ratio=float("inf")), dict(max_grad_norm=-1.0),
                dict(max_grad_norm=float("nan")), dict(steps_per_update=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MLPPredictor(3, 2, **bad)
    assert MLPPredictor(3, 2).steps_per_update is None          # default: the replay-ratio rule


@pytest.mark.parametrize("dtype", DTYPES)
def test_replay_ratio_takes_steps_in_proportion_to_samples(dtype):
    # 8 rows per sample / 32 rows per step = 1/4 step per sample, owed fractions carried over
    p = MLPPredictor(3, 2, hidden=(8,), replay_ratio=8.0, batch_size=32, warmup=20).to(dtype)
    x, y = _data(400, dtype=dtype)
    counts = []
    for a, b in ((0, 10), (10, 12), (12, 52), (52, 152), (152, 153)):
        assert p.steps_for(b - a) == [2, 1, 10, 25, 0][len(counts)]    # predicted before the call
        counts.append(p.update(x[a:b], y[a:b])["steps"])
    assert counts == [2.0, 1.0, 10.0, 25.0, 0.0]                       # floor(2.5), floor(.5+.5), ...
    assert int(p.n_steps) == 38 == math.floor(153 * 8 / 32)
    assert float(p.step_credit) == 153 * 8 / 32 - 38
    # an explicit steps_per_update means what it says, whatever the number of samples
    q = MLPPredictor(3, 2, hidden=(8,), steps_per_update=3, replay_ratio=8.0, batch_size=32).to(dtype)
    assert [q.update(x[a:b], y[a:b])["steps"] for a, b in ((0, 1), (1, 101))] == [3.0, 3.0]
    assert float(q.step_credit) == 0.0


@pytest.mark.parametrize("activation,structure", [("tanh", "plain"), ("silu", "plain"), ("softplus", "plain"),
                                                  ("tanh", "rigid_body")])
@pytest.mark.parametrize("dtype", DTYPES)
def test_written_out_backprop_equals_autograd(activation, structure, dtype):
    if structure == "plain":
        p = MLPPredictor(3, 2, hidden=(7, 5), activation=activation, seed=3).to(dtype)
    else:   # h of 3 joints, one of them prismatic (tests/learners/test_mlp_rigid_body.py)
        p = MLPPredictor(9, 3, hidden=(7, 5), activation=activation, seed=3, structure=structure,
                         revolute=[True, False, True]).to(dtype)
    g = torch.Generator().manual_seed(0)
    xb = torch.randn(33, p.in_features, generator=g, dtype=torch.float64).to(dtype)
    yb = torch.randn(33, p.out_features, generator=g, dtype=torch.float64).to(dtype)
    if structure == "plain":
        loss = ((p.net(xb) - yb) ** 2).mean()
    else:
        phi, beta = p._rb_inputs(xb)
        loss = ((p._rb_contract(p.net(phi), beta) - yb) ** 2).mean()
    ref = torch.autograd.grad(loss, list(p.net.parameters()))
    got = p._loss_and_grads(xb, yb)
    tol = dict(rtol=1e-5, atol=1e-6) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(got, loss.detach(), **tol)
    for r, prm in zip(ref, p.net.parameters()):
        torch.testing.assert_close(prm.grad, r, **tol)


def _grad_norms_seen_by_adam(p):
    """Wrap the optimiser's step to record the global norm of the gradients it is given."""
    opt = p._optimizer()
    seen, step = [], opt.step

    def wrapped(*a, **k):
        seen.append(float(torch.linalg.vector_norm(torch.stack([q.grad.norm() for q in p.net.parameters()]))))
        return step(*a, **k)
    opt.step = wrapped
    return seen


@pytest.mark.parametrize("dtype", DTYPES)
def test_clipping_bounds_the_gradient_of_each_step(dtype):
    x, y = _data(300, dtype=dtype)
    y = y * 1e3                                       # far from the init: large gradients
    for clip in (0.5, 0.0):
        p = MLPPredictor(3, 2, hidden=(16,), steps_per_update=4, warmup=10, max_grad_norm=clip).to(dtype)
        p.update(x[:10], y[:10])                      # normalisers see a small sample ...
        seen = _grad_norms_seen_by_adam(p)
        stats = p.update(x[10:], y[10:] * 30)         # ... then targets 30x off their scale
        if clip:
            assert len(seen) == 4 and max(seen) <= clip * (1 + 1e-5), seen
            assert stats["grad_norm"] > 10 * clip     # reported before clipping: it did clip
        else:
            assert max(seen) > 10 * 0.5, seen         # the same data unclipped: far above the bound


def _poison_gradients(p, after_calls=0):
    """From the (after_calls+1)-th gradient computation on, put an inf into the first weight's grad."""
    orig, n = p._loss_and_grads, [0]

    def poisoned(xb, yb):
        loss = orig(xb, yb)
        n[0] += 1
        if n[0] > after_calls:
            p.net[0].weight.grad[0, 0] = float("inf")
        return loss
    p._loss_and_grads = poisoned


@pytest.mark.parametrize("clip", [1.0, 0.0])
@pytest.mark.parametrize("dtype", DTYPES)
def test_non_finite_update_rolls_back_exactly(dtype, clip):
    x, y = _data(600, dtype=dtype)
    p = MLPPredictor(3, 2, hidden=(16,), steps_per_update=3, warmup=100, max_grad_norm=clip).to(dtype)
    p.update(x[:200], y[:200])
    before = copy.deepcopy(p.state_dict())
    _poison_gradients(p, after_calls=1)               # the 2nd of this call's 3 steps goes bad
    stats = p.update(x[200:300], y[200:300])
    assert stats["rollbacks"] == 1.0 and int(p.n_rollbacks) == 1 and stats["steps"] == 0.0
    after = p.state_dict()
    for k, v in before.items():
        if k.startswith(("buffer.", "gate.")) or k in ("n_seen", "n_rollbacks", "_extra_state"):
            continue       # the new samples were stored (replay, outlier gate), the count moved
        assert torch.equal(after[k], v), k            # parameters, normalisers, n_steps
    opt_b, opt_a = before["_extra_state"]["optimizer"], after["_extra_state"]["optimizer"]
    assert opt_b["state"].keys() == opt_a["state"].keys()
    for i in opt_b["state"]:
        for k in opt_b["state"][i]:
            assert torch.equal(opt_a["state"][i][k], opt_b["state"][i][k]), (i, k)
    # healthy gradients again: the next update trains and stays finite
    del p._loss_and_grads
    w = p.net[0].weight.detach().clone()
    stats = p.update(x[300:], y[300:])
    assert stats["rollbacks"] == 0.0 and int(p.n_rollbacks) == 1 and math.isfinite(stats["loss"])
    assert not torch.equal(w, p.net[0].weight) and all(bool(torch.isfinite(t).all()) for t in p.parameters())


def test_rollback_of_the_first_update_leaves_no_optimiser_state():
    x, y = _data(100)
    p = MLPPredictor(3, 2, hidden=(8,), steps_per_update=2).double()
    w0 = [t.detach().clone() for t in p.net.parameters()]
    _poison_gradients(p)
    assert p.update(x, y)["rollbacks"] == 1.0
    assert all(torch.equal(a, b) for a, b in zip(w0, p.net.parameters()))
    assert len(p._optimizer().state) == 0 and int(p.n_steps) == 0


@pytest.mark.parametrize("dtype", DTYPES)
def test_new_buffers_round_trip_and_old_checkpoints_load(dtype):
    x, y = _data(500, dtype=dtype)
    p = MLPPredictor(3, 2, hidden=(8,), replay_ratio=5.0, batch_size=16, seed=1).to(dtype)
    p.update(x[:37], y[:37])                          # leaves a fractional credit: 37 * 5 / 16 = 11.5625
    p.n_rollbacks.fill_(2)
    sd = p.state_dict()
    assert float(sd["step_credit"]) == 37 * 5 / 16 - 11 and int(sd["n_rollbacks"]) == 2
    q = MLPPredictor(3, 2, hidden=(8,), replay_ratio=5.0, batch_size=16, seed=2).to(dtype)
    q.load_state_dict(sd)
    assert float(q.step_credit) == float(p.step_credit) and int(q.n_rollbacks) == 2
    for m in (p, q):
        assert m.update(x[37:40], y[37:40])["steps"] == 1.0    # floor(.5625 + 3 * 5 / 16) = 1
        m.update(x[40:], y[40:])
    with torch.no_grad():
        assert torch.equal(p(x), q(x))
    old = {k: v for k, v in sd.items() if k not in ("step_credit", "n_rollbacks")}
    r = MLPPredictor(3, 2, hidden=(8,), replay_ratio=5.0, batch_size=16).to(dtype)
    r.load_state_dict(old)                            # a checkpoint from before these buffers
    assert float(r.step_credit) == 0.0 and int(r.n_rollbacks) == 0
