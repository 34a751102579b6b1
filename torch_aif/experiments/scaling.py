"""One agent config for every body: scale the default-arm values by measured body quantities.

``AgentConfig``'s defaults were tuned on the default 2-DOF arm (``torch_aif.robot.DEFAULT_URDF``
and its camera). Most of them are not properties of active inference but of that body: a
precision in 1/px^2 means something else under another camera, and the stiffness of the
dynamics term depends on the mass matrix. This module measures the few body quantities those
values depend on (:func:`body_scales`) and rescales a config by the ratio of each quantity to its
value on the default arm (:func:`scaled_agent_config`), so that every *dimensionless* product that
decides stability and speed is the same on every body as on the default arm, where the values were
tuned and checked. On the default arm every ratio is 1 (up to the sampling: the reference values
below are this module's measurement of the default arm) and the config comes back unchanged.

Measured quantities (``n_samples`` joint configurations drawn uniformly inside the joint ranges,
``qd = 0``, the torque that holds the arm, ``a = G(q)``; continuous joints count as ``[-pi, pi]``):

* ``h_stiffness`` ``S = max_q sigma_max(dh/dq)^2`` [1/s^4], ``dh/dq = -M^-1 dG/dq`` at ``a = G``
  (autograd through ``forward_dynamics``). The Hessian of the ``h`` term in ``mu`` is
  ``p_h (dh/dq)^T (dh/dq)``; with the explicit belief update the product ``dt k0 p_h S`` must
  stay below the stability bound of the explicit step (~2). Default arm: ``S_ref = 7.9e3``, so
  ``dt k0 p_h S = 0.16`` with the default ``p_h = 0.02``, the value that was tuned and verified.
  Light distal links make ``S`` large (Panda: eigenvalues of ``M`` down to 4.5e-3 kg m^2,
  ``S = 8.8e5``, product 17.5): with the default config the Panda's belief leaves the arm within
  0.1 s (measured: ``|mu - q|`` 89 rad at 0.1 s; ``tests/experiments/test_scaling.py``).
* ``pixel_scale`` ``s = median_q sigma_max(J_gv)`` [px/rad], ``J_gv`` the camera's image
  Jacobian of the end-effector. ``p_v s^2`` and ``p_vd s^2`` are the camera terms' equivalent
  joint precisions [1/rad^2], the weight vision has against the encoders in ``mu``'s update.
* ``gn_ratio`` ``rho = max_q (tr(M^-2)/n) / lambda_min(M^-2)``: the Gauss-Newton action step
  ``((dh/da)^T dh/da + lambda I)^-1`` with ``dh/da = M^-1`` and ``lambda = gn_damping tr(M^-2)/n``
  slows its stiffest-to-realize direction (the heaviest one) by ``1 / (1 + gn_damping rho)``;
  ``rho`` is ~ ``cond(M)^2 / n`` (default arm 308, so ``gn_damping rho = 0.03``; Panda 1.5e5,
  the 4-DOF test arm 2.5e5: there the default damping slows the heaviest direction 15-25x).
* ``accel_ratio`` ``r = min_j qdd_max_j / w_j`` [1/s^2] with ``qdd_max_j = min_q (effort_j -
  |G_j(q)|) / M_jj(q)`` (the acceleration the effort limit leaves after holding the arm) and
  ``w_j`` the joint range: how hard the attractor ``Kp (q* - mu)`` drives a full-range goal
  into the effort limit. Measured and reported, *not* used by the rule: lowering ``Kp`` by
  ``r / r_ref`` (Panda 0.12, UR5 0.09) was tried and made the Panda too slow for the 5 s
  protocol (max joint error 0.84 rad at 2.5 s against 6e-3 rad with the default ``Kp``), while
  with the default gains the UR5 and the Panda saturate at the start of a reach and still settle:
  the action is clamped with anti-windup (``saturate``), so saturation only delays the reach.

The rule (``x0`` = the base config's value, meant for the default arm; ``ref`` = the default
arm's measurement, :data:`REFERENCE`):

* ``f_h = min(1, S_ref / S)``:  ``p_h = p_h0 f_h`` (keeps ``dt k0 p_h S`` at its default-arm
  value), and everything whose meaning is relative to ``p_h`` follows so that the balance of the
  terms of ``mu2`` and the action rate stay those of the default arm:
  ``goal_precision = goal_precision0 f_h`` (``P_att / p_h``: where ``mu2`` settles between
  ``h(a, mu, mu1)`` and the attractor), ``k2 = k2_0 / f_h`` (``k2 (p_h + P_att)``: the rate of
  ``mu2``, the same stability bound), ``gn_gain = gn_gain0 / f_h`` (the Gauss-Newton step realizes ``e_h`` at
  the rate ``gn_gain p_h``). Capped at 1: a softer body is stable with the default values, and
  a body without gravity (``S = 0``) keeps them.
* ``f_v = (s_ref / s)^2``: ``p_v = p_v0 f_v``, ``p_vd = p_vd0 f_v`` (the same equivalent joint
  precision of vision as on the default arm). No camera: unchanged.
* ``gn_damping = gn_damping0 min(1, rho_ref / rho)`` (the heaviest direction's step is slowed no
  more than on the default arm).
* ``f_s = max(1, (S / S_ref)^(1/4))``: ``p_q = max(p_q0, min(f_s p_q0, p_q_dflt))`` and the same
  for ``p_qd`` (``p_q_dflt, p_qd_dflt`` = ``AgentConfig()``'s 400 and 200, the noise-free values).
  The encoder terms correct the belief at the rates ``k0 p_q`` and ``k1 p_qd`` [1/s], while a belief
  error ``e`` makes the action that realizes ``mu2`` wrong by an acceleration of about
  ``sigma_max(dh/dq) e``, whose own rate is ``S^(1/4) = sqrt(sigma_max(dh/dq))`` [1/s]. When the
  correction is too slow the arm runs away from the belief: measured on the Panda with the noisy
  preset (``agent=noisy``, ``p_q = p_qd = 20``: correction rates of 20 /s against the Panda's
  ``S^(1/4) = 33`` /s; the default arm's is 9.4 /s), the belief's velocity in the nearly massless, gravity-free
  direction of two nearly aligned joint axes (joints 1 and 3 at ``q_2 ~ 0``) fell behind the arm's
  from 0.06 to 1.5 rad/s within 0.8 s, noise-free sensors included (so it is the low precisions,
  not the noise), and the arm was lost. The factor keeps the products ``k0 p_q / S^(1/4)`` and
  ``k1 p_qd / S^(1/4)`` at least at their default-arm values, but only raises a precision that is
  below the noise-free default (a noisy preset), never beyond it, and never lowers one: the
  noise-free defaults already track every body tried (the Panda 21/21 joint goals with them), and
  on the default arm (``f_s = 1``) every value is kept. Panda, the 8 goals of its noisy run that
  contain its 6 misses (analytic models, seed 0; a diagnostic script, not kept): 3/8 within 0.01
  rad with ``p_q = p_qd = 20``, 6/8 with 70 (this rule: ``f_s = 3.47``), 6/8 with 100, 7/8 with 240;
  with sensor noise off and the same precisions 3/8 (the arm lost as with noise).
* ``torque_limit``: the body's effort limits (when the base config has none and all are finite).

Kept: ``goal_kp, goal_kd`` (see ``accel_ratio``), ``goal_ki, goal_i_band, goal_i_max`` (1/s and
rad: the goal's own dynamics, not the body's); ``p_q, p_qd`` at or above the noise-free
defaults (rad units: they describe the encoders, not the body; only ``f_s`` above raises lower
ones); ``k0, k1`` (the sensor terms' stiffness ``dt k0 p_q`` does not depend on
the body); ``image_damping`` (already relative to ``tr(J J^T) / 2``); ``dt`` and the numerics (the
rule assumes the base config's ``dt``, 1 ms: the stability products scale with ``dt``).
``AgentConfig`` holds scalar precisions and the rule needs none per joint: each factor is
body-wide (a worst case over the joints and the sampled configurations).
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import List, Optional

import torch

from ..inference.agent import AgentConfig


@dataclass
class BodyScales:
    """Measured body quantities the agent's defaults depend on (see the module docstring).

    JSON-serialisable: :meth:`to_dict` / :meth:`to_json`, :meth:`from_dict`.
    """

    n_dof: int
    n_samples: int
    seed: int
    effort: List[float]          # effort limits [N m] (inf -> no limit)
    joint_range: List[float]     # w_j [rad] (continuous joints: 2 pi)
    mass_eig_min: float          # min over samples of lambda_min(M) [kg m^2]
    mass_eig_max: float          # max over samples of lambda_max(M)
    h_stiffness: float           # S [1/s^4]
    gn_ratio: float              # rho
    qdd_max: List[float]         # per joint [rad/s^2]
    accel_ratio: float           # r [1/s^2]
    pixel_scale: Optional[float] = None    # s [px/rad], None without a camera

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["effort"] = [x if math.isfinite(x) else None for x in d["effort"]]   # JSON has no inf
        return d

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)

    @classmethod
    def from_dict(cls, d: dict) -> "BodyScales":
        d = dict(d)
        d["effort"] = [float("inf") if x is None else float(x) for x in d["effort"]]
        return cls(**d)


#: ``body_scales(default arm, default_camera(arm), n_samples=1024, seed=0)`` (float64), the body the
#: AgentConfig defaults were tuned on; ``tests/experiments/test_scaling.py`` re-measures it.
REFERENCE = dict(h_stiffness=7917.7352, pixel_scale=123.57467, gn_ratio=307.84872, accel_ratio=19.749841)


def _finite_range(arm):
    lo = torch.where(torch.isfinite(arm.q_lower), arm.q_lower, arm.q_lower.new_tensor(-math.pi))
    hi = torch.where(torch.isfinite(arm.q_upper), arm.q_upper, arm.q_upper.new_tensor(math.pi))
    return lo, hi


def _batch_jacobian(fn, x):
    """``d fn(x)_b / d x_b`` for a batch-independent ``fn``: ``(B, n) -> (B, m, n)``."""
    J = torch.autograd.functional.jacobian(lambda y: fn(y).sum(0), x)   # (m, B, n)
    return J.permute(1, 0, 2)


def body_scales(arm, camera=None, n_samples: int = 1024, seed: int = 0) -> BodyScales:
    """Measure :class:`BodyScales` of ``arm`` (and ``camera``, optional) at ``n_samples`` joint
    configurations drawn uniformly in the joint ranges with a ``torch.Generator`` seeded by
    ``seed`` (deterministic). Runs in float64 on a copy of the arm's buffers' dtype as given."""
    n = int(arm.n_dof)
    dtype = arm.q_lower.dtype
    lo, hi = _finite_range(arm)
    gen = torch.Generator().manual_seed(int(seed))
    q = lo + (hi - lo) * torch.rand(n_samples, n, generator=gen, dtype=torch.float64).to(dtype)
    zero = torch.zeros_like(q)
    with torch.no_grad():
        M = arm.mass_matrix(q)                                       # (B, n, n)
        G = arm.gravity_torques(q)                                   # (B, n)
    eig = torch.linalg.eigvalsh(M)                                   # (B, n) ascending
    A = _batch_jacobian(lambda y: arm.forward_dynamics(y, zero, G), q).detach()   # dh/dq at a = G
    S = float(torch.linalg.matrix_norm(A, ord=2).pow(2).max())
    inv2 = eig.pow(-2.0)                                             # eigenvalues of M^-2
    rho = float((inv2.mean(-1) / inv2.min(-1).values).max())
    effort = arm.effort_limit
    Mjj = M.diagonal(dim1=-2, dim2=-1)
    qdd = ((effort - G.abs()) / Mjj).min(0).values                   # (n,) may be inf (no limit)
    qdd = torch.clamp(qdd, min=1e-6)
    w = hi - lo
    r = float((qdd / w).min())
    s = None
    if camera is not None:
        with torch.no_grad():
            Jv = camera.ee_pixel_jacobian(arm, q)                    # (B, 2, n)
        s = float(torch.linalg.matrix_norm(Jv, ord=2).median())
    return BodyScales(n_dof=n, n_samples=int(n_samples), seed=int(seed),
                      effort=[float(x) for x in effort], joint_range=[float(x) for x in w],
                      mass_eig_min=float(eig[:, 0].min()), mass_eig_max=float(eig[:, -1].max()),
                      h_stiffness=S, gn_ratio=rho, qdd_max=[float(x) for x in qdd],
                      accel_ratio=r if math.isfinite(r) else float("inf"), pixel_scale=s)


def scale_factors(scales: BodyScales, reference: Optional[dict] = None) -> dict:
    """The dimensionless factors of the rule: ``f_h, f_v, f_damp, f_s`` (module docstring)."""
    ref = REFERENCE if reference is None else reference
    f_h = min(1.0, ref["h_stiffness"] / scales.h_stiffness) if scales.h_stiffness > 0 else 1.0
    f_v = 1.0 if scales.pixel_scale is None else (ref["pixel_scale"] / scales.pixel_scale) ** 2
    f_damp = min(1.0, ref["gn_ratio"] / scales.gn_ratio)
    f_s = max(1.0, (scales.h_stiffness / ref["h_stiffness"]) ** 0.25)
    return dict(f_h=f_h, f_v=f_v, f_damp=f_damp, f_s=f_s)


_NOISE_FREE = AgentConfig()


def _raised(p0: float, f: float, cap: float) -> float:
    """``max(p0, min(f p0, cap))``: ``p0`` raised by ``f >= 1`` up to ``cap``, never lowered."""
    return max(p0, min(f * p0, cap))


def scaled_agent_config(config: Optional[AgentConfig] = None, scales: BodyScales = None,
                        reference: Optional[dict] = None) -> AgentConfig:
    """``config`` (default ``AgentConfig()``; its values are read as the default arm's) rescaled
    to the body measured in ``scales`` by the rule of the module docstring. Returns a new,
    checked ``AgentConfig``; ``config`` is not modified."""
    if scales is None:
        raise ValueError("scaled_agent_config needs the body's scales (body_scales(arm, camera))")
    c = AgentConfig() if config is None else config
    f = scale_factors(scales, reference)
    out = dict(
        p_h=c.p_h * f["f_h"], goal_precision=c.goal_precision * f["f_h"],
        k2=c.k2 / f["f_h"], gn_gain=c.gn_gain / f["f_h"],
        p_v=c.p_v * f["f_v"], p_vd=c.p_vd * f["f_v"],
        gn_damping=c.gn_damping * f["f_damp"],
        p_q=_raised(c.p_q, f["f_s"], _NOISE_FREE.p_q), p_qd=_raised(c.p_qd, f["f_s"], _NOISE_FREE.p_qd),
    )
    if c.torque_limit is None and all(math.isfinite(x) for x in scales.effort):
        out["torque_limit"] = list(scales.effort)
    return dataclasses.replace(c, **out).check()
