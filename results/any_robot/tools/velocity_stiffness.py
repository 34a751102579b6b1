#!/usr/bin/env python
"""How stiff the ``h`` term of the belief update gets with joint speed, per robot (session 20).

The agent config's scaling rule (``torch_aif/experiments/scaling.py``) sizes ``p_h`` from
``S = max_q sigma_max(dh/dq)^2`` measured at rest (``qd = 0``, ``a = G(q)``): the Hessian of the
``h`` term in ``mu`` is ``p_h (dh/dq)^T (dh/dq)``, and the explicit belief sub-step is stable only
while ``dt' k0 p_h S`` stays below ~2 (``dt' = dt / n_iter``). At speed, ``dh/dq`` gains the
Coriolis terms' derivatives (``~ qd^2``) and ``dh/dqd`` (the ``mu'`` update's stiffness,
``k1 p_h sigma_max(dh/dqd)^2``) grows ``~ qd``. This prints both over the same 512 random
configurations as the speed bound grows (``qd`` uniform in ``[-v, v]`` per joint, ``a = G(q)``),
and the product ``dt' k0 p_h S`` with the scaled ``p_h`` and ``perceive``'s ``n_iter = 4``.

    python results/any_robot/tools/velocity_stiffness.py > results/any_robot/velocity_stiffness.txt
"""
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from torch_aif.experiments.build import build_arm  # noqa: E402
from torch_aif.experiments.config import compose  # noqa: E402
from torch_aif.experiments.scaling import _batch_jacobian, _finite_range, body_scales, scale_factors  # noqa: E402

ROBOTS = {"default arm": ["robot=default"], "3-DOF skew arm": ["robot.urdf=tests/assets/arm3dof_skew.urdf"],
          "UR5": ["robot=ur5"], "Panda, fingers locked": ["robot=panda"]}
SPEEDS = (0.0, 3.0, 10.0, 25.0)


def main() -> None:
    torch.set_num_threads(1)
    print("| robot | speed bound v [rad/s] | S_q = sigma_max(dh/dq)^2, median / max [1/s^4] "
          "| S_qd = sigma_max(dh/dqd)^2, median / max [1/s^2] | dt' k0 p_h S_q, median / max |")
    print("|---|---|---|---|---|")
    for name, ov in ROBOTS.items():
        cfg = compose("perceive", ov)
        arm, _ = build_arm(cfg.robot, torch.float64, "cpu")
        p_h = float(cfg.agent.p_h) * scale_factors(body_scales(arm))["f_h"]
        dts = float(cfg.sim.dt) / int(cfg.agent.n_iter)
        n = arm.n_dof
        lo, hi = _finite_range(arm)
        gen = torch.Generator().manual_seed(0)
        q = lo + (hi - lo) * torch.rand(512, n, generator=gen, dtype=torch.float64)
        G = arm.gravity_torques(q).detach()
        for v in SPEEDS:
            qd = v * (2 * torch.rand(512, n, generator=gen, dtype=torch.float64) - 1)
            A = _batch_jacobian(lambda y: arm.forward_dynamics(y, qd, G), q).detach()
            B = _batch_jacobian(lambda y: arm.forward_dynamics(q, y, G), qd).detach()
            Sq = torch.linalg.matrix_norm(A, ord=2).pow(2)
            Sqd = torch.linalg.matrix_norm(B, ord=2).pow(2)
            k = dts * float(cfg.agent.k0) * p_h
            print(f"| {name} | {v:g} | {float(Sq.median()):.3g} / {float(Sq.max()):.3g} "
                  f"| {float(Sqd.median()):.3g} / {float(Sqd.max()):.3g} "
                  f"| {k * float(Sq.median()):.3g} / {k * float(Sq.max()):.3g} |")
    print(f"(dt' = sim.dt / agent.n_iter of configs/perceive.yaml; p_h = agent.p_h x f_h of the scaling rule; "
          f"torch {torch.__version__}, float64)")


if __name__ == "__main__":
    main()
