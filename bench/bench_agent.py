"""Benchmark one active-inference agent step (belief + action) in a control loop.

Models: 2-layer 64-unit tanh MLPs, ``g_v`` (2 -> 2) and ``h`` (6 -> 2), float32 (issue 4,
"Benchmark"). The step is the library's: :class:`ActiveInferenceAgent` (eager, readable path)
and :class:`FastAgent` (the same ``agent_step`` compiled: traced + Inductor by default, or
``torch.compile`` with ``backend="dynamo"``). Default configuration:
joint goal (attractor prior on ``mu2``), direct Gauss-Newton action path, torque limits.

Control loop, every step: observation tensors in (``q, qd`` from a trivial plant
``qd += dt a, q += dt qd``, a fake camera ``v = 100 q, vd = 100 qd``, ``visible``), action out.

Prints: per-step latency at batch 1 (wall and CPU time, median of interleaved repeats), agent-steps/s at
larger batches, compile time (first call, cold unless the Inductor cache is warm), threads and
load average. The machine is shared: compare rows of one run, not across runs.

    python bench/bench_agent.py                       # eager vs compiled, batch 1 + sweep
    python bench/bench_agent.py --variants eager,compiled,inductor_blas,dynamo,skip_guards --batches ''
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from torch import nn

from torch_aif.inference import ActiveInferenceAgent, AgentConfig
from torch_aif.inference.fast import DEFAULT_INDUCTOR_OPTIONS, FastAgent

DT = 1e-3


def tanh_mlp(d_in, d_out, hidden=64, seed=0):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                        nn.Linear(hidden, d_out))
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def make_agent(variant: str, g_v, h, cfg: AgentConfig):
    """``eager``: the readable ActiveInferenceAgent. The others are FastAgent (the same
    agent_step, compiled) with different settings; ``compiled`` is FastAgent's default
    (backend="inductor": traced once, whole step fused, called without Dynamo)."""
    base = {"allow_buffer_reuse": False}       # required by dynamo (see fast.DEFAULT_INDUCTOR_OPTIONS)
    decompose = {"post_grad_fusion_options": {"decompose_mm_pass": {}}}
    if variant == "eager":
        return ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    dyn = {"backend": "dynamo"}
    settings = {
        "compiled": {},                                            # inductor backend
        "inductor_blas": {"small_gemm_rows": 0},                   # keep every GEMM a BLAS call
        "inductor_cpp": {"options": {"cpp_wrapper": True}},
        "inductor_heap": {"options": {"aot_inductor.allow_stack_allocation": False}},
        "dynamo": dyn,                                             # torch.compile, cpp_wrapper on
        "skip_guards": {**dyn, "skip_guards": True},
        "python_wrapper": {**dyn, "options": base},
        "compiled_dynamic": {**dyn, "dynamic": True},
        "decompose_mm": {**dyn, "options": {**DEFAULT_INDUCTOR_OPTIONS, **decompose}},
        "max_autotune": {**dyn, "options": {**DEFAULT_INDUCTOR_OPTIONS, "max_autotune": True}},
        "reduce_overhead": {**dyn, "mode": "reduce-overhead"},
    }
    if variant not in settings:
        raise ValueError(f"unknown variant {variant!r}; choose from eager, {', '.join(settings)}")
    return FastAgent(g_v=g_v, h=h, config=cfg, **settings[variant])


def control_loop(agent, batch: int, steps: int):
    """Run ``steps`` control-loop steps; returns (wall s/step, cpu s/step, last action)."""
    agent.reset(torch.zeros(batch, 2))
    q = torch.full((batch, 2), 0.3)
    qd = torch.zeros(batch, 2)
    vis = torch.ones(batch, dtype=torch.bool)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        a = agent.step({"q": q, "qd": qd, "v": 100.0 * q, "vd": 100.0 * qd, "visible": vis})
        qd = qd + DT * a                       # trivial plant: the action drives the loop
        q = q + DT * qd
    w1, c1 = time.perf_counter(), time.process_time()
    return (w1 - w0) / steps, (c1 - c0) / steps, a


def timed(fn, repeats):
    rows = [fn() for _ in range(repeats)]
    return statistics.median(r[0] for r in rows), statistics.median(r[1] for r in rows), rows


def load():
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default="eager,compiled",
                    help="comma list: eager, compiled, inductor_blas, inductor_cpp, inductor_heap, dynamo, "
                         "skip_guards, python_wrapper, compiled_dynamic, decompose_mm, "
                         "max_autotune, reduce_overhead")
    ap.add_argument("--sweep-variants", default=None,
                    help="variants for the throughput sweep (default: same as --variants)")
    ap.add_argument("--batches", default="64,1024,4096,16384", help="throughput sweep ('' = none)")
    ap.add_argument("--steps1", type=int, default=400, help="control-loop steps per repeat at batch 1")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    ap.add_argument("--threads1", type=int, default=1, help="torch threads for the batch-1 loop")
    ap.add_argument("--cold", action="store_true",
                    help="disable Inductor's on-disk caches so 'compile s' is a cold compile")
    ap.add_argument("--jvp", default="reverse", choices=("forward", "reverse"))
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    sweep_variants = variants if args.sweep_variants is None else [
        v for v in args.sweep_variants.split(",") if v]
    batches = [int(b) for b in args.batches.split(",") if b]
    threads = args.threads or os.cpu_count()
    if args.cold:
        torch._inductor.config.force_disable_caches = True

    g_v, h = tanh_mlp(2, 2, seed=0), tanh_mlp(6, 2, seed=1)
    cfg = AgentConfig(torque_limit=[5.0, 5.0], jvp=args.jvp)
    q_star = torch.tensor([0.1, -0.1])
    print(f"torch {torch.__version__}, {os.cpu_count()} CPU cores, float32, jvp={args.jvp}, "
          f"batch-1 threads={args.threads1}, sweep threads={threads}, "
          f"{'cold compiles' if args.cold else 'Inductor cache as found'}, load avg {load()}")
    print("models: g_v 2-64-64-2 tanh, h 6-64-64-2 tanh; config: attractor joint goal, direct "
          "Gauss-Newton action, torque limit 5 N m")

    agents, compile_s = {}, {}
    torch.set_num_threads(args.threads1)
    print("\n== batch 1, control loop (observation in, action out, every step) ==")
    print(f"medians of {args.repeats} interleaved repeats of {args.steps1} steps; 'best' = fastest repeat")
    print(f"{'variant':18s} {'compile s':>9s} {'wall us/step':>13s} {'cpu us/step':>12s} {'best us':>9s}")
    for v in variants:
        ag = make_agent(v, g_v, h, cfg)
        ag.reset(torch.zeros(1, 2))
        ag.set_goal(q_star=q_star)
        t0 = time.perf_counter()
        control_loop(ag, 1, 3)                 # first calls: compile (compiled variants)
        compile_s[v] = time.perf_counter() - t0
        agents[v] = ag
    # interleaved repeats (A B C A B C ...): load changes hit every variant alike
    rows = {v: [] for v in variants}
    for _ in range(args.repeats):
        for v in variants:
            rows[v].append(control_loop(agents[v], 1, args.steps1))
    base = None
    for v in variants:
        wall = statistics.median(r[0] for r in rows[v])
        cpu = statistics.median(r[1] for r in rows[v])
        best = min(r[0] for r in rows[v])
        base = base or wall
        print(f"{v:18s} {compile_s[v]:9.1f} {wall * 1e6:13.1f} {cpu * 1e6:12.1f} {best * 1e6:9.1f}  "
              f"x{base / wall:.1f} vs first row", flush=True)
    print(f"load avg {load()}")

    if batches:
        torch.set_num_threads(threads)
        print(f"\n== throughput, {threads} threads (agent-steps/s = batch * steps / wall time) ==")
        print(f"{'variant':18s} {'batch':>6s} {'compile s':>9s} {'ms/step':>9s} {'agent-steps/s':>14s} {'agent-steps/cpu-s':>18s}")
        for B in batches:
            steps = max(5, min(200, int(2e5 // B)))
            for v in sweep_variants:
                ag = agents.get(v) or make_agent(v, g_v, h, cfg)
                agents[v] = ag
                ag.reset(torch.zeros(B, 2))
                ag.set_goal(q_star=q_star)
                t0 = time.perf_counter()
                control_loop(ag, B, 2)         # a new batch shape recompiles (dynamic=False)
                c = time.perf_counter() - t0
                wall, cpu, _ = timed(lambda: control_loop(ag, B, steps), args.repeats)
                print(f"{v:18s} {B:6d} {c:9.1f} {wall * 1e3:9.3f} {B / wall:14.3e} {B / cpu:18.3e}",
                      flush=True)
        print(f"load avg {load()}")


if __name__ == "__main__":
    main()
