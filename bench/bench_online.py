"""What learning online costs per control step (issue 13; issue 14's ``online.learn_g_v``).

Protocol: ``reach``'s config (``configs/reach.yaml`` plus ``--overrides``: by default the noisy
sensors, ``sim=noisy``) on the default arm or ``--robot``; ``--arms`` arms (reach's home + 10
goals: 11) driven by the learn stage's exploration oscillator (a rich stream; the reach's own
stream is slower), ``--seconds`` of simulated time at the config's 1 kHz. One
:class:`~torch_aif.experiments.learn.OnlineH` per row is fed the same observations
(``make_online_h``, as ``reach`` builds it: the smoothed ``qdd`` targets under noise, an update
every ``online.update_period`` with ``online.steps_per_update`` optimiser steps). The learners are
the ``learn`` run given as ``--pretrained`` (one per predictor kind, ``kind=path``), else fresh
from the config: an MLP's update costs the same either way, a GP's grows with its support set
(time it pretrained).
Timed: the wall time inside ``OnlineH.step`` (sampling, smoothing, the updates), the simulator
and oscillator excluded, at ``torch.set_num_threads(--threads)``. Printed per row: ms per update,
us per control step (the update's cost spread over the steps between updates: what a 1 kHz
loop's 1000 us budget pays for learning), and the ratio to the first row.

    python bench/bench_online.py                      # mlp, h online vs h + g_v online
    python bench/bench_online.py --predictors mlp,gp --pretrained gp=runs/learn/gvo_noisy_gp
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torch_aif.experiments.build import build_arm, build_oscillator, build_predictor, build_sim, torch_dtype  # noqa: E402
from torch_aif.experiments.config import compose  # noqa: E402
from torch_aif.experiments.learn import load_models, make_online_h  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictors", default="mlp", help="comma-separated predictor kinds (mlp, gp, lwpr)")
    ap.add_argument("--robot", default=None, help="robot zoo name (default: the default arm)")
    ap.add_argument("--overrides", default="sim=noisy", help="space-separated reach config overrides")
    ap.add_argument("--arms", type=int, default=11)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3, help="timed passes per row (the best is kept)")
    ap.add_argument("--pretrained", default="", help="kind=learn-run-dir[,kind=dir]: start from these models")
    a = ap.parse_args(argv)
    pretrained = dict(kv.split("=", 1) for kv in a.pretrained.split(",") if kv)
    torch.set_num_threads(a.threads)
    over = a.overrides.split() + ([f"robot={a.robot}"] if a.robot else [])

    rows = []
    for kind in a.predictors.split(","):
        for learn_g_v in (False, True):
            rows.append((kind, learn_g_v))

    base = compose("reach", over + [f"predictor={rows[0][0]}"])
    dtype = torch_dtype(base.dtype)
    arm, camera = build_arm(base.robot, dtype, base.device)
    # the observations, made once: every row is fed the same stream
    sim = build_sim(base.sim, arm, camera, (a.arms,), base.seed)
    osc = build_oscillator(base.learn.oscillator, arm, (a.arms,), base.sim.dt, base.seed, dtype, base.device)
    obs = sim.reset()
    stream = []
    for _ in range(round(a.seconds / base.sim.dt)):
        obs = sim.step(osc.step(obs.q, obs.qd))
        stream.append(obs)

    print(f"online learning cost: {arm.n_dof} joints, {a.arms} arms, {a.seconds:g} s at "
          f"{1 / base.sim.dt:g} Hz, update every {base.online.update_period:g} s, "
          f"overrides: {' '.join(over) or '-'}, {a.threads} thread(s), best of {a.repeats}")
    print("| predictor | learned online | updates | ms per update | us per control step | ratio |")
    print("|---|---|---|---|---|---|")
    first = None
    for i, (kind, learn_g_v) in enumerate(rows):
        cfg = compose("reach", over + [f"predictor={kind}", f"online.learn_g_v={str(learn_g_v).lower()}"])
        best, n_up = float("inf"), 0
        for rep in range(a.repeats + (i == 0)):       # one untimed warm-up pass before the first row
            if kind in pretrained:
                g_v, h = load_models(pretrained[kind], cfg, arm, camera)
            else:
                g_v = build_predictor(cfg.g_v, "g_v", arm, camera, dtype, cfg.device, cfg.seed)
                h = build_predictor(cfg.h, "h", arm, camera, dtype, cfg.device, cfg.seed)
            online = make_online_h(h, cfg.online, cfg.sim.dt, arm, cfg.sim.noise.qd, g_v=g_v)
            n_up = 0
            t0 = time.perf_counter()
            for o in stream:
                n_up += online.step(o) is not None
            if not (i == 0 and rep == 0):
                best = min(best, time.perf_counter() - t0)
        us_step = 1e6 * best / len(stream)
        first = first if first is not None else us_step
        what = ("h, g_v" if learn_g_v else "h") + (" (pretrained)" if kind in pretrained else "")
        print(f"| {kind} | {what} | {n_up} | {1e3 * best / max(n_up, 1):.2f} | {us_step:.0f} | "
              f"{us_step / first:.2f} |")


if __name__ == "__main__":
    main()
