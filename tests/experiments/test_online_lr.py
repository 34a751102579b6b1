"""``online.lr``: the MLP's Adam rate while acting (``experiments.learn.OnlineH``), the reach
default (5e-4) and what an explicit ``null`` keeps."""
import torch

from torch_aif.experiments.config import compose
from torch_aif.experiments.learn import OnlineH
from torch_aif.learners import MLPPredictor


def _h():
    return MLPPredictor(6, 2, hidden=(8,), lr=1e-2, lr_min=1e-4, warmup=16, seed=0)


def _feed(h, online, steps=400, seed=0):
    """A 2-joint 'arm' driven by a sine torque, ``qdd = a - q`` (semi-implicit Euler): the
    samples ``OnlineH`` makes from it reach ``h.update``."""
    from types import SimpleNamespace
    gen = torch.Generator().manual_seed(seed)
    dt, q, qd = 1e-3, torch.zeros(1, 2), torch.zeros(1, 2)
    for k in range(steps):
        a = torch.sin(torch.tensor([[k * dt * 7.0, k * dt * 11.0]])) + 0.01 * torch.randn(1, 2, generator=gen)
        qdd = a - q
        qd = qd + dt * qdd
        q = q + dt * qd
        online.step(SimpleNamespace(q=q, qd=qd, tau=a, qdd_true=qdd, v=torch.zeros(1, 2),
                                    visible=torch.ones(1, dtype=torch.bool), t=(k + 1) * dt))


def test_online_lr_sets_the_rate_the_steps_use():
    h = _h()
    online = OnlineH(h, 1e-3, 0.001, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0),
                     new_fraction=0.75, steps_per_update=4, lr=1e-3)
    assert h.lr == 1e-3 and h.lr_min == 1e-4            # the floor below the new rate is kept
    _feed(h, online)
    assert int(h.n_steps) > 0
    stats = online.last_stats
    assert 0 < stats["learn/h/lr"] <= 1e-3
    assert abs(h.current_lr() - max(1e-4, 1e-3 / (1 + int(h.n_steps) / h.lr_decay_steps) ** 0.5)) < 1e-12


def test_an_online_lr_below_the_floor_lowers_the_floor():
    h = _h()
    OnlineH(h, 1e-3, 0.01, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0), lr=1e-5)
    assert h.lr == 1e-5 and h.lr_min == 1e-5 and h.current_lr() == 1e-5


def test_online_lr_none_keeps_the_learner_rate_and_same_updates():
    """``lr=None`` leaves the learner as it is: the same weights as an ``OnlineH`` that never
    heard of the knob would give (the run before the knob), and not those of ``lr=1e-3``."""
    outs = {}
    for name, lr in (("none", None), ("low", 1e-3)):
        h = _h()
        online = OnlineH(h, 1e-3, 0.001, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0),
                         new_fraction=0.75, steps_per_update=4, lr=lr)
        _feed(h, online)
        outs[name] = torch.cat([p.detach().flatten() for p in h.parameters()])
        if lr is None:
            assert h.lr == 1e-2 and h.lr_min == 1e-4
    ref = _h()
    online = OnlineH(ref, 1e-3, 0.001, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0),
                     new_fraction=0.75, steps_per_update=4)
    _feed(ref, online)
    assert torch.equal(outs["none"], torch.cat([p.detach().flatten() for p in ref.parameters()]))
    assert not torch.allclose(outs["none"], outs["low"])


def test_reach_default_and_null_override():
    assert compose("reach", []).online.lr == 5e-4      # with g_v learned online (results/noisy_online_g_v/)
    assert compose("reach", ["online.lr=null"]).online.lr is None
    assert compose("adapt", []).online.lr is None      # adaptation keeps the learner's fast rate
