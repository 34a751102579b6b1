"""Bounded replay memory for online learners.

CONVENTIONS
-----------
* The buffer stores pairs ``x (x_dim,)``, ``y (y_dim,)`` in preallocated tensors of
  ``capacity`` rows, so memory is fixed at construction whatever the length of the stream.
* ``add(x (..., x_dim), y (..., y_dim))`` takes any leading batch dims; rows with a NaN/inf in
  ``x`` or ``y`` are rejected (never stored) and counted.
* Policies, when the buffer is full:
    - ``"fifo"``: the oldest sample is overwritten (a sliding window over the stream);
    - ``"reservoir"``: Vitter's algorithm R: sample number ``i`` (0-based, counting every accepted
      sample ever added) replaces a uniformly chosen slot with probability ``capacity / (i + 1)``,
      so the buffer is a uniform sample of the whole stream (old regions are not forgotten).
* ``sample(n)`` draws ``n`` rows uniformly *with replacement* from the stored ones, with the
  buffer's own seeded ``torch.Generator`` (reproducible, independent of the global RNG).
* The whole state (data, counters, generator state) is in ``state_dict``; a round trip gives
  the same future samples.
"""
from __future__ import annotations

import torch
from torch import nn

_POLICIES = ("fifo", "reservoir")


class ReplayBuffer(nn.Module):
    """Fixed-capacity replay memory with FIFO or reservoir replacement.

    Args:
        capacity: maximum number of stored samples (>= 1).
        x_dim, y_dim: feature sizes of inputs and targets.
        policy: ``"fifo"`` or ``"reservoir"`` (see module docstring).
        seed: seed of the buffer's generator (used by ``sample`` and the reservoir policy).
        dtype: storage dtype (default float32); follows ``.to()`` like any buffer.

    Buffers: ``x (capacity, x_dim)``, ``y (capacity, y_dim)``, ``stamp (capacity,)`` (the global
    index of the sample held in each slot, -1 when empty), ``size``, ``n_added``, ``n_rejected``.
    """

    def __init__(self, capacity: int, x_dim: int, y_dim: int, policy: str = "fifo",
                 seed: int = 0, dtype: torch.dtype = torch.float32, device=None):
        super().__init__()
        if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 1:
            raise ValueError(f"ReplayBuffer: capacity must be an int >= 1, got {capacity!r}")
        for name, d in (("x_dim", x_dim), ("y_dim", y_dim)):
            if not isinstance(d, int) or isinstance(d, bool) or d < 1:
                raise ValueError(f"ReplayBuffer: {name} must be an int >= 1, got {d!r}")
        if policy not in _POLICIES:
            raise ValueError(f"ReplayBuffer: unknown policy {policy!r}; valid: {', '.join(_POLICIES)}")
        self.capacity = capacity
        self.x_dim = x_dim
        self.y_dim = y_dim
        self.policy = policy
        self.seed = int(seed)
        self.register_buffer("x", torch.zeros(capacity, x_dim, dtype=dtype, device=device))
        self.register_buffer("y", torch.zeros(capacity, y_dim, dtype=dtype, device=device))
        self.register_buffer("stamp", torch.full((capacity,), -1, dtype=torch.long, device=device))
        self.register_buffer("size", torch.zeros((), dtype=torch.long, device=device))
        self.register_buffer("n_added", torch.zeros((), dtype=torch.long, device=device))
        self.register_buffer("n_rejected", torch.zeros((), dtype=torch.long, device=device))
        # The generator lives on the CPU; indices are moved to the buffer's device.
        self._gen = torch.Generator(device="cpu")
        self._gen.manual_seed(self.seed)

    # ------------------------------------------------------------------ state
    def get_extra_state(self):
        return {"generator": self._gen.get_state(), "policy": self.policy,
                "capacity": self.capacity, "x_dim": self.x_dim, "y_dim": self.y_dim}

    def set_extra_state(self, state) -> None:
        for key in ("policy", "capacity", "x_dim", "y_dim"):
            if state[key] != getattr(self, key):
                raise ValueError(
                    f"ReplayBuffer.load_state_dict: saved {key}={state[key]!r} does not match "
                    f"this buffer's {key}={getattr(self, key)!r}")
        self._gen.set_state(state["generator"])

    def __len__(self) -> int:
        return int(self.size)

    def extra_repr(self) -> str:
        return (f"capacity={self.capacity}, x_dim={self.x_dim}, y_dim={self.y_dim}, "
                f"policy={self.policy!r}, size={len(self)}")

    @torch.no_grad()
    def clear(self) -> None:
        """Forget every stored sample (e.g. after the body changed: old samples are now wrong).

        Capacity, policy and the sampler's random stream are kept; counting restarts at 0.
        """
        self.stamp.fill_(-1)
        self.size.zero_()
        self.n_added.zero_()

    # ------------------------------------------------------------------ add
    @torch.no_grad()
    def add(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        """Store a batch ``x (..., x_dim)``, ``y (..., y_dim)``.

        Returns ``{"added": accepted rows, "rejected": non-finite rows dropped, "size": len}``.
        """
        if not torch.is_tensor(x) or not torch.is_tensor(y):
            raise TypeError("ReplayBuffer.add: x and y must be torch.Tensors")
        if x.dim() == 0 or x.shape[-1] != self.x_dim:
            raise ValueError(f"ReplayBuffer.add: x must have shape (..., {self.x_dim}), got {tuple(x.shape)}")
        if y.dim() == 0 or y.shape[-1] != self.y_dim:
            raise ValueError(f"ReplayBuffer.add: y must have shape (..., {self.y_dim}), got {tuple(y.shape)}")
        if x.shape[:-1] != y.shape[:-1]:
            raise ValueError(f"ReplayBuffer.add: x {tuple(x.shape)} and y {tuple(y.shape)} must "
                             "share their leading (batch) dimensions")
        x2 = x.detach().reshape(-1, self.x_dim).to(self.x)
        y2 = y.detach().reshape(-1, self.y_dim).to(self.y)
        ok = torch.isfinite(x2).all(-1) & torch.isfinite(y2).all(-1)
        rejected = int((~ok).sum())
        if rejected:
            x2, y2 = x2[ok], y2[ok]
            self.n_rejected += rejected
        m = x2.shape[0]
        if m:
            if self.policy == "fifo":
                self._add_fifo(x2, y2)
            else:
                self._add_reservoir(x2, y2)
        return {"added": float(m), "rejected": float(rejected), "size": float(len(self))}

    def _add_fifo(self, x: torch.Tensor, y: torch.Tensor) -> None:
        m, cap = x.shape[0], self.capacity
        start = int(self.n_added)
        s0 = start % cap
        if s0 + m <= cap:  # no wrap-around: contiguous slots (copies instead of index_put)
            self.x[s0:s0 + m] = x
            self.y[s0:s0 + m] = y
            torch.arange(start, start + m, out=self.stamp[s0:s0 + m])
            self.n_added += m
            self.size.fill_(min(cap, start + m))
            return
        gidx = torch.arange(start, start + m, device=x.device)
        if m > cap:  # only the newest `cap` rows can survive
            x, y, gidx = x[-cap:], y[-cap:], gidx[-cap:]
        slots = gidx % cap
        self.x[slots] = x
        self.y[slots] = y
        self.stamp[slots] = gidx
        self.n_added += m
        self.size.fill_(min(cap, int(self.n_added)))

    def _add_reservoir(self, x: torch.Tensor, y: torch.Tensor) -> None:
        m, cap = x.shape[0], self.capacity
        start = int(self.n_added)
        gidx = torch.arange(start, start + m)                           # CPU, global indices
        # Algorithm R: sample i goes to slot i while filling, else to slot j ~ U{0..i}, kept if j < cap.
        rand = torch.rand(m, generator=self._gen, dtype=torch.float64)
        j = (rand * (gidx + 1).to(torch.float64)).floor().long().clamp_max(gidx)
        slots = torch.where(gidx < cap, gidx, j)
        keep = slots < cap
        slots, rows = slots[keep], torch.arange(m)[keep]
        # Within one batch a later sample overwrites an earlier one in the same slot, as the
        # sequential algorithm would: keep only the last row written to each slot.
        last = torch.full((cap,), -1, dtype=torch.long)
        last.scatter_reduce_(0, slots, rows, reduce="amax")
        dst = torch.nonzero(last >= 0).squeeze(-1)
        src = last[dst]
        dev = self.x.device
        dst, src = dst.to(dev), src.to(dev)
        self.x[dst] = x[src]
        self.y[dst] = y[src]
        self.stamp[dst] = gidx.to(dev)[src]
        self.n_added += m
        self.size.fill_(min(cap, int(self.n_added)))

    # ------------------------------------------------------------------ read
    def _require_nonempty(self, what: str) -> None:
        if len(self) == 0:
            raise ValueError(f"ReplayBuffer.{what}: the buffer is empty (add samples first)")

    def sample(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` rows drawn uniformly with replacement: ``x (n, x_dim)``, ``y (n, y_dim)``."""
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ValueError(f"ReplayBuffer.sample: n must be an int >= 0, got {n!r}")
        self._require_nonempty("sample")
        idx = torch.randint(0, len(self), (n,), generator=self._gen).to(self.x.device)
        return self.x[idx], self.y[idx]

    def recent(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``min(n, len)`` most recently added samples still stored, oldest first.

        For ``"fifo"`` these are exactly the last ``n`` accepted samples of the stream; for
        ``"reservoir"`` a recent sample may not have been kept, so they are the newest kept ones.
        """
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ValueError(f"ReplayBuffer.recent: n must be an int >= 0, got {n!r}")
        self._require_nonempty("recent")
        k = min(n, len(self))
        # The newest stored samples have the largest stamps (empty slots have -1).
        idx = torch.topk(self.stamp, k).indices.flip(0)
        return self.x[idx], self.y[idx]

    def all(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every stored sample (slot order): ``x (len, x_dim)``, ``y (len, y_dim)``."""
        n = len(self)
        return self.x[:n], self.y[:n]
