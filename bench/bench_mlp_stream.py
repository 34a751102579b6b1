"""Unseen-stream benchmark for the MLP's DEFAULT options (issue 13, item 3).

Protocol: an arm the defaults were not tuned on (``--urdf``, default the 3-DOF skew arm of
``tests/assets``) explores with the project's own simulator and body-scaled Matsuoka oscillator,
exactly as ``train/learn.py`` streams it (``learn`` config with ``robot.urdf=<urdf>``: central
difference ``qdd`` of the noiseless sensed velocity, samples at a joint stop dropped). The
``h`` stream (``x = (tau, q, qd)``, ``y = qdd``) of ``--arms`` parallel arms is flattened in
time order and fed, ``--samples`` samples in chunks of ``--chunk``, in order, to an
``MLPPredictor`` built with the options of each row (``defaults``: no options at all).
Score: nMSE on a held-out trajectory from another seed (``learn``'s ``make_heldout``: seed +
1000, ``--heldout`` s, noise-free truth). Throughput: samples / total time inside ``update``
at ``torch.set_num_threads(--threads)`` (1 by default).

    python bench/bench_mlp_stream.py                      # old vs new defaults (+ ratio 32), 20k samples
    python bench/bench_mlp_stream.py --rows new --samples 5000
    python bench/bench_mlp_stream.py --rows new,rigid_body --robot ur5   # a zoo robot

The stream is cached in ``--cache`` (runs/ is git-ignored).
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

from torch_aif.learners import MLPPredictor  # noqa: E402

#: option sets compared (name -> constructor options); "new" is the class defaults
ROWS = {
    # the class defaults before issue 13: one Adam step of 64 rows per update call, whatever its
    # size (same numbers as the old code; it ran autograd and the unfused Adam, ~20-40 % slower)
    "old": dict(steps_per_update=1, batch_size=64, lr=3e-3, lr_decay_steps=5000, new_fraction=0.25,
                max_grad_norm=0.0),
    "new": {},
    # one step of 64 rows per sample (issue 13's reference point; far below 10k samples/s)
    "1/sample": dict(steps_per_update=10, batch_size=64, lr=3e-3, lr_decay_steps=5000,
                     new_fraction=0.25, max_grad_norm=0.0),
    # the rule with twice the replay ratio (2x the steps of "new")
    "ratio32": dict(replay_ratio=32.0),
    # the class defaults with the rigid-body structure (MLPPredictor docstring; all joints revolute
    # on the bench's arms)
    "rigid_body": dict(structure="rigid_body"),
    "rigid_body_ratio32": dict(structure="rigid_body", replay_ratio=32.0),
}


def make_stream(urdf: str, n_samples: int, arms: int, heldout: float, seed: int = 0, robot: str = ""):
    """``x (N, 3n), y (N, n)`` of the h stream in time order, and the held-out ``x_h, y_h``
    (``robot``: a ``configs/robot`` choice such as ``ur5``, used instead of ``urdf``)."""
    from torch_aif.experiments.build import build_arm, build_oscillator, build_sim, torch_dtype
    from torch_aif.experiments.config import compose
    from torch_aif.experiments.learn import StreamState, make_heldout, stream_sample

    cfg = compose("learn", [f"robot={robot}" if robot else f"robot.urdf={urdf}", f"learn.batch={arms}", f"seed={seed}",
                            f"learn.heldout_duration={heldout}"])
    s = cfg.learn
    dtype = torch_dtype(cfg.dtype)
    arm, camera = build_arm(cfg.robot, dtype, cfg.device)
    sim = build_sim(cfg.sim, arm, camera, (s.batch,), cfg.seed)
    osc = build_oscillator(s.oscillator, arm, (s.batch,), cfg.sim.dt, cfg.seed, dtype, cfg.device)
    dt = cfg.sim.dt
    every = max(1, round(s.sample_period / dt))
    st = StreamState()
    obs = sim.reset()
    k, got = 0, 0
    xs, ys = [], []
    while got < n_samples:
        tau = osc.step(obs.q, obs.qd)
        obs = sim.step(tau)
        k += 1
        if (k - 1) % every == 0 and k >= 2:
            stream_sample(st, obs, dt, "finite_difference", arm.q_lower, arm.q_upper)
            if st.pending["xh"]:
                xs += st.pending["xh"]
                ys += st.pending["yh"]
                got += sum(x.shape[0] for x in st.pending["xh"])
            st.pending = {kk: [] for kk in st.pending}
        st.prev2, st.prev = st.prev, StreamState.snap(obs)
    held = make_heldout(cfg, arm, camera, s)
    return (torch.cat(xs)[:n_samples], torch.cat(ys)[:n_samples], held["x_h"], held["y_h"],
            dict(n_dof=arm.n_dof, sim_time=k * dt))


def stream_arguments(ap) -> None:
    """The command-line options :func:`cached_stream` reads (``--urdf, --robot, --arms,
    --heldout, --cache``) and the run's ``--dtype, --threads``; shared by the stream benches."""
    ap.add_argument("--urdf", default="tests/assets/arm3dof_skew.urdf")
    ap.add_argument("--robot", default="", help="a configs/robot choice (e.g. ur5, panda) instead of --urdf")
    ap.add_argument("--arms", type=int, default=8, help="arms exploring in parallel")
    ap.add_argument("--heldout", type=float, default=10.0, help="held-out duration [s] (one arm)")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", default="runs/bench_cache/mlp_stream_{name}_{arms}arms.pt")


