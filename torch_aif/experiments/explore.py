"""``explore``: the paper's Fig. 3, one arm driven by the Matsuoka oscillator.

    python train/explore.py [--config-name explore] [--config-dir DIR] [key=value ...] [-m ...]

Drives one arm with :class:`torch_aif.sim.MatsuokaOscillator` torques for ``duration`` s of
simulated time and writes, into ``<out_dir>/explore/<name>/`` (``name`` empty = UTC timestamp):

    config.yaml             the resolved config
    fig3_exploration.png    end-effector path in 3-D and in the image
    metrics.json            joint-space coverage, time near the joint limits, speeds against the URDF
                            velocity limits, wall time, steps/s
    trajectory.npz          t, q, qd, tau (T, n), p_ee (T, 3), v (T, 2), visible (T,)
    tb/                     tensorboard: scalars q/<joint>, qd/<joint>, tau/<joint>, coverage, the figure

In the built-in world (``sim.engine: builtin``) the simulator runs without the camera; the image
path is the projection of the recorded end-effector path afterwards (one batched call instead of
one per step). In the MuJoCo world (``sim=mujoco``) the camera renders every ``sim.camera_period``
steps and the image path is what the marker detector found (``Observation.v`` where ``visible``);
the run also writes

    camera.gif              arm's rendered frames every 50 ms (the first 200; detection drawn)

and the trajectory holds ``t_frame, v_detected, visible_detected, v_projected (F, ...)`` at the
F camera frames. A config error prints one line naming the key and exits with code 2.
"""
from __future__ import annotations

import dataclasses
import time
from datetime import datetime, timezone

import torch

from .schemas_explore import ExploreConfig


def speed_stats(qd: torch.Tensor, velocity_limit: torch.Tensor) -> dict:
    """How the exploration keeps to the URDF velocity limits: ``qd (T, n)``, ``velocity_limit (n,)``
    (``inf`` where the URDF gives none). ``peak_speed_ratio`` (per joint): ``max_t |qd_j| / v_j``;
    ``over_velocity_limit_fraction``: fraction of the samples with some joint above its limit."""
    ratio = qd.abs() / velocity_limit.to(qd)
    return {"peak_speed_ratio": ratio.max(0).values.tolist(),
            "over_velocity_limit_fraction": float((ratio > 1.0).any(-1).double().mean())}


