"""``g_v`` by online camera calibration: the URDF's forward kinematics are known, the camera that
sees the end-effector is learned from the stream as a projective map.

THE MODEL
---------
A pinhole camera (any pose, any intrinsics, no lens distortion) maps the end-effector's world
position ``p(q)`` (forward kinematics, :meth:`torch_aif.robot.Arm.forward_kinematics`) to pixels
by a 3 x 4 projection matrix ``P = K [R | t]`` up to scale:

    v = (P_1 . X / P_3 . X,  P_2 . X / P_3 . X),   X = (p(q), 1)

Each sample gives two equations linear in the 12 entries of ``P``
(the direct linear transform, Hartley and Zisserman, *Multiple View Geometry*, 2nd ed., Alg. 7.1):

    [X^T, 0, -u X^T] P = 0,   [0, X^T, -v X^T] P = 0

In normalised coordinates (``X`` and ``v`` shifted and scaled by the first batch's centroid and
spread, then frozen, Hartley's normalisation, which keeps the 12 x 12 system well conditioned),
the predictor accumulates ``S = sum_rows a a^T`` (float64; ``forgetting`` per sample, 1 = none)
and takes ``P`` as the eigenvector of ``S``'s smallest eigenvalue, recomputed at every update
(a 12 x 12 ``eigh``). The result is exact for noise-free pinhole data after 6 points in general
position; with detection noise it is the algebraic least-squares fit.

Prediction: ``q (..., n) -> v (..., 2)``, smooth in ``q`` to any order where the point is in front
of the camera (``P_3 . X != 0``); the forward pass is the kinematics plus a ratio, so the compiled
agent traces it. What it assumes: the URDF's kinematics of ``ee_link`` and a pinhole camera that
stays still; a marker away from ``ee_link``, lens distortion or a moving camera are model errors
it cannot absorb (an MLP or GP can).
"""
from __future__ import annotations

import torch

from .kinematic import KinematicPredictor


class ProjectivePredictor(KinematicPredictor):
    """``g_v``: ``q (..., n) -> v (..., 2)``, a learned projection of the known forward kinematics.

    Args:
        arm: a :class:`torch_aif.robot.Arm`; only its kinematics are used (a copy, with its
            inertial parameters zeroed).
        forgetting: per-sample forgetting factor in (0, 1].
    """

    kind = "projective"
    FLOAT64_BUFFERS = ("p_c", "p_s", "v_c", "v_s", "S", "P", "eig_ratio")   # the estimate stays float64

    def __init__(self, arm, *, forgetting: float = 1.0):
        super().__init__(arm, self.joints_of(arm, "forward_kinematics"), 2)
        if not 0 < forgetting <= 1:
            raise ValueError(f"ProjectivePredictor: invalid forgetting {forgetting} (0 < forgetting <= 1)")
        self.forgetting = float(forgetting)
        f64 = dict(dtype=torch.float64)
        # normalisation (frozen at the first update): X_n = (p - p_c) / p_s, v_n = (v - v_c) / v_s
        self.register_buffer("p_c", torch.zeros(3, **f64))
        self.register_buffer("p_s", torch.ones((), **f64))
        self.register_buffer("v_c", torch.zeros(2, **f64))
        self.register_buffer("v_s", torch.ones((), **f64))
        self.register_buffer("S", torch.zeros(12, 12, **f64))
        # before any data: a camera at the normalised origin's -z side looking along +z
        P0 = torch.zeros(3, 4, **f64)
        P0[0, 0], P0[1, 1], P0[2, 3] = 1.0, 1.0, 1.0
        self.register_buffer("P", P0)
        self.register_buffer("eig_ratio", torch.zeros((), **f64))   # lambda_min / lambda_2nd (0 = exact)

    # ------------------------------------------------------------------ forward
    def _forward(self, q: torch.Tensor) -> torch.Tensor:
        return self._project(self.kinematics.forward_kinematics(q))

    def _project(self, p: torch.Tensor) -> torch.Tensor:
        """World points ``p (N, 3)`` -> pixels ``(N, 2)`` by the current projection."""
        dt = p.dtype
        X = (p - self.p_c.to(dt)) / self.p_s.to(dt)
        P = self.P.to(dt)
        hom = X @ P[:, :3].T + P[:, 3]                       # (N, 3)
        uv = hom[:, :2] / hom[:, 2:]
        return uv * self.v_s.to(dt) + self.v_c.to(dt)

    # ------------------------------------------------------------------ update
    def _update(self, q: torch.Tensor, v: torch.Tensor) -> dict:
        with torch.no_grad():
            p = self.kinematics.forward_kinematics(q.to(self.kinematics.dtype)).to(torch.float64)
        v = v.to(torch.float64)
        N = p.shape[0]
        if float(self.S.abs().sum()) == 0.0 and N >= 2:        # first data: Hartley's normalisation
            self.p_c.copy_(p.mean(0))
            self.p_s.copy_(((p - p.mean(0)) ** 2).sum(-1).mean().sqrt().clamp_min(1e-9) / 3 ** 0.5)
            self.v_c.copy_(v.mean(0))
            self.v_s.copy_(((v - v.mean(0)) ** 2).sum(-1).mean().sqrt().clamp_min(1e-9) / 2 ** 0.5)
        X = torch.cat([(p - self.p_c) / self.p_s, torch.ones(N, 1, dtype=torch.float64, device=p.device)], -1)
        vn = (v - self.v_c) / self.v_s
        z = torch.zeros_like(X)
        rows = torch.cat([torch.cat([X, z, -vn[:, :1] * X], -1), torch.cat([z, X, -vn[:, 1:] * X], -1)], 0)
        if self.forgetting < 1.0:
            self.S.mul_(self.forgetting ** N)
        self.S.add_(rows.T @ rows)
        lam, vec = torch.linalg.eigh(self.S)
        if bool(torch.isfinite(vec[:, 0]).all()):
            P = vec[:, 0].reshape(3, 4)
            # fix the sign so that the points seen are in front (P_3 . X > 0 on average)
            if float((X @ P[2]).mean()) < 0:
                P = -P
            self.P.copy_(P)
            self.eig_ratio.copy_(lam[0].clamp_min(0) / lam[1].clamp_min(1e-300))
        with torch.no_grad():
            err = (self._project(p) - v).norm(dim=-1)      # the kinematics of this batch, once
        return dict(pixel_rmse=float(err.pow(2).mean().sqrt()), eig_ratio=float(self.eig_ratio))

    def forget_samples(self) -> int:
        """The camera moved: forget the accumulated equations (the projection is kept until new
        samples arrive). Returns the number of samples forgotten."""
        n = int(self.n_seen)
        self.S.zero_()
        return n

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, forgetting={self.forgetting}"


def projective_g_v(arm, **options) -> ProjectivePredictor:
    """``g_v`` (n -> 2) by online camera calibration on ``arm``'s forward kinematics
    (:class:`ProjectivePredictor`; options are its keyword arguments)."""
    return ProjectivePredictor(arm, **options)
