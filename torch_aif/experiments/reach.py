"""``reach``: the paper's Fig. 6, active inference to a joint goal or an image goal.

One goal (``goal.q`` or ``goal.v``) and/or ``goal.n_random`` random reachable goals, all run at
once as a batch of arms (arm ``i`` gets goal ``i``; the joint goal ``goal.q`` (null: the robot's
home goal, ``home_goal``) is arm 0, then the random ones; for image goals ``n_random > 0`` replaces ``goal.v``). Random joint goals are uniform in the joint limits
shrunk by ``goal.margin``; random image goals are the true pixel images of such joint goals
(resampled until visible), so every goal is reachable. Success: after ``duration`` s the joint
error ``|q - q*|`` (Euclidean, rad) is below ``goal.tolerance`` (default 0.01 rad), or for image
goals the pixel error ``|v - v*|`` (true projection) is below it (default 2 px).

Infeasible joint goals: a joint goal ``q*`` whose static holding torque ``G(q*)`` (gravity, the
inverse dynamics at ``qd = qdd = 0``) exceeds the torque limit the run applies on some joint
(:func:`effective_torque_limit`: the agent's ``torque_limit`` and the simulator's effort clamp,
whichever is lower) cannot be held by any controller; such goals are counted as
``joint_infeasible`` (indices in ``joint_infeasible_goals``) and ``joint_success_feasible`` is the
success fraction among the others. ``success_fraction`` / ``n_success`` still count every goal.
"""
from __future__ import annotations

import math

import torch

from . import figures
from .build import agent_state, body_extras, build_agent, build_arm, build_sim, load_agent_state, resolve_agent_backend, torch_dtype
from .config import ConfigError
from .learn import make_online_h, obtain_models
from .loop import StepLoop
from .perceive import _Obs, _obs_dict, belief_scalars, record_belief
from .runs import Recorder, Run


def goal_box(arm, margin: float, margin_fraction: float = 0.0):
    """Joint-goal sampling box ``(lo, hi)`` (n,): the limits shrunk per joint by
    ``max(margin, margin_fraction * (upper - lower))`` (infinite limits count as +-pi/2); a joint
    whose range is too small for that gets its mid-range."""
    lo = torch.where(torch.isfinite(arm.q_lower), arm.q_lower, arm.q_lower.new_tensor(-math.pi / 2))
    hi = torch.where(torch.isfinite(arm.q_upper), arm.q_upper, arm.q_upper.new_tensor(math.pi / 2))
    m = torch.clamp(margin_fraction * (hi - lo), min=margin)
    lo2, hi2 = lo + m, hi - m
    bad = lo2 >= hi2
    mid = 0.5 * (lo + hi)
    return torch.where(bad, mid, lo2), torch.where(bad, mid, hi2)


def home_posture(arm, margin_fraction: float = 0.1):
    """The start posture of reach / adapt runs, (n,): ``q = 0`` clamped into the goal box
    (``goal_box(arm, 0, margin_fraction)``), so no arm starts on a joint stop (the Panda's elbow
    range is [-3.07, -0.07]: zero lies outside it). On the default arm: ``q = 0``."""
    lo, hi = goal_box(arm, 0.0, margin_fraction)
    return torch.minimum(torch.maximum(torch.zeros_like(lo), lo), hi)


def home_goal(arm, margin_fraction: float = 0.1):
    """The default joint goal, (n,): the home posture plus ``+0.1, -0.1, +0.1, ...`` rad, clamped
    into the goal box. On the default arm this is the paper's Fig. 6 goal ``[0.1, -0.1]``."""
    lo, hi = goal_box(arm, 0.0, margin_fraction)
    step = torch.tensor([0.1 if j % 2 == 0 else -0.1 for j in range(arm.n_dof)], dtype=torch.float64).to(lo)
    return torch.minimum(torch.maximum(home_posture(arm, margin_fraction) + step, lo), hi)


def random_joint_goals(arm, n_goals: int, margin: float, gen: torch.Generator, margin_fraction: float = 0.0):
    """``(n_goals, n)`` joint goals uniform in ``goal_box(arm, margin, margin_fraction)``."""
    lo, hi = goal_box(arm, margin, margin_fraction)
    u = torch.rand((n_goals, arm.n_dof), generator=gen, dtype=torch.float64).to(lo)
    return lo + (hi - lo) * u


def random_image_goals(arm, camera, n_goals: int, margin: float, gen: torch.Generator, tries: int = 50,
                       margin_fraction: float = 0.0):
    """``(v_star (N, 2), q_star (N, n))``: images of random joint goals that the camera sees."""
    out_v, out_q = [], []
    for _ in range(tries):
        q = random_joint_goals(arm, 4 * n_goals, margin, gen, margin_fraction)
        v, vis = camera.ee_pixels(arm, q)
        out_v.append(v[vis]), out_q.append(q[vis])
        if sum(x.shape[0] for x in out_v) >= n_goals:
            break
    v, q = torch.cat(out_v)[:n_goals], torch.cat(out_q)[:n_goals]
    if v.shape[0] < n_goals:
        raise ConfigError(f"goal.n_random: only {v.shape[0]} of {n_goals} random joint goals are visible to the camera")
    return v, q


