#!/usr/bin/env python
"""The Arm's rigid-body dynamics against Pinocchio: max errors per robot, printed and written.

    python bench/bench_pinocchio.py [--out results/pinocchio]

For every case of the two tests that compare with Pinocchio, at the tests' own states (float64):

* ``tests/robot/test_robot_dynamics.py::test_dynamics_match_pinocchio``: the default arm and the
  4-joint general URDF (``tests/assets/arm4dof_general.urdf``), 100 states
  ``random_state(arm, (100,), seed=1)``, forward dynamics of the torques of seed 2; here also the
  3-DOF skew arm of the any-robot tables (``tests/assets/arm3dof_skew.urdf``, no test of its own);
* ``tests/robot/test_robot_zoo.py::test_reduced_dynamics_match_pinocchio``: every zoo robot
  (example-robot-data, with its default locked joints) and the extra locked-joint cases, 50
  states of seed 3, against Pinocchio's reduced model.

Per case, the max over states and entries of ``|ours - pinocchio|`` ("abs") and of that divided by
``max |pinocchio|`` ("rel", the quantity the tests bound by 1e-6 / 1e-9) for the mass matrix
``M`` (CRBA), inverse dynamics ``ID`` (RNEA + joint damping) and forward dynamics ``FD`` (ABA),
and the max end-effector position error (m) on the first 10 states. The comparison itself is
``tests/robot/_pinocchio_ref.compare_dynamics``, the function the tests assert on, and the cases
and states are read from the test modules, so the numbers printed are the ones the tests check.

Writes ``<out>/errors.md``, ``errors.csv`` and ``errors.json`` (with the Pinocchio and torch
versions); ``python train/readme_tables.py`` puts them into the README. Needs the ``[test]``
extra (``pin``, ``example-robot-data``); runs in a few seconds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "robot"))

ASSETS = REPO / "tests" / "assets"


def _cases():
    """``(label, test, arm, (model, data), rename, (q, qd, qdd, tau))`` per case."""
    import torch
    from _pinocchio_ref import PIN_RENAME, pin_model
    from _robot_testlib import ROBOTS, random_state
    import test_robot_dynamics as td
    import test_robot_zoo as tz
    from torch_aif.robot import Arm, zoo_urdf

    urdfs = dict(ROBOTS)
    urdfs["arm3dof_skew"] = str(ASSETS / "arm3dof_skew.urdf")
    for name, path in urdfs.items():
        arm = Arm.from_urdf(path, dtype=torch.float64)
        q, qd, qdd = (x.numpy() for x in random_state(arm, (td.N_STATES,), seed=td.SEED_STATE))
        tau = random_state(arm, (td.N_STATES,), seed=td.SEED_TAU)[2].numpy()
        test = "test_robot_dynamics" if name in ROBOTS else "(none)"
        yield name, test, arm, pin_model(path), None, (q, qd, qdd, tau)
    for case in tz.CASES:
        name, locked = case.values
        arm, _ = tz._load(name, locked_joints=locked)
        rename = PIN_RENAME.get(name, {})
        q, qd, x = (t.numpy() for t in random_state(arm, (tz.N_STATES,), seed=tz.SEED_STATE))
        label = name if not locked else f"{name}, {', '.join(f'{k}={v}' for k, v in locked.items())} locked"
        yield label, "test_robot_zoo", arm, pin_model(zoo_urdf(name), arm.locked_joints, rename), rename, \
            (q, qd, x, tz.TAU_SCALE * x)


def measure() -> list[dict]:
    """One row per case: robot, test, dof, states, M/ID/FD rel and abs errors, ee position error."""
    from _pinocchio_ref import compare_dynamics, ee_position_error

    rows = []
    for label, test, arm, (model, data), rename, (q, qd, qdd, tau) in _cases():
        errs = compare_dynamics(arm, model, data, q, qd, qdd, tau)
        row = {"robot": label, "test": test, "dof": arm.n_dof, "states": len(q)}
        for kind in ("M", "ID", "FD"):
            row[f"{kind}_rel"] = errs[kind]["rel"]
            row[f"{kind}_abs"] = errs[kind]["abs"]
        row["ee_pos_abs"] = ee_position_error(arm, model, data, q[:10], rename)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench/bench_pinocchio.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(REPO / "results" / "pinocchio"), help="folder of errors.{md,csv,json}")
    args = p.parse_args(argv)
    try:
        import pinocchio
    except ImportError:
        print("error: pinocchio is not installed (pip install pin, or the [test] extra)", file=sys.stderr)
        return 2
    import torch
    from torch_aif.experiments.cli import results_table

    t0 = time.perf_counter()
    rows = measure()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = results_table(rows, out / "errors.md", out / "errors.csv")
    head = (f"Arm vs Pinocchio {pinocchio.__version__} (torch {torch.__version__}), float64, max errors over "
            f"the tests' states (`python bench/bench_pinocchio.py`)\n\n")
    (out / "errors.md").write_text(head + md)
    meta = {"pinocchio": pinocchio.__version__, "torch": torch.__version__, "dtype": "float64",
            "command": "python bench/bench_pinocchio.py", "rows": rows}
    (out / "errors.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(head + md)
    print(f"{len(rows)} cases in {time.perf_counter() - t0:.1f} s; written to {out}/errors.{{md,csv,json}}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
