"""``perceive``: the paper's Fig. 4, perception without action.

The oscillator drives ``batch`` arms (one oscillator seed each); the agent only infers
(``agent.act=false``), given the applied torque as efference copy for ``h``. The belief starts
``mu0_offset`` rad off the true angles (zero velocity and acceleration). After ``settle`` s the
errors ``mu - q``, ``mu1 - qd``, ``mu2 - qdd`` (truth from the simulator) are accumulated every
step: RMSE over time, arms and joints; ``nrmse_qdd`` is the ``mu2`` RMSE divided by the standard
deviation of ``qdd`` over the same samples.
"""
from __future__ import annotations

import math

import torch

from . import figures
from .build import (agent_state, body_extras, build_agent, build_arm, build_oscillator, build_sim, load_agent_state,
                    resolve_agent_backend, torch_dtype)
from .learn import Observation as _Obs
from .learn import obs_dict as _obs_dict
from .learn import obtain_models
from .loop import StepLoop
from .runs import Recorder, Run


def free_energy_scalars(agent, prefix: str = "F/") -> dict:
    out = {}
    for k, v in agent.free_energy.items():
        out[f"{prefix}{k}"] = float(v.detach().float().mean())
    return out


def belief_scalars(agent, obs) -> dict:
    """F and its terms, plus belief vs truth of every order and the action per joint (arm 0)."""
    b = agent.belief
    sc = free_energy_scalars(agent)
    for j in range(b.mu.shape[-1]):
        sc[f"belief/mu/{j}"] = float(b.mu[0, j]); sc[f"truth/q/{j}"] = float(obs.q_true[0, j])
        sc[f"belief/mu1/{j}"] = float(b.mu1[0, j]); sc[f"truth/qd/{j}"] = float(obs.qd_true[0, j])
        sc[f"belief/mu2/{j}"] = float(b.mu2[0, j]); sc[f"truth/qdd/{j}"] = float(obs.qdd_true[0, j])
        sc[f"action/a{j}"] = float(obs.tau[0, j])
    return sc


def record_belief(rec, agent, obs, g_v, h, **extra) -> dict:
    """One log point of ``B`` arms: append to ``rec`` the truth ``q, qd, qdd`` (B, n), the belief
    ``mu, mu1, mu2`` (B, n), the action ``a`` (B, n), the true pixels ``v`` (B, 2), their
    prediction ``v_hat = g_v(mu)``, ``visible`` (B,), the free energy ``F`` (B,) (zeros for an
    agent without one), ``h_hat = h(a, mu, mu1)`` (B, n) and then ``extra``. Returns the
    prediction errors ``pred_error/q``, ``/qd`` (mean |sensed - belief|), ``/v`` (mean pixel
    distance over the visible arms; absent when none is) and ``/h`` (mean |mu2 - h_hat|)."""
    b = agent.belief
    with torch.no_grad():
        v_hat = g_v(b.mu)
        h_hat = h(torch.cat([obs.tau, b.mu, b.mu1], -1))
    F = agent.free_energy.get("total", b.mu.new_zeros(b.mu.shape[:-1]))
    rec.append(t=obs.t, q=obs.q_true, qd=obs.qd_true, qdd=obs.qdd_true, mu=b.mu, mu1=b.mu1, mu2=b.mu2,
               a=obs.tau, v=obs.v_true, v_hat=v_hat, visible=obs.visible, F=F, h_hat=h_hat, **extra)
    sc = {"pred_error/q": float((obs.q - b.mu).abs().mean()), "pred_error/qd": float((obs.qd - b.mu1).abs().mean())}
    if bool(obs.visible.any()):
        sc["pred_error/v"] = float((obs.v - v_hat)[obs.visible].norm(dim=-1).mean())
    sc["pred_error/h"] = float((b.mu2 - h_hat).abs().mean())
    return sc


