#!/usr/bin/env python
"""Fault injection (issue 14): held-out nMSE after a stream with 1 % finite outliers vs clean.

    python bench/bench_faults.py [--n 20000] [--predictors mlp,gp,lwpr] [--model h|g_v] [--urdf PATH]

The stream: the project's exploration stream of the robot (default arm unless ``--urdf``),
``h`` samples ``x = (a, q, qd) -> qdd`` (finite-difference targets) or ``g_v`` samples
``q -> pixels``, fed in order in chunks of 100 rows. Held out: :func:`held_out_trajectory`
(another oscillator and seed, exact targets, limit steps excluded). Per predictor (default
options of ``configs/<model>/<kind>.yaml`` are NOT used: the class defaults, the same for the
clean and the faulted stream) and fault kind (``torch_aif.learners.faults``): the held-out nMSE,
its ratio to the clean stream's, the rows rejected by the gate (and of those, how many were
the injected ones), and whether the model stayed finite after every chunk. ``--no-gate`` runs
the same with the gate disabled (the before picture).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torch_aif.learners import make_predictor  # noqa: E402
from torch_aif.learners.faults import FAULT_KINDS, inject_outliers, nmse, stream  # noqa: E402
from torch_aif.learners.stream import ExplorationStream, held_out_trajectory  # noqa: E402
from torch_aif.robot import DEFAULT_URDF, Arm, auto_camera, default_camera  # noqa: E402


def data(urdf: str, model: str, n: int, seed: int = 0, cache: str = ""):
    if cache and Path(cache).is_file():
        return torch.load(cache)
    out = tuple(t.float() for t in _data(urdf, model, n, seed))  # the learners' default dtype
    if cache:
        torch.save(out, cache)
    return out


def _data(urdf: str, model: str, n: int, seed: int):
    arm = Arm.from_urdf(urdf)
    try:
        cam = default_camera(arm)
    except Exception:  # noqa: BLE001 - an arm without a camera frame gets the auto camera
        cam = auto_camera(arm)
    s = ExplorationStream(arm, cam, batch_shape=(16,), seed=seed).take(n)
    ho = held_out_trajectory(arm, cam, duration=2.0)
    if model == "h":
        x, y = s["h"]
        keep = ~ho["at_limit"]
        return x[:n], y[:n], ho["x_h"][keep], ho["qdd"][keep]
    x, y = s["g_v"]
    keep = ho["visible"]
    return x[:n], y[:n], ho["q"][keep], ho["v"][keep]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=20000)
    p.add_argument("--predictors", default="mlp,gp,lwpr")
    p.add_argument("--model", default="h", choices=("h", "g_v"))
    p.add_argument("--urdf", default=DEFAULT_URDF)
    p.add_argument("--kinds", default=",".join(FAULT_KINDS))
    p.add_argument("--fraction", type=float, default=0.01)
    p.add_argument("--no-gate", action="store_true")
    p.add_argument("--cache", default="", help="save / reuse the generated stream here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    x, y, xe, ye = data(args.urdf, args.model, args.n, cache=args.cache)
    print(f"stream: {x.shape[0]} rows of {args.model} ({Path(args.urdf).name}), held out {xe.shape[0]}, "
          f"{args.fraction:.1%} corrupted, gate {'off' if args.no_gate else 'on'}")
    print("| predictor | stream | nMSE | ratio to clean | gated | injected | finite | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in args.predictors.split(","):
        clean = None
        for fault in ["clean"] + args.kinds.split(","):
            torch.manual_seed(0)
            pred = make_predictor(kind, x.shape[1], y.shape[1])
            if args.no_gate:
                pred.set_gate(enabled=False)
            if fault == "clean":
                xs, ys, rows = x, y, torch.zeros(0, dtype=torch.long)
            else:
                xs, ys, rows = inject_outliers(x, y, fault, args.fraction, torch.Generator().manual_seed(1))
            t0 = time.perf_counter()
            st = stream(pred, xs, ys)
            wall = time.perf_counter() - t0
            with torch.no_grad():
                e = nmse(pred(xe), ye)
            if fault == "clean":
                clean = e
            print(f"| {kind} | {fault} | {e:.3g} | {e / clean:.2f} | {st['gated']:.0f} | "
                  f"{len(rows)} | {st['always_finite']} | {wall:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