def run_explore(cfg: ExploreConfig) -> dict:
    """Run the exploration described by ``cfg``; return the metrics (also in metrics.json)."""
    from .build import body_extras, build_arm, build_oscillator, build_sim, camera_size, torch_dtype
    from .figures import fig3_exploration
    from .runs import Run, progress
    from torch_aif.sim import exploration_ranges, joint_coverage

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    if not cfg.name:
        cfg = dataclasses.replace(cfg, name=datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S"))
    dtype = torch_dtype(cfg.dtype)
    arm, camera = build_arm(cfg.robot, dtype, cfg.device)
    n = arm.n_dof
    s = cfg.sim
    rendered = s.engine == "mujoco"      # the built-in world needs no camera: projected afterwards
    sim = build_sim(s, arm, camera if rendered else None, (), cfg.seed, true_acceleration=False)
    osc = build_oscillator(cfg.oscillator, arm, (), s.dt, cfg.seed, dtype, cfg.device, prefix="oscillator.")
    run_ = Run(cfg, "explore")
    run_.save_body(arm, camera, **body_extras(osc_options=osc.options))
    steps = max(1, round(cfg.duration / s.dt))

    # ---- simulate: one oscillator step and one simulator step per dt
    Q = arm.q_lower.new_empty(steps + 1, n)
    QD, TAU = torch.empty_like(Q), torch.zeros_like(Q)
    obs = sim.reset()
    Q[0], QD[0] = obs.q_true, obs.qd_true
    # the MuJoCo world's camera: detections at every frame (k % camera_period == 0, reset included)
    cp = int(s.camera_period)
    det_v, det_vis, proj_v, frames = [], [], [], None
    if rendered:
        from torch_aif.sim.mujoco_world import CameraFrames
        frames = CameraFrames(sim, period=0.05)

    def camera_sample(k, obs):
        if rendered and k % cp == 0:
            det_v.append(obs.v.clone())
            det_vis.append(bool(obs.visible))
            proj_v.append(obs.v_true.clone())
            if frames.due(k):
                frames.record(obs)

    camera_sample(0, obs)
    bar = progress(steps, cfg.progress, "explore")
    t0, c0 = time.perf_counter(), time.process_time()
    with torch.no_grad():
        for k in range(1, steps + 1):
            tau = osc.step(obs.q, obs.qd) if osc.feedback else osc.step()   # encoders only
            obs = sim.step(tau)
            Q[k], QD[k], TAU[k] = obs.q_true, obs.qd_true, obs.tau
            camera_sample(k, obs)
            if k % 1000 == 0:
                bar.update(1000)
    sim_wall, sim_cpu = time.perf_counter() - t0, time.process_time() - c0
    bar.close()

    # ---- the end-effector path, in the world and in the image (batched over time)
    with torch.no_grad():
        p_ee = arm.forward_kinematics(Q)                      # (T, 3)
        v, visible = camera.ee_pixels(arm, Q)                 # (T, 2), (T,)
    t = torch.arange(steps + 1, dtype=torch.float64) * s.dt
    cov = joint_coverage(Q, arm.q_lower, arm.q_upper, bins=cfg.coverage_bins, margin=cfg.limit_margin)
    # the grid over the explored window (exploration_ranges: the URDF ranges, cut to one turn,
    # so q and q + 2 pi count as one pose); near-limit shares above are on the URDF limits
    lo_w, hi_w = exploration_ranges(arm)
    win = joint_coverage(Q, lo_w, hi_w, bins=cfg.coverage_bins, margin=cfg.limit_margin)
    cov.update(window_lower=lo_w.tolist(), window_upper=hi_w.tolist(),
               window_grid_fraction=win["grid_fraction"], window_pair_grid_fraction=win["pair_grid_fraction"],
               window_pair_grid_fraction_min=win["pair_grid_fraction_min"],
               window_range_fraction=win["range_fraction"])
    camera_metrics, camera_traj = {}, {}
    if rendered:   # what the detector saw, against the pinhole projection (evaluation only)
        Vd, Vp = torch.stack(det_v), torch.stack(proj_v)
        seen = torch.tensor(det_vis)
        err = (Vd - Vp)[seen].norm(dim=-1)
        camera_metrics = {"frames": int(seen.numel()), "detected_fraction": float(seen.double().mean()),
                          "detection_error_px_rms": float(err.square().mean().sqrt()) if err.numel() else float("nan")}
        camera_traj = dict(t_frame=torch.arange(len(det_v), dtype=torch.float64) * cp * s.dt, v_detected=Vd,
                           visible_detected=seen, v_projected=Vp)
        v_img, vis_img = Vd, seen
    else:
        v_img, vis_img = v, visible
    metrics = {
        "steps": steps, "sim_time_s": steps * s.dt, "sim_wall_s": sim_wall, "steps_per_s": steps / sim_wall,
        "sim_cpu_s": sim_cpu,  # process CPU time: wall time inflates when other jobs share the cores
        "visible_fraction": float(visible.double().mean()),
        "tau_rms": (TAU[1:] ** 2).mean(0).sqrt().tolist(), "tau_max": TAU.abs().max(0).values.tolist(),
        "q_min": Q.min(0).values.tolist(), "q_max": Q.max(0).values.tolist(),
        **cov,
        **speed_stats(QD, arm.velocity_limit),
        **camera_metrics,
    }

    # ---- outputs: figure, tensorboard, metrics, trajectory
    run_.open_writer()
    if run_.writer is not None:
        every = max(1, round(cfg.log_period / s.dt))
        for k in range(0, steps + 1, every):
            for j, name in enumerate(arm.joint_names):
                run_.writer.add_scalar(f"q/{name}", float(Q[k, j]), k)
                run_.writer.add_scalar(f"qd/{name}", float(QD[k, j]), k)
                run_.writer.add_scalar(f"tau/{name}", float(TAU[k, j]), k)
        run_.scalars(steps, {"coverage/grid_fraction": cov["grid_fraction"],
                             "coverage/over_velocity_limit_fraction": metrics["over_velocity_limit_fraction"],
                             "coverage/pair_grid_fraction": cov["window_pair_grid_fraction"],
                             "coverage/near_limit_fraction": cov["near_limit_fraction"],
                             "coverage/visible_fraction": metrics["visible_fraction"]})
        if frames is not None:   # every 10th kept frame (every 0.5 s) as an image
            for i in range(0, len(frames.frames), 10):
                run_.writer.add_image("camera/frame", frames.frames[i], i * frames.every, dataformats="HWC")
    width, height = camera_size(camera)
    if frames is not None:
        frames.write_gif(run_.dir / "camera.gif")
    fig = fig3_exploration(p_ee, v_img, vis_img, width, height,
                           title=f"Fig. 3: {'MuJoCo, detected marker' if rendered else 'Matsuoka exploration'}, "
                                 f"{steps * s.dt:g} s "
                                 f"(joint-pair grids {100 * cov['window_pair_grid_fraction']:.0f}% visited, "
                                 f"{100 * cov['near_limit_fraction']:.1f}% of the time within "
                                 f"{cfg.limit_margin:g} rad of a limit)")
    run_.figure("fig3/exploration", fig, steps, png="fig3_exploration.png")
    if hasattr(sim, "close"):
        sim.close()
    return run_.finish(metrics, trajectory=dict(t=t, q=Q, qd=QD, tau=TAU, p_ee=p_ee, v=v, visible=visible,
                                                **camera_traj))
