"""Simulator and forward-dynamics throughput on the default arm (float64, CPU).

    python bench/bench_sim.py [--threads 1] [--steps1 300] [--steps4096 20] [--loop 256] [--steps-mj 200] [--no-mujoco] [--worlds-only]

Prints one table, all rows measured in this run:
* simulator steps/s at batch 1 and 4096, semi-implicit Euler and RK4 (camera off; with and
  without the extra forward-dynamics call for ``qdd_true``), and batch 1 with the camera;
* the built-in simulator and the MuJoCo world (``torch_aif.sim.MujocoWorld``) side by side at
  batch 1 and 32: a step (camera off) and a camera frame (MuJoCo: render at 320x240 + marker
  detection; built-in: the pinhole projection), skipped when ``mujoco`` is not installed;
* ``Arm.forward_dynamics`` time per call at B = 4096 against a Python loop over single arms
  (measured on ``--loop`` arms and scaled to 4096, per arm), and their ratio.
Wall and process-CPU time are both shown: on a shared machine wall time includes waiting.
"""
from __future__ import annotations

import argparse
import os
import time

import torch


def timed(fn, reps: int):
    fn()  # warm-up
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - w0) / reps, (time.process_time() - c0) / reps


def mujoco_rows(arm, cam, gen, rows, steps):
    """The built-in simulator and the MuJoCo world side by side at B = 1 and 32 (semi-implicit
    Euler, qdd_true on, camera off), and one MuJoCo camera frame (render at 320x240 + detect) vs
    the built-in pinhole projection (one step with the camera on every step, minus one without)."""
    from torch_aif.sim import MujocoWorld, Simulator
    try:
        MujocoWorld(arm, None)
    except ImportError as e:
        rows.append((f"MuJoCo world: skipped ({e})", "", "", "", ""))
        return
    n = arm.n_dof
    for B in (1, 32):
        shape = (B,)
        q0 = 0.5 * (arm.q_lower + (arm.q_upper - arm.q_lower) * torch.rand(shape + (n,), generator=gen, dtype=torch.float64))
        tau = torch.randn(shape + (n,), generator=gen, dtype=torch.float64)
        for name, world in (("builtin", Simulator), ("mujoco ", MujocoWorld)):
            kw = dict(render_scale=0.5, marker_radius=0.02) if world is MujocoWorld else {}
            times = {}
            for camera in (None, cam):
                sim = world(arm, camera, batch_shape=shape, integrator="semi_implicit_euler", **kw)
                sim.reset(q0)
                with torch.no_grad():
                    times[camera is None] = timed(lambda: sim.step(tau), steps if camera is None else max(1, steps // 4))
            (w, c), (wc, cc) = times[True], times[False]
            rows.append((f"world {name} step  semi_implicit_euler B={B:<3d} camera=off qdd_true=on ",
                         f"{1 / w:10.1f} steps/s", f"{1e6 * w / B:9.1f} us/arm", f"{1e3 * w:9.3f} ms wall", f"{1e3 * c:9.3f} ms CPU"))
            what = "render 320x240 + detect" if world is MujocoWorld else "pinhole projection"
            rows.append((f"world {name} camera frame ({what}) B={B:<3d}",
                         f"{1 / max(wc - w, 1e-9):10.1f} frames/s", f"{1e6 * (wc - w) / B:9.1f} us/arm",
                         f"{1e3 * (wc - w):9.3f} ms wall", f"{1e3 * (cc - c):9.3f} ms CPU"))
            if world is MujocoWorld:
                sim.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (0 = leave torch's default)")
    ap.add_argument("--steps1", type=int, default=300, help="steps timed at batch 1")
    ap.add_argument("--steps4096", type=int, default=20, help="steps timed at batch 4096")
    ap.add_argument("--loop", type=int, default=256, help="arms in the Python-loop measurement")
    ap.add_argument("--steps-mj", type=int, default=200, help="steps timed per MuJoCo row")
    ap.add_argument("--no-mujoco", action="store_true", help="skip the MuJoCo world rows")
    ap.add_argument("--worlds-only", action="store_true", help="only the built-in vs MuJoCo world rows")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from torch_aif.robot import DEFAULT_URDF, Arm, default_camera
    from torch_aif.sim import Simulator

    arm = Arm.from_urdf(DEFAULT_URDF, dtype=torch.float64)
    cam = default_camera(arm)
    n = arm.n_dof
    gen = torch.Generator().manual_seed(0)
    rows = []

    def sim_row(B, integrator, camera, true_acc, steps):
        shape = () if B == 1 else (B,)
        sim = Simulator(arm, camera, batch_shape=shape, integrator=integrator, true_acceleration=true_acc)
        q0 = (arm.q_lower + (arm.q_upper - arm.q_lower) * torch.rand(shape + (n,), generator=gen, dtype=torch.float64))
        sim.reset(q0 * 0.5)
        tau = torch.randn(shape + (n,), generator=gen, dtype=torch.float64)
        with torch.no_grad():
            w, c = timed(lambda: sim.step(tau), steps)
        label = f"sim.step {integrator:19s} B={B:<5d} camera={'on ' if camera is not None else 'off'} qdd_true={'on ' if true_acc else 'off'}"
        rows.append((label, f"{1 / w:10.1f} steps/s", f"{B / w:12.0f} arm-steps/s", f"{1e3 * w:9.3f} ms wall", f"{1e3 * c:9.3f} ms CPU"))

    for integrator in () if args.worlds_only else ("semi_implicit_euler", "rk4"):
        sim_row(1, integrator, None, True, args.steps1)
        sim_row(1, integrator, None, False, args.steps1)
        sim_row(1, integrator, cam, True, max(1, args.steps1 // 3))
        sim_row(4096, integrator, None, True, args.steps4096)

    if not args.no_mujoco:
        mujoco_rows(arm, cam, gen, rows, args.steps_mj)

    if not args.worlds_only:
        forward_dynamics_rows(arm, gen, rows, args.loop)
    print_table(rows, n)


def forward_dynamics_rows(arm, gen, rows, loop_arms):
    """Forward dynamics: one batched call vs a Python loop over single arms."""
    n = arm.n_dof
    B = 4096
    q = (arm.q_lower + (arm.q_upper - arm.q_lower) * torch.rand(B, n, generator=gen, dtype=torch.float64))
    qd = torch.randn(B, n, generator=gen, dtype=torch.float64)
    tau = torch.randn(B, n, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        wb, cb = timed(lambda: arm.forward_dynamics(q, qd, tau), 10)
        m = min(loop_arms, B)

        def loop():
            for i in range(m):
                arm.forward_dynamics(q[i], qd[i], tau[i])
        wl, cl = timed(loop, 1)
        batched = arm.forward_dynamics(q[:m], qd[:m], tau[:m])
        looped = torch.stack([arm.forward_dynamics(q[i], qd[i], tau[i]) for i in range(m)])
        err = float((batched - looped).abs().max())
    wl_full, cl_full = wl * B / m, cl * B / m
    rows.append((f"forward_dynamics batched, one call B={B}", f"{1e3 * wb:10.3f} ms/call", f"{1e6 * wb / B:9.3f} us/arm", "", f"{1e3 * cb:9.3f} ms CPU"))
    rows.append((f"forward_dynamics Python loop, {m} arms x {B // m} (scaled)", f"{1e3 * wl_full:10.1f} ms/4096", f"{1e6 * wl / m:9.1f} us/arm", "", f"{1e3 * cl_full:9.1f} ms CPU"))
    rows.append(("ratio loop / batched (same run)", f"{wl_full / wb:10.0f} x wall", f"{cl_full / cb:9.0f} x CPU", "", f"max |batched - looped| = {err:.1e}"))


def print_table(rows, n):
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"# torch {torch.__version__}, threads={torch.get_num_threads()}, float64, CPU, "
          f"default arm (n={n}), load average {load[0]:.1f} on {os.cpu_count()} cores")
    w0 = max(len(r[0]) for r in rows)
    print(f"| {'what':{w0}s} | rate | per arm | wall | CPU |")
    print(f"|{'-' * (w0 + 2)}|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]:{w0}s} | " + " | ".join(x.strip() for x in r[1:]) + " |")


if __name__ == "__main__":
    main()
