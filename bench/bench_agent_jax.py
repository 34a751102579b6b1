"""The benchmark agent step of ``bench/bench_agent.py`` re-implemented in JAX, checked and timed
against the library's torch step in the same process.

What is replicated: one call of ``torch_aif.inference.agent.agent_step`` for the configuration of
``bench_agent.py`` (``AgentConfig(torque_limit=[5, 5], jvp="reverse")``, every other field its
default; joint goal ``q* = (0.1, -0.1)``), i.e.

1. clean the sample (non-finite rows / ``visible=False`` masked out, ``as_sensor_sample``);
2. belief update, ``scheme="predict_correct"``, ``n_iter=1``: shift ``mu~ <- mu~ + dt D mu~``,
   then ``mu~ <- mu~ - dt K dF/dmu~`` with ``F`` = encoder + encoder-velocity + optical-flow
   (``J_gv(mu) mu1`` by ``jax.jvp``) + camera + dynamics (``h(a, mu, mu1)``) + attractor joint
   goal terms, ``dF/dmu~`` by ``jax.grad``;
3. direct Gauss-Newton action through ``h``: ``dh/da`` by reverse mode (``jax.vjp`` with the
   basis cotangents under ``jax.vmap``, i.e. ``jax.jacrev``), damped normal equations solved by
   the same unrolled 2x2 Cholesky as ``linalg.spd_solve``, ``a += dt gn_gain delta``;
4. torque saturation (clamp = anti-windup), divergence flag (``F`` non-finite or ``> f_max`` or a
   non-finite belief/action), flagged arms frozen.

Same MLP weights (copied from the torch modules), same precisions (read from
``Precisions.values``, i.e. ``exp(log p)`` as the library stores them).

Two ways to batch the JAX step, both jitted: ``vmap`` (the step written for one arm, shapes
``(n,)``, mapped with ``jax.vmap``) and ``batched`` (the same code on ``(B, n)`` arrays, ``grad``
of ``F.sum()``), both timed. The batch-1 loop is timed as ``bench_agent.control_loop`` does it
(plant and camera as separate array ops, here op-by-op ``jnp``, ~25-35 us per op dispatch on
this machine) and, for reference, with the plant in one jitted call (``jit plant``) and with step
+ plant in one jitted call (``fused``). The parameters are arguments of the jitted step (as they
are graph inputs of FastAgent), not baked-in constants.

    python bench/bench_agent_jax.py --check      # float64: torch eager agent vs JAX, 20 steps
    python bench/bench_agent_jax.py              # float32 timing (runs the two parts below)
    python bench/bench_agent_jax.py --part b1    # batch-1 control loop only (1 thread each)
    python bench/bench_agent_jax.py --part tput  # throughput at --batches only (2 threads)

Threads: the batch-1 part runs with ``torch.set_num_threads(1)`` and
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` (set before jax is imported; the
``intra_op_parallelism_threads=1`` often quoted with it is a TensorFlow option, not an XLA flag:
jaxlib 0.10 aborts on ``--intra_op_parallelism_threads``); the throughput part runs with
``torch.set_num_threads(2)`` and XLA's defaults. XLA reads its flags once per process, so the
timing mode runs each part in its own subprocess; inside a part torch and JAX share the process
and their repeats are interleaved (A B A B ...). Not a project dependency: without jax the script
says so and exits 0.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import time

B1_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="float64 numerical check, no timing")
    ap.add_argument("--check-steps", type=int, default=20)
    ap.add_argument("--part", choices=("b1", "tput"), default=None,
                    help="run one timing part in this process (default: both, as subprocesses)")
    ap.add_argument("--steps1", type=int, default=400, help="control-loop steps per repeat, batch 1")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--batches", default="1024,4096")
    ap.add_argument("--threads", type=int, default=2, help="torch threads for the throughput part")
    return ap.parse_args(argv)


ARGS = parse() if __name__ == "__main__" else None
if ARGS is not None and ARGS.part == "b1":
    # must precede the first import of jax (XLA reads XLA_FLAGS when its CPU client starts)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + B1_XLA_FLAGS).strip()

if importlib.util.find_spec("jax") is None:
    print("bench_agent_jax: jax is not installed (not a project dependency); "
          "pip install 'jax[cpu]' to run this benchmark. Skipping.")
    sys.exit(0)
try:
    import jax
    if ARGS is not None and ARGS.check:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import jaxlib
except Exception as exc:  # broken install: same policy as a missing one
    print(f"bench_agent_jax: jax is not importable ({type(exc).__name__}: {exc}). Skipping.")
    sys.exit(0)

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_agent import DT, control_loop, make_agent, tanh_mlp  # noqa: E402

from torch_aif.inference import ActiveInferenceAgent, AgentConfig  # noqa: E402

N = 2
Q_STAR = (0.1, -0.1)


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# ---------------------------------------------------------------------------------------------
# the JAX step
# ---------------------------------------------------------------------------------------------
def mlp_params(net, dtype):
    """``nn.Sequential(Linear, Tanh, ...)`` -> tuple of ``(W (out, in), b (out,))`` jnp arrays."""
    return tuple((jnp.asarray(m.weight.detach().double().numpy(), dtype),
                  jnp.asarray(m.bias.detach().double().numpy(), dtype))
                 for m in net if isinstance(m, torch.nn.Linear))


def mlp(layers, x):
    for i, (W, b) in enumerate(layers):
        x = x @ W.T + b
        if i < len(layers) - 1:
            x = jnp.tanh(x)
    return x


def spd_solve(A, b):
    """``linalg.spd_solve`` for small static ``n``: the library's own unrolled Cholesky on JAX arrays."""
    from torch_aif.inference.linalg import unrolled_spd_solve
    return unrolled_spd_solve(A, b, jnp.sqrt, lambda xs: jnp.stack(xs, axis=-1))