#: Fraction of a joint's torque limit that may go to holding the goal posture against gravity
#: before the goal counts as infeasible: 1.0 = exactly the physical criterion
#: ``|G_i(q*)| > limit_i`` (no controller can hold the arm there). Kept at 1 so that a goal is
#: only reported infeasible when it is provably so, never for being merely hard.
HOLD_LIMIT_FRACTION = 1.0


def effective_torque_limit(arm, agent_limit=None, sim_limit=None):
    """The torque limit (n,) float64 a run applies: elementwise min of the agent's
    ``torque_limit`` (None = none) and the simulator's clamp (``sim_limit``; None = the URDF
    ``effort_limit``, as :class:`~torch_aif.sim.Simulator` defaults to); inf = unlimited."""
    n = arm.n_dof
    lim = (arm.effort_limit if sim_limit is None else torch.as_tensor(sim_limit)).detach().cpu().double()
    lim = lim.expand(n).clone()
    if agent_limit is not None:
        a = torch.as_tensor(agent_limit, dtype=torch.float64).detach().cpu().expand(n)
        lim = torch.minimum(lim, a)
    return lim


def joint_goal_feasibility(arm, q_star, limit, fraction: float = HOLD_LIMIT_FRACTION) -> dict:
    """Can each joint goal be held at rest within the torque limit?

    Args:
        arm: the run's :class:`~torch_aif.robot.Arm` (with any payload attached).
        q_star: (B, n) joint goals.
        limit: (n,) torque limit [N m] (inf = unlimited), e.g. :func:`effective_torque_limit`.
        fraction: a goal is infeasible when ``|G_i(q*)| > fraction * limit_i`` for some joint
            ``i`` (default :data:`HOLD_LIMIT_FRACTION`).

    Returns a dict: ``hold_torque`` (B, n) ``G(q*)`` in float64, ``ratio`` (B,) the largest
    ``|G_i(q*)| / limit_i`` over the joints (0 for unlimited joints), ``infeasible`` (B,) bool.
    """
    q = torch.as_tensor(q_star)
    with torch.no_grad():
        G = arm.gravity_torques(q.to(arm.q_lower)).detach().cpu().double()
    lim = torch.as_tensor(limit, dtype=torch.float64).cpu().expand(G.shape[-1])
    safe = torch.where(torch.isfinite(lim) & (lim > 0), lim, torch.ones_like(lim))
    ratio = torch.where(torch.isfinite(lim), G.abs() / safe, torch.zeros_like(G))
    infeasible = (G.abs() > fraction * lim).any(-1)
    return {"hold_torque": G, "ratio": ratio.max(-1).values, "infeasible": infeasible}


def make_goals(cfg, arm, camera):
    """``(kind, q_star (B, n) or None, v_star (B, 2) or None)`` for the run's batch."""
    g = cfg.goal
    g.check_robot("goal.", arm.n_dof)
    gen = torch.Generator().manual_seed(int(cfg.seed) + 77)
    dtype = arm.q_lower.dtype
    if g.kind == "joint":
        # the given goal (null: the home goal) first, then the random ones
        if g.q is not None:
            q = torch.tensor([g.q], dtype=dtype)
            lo, hi = arm.q_lower, arm.q_upper
            if bool(((q < lo) | (q > hi)).any()):
                raise ConfigError(f"goal.q: {list(g.q)} is outside the joint limits "
                                  f"[{lo.tolist()}, {hi.tolist()}]")
        else:
            q = home_goal(arm, g.margin_fraction)[None].to(dtype)
        qs = [q]
        if g.n_random:
            qs.append(random_joint_goals(arm, g.n_random, g.margin, gen, g.margin_fraction))
        return "joint", torch.cat(qs), None
    if g.n_random:
        v, q = random_image_goals(arm, camera, g.n_random, g.margin, gen, margin_fraction=g.margin_fraction)
        return "image", q, v
    if g.v is None:  # the home goal's image
        q = home_goal(arm, g.margin_fraction)[None]
        v, vis = camera.ee_pixels(arm, q)
        if not bool(vis.all()):
            raise ConfigError(f"goal.v: the home goal's image {v[0].tolist()} is outside the camera image; "
                              "give goal.v or use goal.n_random")
        return "image", q, v.to(dtype)
    return "image", None, torch.tensor([g.v], dtype=dtype)


