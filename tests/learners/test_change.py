"""Change detection on a learner's prequential error (torch_aif.learners.change) and forgetting."""
import math
import random

import pytest
import torch

from torch_aif.learners import MLPPredictor, ReplayBuffer
from torch_aif.learners.change import ChangeDetector


def _noisy(level, n, rng, sigma=0.5):
    """Log-normal errors around ``level`` (spread of a learner's per-update error)."""
    return [level * math.exp(sigma * rng.gauss(0, 1)) for _ in range(n)]


def test_no_change_on_a_stationary_or_improving_stream():
    rng = random.Random(0)
    det = ChangeDetector(factor=10, window=10, min_baseline=20, holdoff=100)
    stream = [1.0 / (1 + 0.05 * i) for i in range(300)] + _noisy(0.05, 3000, rng)
    assert not any(det.update(e) for e in stream)
    assert det.n_changes == 0


def test_a_jump_is_detected_once_per_change_then_the_baseline_restarts():
    rng = random.Random(1)
    det = ChangeDetector(factor=10, window=10, min_baseline=20, holdoff=50)
    stream = _noisy(0.05, 300, rng) + _noisy(3.0, 200, rng) + _noisy(0.2, 300, rng) \
        + _noisy(20.0, 100, rng)
    hits = [i for i, e in enumerate(stream) if det.update(e)]
    # first change at 300: the 10-update mean passes 10x the baseline within the window
    assert len(hits) == 2, hits
    assert 300 <= hits[0] < 310
    # the baseline restarted on the post-change level (3.0, then 0.2): the drop to 0.2 is no
    # change, the jump to 20 (100x the new baseline) at 800 is
    assert 800 <= hits[1] < 810


def test_non_finite_errors_count_as_changes_and_state_round_trips():
    rng = random.Random(2)
    a = ChangeDetector(factor=5, window=4, min_baseline=8, holdoff=10)
    for e in _noisy(0.1, 30, rng):
        a.update(e)
    b = ChangeDetector(factor=5, window=4, min_baseline=8, holdoff=10)
    b.load_state_dict(a.state_dict())
    tail = _noisy(0.1, 5, rng) + [float("nan")] * 4 + _noisy(0.1, 20, rng)
    assert [a.update(e) for e in tail] == [b.update(e) for e in tail]
    assert a.n_changes == 1


def test_median_ignores_a_burst_of_two_updates_but_not_a_sustained_jump():
    """A burst (two updates at 1e4x the level, a move's first samples) fires the mean test and
    not the median one; a sustained jump (a payload) fires both, the median within the window's
    half; both restart their baselines and state round-trips (the median's list too)."""
    rng = random.Random(3)
    stream = _noisy(0.05, 300, rng) + [500.0, 500.0] + _noisy(0.05, 200, rng) + _noisy(3.0, 100, rng)
    hits = {}
    for stat in ("mean", "median"):
        det = ChangeDetector(factor=10, window=10, min_baseline=20, holdoff=30, statistic=stat)
        hits[stat] = [i for i, e in enumerate(stream) if det.update(e)]
    assert hits["mean"][0] in (300, 301), hits
    assert 502 <= hits["mean"][-1] < 512, hits
    assert len(hits["median"]) == 1 and 502 + 4 <= hits["median"][0] < 502 + 10, hits
    a = ChangeDetector(factor=5, window=4, min_baseline=8, holdoff=10, statistic="median")
    for e in _noisy(0.1, 30, rng):
        a.update(e)
    b = ChangeDetector(factor=5, window=4, min_baseline=8, holdoff=10, statistic="median")
    b.load_state_dict(a.state_dict())
    assert b.base_vals == a.base_vals and len(a.base_vals) == 30 - 4
    tail = _noisy(0.1, 5, rng) + _noisy(2.0, 6, rng) + _noisy(0.1, 20, rng)
    assert [a.update(e) for e in tail] == [b.update(e) for e in tail]
    assert a.n_changes == 1
    with pytest.raises(ValueError, match="statistic"):
        ChangeDetector(factor=3, window=2, min_baseline=2, holdoff=2, statistic="mode")


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="factor"):
        ChangeDetector(factor=1.0, window=2, min_baseline=2, holdoff=2)
    with pytest.raises(ValueError, match="window"):
        ChangeDetector(factor=3, window=0, min_baseline=2, holdoff=2)


def test_forgetting_clears_the_replay_buffer_but_keeps_the_model():
    buf = ReplayBuffer(10, 2, 1)
    buf.add(torch.randn(15, 2), torch.randn(15, 1))
    buf.clear()
    assert len(buf) == 0
    x_new = torch.randn(3, 2)
    buf.add(x_new, torch.zeros(3, 1))
    assert len(buf) == 3
    xs, _ = buf.sample(50)                    # only the samples added after the clear
    assert all(any(torch.equal(r, x) for x in x_new) for r in xs)

    h = MLPPredictor(3, 2, hidden=(8,), warmup=10)
    x = torch.randn(40, 3)
    h.update(x, x[:, :2])
    before = h(x)
    assert h.forget_samples() == 40
    assert len(h.buffer) == 0
    assert torch.equal(h(x), before)          # the model itself is kept
    x2 = torch.randn(5, 3)                    # new samples (the outlier gate drops exact
    h.update(x2, x2[:, :2])                   # repeats of old targets as a stuck sensor)
    assert len(h.buffer) == 5                 # and it keeps learning from the new samples


def test_online_learning_forgets_when_the_stream_changes():
    """experiments.learn.OnlineH: a jump of the prequential error calls h.forget_samples() once.

    The "body" is a spring ``qdd = -k q`` (integrated by semi-implicit Euler, so ``q, qd`` stay
    continuous); the model knows ``k = 25``; at 2 s the spring becomes ``k = 100``.
    """
    from types import SimpleNamespace

    from torch_aif.experiments.learn import OnlineH

    class SpringH(torch.nn.Module):
        """Predicts ``qdd = -25 q`` from ``x = [a, q, qd]``; counts updates and forgets."""
        def __init__(self):
            super().__init__()
            self.forgets, self.updates = 0, 0

        def forward(self, x):
            return -25.0 * x[..., 2:4]

        def update(self, x, y):
            self.updates += 1
            return {}

        def forget_samples(self):
            self.forgets += 1
            return 0

    h = SpringH()
    dt = 1e-3
    det = ChangeDetector(factor=10, window=5, min_baseline=20, holdoff=40)
    online = OnlineH(h, dt, 0.01, 0.05, torch.full((2,), -3.0), torch.full((2,), 3.0), change=det)
    q, qd = torch.tensor([[0.5, -0.3]]), torch.tensor([[0.0, 1.0]])
    for k in range(4000):                     # 4 s
        stiff = 25.0 if k * dt < 2.0 else 100.0
        qd = qd - dt * stiff * q
        q = q + dt * qd
        obs = SimpleNamespace(q=q, qd=qd, tau=torch.zeros(1, 2), qdd_true=-stiff * q,
                              v=torch.zeros(1, 2), visible=torch.ones(1, dtype=torch.bool),
                              t=(k + 1) * dt)
        online.step(obs)
    assert h.updates > 50
    assert h.forgets == 1 and len(online.changes) == 1
    assert 2.0 <= online.changes[0] < 2.5
