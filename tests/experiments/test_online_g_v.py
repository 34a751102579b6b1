"""``online.learn_g_v``: ``g_v`` keeps learning from the sensed ``(q, v)`` pairs of the stream
``OnlineH`` samples while the agent acts (reach), with the same knobs as ``h``."""
from types import SimpleNamespace

import torch

from torch_aif.experiments.config import compose
from torch_aif.experiments.learn import OnlineH
from torch_aif.learners import MLPPredictor


def _models():
    h = MLPPredictor(6, 2, hidden=(8,), lr=1e-2, lr_min=1e-4, warmup=16, seed=0)
    g = MLPPredictor(2, 2, hidden=(8,), lr=1e-2, lr_min=1e-4, warmup=16, seed=1)
    return h, g


def _feed(online, steps=600, hidden_every=7):
    """A 2-joint 'arm' (``qdd = a - q``) seen by a 'camera' ``v = 100 [cos q0, sin(q0 + q1)]``,
    the marker hidden on every ``hidden_every``-th step."""
    dt, q, qd = 1e-3, torch.zeros(1, 2), torch.zeros(1, 2)
    for k in range(steps):
        a = 20 * torch.sin(torch.tensor([[k * dt * 7.0, k * dt * 11.0]]))
        qdd = a - q
        qd = qd + dt * qdd
        q = q + dt * qd
        v = 100 * torch.stack([torch.cos(q[:, 0]), torch.sin(q[:, 0] + q[:, 1])], -1)
        online.step(SimpleNamespace(q=q, qd=qd, tau=a, qdd_true=qdd, v=v,
                                    visible=torch.tensor([k % hidden_every != 0]), t=(k + 1) * dt))
    return q


def _new(h, g=None):
    return OnlineH(h, 1e-3, 0.002, 0.02, torch.full((2,), -3.0), torch.full((2,), 3.0),
                   new_fraction=0.75, steps_per_update=4, lr=1e-3, g_v=g)


def test_g_v_learns_the_visible_samples_with_the_online_knobs():
    h, g = _models()
    online = _new(h, g)
    assert (g.lr, g.new_fraction, g.steps_per_update) == (1e-3, 0.75, 4)
    x = torch.rand(200, 2) * 0.2
    v = 100 * torch.stack([torch.cos(x[:, 0]), torch.sin(x[:, 0] + x[:, 1])], -1)
    err0 = float(((g(x) - v) ** 2).mean())
    rows, update = [], g.update

    def counted(xg, yg):
        assert xg.shape[1:] == (2,) and yg.shape[1:] == (2,)
        rows.append(xg.shape[0])
        return update(xg, yg)
    g.update = counted
    _feed(online)
    # one sample every 2 ms, of the step before (the feed's steps 1, 3, ..., 597), minus the hidden ones
    assert sum(rows) == sum(1 for k in range(1, 598, 2) if k % 7 != 0)
    assert 0 < int(g.n_seen) <= sum(rows) and int(g.n_steps) > 0    # (its outlier gate may drop some)
    assert "learn/g_v/loss" in online.last_stats and "learn/h/loss" in online.last_stats
    assert float(((g(x) - v) ** 2).mean()) < 0.5 * err0


def test_without_g_v_h_learns_the_same_and_g_v_is_untouched():
    h1, g1 = _models()
    h2, g2 = _models()
    w = [p.detach().clone() for p in g2.parameters()]
    _feed(_new(h1, g1))
    online = _new(h2)
    _feed(online)
    assert all(torch.equal(a, b) for a, b in zip(h1.parameters(), h2.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(w, g2.parameters())) and int(g2.n_seen) == 0
    assert not any(k.startswith("learn/g_v/") for k in online.last_stats)


def test_reach_and_adapt_learn_g_v_online_by_default_paper_does_not():
    assert compose("reach", []).online.learn_g_v is True
    assert compose("reach", ["online.learn_g_v=false"]).online.learn_g_v is False
    assert compose("adapt", []).online.learn_g_v is True
    assert compose("paper", []).online.learn_g_v is False