def cached_stream(args, n_samples: int):
    """``(name, d)``: the stream of ``make_stream`` for ``args.robot`` / ``args.urdf`` with
    ``args.arms`` and ``args.heldout``, ``d = dict(key, x, y, xe, ye, info)``, read from
    ``args.cache`` (a format with ``{name}`` and ``{arms}``; empty: none) when it holds at least
    ``n_samples`` samples of the same stream, else made and saved there."""
    name = args.robot or Path(args.urdf).stem
    cache = args.cache.format(name=name, arms=args.arms) if args.cache else ""
    key = dict(urdf=args.robot or args.urdf, arms=args.arms, heldout=args.heldout, version=1)
    d = torch.load(cache) if cache and os.path.exists(cache) else None
    if d is None or d["key"] != key or d["x"].shape[0] < n_samples:
        t0 = time.perf_counter()
        x, y, xe, ye, info = make_stream(args.urdf, n_samples, args.arms, args.heldout, robot=args.robot)
        d = dict(key=key, x=x, y=y, xe=xe, ye=ye, info=info)
        print(f"[data] {name}: {x.shape[0]} h samples ({args.arms} arms x {info['sim_time']:.1f} s), "
              f"held-out {xe.shape[0]} points, in {time.perf_counter() - t0:.0f} s")
        if cache:
            os.makedirs(os.path.dirname(cache), exist_ok=True)
            torch.save(d, cache)
    else:
        print(f"[data] loaded {cache}")
    return name, d


def nmse(pred: torch.Tensor, y: torch.Tensor) -> float:
    """``mean_j MSE_j / Var_j(y)`` (as ``learn``'s held-out score)."""
    var = y.var(0, unbiased=False).clamp_min(1e-12)
    return float((((pred - y) ** 2).mean(0) / var).mean())


def feed(p, x, y, xe, ye, chunk: int, checkpoints):
    """Stream ``x, y`` to predictor ``p`` in chunks of ``chunk``, in order; returns ``(scores
    {checkpoint: held-out nMSE}, samples/s of update wall time, samples/s of update CPU time)``."""
    scores, t_upd, c_upd, n, k = {}, 0.0, 0.0, 0, 0
    for i in range(0, checkpoints[-1], chunk):
        xb, yb = x[i:i + chunk], y[i:i + chunk]
        t0, c0 = time.perf_counter(), time.process_time()
        p.update(xb, yb)
        t_upd += time.perf_counter() - t0
        c_upd += time.process_time() - c0
        n += xb.shape[0]
        while k < len(checkpoints) and n >= checkpoints[k]:
            with torch.no_grad():
                scores[checkpoints[k]] = nmse(p(xe).double(), ye.double())
            k += 1
    return scores, n / t_upd, n / c_upd


def run_row(opts: dict, x, y, xe, ye, chunk: int, checkpoints, dtype, seed: int = 0):
    p = MLPPredictor(x.shape[1], y.shape[1], seed=seed, **opts).to(dtype)
    x, y, xe = x.to(dtype), y.to(dtype), xe.to(dtype)
    return (p, *feed(p, x, y, xe, ye, chunk, checkpoints))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    stream_arguments(ap)
    ap.add_argument("--samples", default="5000,10000,20000", help="checkpoints (streamed samples)")
    ap.add_argument("--chunk", type=int, default=10, help="samples per update call")
    ap.add_argument("--rows", default="old,new,ratio32", help=f"option sets among {','.join(ROWS)}")
    ap.add_argument("--seed", type=int, default=0, help="learner seed (weights, sampling)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    checkpoints = sorted(int(s) for s in args.samples.split(","))
    dtype = getattr(torch, args.dtype)

    name, d = cached_stream(args, checkpoints[-1])

    rows = []
    for r in [r for r in args.rows.split(",") if r]:
        t0 = time.perf_counter()
        p, scores, sps, cps = run_row(ROWS[r], d["x"], d["y"], d["xe"], d["ye"], args.chunk, checkpoints,
                                 dtype, args.seed)
        rows.append((r, scores, sps, cps, int(p.n_steps)))
        print(f"[run] {r:8s} " + "  ".join(f"{n}: {s:.2e}" for n, s in scores.items())
              + f"  {sps:.0f} samples/s wall, {cps:.0f} CPU  {int(p.n_steps)} Adam steps  "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    print()
    print(f"unseen stream: {name} ({d['info']['n_dof']} joints), chunks of {args.chunk}, {args.dtype}, "
          f"{args.threads} thread(s), learner seed {args.seed}")
    head = ("| options | " + " | ".join(f"h nMSE @ {n}" for n in checkpoints)
            + " | update throughput [samples/s], wall / CPU time | Adam steps |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r, scores, sps, cps, steps in rows:
        print(f"| {r} | " + " | ".join(f"{scores.get(n, math.nan):.2e}" for n in checkpoints)
              + f" | {sps:.0f} / {cps:.0f} | {steps} |")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(throughput on a shared machine is a lower bound)")
    for r, *_ in rows:
        print(f"options {r}: {ROWS[r] or '(class defaults)'}")


if __name__ == "__main__":
    main()
