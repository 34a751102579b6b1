"""Generative models of the body behind one interface (:class:`Predictor`).

``make_predictor(kind, in_features, out_features, **options)`` builds a learned predictor by
name (``"mlp" | "gp" | "lwpr"``) so configs can swap learners. The analytic ground truth and the
learners that need the robot's kinematics are not factory kinds: build them with
``analytic_g_v(arm, camera)``, ``analytic_h(arm)``, ``inertial_h(arm, **options)``
(``torch_aif.learners.inertial``: the URDF's kinematics known, masses, inertias and damping
learned) and ``projective_g_v(arm, **options)`` (``torch_aif.learners.projective``: the
forward kinematics known, the camera learned).

Input layouts (see docs/architecture.md): ``g_v``: ``x = q (n) -> v (2)`` pixels;
``h``: ``x = cat([a, q, qd]) (3n) -> qdd (n)``.
"""
from __future__ import annotations

import importlib
import inspect

from .analytic import AnalyticPredictor, analytic_g_v, analytic_h
from .base import (AutogradBeliefGradient, AutogradJacobian, KnownActionJacobian, KnownInputVJP, Predictor,
                   RunningNormalizer)
from .inertial import InertialPredictor, inertial_h
from .projective import ProjectivePredictor, projective_g_v
from .mlp import MLPPredictor
from .replay import ReplayBuffer
from .stream import ExplorationStream, held_out_trajectory

# kind -> (module, class name). gp/lwpr are imported inside make_predictor so that a missing or
# broken learner module does not break the others.
_KINDS = {
    "mlp": ("torch_aif.learners.mlp", "MLPPredictor"),
    "gp": ("torch_aif.learners.gp", "GPPredictor"),
    "lwpr": ("torch_aif.learners.lwpr", "LWPRPredictor"),
}
PREDICTOR_KINDS = tuple(_KINDS)


def predictor_class(kind: str) -> type:
    """The :class:`Predictor` subclass registered under ``kind`` (``mlp | gp | lwpr``)."""
    if kind not in _KINDS:
        raise ValueError(f"unknown predictor kind {kind!r}; valid kinds: {', '.join(_KINDS)} "
                         "(the analytic ground truth needs the robot: use analytic_g_v(arm, camera) "
                         "or analytic_h(arm))")
    module, name = _KINDS[kind]
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ImportError(f"predictor kind {kind!r} is unavailable: cannot import {module}.{name} "
                          f"({type(err).__name__}: {err})") from err


def make_predictor(kind: str, in_features: int, out_features: int, **options) -> Predictor:
    """Build a learned predictor ``(..., in_features) -> (..., out_features)`` by name.

    Args:
        kind: ``"mlp"`` (:class:`MLPPredictor`), ``"gp"`` (``GPPredictor``) or ``"lwpr"``
            (``LWPRPredictor``).
        in_features, out_features: sizes of ``x`` and ``y``.
        **options: keyword options of that class's constructor.

    Raises:
        ValueError: unknown ``kind`` (the message lists the valid kinds).
        TypeError: an option the class does not accept (named, with the accepted ones).
    """
    cls = predictor_class(kind)
    params = inspect.signature(cls.__init__).parameters
    accepts_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    if not accepts_any:
        valid = [n for n, p in params.items()
                 if n not in ("self", "in_features", "out_features")
                 and p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)]
        unknown = sorted(set(options) - set(valid))
        if unknown:
            raise TypeError(f"make_predictor({kind!r}): unknown option(s) {', '.join(map(repr, unknown))}; "
                            f"valid options: {', '.join(valid)}")
    return cls(in_features, out_features, **options)


def __getattr__(name):  # lazy access to the other helpers' learners
    if name == "GPPredictor":
        return predictor_class("gp")
    if name == "LWPRPredictor":
        return predictor_class("lwpr")
    raise AttributeError(f"module 'torch_aif.learners' has no attribute {name!r}")


__all__ = ["Predictor", "RunningNormalizer", "KnownActionJacobian", "KnownInputVJP", "AutogradJacobian",
           "AutogradBeliefGradient", "make_predictor", "predictor_class", "PREDICTOR_KINDS",
           "MLPPredictor", "ReplayBuffer", "ExplorationStream", "held_out_trajectory", "AnalyticPredictor", "analytic_g_v", "analytic_h",
           "InertialPredictor", "inertial_h", "ProjectivePredictor", "projective_g_v",
           "GPPredictor", "LWPRPredictor"]