def run_reach(cfg, run_dir=None) -> dict:
    dtype = torch_dtype(cfg.dtype)
    arm, camera = build_arm(cfg.robot, dtype, cfg.device)
    kind, q_star, v_star = make_goals(cfg, arm, camera)      # config errors before any learning
    if cfg.q0 is not None and len(cfg.q0) != arm.n_dof:
        raise ConfigError(f"q0: must have {arm.n_dof} values (one per joint), got {len(cfg.q0)}")
    run = Run(cfg, "reach", run_dir=run_dir)                 # after the config checks that need the robot
    (g_v, h), learn_metrics = obtain_models(cfg, run, arm, camera)
    dt = cfg.sim.dt
    B = (q_star if q_star is not None else v_star).shape[0]
    sim = build_sim(cfg.sim, arm, camera, (B,), cfg.seed)
    q0 = home_posture(arm, cfg.goal.margin_fraction) if cfg.q0 is None else torch.tensor(cfg.q0, dtype=dtype)
    try:
        obs = sim.reset(q0=q0)
    except ValueError as e:
        raise ConfigError(f"q0: {str(e).splitlines()[0]}") from None
    backend = resolve_agent_backend(cfg)
    agent = build_agent(cfg.agent, g_v, h, arm, act=True, backend=backend,
                        camera=camera, scale=cfg.scale_to_body, world=sim)
    run.save_body(arm, camera, **body_extras(agent))
    agent.reset(obs.q.clone())
    if kind == "joint":
        agent.set_goal(q_star=q_star)
        tol = cfg.goal.tolerance or 0.01
    else:
        # a redundant arm's null space is pulled toward the start (home) posture
        # ... and, with agent.image_limit_margin > 0, its pseudo-inverse keeps off the joint limits
        agent.set_goal(v_star=v_star, rest=q0.to(dtype), limits=(arm.q_lower, arm.q_upper))
        tol = cfg.goal.tolerance or 2.0

    online = None
    if cfg.learn_online and cfg.h.kind != "analytic":
        online = make_online_h(h, cfg.online, dt, arm, cfg.sim.noise.qd, g_v=g_v)
    total = max(1, round(cfg.duration / dt))
    rec = Recorder()
    # first time each arm entered the tolerance for good (reset when it leaves), -1 = not yet
    t_in = torch.full((B,), -1.0, dtype=torch.float64)
    hit_limit = torch.zeros(B, dtype=torch.bool)
    err = inside = None     # (B,) goal error and whether it is within tol, at the current step

    def error(o):
        if kind == "joint":
            return (o.q_true - q_star).norm(dim=-1)
        return (o.v_true - v_star).norm(dim=-1)

    def restore(ckpt):
        nonlocal obs, t_in, hit_limit
        sim.set_state(ckpt["sim"])
        load_agent_state(agent, ckpt["agent"])
        rec.load_state_dict(ckpt["rec"])
        t_in, hit_limit, obs = ckpt["t_in"], ckpt["hit_limit"], _Obs(**ckpt["obs"])
        if frames is not None and "frames" in ckpt:   # (older checkpoints hold no frames)
            frames.load_state_dict(ckpt["frames"])
        if online is not None:
            h.load_state_dict(ckpt["h"])
            if online.g_v is not None:
                g_v.load_state_dict(ckpt["g_v"])
            online.load_state_dict(ckpt["online"])
            torch.set_rng_state(ckpt["torch_rng"])

    def step(k):                 # the agent acts, the world moves to step k + 1, h learns online
        nonlocal obs
        obs = sim.step(agent.step(obs))
        if online is not None and online.step(obs) is not None:
            run.scalars(k + 1, online.last_stats)

    def after(k):                # at step k: camera frames, goal error, time in tolerance, joint stops
        nonlocal err, inside, t_in, hit_limit
        if frames is not None and frames.due(k):
            with torch.no_grad():
                frames.record(obs, g_v(agent.belief.mu[:1]), run.writer, k)
        err = error(obs).detach().cpu().double()
        inside = err < tol
        t_in = torch.where(inside & (t_in < 0), torch.full_like(t_in, obs.t), t_in)
        t_in = torch.where(~inside, torch.full_like(t_in, -1.0), t_in)
        lim_eps = 1e-9
        hit_limit |= ((obs.q_true <= arm.q_lower + lim_eps) | (obs.q_true >= arm.q_upper - lim_eps)).any(-1).cpu()

    def log(k):
        pred = record_belief(rec, agent, obs, g_v, h, err=err)
        sc = belief_scalars(agent, obs)
        sc["goal/error_mean"] = float(err.mean())
        sc["goal/fraction_within_tol"] = float(inside.double().mean())
        return {**sc, **pred}

    def state():
        out = {"sim": sim.get_state(), "agent": agent_state(agent), "rec": rec.state_dict(),
               "t_in": t_in, "hit_limit": hit_limit, "obs": _obs_dict(obs)}
        if frames is not None:
            out["frames"] = frames.state_dict()
        if online is not None:
            out.update(h=h.state_dict(), online=online.state_dict(), torch_rng=torch.get_rng_state())
            if online.g_v is not None:
                out["g_v"] = g_v.state_dict()
        return out

    # the MuJoCo world's camera: arm 0's frames (detection, g_v(mu)) to tensorboard and camera.gif;
    # the frames so far are in the checkpoint (made before loop.start, whose restore puts them back),
    # so a resumed run's camera.gif is an uninterrupted run's
    frames = None
    if getattr(sim, "renderer", None) is not None:
        from torch_aif.sim.mujoco_world import CameraFrames
        frames = CameraFrames(sim, period=0.05)
    loop = StepLoop(run, total, dt, log_at_end=True)
    loop.start(restore)
    k = loop.run(f"reach {kind} {cfg.g_v.kind}/{cfg.h.kind}", step=step, log=log, state=state, after=after)

    if frames is not None:
        frames.write_gif(run.dir / "camera.gif")
    final_err = error(obs).detach().cpu().double()
    success = final_err < tol
    reached_t = t_in[success]
    metrics = {
        "experiment": "reach", "agent_backend": backend, "goal_kind": kind, "learn_online": online is not None,
        "online_qdd_target": None if online is None else online.qdd_target,
        "learn_g_v_online": online is not None and online.g_v is not None, "g_v": cfg.g_v.kind, "h": cfg.h.kind, "seed": cfg.seed,
        "n_goals": B, "tolerance": tol, "duration_s": total * dt,
        "success_fraction": float(success.double().mean()), "n_success": int(success.sum()),
        "final_error_mean": float(final_err.mean()), "final_error_max": float(final_err.max()),
        "final_error_median": float(final_err.median()),
        "time_to_reach_mean_s": float(reached_t.mean()) if reached_t.numel() else float("nan"),
        "time_to_reach_max_s": float(reached_t.max()) if reached_t.numel() else float("nan"),
        "hit_joint_limit": int(hit_limit.sum()), "diverged": int(agent.diverged.sum()),
        "final_errors": final_err.tolist(),
    }
    n_given = 1 if kind == "joint" else 0
    if cfg.goal.n_random:
        metrics["random_success_fraction"] = float(success[n_given:].double().mean())
    if n_given:
        metrics["given_goal_error"] = float(final_err[0])
    if kind == "joint":
        # infeasible goals: the torque the run applies cannot hold the arm at q* against gravity.
        # Image goals are not classified: a pixel goal can be reached by other postures than
        # the q* it was sampled from (and on a redundant arm by infinitely many), so G(q*) of one
        # of them says nothing about whether the goal itself can be held.
        limit = effective_torque_limit(arm, agent.run_config.torque_limit, sim.torque_limit)
        feas = joint_goal_feasibility(arm, q_star, limit)
        bad = feas["infeasible"]
        n_feasible = int((~bad).sum())
        metrics["joint_infeasible"] = int(bad.sum())
        metrics["joint_infeasible_goals"] = [int(i) for i in torch.nonzero(bad).flatten()]
        metrics["joint_success_feasible"] = (float(success[~bad].double().mean()) if n_feasible
                                             else float("nan"))
        metrics["joint_hold_torque_ratio"] = feas["ratio"].tolist()
        metrics["torque_limit"] = [float(x) if math.isfinite(x) else None for x in limit.tolist()]
    if learn_metrics is not None:
        metrics["learn_nmse_h"] = learn_metrics["nmse_h"]
        metrics["learn_nmse_g_v"] = learn_metrics["nmse_g_v"]
    tr = rec.stack()
    goal_arr = q_star if kind == "joint" else v_star
    unit = "rad" if kind == "joint" else "px"
    run.figure("fig6_reach", figures.fig6_reach(
        tr["t"], tr["q"][:, 0], tr["mu"][:, 0], tr["mu1"][:, 0], tr["mu2"][:, 0], tr["qdd"][:, 0], tr["h_hat"][:, 0],
        tr["a"][:, 0], tr["F"][:, 0], goal_q=None if q_star is None else q_star[0].cpu(),
        title=f"Fig. 6: {kind} goal, g_v {cfg.g_v.kind}, h {cfg.h.kind}: {int(success.sum())}/{B} within "
              f"{tol:g} {unit} after {total * dt:g} s"), k, png="fig6_reach.png")
    traj = {key: tr[key] for key in ("t", "q", "qd", "qdd", "mu", "mu1", "mu2", "a", "v", "v_hat", "visible", "F")}
    traj["goal"] = goal_arr.cpu()
    traj["goal_q"] = q_star.cpu() if q_star is not None else torch.zeros(0)
    traj["error"] = tr["err"]
    return run.finish(metrics, traj)
