"""ReplayBuffer: bounded memory, FIFO / reservoir semantics, rejection, seeding, state round trip."""
import pytest
import torch

from torch_aif.learners import ReplayBuffer


def _rows(start, m, x_dim=3, y_dim=2, dtype=torch.float32):
    """Row i carries its global index i in every feature, so stored rows identify themselves."""
    idx = torch.arange(start, start + m, dtype=dtype)
    return idx[:, None].expand(m, x_dim).clone(), -idx[:, None].expand(m, y_dim).clone()


@pytest.mark.parametrize("batch_shape", [(), (1,), (7,), (2, 5)])
def test_add_batch_shapes(batch_shape):
    buf = ReplayBuffer(100, 3, 2)
    x = torch.randn(*batch_shape, 3)
    y = torch.randn(*batch_shape, 2)
    out = buf.add(x, y)
    m = int(torch.tensor(batch_shape).prod()) if batch_shape else 1
    assert out["added"] == m and out["rejected"] == 0 and len(buf) == m
    xs, ys = buf.all()
    torch.testing.assert_close(xs, x.reshape(-1, 3))
    torch.testing.assert_close(ys, y.reshape(-1, 2))


def test_fifo_keeps_newest_in_order():
    buf = ReplayBuffer(10, 3, 2, policy="fifo")
    for start in range(0, 37, 4):       # batches of 4, wrapping around several times
        buf.add(*_rows(start, 4))
    assert len(buf) == 10 and int(buf.n_added) == 40
    xr, yr = buf.recent(10)
    assert xr[:, 0].tolist() == list(range(30, 40))
    assert yr[:, 0].tolist() == [-i for i in range(30, 40)]
    assert buf.recent(3)[0][:, 0].tolist() == [37, 38, 39]
    # a single batch bigger than the capacity keeps its last `capacity` rows
    buf.add(*_rows(100, 25))
    assert sorted(buf.all()[0][:, 0].tolist()) == list(range(115, 125))


@pytest.mark.slow
def test_reservoir_is_uniform_over_stream():
    # Each of 1000 stream items should be kept with probability cap/1000 = 0.1; over 200 seeds
    # the keep frequency of the first and the last half must both be close to 0.1.
    cap, n, seeds = 100, 1000, 200
    counts = torch.zeros(n)
    for seed in range(seeds):
        buf = ReplayBuffer(cap, 3, 2, policy="reservoir", seed=seed)
        for start in range(0, n, 50):
            buf.add(*_rows(start, 50))
        assert len(buf) == cap
        kept = buf.all()[0][:, 0].long()
        assert kept.unique().numel() == cap          # no duplicated sample
        counts[kept] += 1
    freq = counts / seeds
    assert abs(freq[:500].mean() - 0.1) < 0.01 and abs(freq[500:].mean() - 0.1) < 0.01
    # FIFO, in contrast, keeps only the end of the stream
    buf = ReplayBuffer(cap, 3, 2, policy="fifo")
    for start in range(0, n, 50):
        buf.add(*_rows(start, 50))
    assert buf.all()[0][:, 0].min() == n - cap


def test_reservoir_big_batch_matches_sequential():
    # the vectorised batch insert must equal inserting the same stream one row at a time
    a = ReplayBuffer(20, 3, 2, policy="reservoir", seed=3)
    b = ReplayBuffer(20, 3, 2, policy="reservoir", seed=3)
    a.add(*_rows(0, 500))
    # same random numbers: algorithm R draws one uniform per row in stream order
    for i in range(500):
        b.add(*_rows(i, 1))
    torch.testing.assert_close(a.x, b.x)
    torch.testing.assert_close(a.stamp, b.stamp)


def test_nonfinite_rows_rejected_and_counted():
    buf = ReplayBuffer(50, 3, 2)
    x, y = _rows(0, 6)
    x[1, 2] = float("nan")
    y[3, 0] = float("inf")
    x[4, 0] = -float("inf")
    out = buf.add(x, y)
    assert out == {"added": 3.0, "rejected": 3.0, "size": 3.0}
    assert int(buf.n_rejected) == 3
    assert buf.all()[0][:, 0].tolist() == [0, 2, 5]
    assert torch.isfinite(buf.x).all() and torch.isfinite(buf.y).all()


def test_sample_seeded_and_from_stored_rows():
    def draw(seed):
        buf = ReplayBuffer(100, 3, 2, seed=seed)
        buf.add(*_rows(0, 30))
        return buf.sample(64)
    x1, y1 = draw(0)
    x2, _ = draw(0)
    x3, _ = draw(1)
    assert x1.shape == (64, 3) and y1.shape == (64, 2)
    torch.testing.assert_close(x1, x2)
    assert not torch.equal(x1, x3)
    assert set(x1[:, 0].long().tolist()) <= set(range(30))
    torch.testing.assert_close(y1[:, 0], -x1[:, 0])     # pairs stay together


def test_empty_buffer_errors():
    buf = ReplayBuffer(10, 3, 2)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4)
    with pytest.raises(ValueError, match="empty"):
        buf.recent(4)
    x, y = _rows(0, 2)
    x[:] = float("nan")
    buf.add(x, y)                                      # everything rejected: still empty
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1)


def test_bad_arguments():
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, 3, 2)
    with pytest.raises(ValueError, match="policy"):
        ReplayBuffer(10, 3, 2, policy="lifo")
    with pytest.raises(ValueError, match="x_dim"):
        ReplayBuffer(10, 0, 2)
    buf = ReplayBuffer(10, 3, 2)
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 3\)"):
        buf.add(torch.zeros(4, 2), torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"y must have shape"):
        buf.add(torch.zeros(4, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match="leading"):
        buf.add(torch.zeros(4, 3), torch.zeros(5, 2))
    with pytest.raises(TypeError, match="x and y must be torch.Tensors"):
        buf.add([0.0, 1.0, 2.0], torch.zeros(2))


@pytest.mark.parametrize("policy", ["fifo", "reservoir"])
def test_state_dict_round_trip(policy):
    buf = ReplayBuffer(16, 3, 2, policy=policy, seed=5)
    buf.add(*_rows(0, 40))
    buf.sample(7)                                      # advance the generator
    other = ReplayBuffer(16, 3, 2, policy=policy, seed=99)
    other.load_state_dict(buf.state_dict())
    assert len(other) == len(buf)
    torch.testing.assert_close(other.all()[0], buf.all()[0])
    # same generator state: identical future samples and identical future reservoir decisions
    torch.testing.assert_close(other.sample(10)[0], buf.sample(10)[0])
    buf.add(*_rows(40, 40))
    other.add(*_rows(40, 40))
    torch.testing.assert_close(other.x, buf.x)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(8, 3, 2, policy=policy).load_state_dict(buf.state_dict())


def test_dtype_follows_module():
    buf = ReplayBuffer(10, 3, 2).to(torch.float64)
    buf.add(torch.randn(4, 3, dtype=torch.float64), torch.randn(4, 2, dtype=torch.float64))
    assert buf.sample(2)[0].dtype == torch.float64