def make_jax_step(cfg: AgentConfig, prec: dict):
    """Pure ``step(params, q_star, limit, state, q, qd, v, vd, visible) -> (state, F)``.

    Written on ``(..., n)`` arrays: called on ``(n,)`` it is the per-arm step (for ``jax.vmap``),
    on ``(B, n)`` the batched one. ``state = (mu, mu1, mu2, a, diverged)``. ``prec``: Python
    floats (weakly typed: they take the arrays' dtype, as the torch precisions are cast to it).
    """
    dt, k0, k1, k2 = cfg.dt, cfg.k0, cfg.k1, cfg.k2
    P = prec
    goal_p, kp, kd = cfg.goal_precision, cfg.goal_kp, cfg.goal_kd

    def clean(x, valid=None):
        ok = jnp.all(jnp.isfinite(x), -1)
        if valid is not None:
            ok = ok & valid
        return jnp.where(ok[..., None], x, jnp.zeros_like(x)), ok

    def gauss(err, p, mask=None):
        e = 0.5 * jnp.sum(p * err * err, -1)
        return e if mask is None else jnp.where(mask, e, jnp.zeros_like(e))

    def free_energy(b, a, s, params, q_star):
        mu, mu1, mu2 = b
        q, qd, v, vd, m_q, m_qd, m_v, m_vd = s
        g_v = lambda x: mlp(params[0], x)                          # noqa: E731
        v_pred, vd_pred = jax.jvp(g_v, (mu,), (mu1,))               # g_v(mu), J_gv(mu) mu1
        h_pred = mlp(params[1], jnp.concatenate([a, mu, mu1], -1))
        e_goal = mu2 - (kp * (q_star - mu) - kd * mu1)             # attractor joint goal
        F = jnp.zeros(mu.shape[:-1], mu.dtype)                     # same order as the library
        F = F + gauss(q - mu, P["q"], m_q)
        F = F + gauss(qd - mu1, P["qd"], m_qd)
        F = F + gauss(vd - vd_pred, P["vd"], m_vd)
        F = F + gauss(v - v_pred, P["v"], m_v)
        F = F + gauss(mu2 - h_pred, P["h"])
        F = F + 0.5 * goal_p * jnp.sum(e_goal * e_goal, -1)
        return F

    def step(params, q_star, limit, state, q, qd, v, vd, visible):
        mu, mu1, mu2, a, diverged = state
        q, m_q = clean(q)
        qd, m_qd = clean(qd)
        v, m_v = clean(v, visible)
        vd, m_vd = clean(vd, visible)
        s = (q, qd, v, vd, m_q, m_qd, m_v, m_vd)
        # 1. perception: predict (shift along the generalized motion), then correct (grad F)
        b = (mu + dt * mu1, mu1 + dt * mu2, mu2)

        def total(b):
            F = free_energy(b, a, s, params, q_star)
            return jnp.sum(F), F

        g, F = jax.grad(total, has_aux=True)(b)
        nmu = b[0] - dt * k0 * g[0]
        nmu1 = b[1] - dt * k1 * g[1]
        nmu2 = b[2] - dt * k2 * g[2]
        # 2. action: damped Gauss-Newton step through h, dh/da by reverse mode (jacrev)
        h_val, vjp = jax.vjp(lambda u: mlp(params[1], jnp.concatenate([u, nmu, nmu1], -1)), a)
        eye = jnp.eye(N, dtype=a.dtype)
        cot = jnp.broadcast_to(eye.reshape(N, *([1] * (a.ndim - 1)), N), (N, *a.shape))
        J = jnp.moveaxis(jax.vmap(vjp)(cot)[0], 0, -2)             # (..., n, n) = dh_i / da_k
        r = P["h"] * (nmu2 - h_val)
        dF_da = -jnp.einsum("...ik,...i->...k", J, r)
        JtJ = jnp.einsum("...ik,...il->...kl", J, J)
        lam = cfg.gn_damping * jnp.trace(JtJ, axis1=-2, axis2=-1) / N + 1e-12
        delta = spd_solve(JtJ + lam[..., None, None] * eye, -dF_da)
        a_new = a + cfg.dt * cfg.gn_gain * delta
        a_new = jnp.maximum(jnp.minimum(a_new, limit), -limit)     # saturation = anti-windup
        # 3. divergence flag; flagged arms keep their last state
        finite = jnp.all(jnp.isfinite(nmu) & jnp.isfinite(nmu1) & jnp.isfinite(nmu2)
                         & jnp.isfinite(a_new), -1)
        bad = ~jnp.isfinite(F) | (F > cfg.f_max) | ~finite
        diverged = diverged | bad
        keep = diverged[..., None]
        new = (jnp.where(keep, mu, nmu), jnp.where(keep, mu1, nmu1), jnp.where(keep, mu2, nmu2),
               jnp.where(keep, a, a_new), diverged)
        return new, F

    return step


