"""``paper``: the paper's Figs. 3-6 in one go, each stage a resumable sub-run of this run.

    <run dir>/learn/          explore + learn g_v and h      -> fig3_exploration.png, fig5_predictions.png
    <run dir>/perceive/       perception without action      -> fig4_perception.png
    <run dir>/reach_joint/    arm 0: q* = reach_goal (default: the home goal, [0.1, -0.1] on the default arm) -> fig6_reach.png;
                              arms 1..n_random_goals: random joint goals
    <run dir>/reach_image/    image_goals random image goals
    <run dir>/fig*.png        copies of the four figures;  metrics.json: every stage's numbers
    <run dir>/results.md      the summary table
"""
from __future__ import annotations

import dataclasses
import shutil

from .learn import learn_config_from, run_learn
from .perceive import run_perceive
from .build import build_arm, torch_dtype
from .reach import home_goal, run_reach
from .runs import Run
from .schemas import GoalConfig, PerceiveConfig, ReachConfig


def _common(cfg, cls):
    names = {f.name for f in dataclasses.fields(cls)}
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name in names}


def run_paper(cfg, run_dir=None) -> dict:
    run = Run(cfg, "paper", run_dir=run_dir)
    run.open_writer(0)
    d = run.dir
    learn_m = run_learn(learn_config_from(cfg), run_dir=d / "learn")
    pre = str(d / "learn")
    per_cfg = PerceiveConfig(**{**_common(cfg, PerceiveConfig), "duration": cfg.perceive_duration,
                                "pretrained": pre, "name": "perceive",
                                "agent": dataclasses.replace(cfg.agent, n_iter=cfg.perceive_n_iter)})
    per_m = run_perceive(per_cfg, run_dir=d / "perceive")
    stages = {"learn": learn_m, "perceive": per_m}
    reach_common = {**_common(cfg, ReachConfig), "duration": cfg.reach_duration, "pretrained": pre,
                    "learn_online": cfg.reach_learn_online}
    # arm 0 reaches the paper's goal (Fig. 6), arms 1..N the random joint goals, in one batch
    reach_goal = cfg.reach_goal
    if reach_goal is None:  # the robot's home goal ([0.1, -0.1] on the default arm)
        arm, _ = build_arm(cfg.robot, torch_dtype(cfg.dtype), cfg.device)
        reach_goal = home_goal(arm, GoalConfig().margin_fraction).tolist()
    reach_specs = [("reach_joint", GoalConfig(kind="joint", q=list(reach_goal), n_random=cfg.n_random_goals))]
    if cfg.image_goals:
        reach_specs.append(("reach_image", GoalConfig(kind="image", n_random=cfg.image_goals)))
    for name, goal in reach_specs:
        rc = ReachConfig(**{**reach_common, "goal": goal, "name": name})
        stages[name] = run_reach(rc, run_dir=d / name)
    for src in ("learn/fig3_exploration.png", "learn/fig5_predictions.png", "perceive/fig4_perception.png",
                "reach_joint/fig6_reach.png"):
        if (d / src).exists():
            shutil.copyfile(d / src, d / src.split("/")[-1])
    metrics = {
        "experiment": "paper", "g_v": cfg.g_v.kind, "h": cfg.h.kind, "seed": cfg.seed,
        "agent_backend": per_m["agent_backend"],
        "learn_nmse_g_v": learn_m["nmse_g_v"], "learn_nmse_h": learn_m["nmse_h"],
        "perceive_rmse_q": per_m["rmse_q"], "perceive_rmse_qd": per_m["rmse_qd"],
        "perceive_nrmse_qdd": per_m["nrmse_qdd"],
        "perceive_free_rmse_q": per_m["free_rmse_q"], "perceive_free_rmse_qd": per_m["free_rmse_qd"],
        "perceive_free_nrmse_qdd": per_m["free_nrmse_qdd"], "perceive_free_fraction": per_m["free_fraction"],
        "reach_fig6_error": stages["reach_joint"]["final_errors"][0],
        "reach_fig6_success": stages["reach_joint"]["final_errors"][0] < stages["reach_joint"]["tolerance"],
        # over the random joint goals only (arm 0, the paper's goal, is reach_fig6_*): their count
        "reach_joint_success": stages["reach_joint"].get("random_success_fraction", float("nan")),
        "reach_joint_n": stages["reach_joint"]["n_goals"] - 1,
    }
    if "reach_image" in stages:
        metrics["reach_image_success"] = stages["reach_image"]["success_fraction"]
        metrics["reach_image_n"] = stages["reach_image"]["n_goals"]
    lines = ["| quantity | value |", "|---|---|"]
    for k, v in metrics.items():
        lines.append(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |")
    (d / "results.md").write_text("\n".join(lines) + "\n")
    return run.finish(metrics)
