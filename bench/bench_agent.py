"""Benchmark one active-inference agent step (belief + action) in a control loop.

Models: 2-layer 64-unit tanh MLPs, ``g_v`` (n -> 2) and ``h`` (3n -> n), float32 (issue 4,
"Benchmark"), for each ``n`` in ``--joints`` (default 2 and 7: the default arm and a Panda); or,
``--h gp``, both ``g_v`` and ``h`` Gaussian processes (:class:`~torch_aif.learners.GPPredictor`,
their support sets filled to ``--gp-support`` points from those same MLPs' values at random
inputs, the paper's other learner), or
``--h inertial``, ``h`` = :class:`~torch_aif.learners.InertialPredictor` (its prior body) of each
arm in ``--robots`` (zoo names or URDF paths; ``g_v`` stays the MLP), or ``--h analytic``, the
arm's own forward dynamics (:class:`~torch_aif.learners.analytic.AnalyticDynamics`). The step is the library's: :class:`ActiveInferenceAgent` (eager, readable path)
and :class:`FastAgent` (the same ``agent_step`` compiled: traced + Inductor by default, or
``torch.compile`` with ``backend="dynamo"``). Default configuration:
joint goal (attractor prior on ``mu2``), direct Gauss-Newton action path, torque limits.

Control loop, every step: observation tensors in (``q, qd`` from a trivial plant
``qd += dt a, q += dt qd``, a fake camera ``v = 100 q[:2], vd = 100 qd[:2]``, ``visible``), action out.

Prints: per-step latency at batch 1 (wall and CPU time, median of interleaved repeats), agent-steps/s at
larger batches, compile time (first call, cold unless the Inductor cache is warm), threads and
load average. The machine is shared: compare rows of one run, not across runs. Variant
``eager_autograd``: the eager agent with ``h``'s own action Jacobian hidden
(:class:`~torch_aif.learners.AutogradJacobian`: ``dh/da`` by autograd, as for a model that does
not know it), against ``eager`` (the model's ``value_and_action_jacobian``, if it has one).
Variant ``eager_autograd_belief``: the eager agent with ``h``'s input VJP hidden
(:class:`~torch_aif.learners.AutogradBeliefGradient`: the belief gradient by autograd through
``h`` inside ``torch.func.grad``, the route before issue 13; ``dh/da`` still the model's), against
``eager`` (``h.value_and_input_vjp``: one evaluation and one closed-form VJP per step).
Suffix ``+implicit`` on any variant: the belief step ``scheme="implicit", predict_jerk=True``
(its Gauss-Newton curvature and ``3n x 3n`` solve per sub-step) in place of the default.

    python bench/bench_agent.py                       # eager vs compiled, batch 1 + sweep
    python bench/bench_agent.py --variants eager,compiled,inductor_blas,dynamo,skip_guards --batches ''
    python bench/bench_agent.py --h mlp,gp --joints 2 --batches ''   # GP models beside the MLPs, batch 1
    python bench/bench_agent.py --h inertial --variants eager,eager_autograd --batches 32 --threads 1 --sweep-all
    python bench/bench_agent.py --h inertial --variants eager,eager_autograd_belief --batches 32 --threads 1 --sweep-all
    python bench/bench_agent.py --h analytic --variants eager,eager+implicit,compiled,compiled+implicit --batches ''
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import torch
from torch import nn

from torch_aif.inference import ActiveInferenceAgent, AgentConfig
from torch_aif.inference.fast import DEFAULT_INDUCTOR_OPTIONS, SCALAR_LOOP_OPTIONS, FastAgent
from torch_aif.learners import AutogradBeliefGradient, AutogradJacobian, InertialPredictor
from torch_aif.learners.analytic import AnalyticDynamics

DT = 1e-3


def tanh_mlp(d_in, d_out, hidden=64, seed=0):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                        nn.Linear(hidden, d_out))
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def gp_like(net: nn.Module, d_in: int, d_out: int, support: int, seed: int = 0):
    """A :class:`GPPredictor` with ``support`` points taken from ``net``'s values at standard
    normal inputs (``var_threshold=0``: every sample is admitted until the set is full)."""
    from torch_aif.learners import GPPredictor
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(support, d_in, generator=gen)
    gp = GPPredictor(d_in, d_out, max_support=support, var_threshold=0.0, warmup=support,
                     refit_first=support)
    with torch.no_grad():
        gp.update(x, net(x))
    if int(gp.n_support) != support:
        raise RuntimeError(f"gp_like: support set holds {int(gp.n_support)} of {support} points")
    return gp


def make_agent(variant: str, g_v, h, cfg: AgentConfig):
    """``eager``: the readable ActiveInferenceAgent. The others are FastAgent (the same
    agent_step, compiled) with different settings; ``compiled`` is FastAgent's default
    (backend="inductor": traced once, whole step fused, called without Dynamo). A variant with
    the suffix ``+implicit`` (``eager+implicit``, ``compiled+implicit``) runs the belief step of
    ``scheme="implicit", predict_jerk=True`` (``updates.belief_update``) instead of the default."""
    if variant.endswith("+implicit"):
        cfg = dataclasses.replace(cfg, scheme="implicit", predict_jerk=True)
        variant = variant[:-len("+implicit")]
    base = {"allow_buffer_reuse": False}       # required by dynamo (see fast.DEFAULT_INDUCTOR_OPTIONS)
    decompose = {"post_grad_fusion_options": {"decompose_mm_pass": {}}}
    if variant == "eager":
        return ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    if variant == "eager_autograd":
        return ActiveInferenceAgent(g_v=g_v, h=AutogradJacobian(h), config=cfg)
    if variant == "eager_autograd_belief":
        return ActiveInferenceAgent(g_v=g_v, h=AutogradBeliefGradient(h), config=cfg)
    dyn = {"backend": "dynamo"}
    settings = {
        "compiled": {},                                            # inductor backend
        "inductor_blas": {"small_gemm_rows": 0},                   # keep every GEMM a BLAS call
        "inductor_scalar": {"options": SCALAR_LOOP_OPTIONS},        # no SIMD vectorisation (fast.py)
        "inductor_cpp": {"options": {"cpp_wrapper": True}},
        "inductor_pywrapper": {"options": {"cpp_wrapper": False}},  # Python driver code
        "inductor_pywrapper_scalar": {"options": {**SCALAR_LOOP_OPTIONS, "cpp_wrapper": False}},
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


def control_loop(agent, batch: int, steps: int, n: int = 2):
    """Run ``steps`` control-loop steps of ``n`` joints; returns (wall s/step, cpu s/step, last action)."""
    agent.reset(torch.zeros(batch, n))
    q = torch.full((batch, n), 0.3)
    qd = torch.zeros(batch, n)
    vis = torch.ones(batch, dtype=torch.bool)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        a = agent.step({"q": q, "qd": qd, "v": 100.0 * q[:, :2], "vd": 100.0 * qd[:, :2], "visible": vis})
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
                    help="comma list: eager, eager_autograd, eager_autograd_belief, compiled, inductor_blas, inductor_cpp, inductor_pywrapper, inductor_pywrapper_scalar, inductor_heap, dynamo, "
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
    ap.add_argument("--joints", default="2,7",
                    help="joint counts n for the batch-1 table (the sweep uses the first; --h mlp)")
    ap.add_argument("--h", default="mlp",
                    help="comma list of models: mlp (g_v, h MLPs), gp (g_v, h GPs), inertial, "
                         "analytic (h of each robot; g_v the MLP); mlp/gp rows per --joints")
    ap.add_argument("--gp-support", type=int, default=500, help="support points of each GP (--h gp)")
    ap.add_argument("--robots", default="tests/assets/arm3dof_skew.urdf,ur5,panda",
                    help="arms for --h inertial / analytic (zoo names or URDF paths), in place of --joints")
    ap.add_argument("--sweep-all", action="store_true",
                    help="run the throughput sweep for every model of the batch-1 table, not the first")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    sweep_variants = variants if args.sweep_variants is None else [
        v for v in args.sweep_variants.split(",") if v]
    batches = [int(b) for b in args.batches.split(",") if b]
    threads = args.threads or os.cpu_count()
    if args.cold:
        torch._inductor.config.force_disable_caches = True

    joints = [int(n) for n in args.joints.split(",") if n]
    kinds = [k for k in args.h.split(",") if k]
    for kind in kinds:
        if kind not in ("mlp", "gp", "inertial", "analytic"):
            raise SystemExit(f"--h: unknown model {kind!r}; choose from mlp, gp, inertial, analytic")
    robots = [r for r in args.robots.split(",") if r]
    # a row per (model, n) for mlp/gp and per (model, robot) for inertial/analytic
    keys = [(kind, x) for kind in kinds for x in (joints if kind in ("mlp", "gp") else robots)]
    arms = {}

    def models(key):
        """``(g_v, h, cfg, q_star, n)`` of a table row, ``key = (model, n or robot)``."""
        kind, x = key
        if kind in ("mlp", "gp"):
            n = x
            h = tanh_mlp(3 * n, n, seed=1)
            g_v = tanh_mlp(n, 2, seed=0)
            if kind == "gp":
                g_v = gp_like(g_v, n, 2, args.gp_support, seed=0)
                h = gp_like(h, 3 * n, n, args.gp_support, seed=1)
        else:
            if x not in arms:
                arms[x] = load_arm(x)
            n = arms[x].n_dof
            h = InertialPredictor(arms[x]) if kind == "inertial" else AnalyticDynamics(arms[x])
            g_v = tanh_mlp(n, 2, seed=0)
        cfg = AgentConfig(torque_limit=[5.0] * n, jvp=args.jvp)
        q_star = torch.tensor([0.1 if j % 2 == 0 else -0.1 for j in range(n)])
        return g_v, h, cfg, q_star, n

    def label(key):
        kind, x = key
        return f"{kind} {x if kind in ('mlp', 'gp') else os.path.splitext(os.path.basename(x))[0]}"

    import sys
    print("$ python bench/bench_agent.py " + " ".join(sys.argv[1:] if argv is None else argv))
    print(f"torch {torch.__version__}, {os.cpu_count()} CPU cores, float32, jvp={args.jvp}, "
          f"batch-1 threads={args.threads1}, sweep threads={threads}, "
          f"{'cold compiles' if args.cold else 'Inductor cache as found'}, load avg {load()}")
    desc = {"mlp": "mlp: g_v n-64-64-2 tanh, h 3n-64-64-n tanh",
            "gp": f"gp: g_v, h GPPredictor (RBF, {args.gp_support} support points each) fit to the mlp's functions",
            "inertial": "inertial: g_v the mlp's, h InertialPredictor (prior body) of the robot",
            "analytic": "analytic: g_v the mlp's, h AnalyticDynamics (the robot's own forward dynamics)"}
    print("models: " + "; ".join(desc[k] for k in kinds))
    print("config: attractor joint goal, direct Gauss-Newton action, torque limit 5 N m")

    agents, compile_s, dims = {}, {}, {}
    torch.set_num_threads(args.threads1)
    print("\n== batch 1, control loop (observation in, action out, every step) ==")
    print(f"medians of {args.repeats} interleaved repeats of {args.steps1} steps; 'best' = fastest repeat")
    print(f"{'variant':21s} {'model':>22s} {'n':>3s} {'compile s':>9s} {'wall us/step':>13s} "
          f"{'cpu us/step':>12s} {'best us':>9s}")
    cells = [(v, k) for k in keys for v in variants]
    goals = {}
    for v, k in cells:
        g_v_n, h_n, cfg_n, q_star_n, n = models(k)
        dims[k], goals[k] = n, q_star_n
        ag = make_agent(v, g_v_n, h_n, cfg_n)
        ag.reset(torch.zeros(1, n))
        ag.set_goal(q_star=q_star_n)
        t0 = time.perf_counter()
        control_loop(ag, 1, 3, n)              # first calls: compile (compiled variants)
        compile_s[v, k] = time.perf_counter() - t0
        agents[v, k] = ag
    # interleaved repeats (A B C A B C ...): load changes hit every cell alike
    rows = {c: [] for c in cells}
    for _ in range(args.repeats):
        for v, k in cells:
            rows[v, k].append(control_loop(agents[v, k], 1, args.steps1, dims[k]))
    walls = {}
    for v, k in cells:
        wall = statistics.median(r[0] for r in rows[v, k])
        cpu = statistics.median(r[1] for r in rows[v, k])
        best = min(r[0] for r in rows[v, k])
        walls[v, k] = wall
        base = walls[variants[0], k]
        ratio = f"x{base / wall:.2f} vs {variants[0]}"
        if k != keys[0] and (v, keys[0]) in walls:
            ratio += f", {wall / walls[v, keys[0]]:.2f}x its {label(keys[0])} time"
        print(f"{v:21s} {label(k):>22s} {dims[k]:3d} {compile_s[v, k]:9.1f} {wall * 1e6:13.1f} "
              f"{cpu * 1e6:12.1f} {best * 1e6:9.1f}  {ratio}", flush=True)
    print(f"load avg {load()}")

    if batches:
        torch.set_num_threads(threads)
        print(f"\n== throughput, {threads} threads (agent-steps/s = batch * steps / wall time) ==")
        print(f"{'variant':21s} {'model':>22s} {'batch':>6s} {'compile s':>9s} {'ms/step':>9s} "
              f"{'agent-steps/s':>14s} {'agent-steps/cpu-s':>18s}")
        for k in (keys if args.sweep_all else keys[:1]):
            n = dims[k]
            for B in batches:
                steps = max(5, min(200, int(2e5 // B)))
                walls = {}
                for v in sweep_variants:
                    if (v, k) not in agents:
                        g_v_n, h_n, cfg_n, _, _ = models(k)
                        agents[v, k] = make_agent(v, g_v_n, h_n, cfg_n)
                    ag = agents[v, k]
                    ag.reset(torch.zeros(B, n))
                    ag.set_goal(q_star=goals[k])
                    t0 = time.perf_counter()
                    control_loop(ag, B, 2, n)  # a new batch shape recompiles (dynamic=False)
                    c = time.perf_counter() - t0
                    wall, cpu, _ = timed(lambda: control_loop(ag, B, steps, n), args.repeats)
                    walls[v] = wall
                    ratio = f"x{walls[sweep_variants[0]] / wall:.2f} vs {sweep_variants[0]}"
                    print(f"{v:21s} {label(k):>22s} {B:6d} {c:9.1f} {wall * 1e3:9.3f} {B / wall:14.3e} "
                          f"{B / cpu:18.3e}  {ratio}", flush=True)
        print(f"load avg {load()}")


def load_arm(name: str, dtype=torch.float32):
    """A zoo robot (``torch_aif.robot.zoo_names()``) or a URDF path, as an :class:`Arm`."""
    import warnings
    from torch_aif.robot import Arm, load_zoo_arm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # URDF items the parser ignores
        if name.endswith(".urdf"):
            return Arm.from_urdf(name, dtype=dtype)
        return load_zoo_arm(name, dtype=dtype)


if __name__ == "__main__":
    main()
