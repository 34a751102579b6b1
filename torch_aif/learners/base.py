"""The one interface every learned (or analytic) generative model implements.

CONVENTIONS
-----------
* A predictor maps ``x (..., d_in) -> y (..., d_out)``; leading batch dimensions are arbitrary
  (``()``, ``(1,)``, ``(7,)``, ``(B, T)``...).
* ``forward`` is differentiable in ``x`` to second order (the free energy differentiates through
  the Jacobian of ``g_v``), so smooth operations only.
* ``update(x, y)`` consumes a new batch from the stream, ``x (..., d_in)``, ``y (..., d_out)``.
  Rows with a NaN or inf anywhere are rejected (never learned) and counted in the returned
  statistics under ``"rejected"``; finite rows implausibly far from the data accepted so far are
  rejected by the learner's :class:`~torch_aif.learners.gate.OutlierGate` and counted under
  ``"gated"``. The return value is a small ``dict[str, float]``.
* Input/output normalisation lives inside the predictor (buffers, so it moves with ``.to()`` and
  is saved in ``state_dict``).
* ``state_dict`` / ``load_state_dict`` round-trips restore exactly the same predictions.
"""
from __future__ import annotations

import abc

import torch
from torch import nn

from .gate import OutlierGate


class RunningNormalizer(nn.Module):
    """Per-feature running mean and standard deviation (Welford), stored as buffers.

    ``normalize(x) = (x - mean) / std`` and ``denormalize(z) = z * std + mean`` with
    ``x, z (..., d)``. Until ``count >= 2`` the std is 1. ``std`` is floored at ``eps``.
    """

    def __init__(self, num_features: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(num_features))
        self.register_buffer("m2", torch.zeros(num_features))
        self.register_buffer("frozen", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def observe(self, x: torch.Tensor) -> None:
        """Fold a batch ``x (N, d)`` into the running statistics (Chan et al. parallel Welford)."""
        if bool(self.frozen) or x.shape[0] == 0:
            return
        x = x.to(self.mean.dtype)
        n_b = x.shape[0]
        mean_b = x.mean(0)
        m2_b = ((x - mean_b) ** 2).sum(0)
        n_a = self.count.to(self.mean.dtype)
        n = n_a + n_b
        delta = mean_b - self.mean
        self.mean.add_(delta * (n_b / n))
        self.m2.add_(m2_b + delta ** 2 * (n_a * n_b / n))
        self.count.add_(n_b)

    @property
    def std(self) -> torch.Tensor:
        """``sqrt(m2 / (count - 1))`` (clamped to ``eps``), or ones before the second sample.

        Written without a data-dependent Python branch (``torch.where`` on the count), so a traced
        or compiled forward pass does not specialize on how many samples have been seen.
        """
        n = self.count.to(self.m2.dtype)
        var = self.m2 / (n - 1).clamp_min(1)
        std = var.clamp_min(0).sqrt().clamp_min(self.eps)
        return torch.where(n >= 2, std, torch.ones_like(std))

    def freeze(self) -> None:
        self.frozen.fill_(True)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std + self.mean

    def denormalize_scale(self, z: torch.Tensor) -> torch.Tensor:
        """Scale only (for derivatives / standard deviations): ``z * std``."""
        return z * self.std


class Predictor(nn.Module, abc.ABC):
    """Abstract base: ``forward(x) (..., d_in) -> (..., d_out)`` plus online ``update``.

    Subclasses implement ``_forward(x2d (N, d_in)) -> (N, d_out)`` and
    ``_update(x2d (N, d_in), y2d (N, d_out)) -> dict``; the base class checks shapes, flattens
    leading dimensions and filters non-finite samples so every learner behaves the same at the
    boundary.
    """

    #: short name used by :func:`torch_aif.learners.make_predictor` and in logs
    kind: str = "base"

    #: buffers that stay float64 whatever the module dtype (:meth:`_restore_float64`)
    FLOAT64_BUFFERS: tuple = ()

    def _restore_float64(self) -> bool:
        """Cast the buffers named in ``FLOAT64_BUFFERS`` back to float64 after ``_apply`` (a
        ``.to(dtype)`` / ``.float()``) changed their dtype; True if any was cast."""
        cast = False
        for name in self.FLOAT64_BUFFERS:
            t = getattr(self, name)
            if t.dtype != torch.float64:
                setattr(self, name, t.to(torch.float64))
                cast = True
        return cast

    def __init__(self, in_features: int, out_features: int):
        super().__init__()
        if int(in_features) < 1 or int(out_features) < 1:
            raise ValueError(
                f"{type(self).__name__}: in_features and out_features must be >= 1, "
                f"got {in_features} and {out_features}")
        self.in_features = int(in_features)
        self.out_features = int(out_features)
        self.register_buffer("n_seen", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_rejected", torch.zeros((), dtype=torch.long))
        self.gate = OutlierGate(self.in_features + self.out_features, enabled=self.learns,
                                num_outputs=self.out_features)

    #: False for predictors whose ``update`` learns nothing (the analytic ground truth): their
    #: gate is disabled and keeps no statistics
    learns: bool = True

    def set_gate(self, **options) -> OutlierGate:
        """Replace the outlier gate by a fresh one with these :class:`OutlierGate` options
        (``sigma``, ``hard``, ``open_rate``, ``horizon``, ``capacity``, ``min_rows``, ``enabled``,
        ``refresh``, ``residual``, ``residual_after``, ``residual_sigma``, ``stuck``,
        ``open_sigma``); call it before the first ``update``. Returns the new gate."""
        options.setdefault("num_outputs", self.out_features)
        gate = OutlierGate(self.in_features + self.out_features, **options)
        self.gate = gate.to(device=self.n_seen.device)
        return self.gate

    # ------------------------------------------------------------------ checks
    def _check_x(self, x: torch.Tensor, name: str = "x") -> None:
        if not torch.is_tensor(x):
            raise TypeError(f"{type(self).__name__}: {name} must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() == 0 or x.shape[-1] != self.in_features:
            raise ValueError(
                f"{type(self).__name__}: {name} must have shape (..., {self.in_features}), "
                f"got {tuple(x.shape)}")

    # ------------------------------------------------------------------ forward
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Predict ``y (..., d_out)`` from ``x (..., d_in)``."""
        self._check_x(x)
        lead = x.shape[:-1]
        y = self._forward(x.reshape(-1, self.in_features))
        return y.reshape(*lead, self.out_features)

    @abc.abstractmethod
    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (N, d_in) -> y (N, d_out)``, differentiable to second order in ``x``."""

    # ------------------------------------------------------------------ update
    def update(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        """Consume a batch ``x (..., d_in)``, ``y (..., d_out)`` from the stream.

        Returns a dict of floats; always contains ``n`` (samples accepted), ``rejected``
        (non-finite rows dropped in this call), ``gated`` (finite rows the outlier gate dropped
        in this call), ``n_gated`` (all calls) and ``n_seen`` (total accepted so far).
        """
        self._check_x(x)
        if not torch.is_tensor(y) or y.dim() == 0 or y.shape[-1] != self.out_features:
            raise ValueError(
                f"{type(self).__name__}: y must have shape (..., {self.out_features}), "
                f"got {tuple(y.shape) if torch.is_tensor(y) else type(y).__name__}")
        if x.shape[:-1] != y.shape[:-1]:
            raise ValueError(
                f"{type(self).__name__}: x {tuple(x.shape)} and y {tuple(y.shape)} must share "
                f"their leading (batch) dimensions")
        x2 = x.detach().reshape(-1, self.in_features)
        y2 = y.detach().reshape(-1, self.out_features)
        ok = torch.isfinite(x2).all(-1) & torch.isfinite(y2).all(-1)
        rejected = int((~ok).sum())
        if rejected:
            x2, y2 = x2[ok], y2[ok]
            self.n_rejected += rejected
        gated = 0
        if x2.shape[0] > 0 and self.gate.enabled:
            res = None
            if self.gate.wants_residuals:
                with torch.no_grad():
                    res = y2 - self._forward(x2).to(y2.dtype)   # the current model's errors
            keep = self.gate(torch.cat([x2, y2.to(x2.dtype)], -1), res)
            gated = int((~keep).sum())
            if gated:
                x2, y2 = x2[keep], y2[keep]
        stats = {}
        if x2.shape[0] > 0:
            stats = dict(self._update(x2, y2))
            self.n_seen += x2.shape[0]
        stats.update(n=float(x2.shape[0]), rejected=float(rejected), gated=float(gated),
                     n_gated=float(self.gate.n_gated), n_seen=float(self.n_seen))
        return stats

    def _update(self, x: torch.Tensor, y: torch.Tensor) -> dict:
        """Learn from finite ``x (N, d_in)``, ``y (N, d_out)``. Analytic predictors do nothing."""
        return {}

    def forget_samples(self) -> int:
        """Drop the stored samples the learner trains on (the body changed: they are now wrong).

        The model itself (its current predictions) is kept. Returns how many samples were
        dropped or marked for replacement; the default (learners that keep no samples) does
        nothing. MLP: clears its replay buffer; GP: marks its support set stale (``gp.py``).
        """
        return 0

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}"


class KnownActionJacobian:
    """Mixin of a :class:`Predictor` ``h: x = cat([a, q, qd]) (..., 3n) -> qdd (..., n)`` that knows
    its Jacobian in the action, ``dh/da (..., n, n)`` (the first ``n`` inputs).

    The agent's Gauss-Newton action step needs ``h(x)`` and ``dh/da`` every control step
    (:func:`torch_aif.inference.free_energy.h_and_action_jacobian`); for a model with this mixin it
    calls :meth:`value_and_action_jacobian` instead of pulling ``n`` cotangents back through the
    model's graph by autograd (what every other model gets). A subclass implements
    ``_value_and_action_jacobian(x2d (N, 3n)) -> (qdd (N, n), dh/da (N, n, n))`` with
    differentiable tensor operations (a gradient of the returned Jacobian is then autograd's), and
    no Python branching on tensor values (the compiled agent traces it).
    """

    def value_and_action_jacobian(self, x: torch.Tensor):
        """``(h(x) (..., n), dh/da (..., n, n))`` for ``x (..., 3n)``; ``J[..., i, j] = d h_i / d a_j``."""
        self._check_x(x)
        lead, n = x.shape[:-1], self.out_features
        y, J = self._value_and_action_jacobian(x.reshape(-1, self.in_features))
        return y.reshape(*lead, n), J.reshape(*lead, n, n)


class KnownInputVJP:
    """Mixin of a :class:`Predictor` that gives its value with its vector-Jacobian product in the
    input, ``g (..., d_out) -> g^T dy/dx (..., d_in)``, from one evaluation.

    The agent's belief update needs ``h(x)`` and one such product per step, for the dynamics
    term's cotangent ``g = P_h (mu2 - h(x))`` (:func:`torch_aif.inference.updates.belief_gradient`);
    for a model with this mixin it calls :meth:`value_and_input_vjp` instead of running autograd
    through the model inside ``torch.func.grad``. A subclass implements
    ``_value_and_input_vjp(x2d (N, d_in)) -> (y (N, d_out), vjp)`` with ``vjp(g (N, d_out)) ->
    (N, d_in)``, both with differentiable tensor operations (derivatives of the product are then
    autograd's, exact to any order).
    """

    def value_and_input_vjp(self, x: torch.Tensor):
        """``(y (..., d_out), vjp)`` for ``x (..., d_in)``, ``vjp(g (..., d_out)) -> g^T dy/dx (..., d_in)``."""
        self._check_x(x)
        lead, d_in, d_out = x.shape[:-1], self.in_features, self.out_features
        y, vjp = self._value_and_input_vjp(x.reshape(-1, d_in))
        return y.reshape(*lead, d_out), lambda g: vjp(g.expand(*lead, d_out).reshape(-1, d_out)).reshape(*lead, d_in)


class AutogradBeliefGradient(nn.Module):
    """``model`` with its input VJP (:class:`KnownInputVJP`) hidden and its action Jacobian
    (:class:`KnownActionJacobian`) kept: the agent's belief gradient then runs autograd through
    ``model`` (the route before issue 13), its action step is unchanged; for comparing the two
    routes (tests, ``bench/bench_agent.py``, variant ``eager_autograd_belief``)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model
        if hasattr(model, "value_and_action_jacobian"):
            self.value_and_action_jacobian = model.value_and_action_jacobian

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class AutogradJacobian(nn.Module):
    """``model`` with its own Jacobian hidden: ``forward`` is ``model``'s, and the agent gets every
    derivative by autograd (the route of a model without :class:`KnownActionJacobian`); for
    comparing the two routes (tests, ``bench/bench_agent.py``)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)
