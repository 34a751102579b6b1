"""``adapt``: continual learning while acting; a payload is attached mid-run.

One arm reaches a new random joint goal every ``goal_period`` s with the learned models. The
agent's own stream (applied torque, sensed ``q, qd``, central-difference ``qdd``) keeps training
``h`` online every ``online.update_period`` s. At ``attach_at`` a point mass ``payload.mass`` is
added at the end-effector of the *simulated* arm (``arm.add_payload``); the agent is not told.

Measured (prequential, so the model is always scored on samples it has not trained on yet):
* ``h`` error of each new sample before ``h`` learns from it: squared error normalised by the
  variance of ``qdd`` over the pre-payload samples, averaged over the last ``online.recent_window``
  s (``h_err`` in the trajectory, ``adapt/h_nmse_recent`` in tensorboard);
* ``pre_level``: that average just before the payload; ``recovery_time_s``: from the attachment
  to the first time the recent error is back within ``recovery_factor`` x ``pre_level`` after it
  went above (0 if it never went above; null if it never came back);
* reaching: fraction of goals within ``tolerance`` rad at the end of their period, before and
  after the payload.
"""
from __future__ import annotations

import math

import torch

from . import figures
from .build import (agent_state, body_extras, build_agent, build_arm, build_sim, load_agent_state,
                    load_goal_state, resolve_agent_backend, torch_dtype)
from .learn import make_online_h, obtain_models
from .loop import StepLoop
from .perceive import _Obs, _obs_dict, free_energy_scalars
from .reach import home_posture, random_joint_goals
from .runs import Recorder, Run


def recovery_time(t, err, attach_at: float, level: float, factor: float):
    """Seconds after ``attach_at`` until ``err`` is back within ``factor * level`` (see module doc)."""
    thr = factor * level
    above = False
    for ti, e in zip(t, err):
        if ti < attach_at or not math.isfinite(e):
            continue
        if e > thr:
            above = True
        elif above:
            return ti - attach_at
    return 0.0 if not above else None