class JaxAgent:
    """The JAX step jitted, with the torch agent's weights, precisions, goal and limit."""

    def __init__(self, g_v, h, cfg, prec, batching: str, dtype):
        step = make_jax_step(cfg, prec)
        if batching == "vmap":
            step = jax.vmap(step, in_axes=(None, None, None, 0, 0, 0, 0, 0, 0))
        elif batching != "batched":
            raise ValueError(batching)
        self.step = jax.jit(step)
        self.params = (mlp_params(g_v, dtype), mlp_params(h, dtype))
        self.q_star = jnp.asarray(Q_STAR, dtype)
        self.limit = jnp.asarray(cfg.torque_limit, dtype)
        self.dtype = dtype
        # loop variants: the plant in one jit call, and plant + step in one jit call
        self.plant = jax.jit(_plant)

        def fused(params, q_star, limit, state, q, qd, vis):
            state, F = step(params, q_star, limit, state, q, qd, 100.0 * q, 100.0 * qd, vis)
            qd = qd + DT * state[3]
            return state, q + DT * qd, qd

        self.fused = jax.jit(fused)

    def init(self, mu0):
        z = jnp.zeros_like(mu0)
        return (mu0, z, z, z, jnp.zeros(mu0.shape[:-1], bool))

    def __call__(self, state, q, qd, v, vd, visible):
        return self.step(self.params, self.q_star, self.limit, state, q, qd, v, vd, visible)


def _plant(a, q, qd):
    qd = qd + DT * a
    q = q + DT * qd
    return q, qd, 100.0 * q, 100.0 * qd


def precision_floats(agent):
    """The torch agent's precisions as Python floats (float64 values of ``exp(log p)``)."""
    return {k: float(v) for k, v in agent.precisions.values(torch.zeros((), dtype=torch.float64)).items()}


