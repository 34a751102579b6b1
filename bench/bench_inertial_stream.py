"""The inertial-parameter ``h`` on an exploration stream, against the MLP's defaults (issue 13).

Protocol: the stream of ``bench/bench_mlp_stream.py`` (same function, same cache): ``--robot``
(a ``configs/robot`` choice) or ``--urdf`` explores with the body-scaled oscillator as
``train/learn.py`` streams it (central-difference ``qdd`` of the noiseless sensed velocity,
samples at a joint stop dropped), flattened in time order and fed ``--samples`` samples in chunks
of ``--chunk``, in order, to each learner:

* ``inertial``: :class:`torch_aif.learners.InertialPredictor` with its defaults (the recursive
  least squares of ``learners/inertial.py``, gate included, as ``h=inertial`` runs it);
* ``mlp``: :class:`torch_aif.learners.MLPPredictor` with its defaults (``h=mlp``).

Score: nMSE on the held-out trajectory (another seed, noise-free truth). Throughput: samples /
time inside ``update`` (wall and CPU) at ``torch.set_num_threads(--threads)``; a 1 kHz stream
needs 1000 samples/s. ``forward+J``: one forward and the input Jacobian
(``torch.autograd.functional.jacobian``) at batch 1, ms.

    python bench/bench_inertial_stream.py --robot ur5
    python bench/bench_inertial_stream.py --urdf tests/assets/arm3dof_skew.urdf --chunk 10,160
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from bench_mlp_stream import cached_stream, feed, stream_arguments  # noqa: E402

from torch_aif.learners import InertialPredictor, MLPPredictor  # noqa: E402


def forward_jacobian_ms(p, x1, reps: int = 20) -> float:
    torch.autograd.functional.jacobian(p, x1)
    t0 = time.perf_counter()
    for _ in range(reps):
        torch.autograd.functional.jacobian(p, x1)
    return 1e3 * (time.perf_counter() - t0) / reps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    stream_arguments(ap)
    ap.add_argument("--samples", default="1000,5000,20000", help="checkpoints (streamed samples)")
    ap.add_argument("--chunk", default="10,160", help="samples per update call (comma list: one row each)")
    ap.add_argument("--learners", default="inertial,mlp")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    checkpoints = sorted(int(s) for s in args.samples.split(","))
    dtype = getattr(torch, args.dtype)
    name, d = cached_stream(args, checkpoints[-1])
    from torch_aif.experiments.build import build_arm
    from torch_aif.experiments.config import compose
    cfg = compose("learn", [f"robot={args.robot}" if args.robot else f"robot.urdf={args.urdf}"])
    arm, _ = build_arm(cfg.robot, torch.float64, "cpu")
    x, y, xe, ye = (t.to(dtype) for t in (d["x"], d["y"], d["xe"], d["ye"]))
    rows = []
    for learner in [s for s in args.learners.split(",") if s]:
        for chunk in [int(c) for c in args.chunk.split(",")]:
            p = (InertialPredictor(arm) if learner == "inertial" else MLPPredictor(x.shape[1], y.shape[1])).to(dtype)
            t0 = time.perf_counter()
            scores, sps, cps = feed(p, x, y, xe, ye, chunk, checkpoints)
            fj = forward_jacobian_ms(p, xe[:1])
            rows.append((learner, chunk, scores, sps, cps, fj))
            print(f"[run] {learner:8s} chunk {chunk:4d} " + "  ".join(f"{n}: {s:.2e}" for n, s in scores.items())
                  + f"  {sps:.0f} samples/s wall, {cps:.0f} CPU, forward+J {fj:.2f} ms "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    print()
    print(f"stream: {name} ({d['info']['n_dof']} joints), {args.dtype}, {args.threads} thread(s)")
    head = ("| learner | chunk | " + " | ".join(f"h nMSE @ {n}" for n in checkpoints)
            + " | update [samples/s], wall / CPU | forward+J, batch 1 [ms] |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for learner, chunk, scores, sps, cps, fj in rows:
        print(f"| {learner} | {chunk} | " + " | ".join(f"{scores.get(n, math.nan):.2e}" for n in checkpoints)
              + f" | {sps:.0f} / {cps:.0f} | {fj:.2f} |")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(throughput on a shared machine is a lower bound)")


if __name__ == "__main__":
    main()