def run_adapt(cfg, run_dir=None) -> dict:
    run = Run(cfg, "adapt", run_dir=run_dir)
    dtype = torch_dtype(cfg.dtype)
    arm, camera = build_arm(cfg.robot, dtype, cfg.device)
    (g_v, h), learn_metrics = obtain_models(cfg, run, arm, camera)
    n, dt = arm.n_dof, cfg.sim.dt
    online = make_online_h(h, cfg.online, dt, arm, cfg.sim.noise.qd, g_v=g_v)
    sim = build_sim(cfg.sim, arm, camera, (1,), cfg.seed)
    obs = sim.reset(q0=home_posture(arm, cfg.goal_margin_fraction))
    backend = resolve_agent_backend(cfg)
    agent = build_agent(cfg.agent, g_v, h, arm, act=True, backend=backend,
                        camera=camera, scale=cfg.scale_to_body, world=sim)
    run.save_body(arm, camera, **body_extras(agent))
    agent.reset(obs.q.clone())
    n_goals = max(1, math.ceil(cfg.duration / cfg.goal_period))
    goals = random_joint_goals(arm, n_goals, cfg.goal_margin, torch.Generator().manual_seed(cfg.seed + 99),
                               cfg.goal_margin_fraction)

    total = max(1, round(cfg.duration / dt))
    k_attach = round(cfg.attach_at / dt)
    k_goal = max(1, round(cfg.goal_period / dt))
    window = max(1, round(cfg.online.recent_window / cfg.online.sample_period))

    rec, errs = Recorder(), Recorder()
    st = {"sq": [], "qdd_var": None, "pre_y": [], "goal_results": [], "attached": False}

    def restore(ckpt):
        nonlocal obs, st
        if ckpt["st"]["attached"]:
            arm.add_payload(cfg.payload.mass, cfg.payload.com_offset)
        sim.set_state(ckpt["sim"])
        load_agent_state(agent, ckpt["agent"])
        h.load_state_dict(ckpt["h"])
        if online.g_v is not None:
            g_v.load_state_dict(ckpt["g_v"])
        online.load_state_dict(ckpt["online"])
        rec.load_state_dict(ckpt["rec"])
        errs.load_state_dict(ckpt["errs"])
        st = ckpt["st"]
        obs = _Obs(**ckpt["obs"])
        torch.set_rng_state(ckpt["torch_rng"])

    loop = StepLoop(run, total, dt, log_at_end=True)   # the final step is a log point too
    ckpt = loop.start(restore)
    agent.set_goal(q_star=goals[min(loop.k // k_goal, n_goals - 1)][None])
    if ckpt is not None:
        load_goal_state(agent, ckpt["agent"])       # the goal's integral offset, as it was

    def prequential(X, Y):
        """Error of each new sample before ``h`` learns it, normalised by the pre-payload qdd variance."""
        with torch.no_grad():
            se = (h(X) - Y) ** 2
        if not st["attached"]:
            st["pre_y"].append(Y.clone())
            allY = torch.cat(st["pre_y"])
            if allY.shape[0] > 1:
                st["qdd_var"] = allY.var(0, unbiased=False).clamp_min(1e-12)
        var = st["qdd_var"] if st["qdd_var"] is not None else Y.new_ones(n)
        st["sq"].extend((se / var).mean(-1).tolist())
        st["sq"] = st["sq"][-window:]

    def step(k):      # the payload (at k_attach), the agent acts, the world moves, h learns, next goal
        nonlocal obs
        if k == k_attach and not st["attached"]:
            arm.add_payload(cfg.payload.mass, cfg.payload.com_offset)
            st["attached"] = True
        obs = sim.step(agent.step(obs))
        k += 1                                      # the step the world is at now
        if online.step(obs, before_update=prequential) is not None:
            recent = sum(st["sq"]) / len(st["sq"])
            errs.append(t=obs.t, h_err=recent)
            run.scalars(k, {"adapt/h_nmse_recent": recent, **online.last_stats})
        if k % k_goal == 0 or k == total:
            gi = (k - 1) // k_goal
            e = float((obs.q_true - goals[min(gi, n_goals - 1)]).norm())
            st["goal_results"].append([obs.t, e])
            if k < total:
                agent.set_goal(q_star=goals[min(k // k_goal, n_goals - 1)][None])

    def log(k):
        b = agent.belief
        gq = goals[min((k - 1) // k_goal, n_goals - 1)]
        with torch.no_grad():
            v_hat = g_v(b.mu)
        F = agent.free_energy.get("total", b.mu.new_zeros(1))
        rec.append(t=obs.t, q=obs.q_true, qd=obs.qd_true, qdd=obs.qdd_true, mu=b.mu, mu1=b.mu1, mu2=b.mu2,
                   a=obs.tau, v=obs.v_true, v_hat=v_hat, visible=obs.visible, F=F, goal=gq[None],
                   err=(obs.q_true - gq).norm(dim=-1))
        sc = free_energy_scalars(agent)
        sc["goal/error"] = float((obs.q_true - gq).norm())
        for j in range(n):
            sc[f"belief/mu/{j}"] = float(b.mu[0, j]); sc[f"truth/q/{j}"] = float(obs.q_true[0, j])
            sc[f"action/a{j}"] = float(obs.tau[0, j])
        return sc

    def state():
        out = {"sim": sim.get_state(), "agent": agent_state(agent), "h": h.state_dict(),
               "online": online.state_dict(), "rec": rec.state_dict(), "errs": errs.state_dict(), "st": st,
               "obs": _obs_dict(obs), "torch_rng": torch.get_rng_state()}
        if online.g_v is not None:
            out["g_v"] = g_v.state_dict()
        return out

    k = loop.run(f"adapt {cfg.h.kind}", step=step, log=log, state=state)

    ev = errs.stack()
    te, he = ev["t"].tolist(), ev["h_err"].tolist()
    pre = [e for t, e in zip(te, he) if cfg.attach_at - cfg.online.recent_window <= t < cfg.attach_at]
    pre_level = pre[-1] if pre else float("nan")
    rec_t = recovery_time(te, he, cfg.attach_at, pre_level, cfg.recovery_factor) if pre else None
    peak = max((e for t, e in zip(te, he) if t >= cfg.attach_at), default=float("nan"))
    gr = st["goal_results"]
    before = [e < cfg.tolerance for t, e in gr if t <= cfg.attach_at]
    after = [e < cfg.tolerance for t, e in gr if t > cfg.attach_at]
    metrics = {
        "experiment": "adapt", "agent_backend": backend, "g_v": cfg.g_v.kind, "h": cfg.h.kind, "seed": cfg.seed,
        "payload_mass": cfg.payload.mass, "attach_at_s": cfg.attach_at, "duration_s": total * dt,
        "h_err_pre": pre_level, "h_err_peak_after": peak, "h_err_final": he[-1] if he else float("nan"),
        "recovery_time_s": rec_t, "recovered": rec_t is not None,
        "recovered_within_20s": rec_t is not None and rec_t <= 20.0,
        "reach_success_before": sum(before) / len(before) if before else float("nan"),
        "reach_success_after": sum(after) / len(after) if after else float("nan"),
        "goal_errors": [e for _, e in gr], "goal_times": [t for t, _ in gr],
        "changes_detected_at_s": list(online.changes), "online_qdd_target": online.qdd_target,
        "learn_g_v_online": online.g_v is not None,
    }
    if learn_metrics is not None:
        metrics["learn_nmse_h"] = learn_metrics["nmse_h"]
    tr = rec.stack()
    run.figure("fig_adapt", figures.fig_adapt(ev["t"], ev["h_err"], tr["t"], tr["err"][:, 0], cfg.attach_at,
                                               pre_level, cfg.recovery_factor,
                                               title=f"Adaptation: {cfg.payload.mass} kg payload at {cfg.attach_at} s, "
                                                     f"h ({cfg.h.kind}) learned online; recovery "
                                                     f"{'n/a' if rec_t is None else f'{rec_t:.2f} s'}"),
               k, png="fig_adapt.png")
    traj = {key: tr[key] for key in ("t", "q", "qd", "qdd", "mu", "mu1", "mu2", "a", "v", "v_hat", "visible", "F")}
    traj["goal"] = tr["goal"]
    traj["t_h_err"], traj["h_err"] = ev["t"], ev["h_err"]
    return run.finish(metrics, traj)
