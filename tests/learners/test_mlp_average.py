"""``MLPPredictor(average=...)``: the served weights are a running average of the trained ones
(Polyak-Ruppert; ``learners/mlp.py`` module doc), checked against an independent recursion over
a plain learner's weights, through rollback, ``forget_samples`` and ``state_dict``."""
import copy
import math

import pytest
import torch

from torch_aif.learners import MLPPredictor

DTYPES = [torch.float32, torch.float64]


def _data(n, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(n, 3, generator=g, dtype=torch.float64) * 4 - 2).to(dtype)
    y = torch.stack([torch.sin(x[:, 0]) * 5 + 1, x[:, 1] * x[:, 2]], -1)
    return x, y


def _pair(dtype, average):
    kw = dict(hidden=(16,), steps_per_update=3, warmup=100, seed=3)
    return MLPPredictor(3, 2, **kw).to(dtype), MLPPredictor(3, 2, average=average, **kw).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_served_weights_are_the_running_average_of_a_plain_learners(dtype):
    x, y = _data(800, dtype=dtype)
    plain, avg = _pair(dtype, 0.8)
    served = [t.detach().clone() for t in plain.net.parameters()]     # both start at the init
    for i in range(0, 800, 40):
        plain.update(x[i:i + 40], y[i:i + 40])
        avg.update(x[i:i + 40], y[i:i + 40])
        served = [0.8 * s + 0.2 * t.detach() for s, t in zip(served, plain.net.parameters())]
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    for t, p in zip(avg._trained, plain.net.parameters()):              # training is unchanged
        assert torch.allclose(t, p, atol=tol, rtol=0)
    for s, p in zip(served, avg.net.parameters()):                      # prediction uses the average
        assert torch.allclose(s, p, atol=tol, rtol=0)
    assert not torch.allclose(avg.net[0].weight, plain.net[0].weight, atol=1e-3)
    xt = x[:50]
    assert not torch.allclose(avg(xt), plain(xt))


def test_average_zero_is_the_plain_learner_and_bad_values_are_named():
    x, y = _data(300)
    plain, off = _pair(torch.float64, 0.0)
    for i in range(0, 300, 30):
        plain.update(x[i:i + 30], y[i:i + 30])
        off.update(x[i:i + 30], y[i:i + 30])
    assert off._trained is None
    assert all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), off.state_dict().values())
               if torch.is_tensor(a))
    for bad in (1.0, -0.1, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="average"):
            MLPPredictor(3, 2, average=bad)


def test_rollback_keeps_the_served_and_the_trained_weights():
    x, y = _data(600)
    _, p = _pair(torch.float64, 0.9)
    p.update(x[:200], y[:200])
    served = [t.detach().clone() for t in p.net.parameters()]
    trained = [t.clone() for t in p._trained]
    loss_and_grads = p._loss_and_grads

    def poisoned(xb, yb):
        loss = loss_and_grads(xb, yb)
        p.net[0].weight.grad[0, 0] = float("inf")
        return loss
    p._loss_and_grads = poisoned
    assert p.update(x[200:300], y[200:300])["rollbacks"] == 1.0
    assert all(torch.equal(a, b) for a, b in zip(served, p.net.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(trained, p._trained))
    del p._loss_and_grads
    assert p.update(x[300:400], y[300:400])["rollbacks"] == 0.0
    assert not torch.equal(trained[0], p._trained[0])


def test_forget_samples_restarts_the_average_at_the_trained_weights():
    x, y = _data(400)
    _, p = _pair(torch.float64, 0.95)
    for i in range(0, 400, 40):
        p.update(x[i:i + 40], y[i:i + 40])
    assert not torch.equal(p.net[0].weight, p._trained[0])
    p.forget_samples()
    assert all(torch.equal(a, b) for a, b in zip(p.net.parameters(), p._trained))


@pytest.mark.parametrize("dtype", DTYPES)
def test_state_dict_round_trip_continues_the_average(dtype):
    x, y = _data(600, dtype=dtype)
    _, p = _pair(dtype, 0.7)
    p.update(x[:300], y[:300])
    q = MLPPredictor(3, 2, hidden=(16,), steps_per_update=3, warmup=100, seed=9, average=0.7).to(dtype)
    q.load_state_dict(copy.deepcopy(p.state_dict()))
    for i in (300, 400, 500):
        p.update(x[i:i + 100], y[i:i + 100])
        q.update(x[i:i + 100], y[i:i + 100])
    assert all(torch.equal(a, b) for a, b in zip(p.net.parameters(), q.net.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(p._trained, q._trained))


def test_online_average_tau_sets_the_factor():
    from torch_aif.experiments.learn import OnlineH
    h = MLPPredictor(6, 2, hidden=(8,), seed=0)
    OnlineH(h, 1e-3, 0.01, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0), average_tau=2.0)
    assert math.isclose(h.average, math.exp(-0.05 / 2.0))
    h2 = MLPPredictor(6, 2, hidden=(8,), seed=0)
    OnlineH(h2, 1e-3, 0.01, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0))
    assert h2.average == 0.0