def run_perceive(cfg, run_dir=None) -> dict:
    run = Run(cfg, "perceive", run_dir=run_dir)
    dtype = torch_dtype(cfg.dtype)
    arm, camera = build_arm(cfg.robot, dtype, cfg.device)
    (g_v, h), learn_metrics = obtain_models(cfg, run, arm, camera)
    n, B, dt = arm.n_dof, cfg.batch, cfg.sim.dt
    sim = build_sim(cfg.sim, arm, camera, (B,), cfg.seed)
    osc = build_oscillator(cfg.oscillator, arm, (B,), dt, cfg.seed, dtype, cfg.device, prefix="oscillator.")
    backend = resolve_agent_backend(cfg)
    agent = build_agent(cfg.agent, g_v, h, arm, act=False, backend=backend,
                        camera=camera, scale=cfg.scale_to_body, world=sim)
    run.save_body(arm, camera, **body_extras(agent))
    obs = sim.reset()
    agent.reset(obs.q + cfg.mu0_offset)

    total = max(1, round(cfg.duration / dt))
    k_settle = round(cfg.settle / dt)
    rec = Recorder()
    # running sums after settle: squared errors per order, and qdd moments for the spread
    acc = {"last_stop": torch.full((B,), -1e9, dtype=torch.float64)}
    for tag in ("", "free_"):
        acc[f"{tag}n"] = torch.zeros((), dtype=torch.float64)
        for key in ("se_q", "se_qd", "se_qdd", "s_qdd", "ss_qdd"):
            acc[f"{tag}{key}"] = torch.zeros(n, dtype=torch.float64)
    tau = None                  # (B, n) the oscillator's torque for the step from k to k + 1

    def restore(ckpt):
        nonlocal acc, obs
        sim.set_state(ckpt["sim"])
        osc.set_state(ckpt["osc"])
        load_agent_state(agent, ckpt["agent"])
        rec.load_state_dict(ckpt["rec"])
        acc = ckpt["acc"]
        obs = _Obs(**ckpt["obs"])

    def infer(k):               # at step k: the agent infers, the oscillator picks tau, errors after settle
        nonlocal tau
        agent.step(obs, applied_action=obs.tau)
        tau = osc.step(obs.q, obs.qd)
        b = agent.belief
        at_stop = ((obs.q_true <= arm.q_lower + 1e-6) | (obs.q_true >= arm.q_upper - 1e-6)).any(-1).cpu()
        acc["last_stop"] = torch.where(at_stop, torch.full_like(acc["last_stop"], obs.t), acc["last_stop"])
        if k >= k_settle:
            e_q, e_qd, e_qdd = b.mu - obs.q_true, b.mu1 - obs.qd_true, b.mu2 - obs.qdd_true
            # "free": arms that have not touched a joint stop in the last stop_window s (the
            # end stop is an impact that the smooth model h of Eq. 22 does not contain, and
            # the simulator's qdd_true there is the free acceleration, not the clamped one)
            free = ((obs.t - acc["last_stop"]) > cfg.stop_window).to(e_q.device)
            for tag, w in (("", None), ("free_", free)):
                m_ = e_q.new_ones(B) if w is None else w.to(e_q.dtype)
                acc[f"{tag}n"] += float(m_.sum())
                acc[f"{tag}se_q"] += ((e_q ** 2) * m_[:, None]).sum(0).double().cpu()
                acc[f"{tag}se_qd"] += ((e_qd ** 2) * m_[:, None]).sum(0).double().cpu()
                acc[f"{tag}se_qdd"] += ((e_qdd ** 2) * m_[:, None]).sum(0).double().cpu()
                acc[f"{tag}s_qdd"] += (obs.qdd_true * m_[:, None]).sum(0).double().cpu()
                acc[f"{tag}ss_qdd"] += (obs.qdd_true ** 2 * m_[:, None]).sum(0).double().cpu()

    def step(k):                # the world moves to step k + 1 under tau
        nonlocal obs
        obs = sim.step(tau)

    def log(k):                 # the belief inferred at step k, before the world moved
        b = agent.belief
        pred = record_belief(rec, agent, obs, g_v, h)
        sc = belief_scalars(agent, obs)
        sc["error/q"] = float((b.mu - obs.q_true).abs().mean())
        sc["error/qd"] = float((b.mu1 - obs.qd_true).abs().mean())
        sc["error/qdd"] = float((b.mu2 - obs.qdd_true).abs().mean())
        return {**sc, **pred}

    def state():
        return {"sim": sim.get_state(), "osc": osc.get_state(), "agent": agent_state(agent),
                "rec": rec.state_dict(), "acc": acc, "obs": _obs_dict(obs)}

    # log_at_end: the last inferred belief (step total - 1) is a log point too
    loop = StepLoop(run, total, dt, log_before_step=True, log_at_end=True)
    loop.start(restore)
    k = loop.run(f"perceive {cfg.g_v.kind}/{cfg.h.kind}", before=infer, step=step, log=log, state=state)

    def summary(tag):
        m = float(acc[f"{tag}n"])
        if m == 0:
            return {o: float("nan") for o in ("q", "qd", "qdd")}, float("nan"), m
        r = {o: math.sqrt(float(acc[f"{tag}se_{o}"].sum()) / (m * n)) for o in ("q", "qd", "qdd")}
        mean = acc[f"{tag}s_qdd"] / m
        var = (acc[f"{tag}ss_qdd"] / m - mean ** 2).clamp_min(0)
        return r, math.sqrt(float(var.mean())), m

    rmse, spread, m = summary("")
    rmse_f, spread_f, m_f = summary("free_")
    metrics = {
        "experiment": "perceive", "agent_backend": backend, "g_v": cfg.g_v.kind, "h": cfg.h.kind, "seed": cfg.seed,
        "rmse_q": rmse["q"], "rmse_qd": rmse["qd"], "rmse_qdd": rmse["qdd"],
        "nrmse_qdd": rmse["qdd"] / spread if spread > 0 else float("nan"), "qdd_std": spread,
        "rmse_q_per_joint": (acc["se_q"] / max(1.0, m)).sqrt().tolist(),
        "rmse_qd_per_joint": (acc["se_qd"] / max(1.0, m)).sqrt().tolist(),
        "rmse_qdd_per_joint": (acc["se_qdd"] / max(1.0, m)).sqrt().tolist(),
        "pass_q": rmse["q"] < 0.01, "pass_qd": rmse["qd"] < 0.05,
        "free_rmse_q": rmse_f["q"], "free_rmse_qd": rmse_f["qd"], "free_rmse_qdd": rmse_f["qdd"],
        "free_nrmse_qdd": rmse_f["qdd"] / spread_f if spread_f > 0 else float("nan"),
        "free_fraction": m_f / m if m else float("nan"),
        "free_pass_q": rmse_f["q"] < 0.01, "free_pass_qd": rmse_f["qd"] < 0.05,
        "diverged": int(agent.diverged.sum()), "settle_s": cfg.settle, "sim_time_s": total * dt,
    }
    if learn_metrics is not None:
        metrics["learn_nmse_h"] = learn_metrics["nmse_h"]
        metrics["learn_nmse_g_v"] = learn_metrics["nmse_g_v"]
    tr = rec.stack()
    run.figure("fig4_perception", figures.fig4_perception(
        tr["t"], tr["q"][:, 0], tr["qd"][:, 0], tr["qdd"][:, 0], tr["mu"][:, 0], tr["mu1"][:, 0], tr["mu2"][:, 0],
        title=f"Fig. 4: perception without action (g_v {cfg.g_v.kind}, h {cfg.h.kind})\nafter {cfg.settle} s: "
              f"RMSE q {rmse['q']:.1e} rad, qd {rmse['qd']:.1e} rad/s, qdd {metrics['nrmse_qdd']:.1%} of spread"),
        k, png="fig4_perception.png")
    traj = {key: tr[key] for key in ("t", "q", "qd", "qdd", "mu", "mu1", "mu2", "a", "v", "v_hat", "visible", "F")}
    traj["goal"] = torch.zeros(0)
    return run.finish(metrics, traj)