# ---------------------------------------------------------------------------------------------
# --check
# ---------------------------------------------------------------------------------------------
def observation_streams(B, steps, seed=0):
    """Random-ish observations (float64 numpy): q, qd, v ~ 100 q + noise, vd, visible; a NaN
    row in v, an inf in qd, invisible frames, and a huge q on arm B-1 at step 15 (F > f_max:
    that arm must be flagged and frozen)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(steps):
        q = rng.normal(0.0, 0.5, (B, N))
        qd = rng.normal(0.0, 2.0, (B, N))
        v = 100.0 * q + rng.normal(0.0, 3.0, (B, 2))
        vd = rng.normal(0.0, 50.0, (B, 2))
        vis = rng.random(B) > 0.3
        if t == 4:
            v[0, 1] = np.nan
        if t == 7:
            qd[1, 0] = np.inf
        if t == 15:
            q[B - 1] = 1e6
        out.append((q, qd, v, vd, vis))
    return out


def run_check(args):
    dtype = jnp.float64
    cfg = AgentConfig(torque_limit=[5.0, 5.0], jvp="reverse")
    g_v, h = tanh_mlp(2, 2, seed=0).double(), tanh_mlp(6, 2, seed=1).double()
    print(f"jax {jax.__version__} (jaxlib {jaxlib.__version__}), torch {torch.__version__}, "
          f"float64, load avg {load()}")
    print("check: torch ActiveInferenceAgent (eager) vs JAX step, same initial state and "
          "observations; max |torch - jax| over the batch per step")
    worst = 0.0
    cases = [("control loop, B=1", 1, "loop"), ("control loop, B=3", 3, "loop"),
             ("control loop near the goal (unsaturated), B=3", 3, "near"),
             ("random obs, B=3", 3, "random")]
    for batching in ("vmap", "batched"):
        for label, B, kind in cases:
            ag = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
            mu0 = torch.zeros(B, N, dtype=torch.float64)
            if kind == "near":
                mu0 = torch.tensor(Q_STAR, dtype=torch.float64) + 0.002 * torch.arange(
                    B * N, dtype=torch.float64).reshape(B, N)
            elif B > 1:
                mu0 = torch.linspace(-0.2, 0.3, B * N, dtype=torch.float64).reshape(B, N)
            ag.reset(mu0)
            ag.set_goal(q_star=torch.tensor(Q_STAR))
            jx = JaxAgent(g_v, h, cfg, precision_floats(ag), batching, dtype)
            # the goal as the torch agent holds it: torch.tensor(Q_STAR) is float32, cast to
            # float64 by set_goal, so q* = 0.1f (0.10000000149...), not the float64 0.1
            jx.q_star = jnp.asarray(ag.goals[0].target.numpy())
            state = jx.init(jnp.asarray(mu0.numpy()))
            print(f"\n[{batching}] {label}")
            print(f"{'step':>4s} {'|da|':>9s} {'|dmu|':>9s} {'|dmu1|':>9s} {'|dmu2|':>9s} "
                  f"{'|dF|/|F|':>9s} {'max|a|':>7s} {'#|a|<5':>6s} {'max|mu2|':>9s} div")
            if kind == "near":
                q = mu0.clone()
                qd = torch.zeros(B, N, dtype=torch.float64)
                stream = None
            elif kind == "loop":
                q = torch.full((B, N), 0.3, dtype=torch.float64) + 0.05 * torch.arange(B)[:, None]
                qd = torch.zeros(B, N, dtype=torch.float64)
                stream = None
            else:
                stream = observation_streams(B, args.check_steps)
            case_worst = 0.0
            for t in range(args.check_steps):
                if stream is None:
                    obs = (q.numpy(), qd.numpy(), 100.0 * q.numpy(), 100.0 * qd.numpy(),
                           np.ones(B, bool))
                else:
                    obs = stream[t]
                tq = [torch.from_numpy(np.array(x)) for x in obs]
                a_t = ag.step({"q": tq[0], "qd": tq[1], "v": tq[2], "vd": tq[3], "visible": tq[4]})
                state, F_j = jx(state, *(jnp.asarray(x) for x in obs))
                st = ag.state
                pairs = ((st.a, state[3]), (st.mu, state[0]), (st.mu1, state[1]), (st.mu2, state[2]))
                d = [float(np.max(np.abs(x.numpy() - np.asarray(y)))) for x, y in pairs]
                F_t = ag.free_energy["total"].numpy()
                dF = float(np.max(np.abs(F_t - np.asarray(F_j)) / np.maximum(np.abs(F_t), 1e-300)))
                same_div = bool(np.array_equal(st.diverged.numpy(), np.asarray(state[4])))
                print(f"{t:4d} {d[0]:9.2e} {d[1]:9.2e} {d[2]:9.2e} {d[3]:9.2e} {dF:9.2e} "
                      f"{float(st.a.abs().max()):7.3f} {int((st.a.abs() < 5.0).sum()):6d} "
                      f"{float(st.mu2.abs().max()):9.3g} "
                      f"{'same' if same_div else 'DIFFERENT'} {st.diverged.int().tolist()}")
                if not same_div:
                    case_worst = float("inf")
                case_worst = max(case_worst, *d)
                if stream is None:           # trivial plant driven by the torch agent's action
                    qd = qd + DT * a_t
                    q = q + DT * qd
            print(f"max over steps: {case_worst:.2e}")
            worst = max(worst, case_worst)
    tol = 1e-8
    print(f"\nCHECK {'PASSED' if worst <= tol else 'FAILED'}: max abs difference of a, mu, mu1, "
          f"mu2 over all cases {worst:.2e} (tolerance {tol:g})")
    return 0 if worst <= tol else 1


# ---------------------------------------------------------------------------------------------
# timing
# ---------------------------------------------------------------------------------------------
def jax_loop(jx: JaxAgent, batch: int, steps: int, plant: str):
    """``bench_agent.control_loop`` in JAX: observation in, action out (blocked on) every step.

    ``plant="eager"``: plant and camera as op-by-op jnp (4 dispatches, as the torch loop does in
    torch); ``"jit"``: plant + camera in one jitted call; ``"fused"``: step + plant + camera in
    one jitted call per loop iteration.
    """
    f32 = jx.dtype
    state = jx.init(jnp.zeros((batch, N), f32))
    q = jnp.full((batch, N), 0.3, f32)
    qd = jnp.zeros((batch, N), f32)
    vis = jnp.ones((batch,), bool)
    w0, c0 = time.perf_counter(), time.process_time()
    if plant == "eager":
        for _ in range(steps):
            state, F = jx(state, q, qd, 100.0 * q, 100.0 * qd, vis)
            a = state[3].block_until_ready()
            qd = qd + DT * a
            q = q + DT * qd
    elif plant == "jit":
        v, vd = 100.0 * q, 100.0 * qd
        for _ in range(steps):
            state, F = jx(state, q, qd, v, vd, vis)
            a = state[3].block_until_ready()
            q, qd, v, vd = jx.plant(a, q, qd)
    else:
        p, g, lim, fused = jx.params, jx.q_star, jx.limit, jx.fused
        for _ in range(steps):
            state, q, qd = fused(p, g, lim, state, q, qd, vis)
            a = state[3].block_until_ready()
    q.block_until_ready()
    w1, c1 = time.perf_counter(), time.process_time()
    jx.last = state
    return (w1 - w0) / steps, (c1 - c0) / steps, np.asarray(a)


def setup(B):
    cfg = AgentConfig(torque_limit=[5.0, 5.0], jvp="reverse")
    g_v, h = tanh_mlp(2, 2, seed=0), tanh_mlp(6, 2, seed=1)
    fast = make_agent("compiled", g_v, h, cfg)            # FastAgent(g_v, h, cfg), defaults
    fast.reset(torch.zeros(B, 2))
    fast.set_goal(q_star=torch.tensor(Q_STAR))
    prec = precision_floats(fast)
    jaxes = {b: JaxAgent(g_v, h, cfg, prec, b, jnp.float32) for b in ("vmap", "batched")}
    return fast, jaxes


def header(part, threads):
    print(f"jax {jax.__version__} (jaxlib {jaxlib.__version__}, {jax.devices()[0].platform}), "
          f"torch {torch.__version__}, {os.cpu_count()} CPU cores, float32, part {part}: "
          f"torch threads {threads}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, "
          f"load avg {load()}")


def run_b1(args):
    torch.set_num_threads(1)
    header("b1", 1)
    fast, jaxes = setup(1)
    variants = {
        "torch FastAgent": lambda s: control_loop(fast, 1, s),
        "jax vmap": lambda s: jax_loop(jaxes["vmap"], 1, s, "eager"),
        "jax batched": lambda s: jax_loop(jaxes["batched"], 1, s, "eager"),
        "jax vmap, jit plant": lambda s: jax_loop(jaxes["vmap"], 1, s, "jit"),
        "jax vmap, fused": lambda s: jax_loop(jaxes["vmap"], 1, s, "fused"),
    }
    compile_s = {}
    for k, fn in variants.items():
        t0 = time.perf_counter()
        fn(3)                                 # first calls: trace + compile
        compile_s[k] = time.perf_counter() - t0
    # float32 agreement after 50 loop steps (sanity only; the float64 check is --check). The
    # action is saturated at +-5 in this loop, so compare the belief too.
    control_loop(fast, 1, 50)
    jx = jaxes["vmap"]
    jax_loop(jx, 1, 50, "eager")
    print(f"float32 sanity after 50 loop steps: torch mu {fast.state.mu.numpy().ravel()} "
          f"mu2 {fast.state.mu2.numpy().ravel()}; jax mu {np.asarray(jx.last[0]).ravel()} "
          f"mu2 {np.asarray(jx.last[2]).ravel()}")
    rows = {k: [] for k in variants}
    for _ in range(args.repeats):             # interleaved: A B C ... A B C ...
        for k, fn in variants.items():
            rows[k].append(fn(args.steps1))
    print(f"\n== batch 1 control loop: {args.repeats} interleaved repeats x {args.steps1} steps "
          f"(observation in, action out, plant + camera each step) ==")
    print(f"{'variant':22s} {'compile s':>9s} {'median us':>10s} {'best us':>8s} {'cpu us':>7s} "
          f"{'median/torch':>12s}")
    base = statistics.median(r[0] for r in rows["torch FastAgent"])
    for k in variants:
        wall = statistics.median(r[0] for r in rows[k])
        best = min(r[0] for r in rows[k])
        cpu = statistics.median(r[1] for r in rows[k])
        print(f"{k:22s} {compile_s[k]:9.2f} {wall * 1e6:10.1f} {best * 1e6:8.1f} {cpu * 1e6:7.1f} "
              f"{wall / base:12.2f}")
    print(f"load avg {load()}")


def run_tput(args):
    torch.set_num_threads(args.threads)
    header("tput", args.threads)
    batches = [int(b) for b in args.batches.split(",") if b]
    print(f"\n== throughput: agent-steps/s = batch * steps / wall time; median (best) of "
          f"{args.repeats} interleaved repeats; same control loop ==")
    print(f"{'variant':16s} {'batch':>6s} {'steps':>5s} {'compile s':>9s} {'ms/step':>8s} "
          f"{'agent-steps/s':>13s} {'best':>10s} {'cpu/wall':>8s} {'vs torch':>8s}")
    for B in batches:
        steps = max(5, min(200, int(2e5 // B)))
        fast, jaxes = setup(B)
        variants = {
            "torch FastAgent": lambda s: control_loop(fast, B, s),
            "jax vmap": lambda s: jax_loop(jaxes["vmap"], B, s, "eager"),
            "jax batched": lambda s: jax_loop(jaxes["batched"], B, s, "eager"),
        }
        compile_s = {}
        for k, fn in variants.items():
            t0 = time.perf_counter()
            fn(2)
            compile_s[k] = time.perf_counter() - t0
        rows = {k: [] for k in variants}
        for _ in range(args.repeats):
            for k, fn in variants.items():
                rows[k].append(fn(steps))
        base = B / statistics.median(r[0] for r in rows["torch FastAgent"])
        for k in variants:
            wall = statistics.median(r[0] for r in rows[k])
            best = min(r[0] for r in rows[k])
            ratio = statistics.median(r[1] / r[0] for r in rows[k])
            print(f"{k:16s} {B:6d} {steps:5d} {compile_s[k]:9.2f} {wall * 1e3:8.3f} "
                  f"{B / wall:13.3e} {B / best:10.3e} {ratio:8.2f} {B / wall / base:8.2f}",
                  flush=True)
    print(f"load avg {load()}")


def main(args):
    if args.check:
        return run_check(args)
    if args.part == "b1":
        return run_b1(args) or 0
    if args.part == "tput":
        return run_tput(args) or 0
    rc = 0
    for part in ("b1", "tput"):
        cmd = [sys.executable, os.path.abspath(__file__), "--part", part, "--repeats",
               str(args.repeats), "--steps1", str(args.steps1), "--batches", args.batches,
               "--threads", str(args.threads)]
        sys.stdout.flush()
        rc = rc or subprocess.call(cmd)
        print()
    return rc


if __name__ == "__main__":
    sys.exit(main(ARGS))
