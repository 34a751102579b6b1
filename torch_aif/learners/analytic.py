"""Analytic ground-truth predictors built from the robot model (no learning).

``analytic_g_v(arm, camera)``: ``x = q (..., n) -> v (..., 2)`` pixels of the end-effector,
``v = camera.ee_pixels(arm, q)[0]`` (pinhole projection of the forward kinematics).

``analytic_h(arm)``: ``x = cat([a, q, qd]) (..., 3n) -> qdd (..., n)``,
``qdd = M(q)^-1 (a - C(q, qd) qd - G(q) - beta qd)`` (paper Eq. 22, ``arm.forward_dynamics``).

Both are as differentiable as the robot model (second order in ``x``), and ``update`` learns
nothing: it still validates its input and returns the base statistics (``n``, ``rejected``,
``n_seen``), so an analytic predictor drops into any place a learner goes.

Note: ``arm`` (and ``camera``) are registered as sub-modules, so ``predictor.to(dtype)`` moves
them too (nn.Module semantics: the objects are shared, not copied). Outside the image the
projected pixels are still finite but meaningless (``visible=False`` there); the predictor
returns them as they are, as a learned ``g_v`` would extrapolate.
"""
from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from .base import KnownActionJacobian, KnownInputVJP, Predictor


class AnalyticPredictor(Predictor):
    """A fixed function ``fn(x (N, d_in)) -> (N, d_out)`` of registered model modules.

    Args:
        in_features, out_features: sizes of ``x`` and ``y``.
        fn: the function, called on 2-D input.
        modules: modules ``fn`` reads (registered, so they follow ``.to()`` and ``state_dict``).
        name: short description for ``repr``.
    """

    kind = "analytic"
    learns = False

    def __init__(self, in_features: int, out_features: int, fn: Callable[[torch.Tensor], torch.Tensor],
                 modules: dict[str, nn.Module] | None = None, name: str = "analytic"):
        super().__init__(in_features, out_features)
        if not callable(fn):
            raise TypeError(f"AnalyticPredictor: fn must be callable, got {type(fn).__name__}")
        self._fn = fn
        self.name = name
        self.models = nn.ModuleDict(modules or {})

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._fn(x)

    def extra_repr(self) -> str:
        return f"{self.name}, {super().extra_repr()}"


def _n_dof(arm) -> int:
    n = getattr(arm, "n_dof", None)
    if not isinstance(n, int) or n < 1:
        raise TypeError(f"expected a torch_aif.robot.Arm (with an int n_dof >= 1), got {type(arm).__name__}")
    return n


def analytic_g_v(arm, camera) -> AnalyticPredictor:
    """Ground-truth ``g_v``: ``q (..., n) -> v (..., 2)`` = ``camera.ee_pixels(arm, q)[0]``."""
    n = _n_dof(arm)
    if not hasattr(camera, "ee_pixels"):
        raise TypeError(f"analytic_g_v: camera must provide ee_pixels(arm, q), got {type(camera).__name__}")

    def fn(q: torch.Tensor) -> torch.Tensor:
        return camera.ee_pixels(arm, q)[0]

    modules = {"arm": arm}
    if isinstance(camera, nn.Module):
        modules["camera"] = camera
    return AnalyticPredictor(n, 2, fn, modules, name="g_v = camera.ee_pixels(arm, q)")


class AnalyticDynamics(KnownActionJacobian, KnownInputVJP, AnalyticPredictor):
    """Ground-truth ``h``: ``x = cat([a, q, qd]) (..., 3n) -> qdd (..., n)`` by Eq. 22,
    ``qdd = M(q)^-1 (a - C(q, qd) qd - G(q) - beta qd)`` (``arm.forward_dynamics``), with its
    action Jacobian ``dh/da = M(q)^-1`` from the same Cholesky solve
    (:class:`~torch_aif.learners.base.KnownActionJacobian`) and its input VJP
    ``g -> g^T dh/dx`` from the same kinematic pass (:class:`~torch_aif.learners.base.KnownInputVJP`,
    ``arm.forward_dynamics_vjp``)."""

    def __init__(self, arm):
        n = _n_dof(arm)
        super().__init__(3 * n, n, self._dynamics, {"arm": arm}, name="h = arm.forward_dynamics(q, qd, a)")

    def _dynamics(self, x: torch.Tensor, jacobian: bool | str = False):
        n = self.out_features
        a, q, qd = x[:, :n], x[:, n:2 * n], x[:, 2 * n:]
        return self.models["arm"].forward_dynamics(q, qd, a, jacobian=jacobian)

    def _value_and_action_jacobian(self, x: torch.Tensor):
        return self._dynamics(x, jacobian="tau")

    def _value_and_input_vjp(self, x: torch.Tensor):
        n = self.out_features
        y, vjp = self.models["arm"].forward_dynamics_vjp(x[:, n:2 * n], x[:, 2 * n:], x[:, :n])
        return y, lambda g: torch.cat(vjp(g), -1)


def analytic_h(arm) -> AnalyticDynamics:
    """Ground-truth ``h``: ``cat([a, q, qd]) (..., 3n) -> qdd (..., n)`` by Eq. 22
    (:class:`AnalyticDynamics`, an :class:`AnalyticPredictor` that knows ``dh/da``)."""
    return AnalyticDynamics(arm)
