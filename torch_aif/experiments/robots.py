"""``robots``: the any-robot protocol, one row per robot, with one default config for all.

For each robot (a name of ``configs/robot/`` such as ``default``, ``panda``, ``ur5``, or a URDF
path) and the chosen models (``predictor=analytic`` by default):

* ``explore``: the default oscillator for ``explore_duration`` s (coverage of the joint ranges,
  time near a joint limit);
* ``reach_joint``: the home goal plus ``goals`` random joint goals inside the ranges shrunk by
  ``goal.margin_fraction`` (10 % by default) at each end, ``duration`` s, success within 0.01 rad;
* ``reach_image``: ``image_goals`` random image goals (images of such joint goals), within 2 px.

Learned models (``predictor=mlp|gp``) are learned once per robot by a ``learn`` run
(``configs/learn.yaml``: 32 arms x 10 s; the overrides of its groups, ``sim=noisy`` among them,
apply to it too) and shared by both reach stages (``pretrained=``).
Every stage is an ordinary run under ``<out>/runs/`` (resumable); the small files that the README
quotes are copied to ``<out>/<robot>/<stage>.json`` (metrics) and ``<out>/<robot>/body.json``,
and the table to ``<out>/table.md`` and ``<out>/summary.json``.

    python train/robots.py                                   # default, arm3dof, ur5, panda; analytic
    python train/robots.py --robots panda --predictor mlp
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: robots of the protocol: configs/robot/<name>.yaml, or a URDF of the repo's test assets
ROBOTS = {"default": ["robot=default"],
          "arm3dof": [f"robot.urdf={REPO / 'tests' / 'assets' / 'arm3dof_skew.urdf'}"],
          "ur5": ["robot=ur5"],
          "panda": ["robot=panda"]}


def robot_overrides(name: str) -> list[str]:
    if name in ROBOTS:
        return list(ROBOTS[name])
    if name.endswith(".urdf"):
        return [f"robot.urdf={name}"]
    return [f"robot={name}"]


def _row(robot, explore, joint, image, learn):
    row = {"robot": robot}
    if explore is not None:
        row.update(explore_pair_grid=explore["window_pair_grid_fraction"],
                   explore_near_limit=explore["near_limit_fraction"])
    if learn is not None:
        row.update(nmse_g_v=learn["nmse_g_v"], nmse_h=learn["nmse_h"], learn_wall_s=learn.get("wall_time_s"))
    if joint is not None:
        row.update(joint_success=f"{joint['n_success']}/{joint['n_goals']}",
                   joint_err_max=joint["final_error_max"], joint_diverged=joint["diverged"],
                   joint_wall_s=joint.get("wall_time_s"))
    if image is not None:
        row.update(image_success=f"{image['n_success']}/{image['n_goals']}",
                   image_err_max=image["final_error_max"], image_diverged=image["diverged"])
    return row


def main(argv=None) -> int:
    from .cli import results_table
    from .config import ConfigError, compose
    from .explore import run_explore
    from .learn import run_learn
    from .reach import run_reach

    p = argparse.ArgumentParser(prog="train/robots.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="default,arm3dof,ur5,panda")
    p.add_argument("--predictor", default="analytic", help="analytic | mlp | gp | lwpr")
    p.add_argument("--out", default="results/any_robot")
    p.add_argument("--goals", type=int, default=20, help="random joint goals (plus the home goal)")
    p.add_argument("--image-goals", type=int, default=10)
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--explore-duration", type=float, default=60.0, help="0 = no exploration stage")
    p.add_argument("--stages", default="explore,joint,image")
    p.add_argument("overrides", nargs="*", help="key=value overrides for every reach stage")
    args = p.parse_args(argv)
    out = Path(args.out)
    runs = out / "runs"
    stages = set(args.stages.split(","))
    rows = []
    try:
        for robot in args.robots.split(","):
            ro = robot_overrides(robot)
            t0 = time.perf_counter()
            res = {"explore": None, "joint": None, "image": None, "learn": None}
            tag = f"{robot}_{args.predictor}"
            if "explore" in stages and args.explore_duration > 0:
                ecfg = compose("explore", [*ro, f"out_dir={runs}", f"name={robot}",
                                           f"duration={args.explore_duration}", "tensorboard=false"])
                res["explore"] = run_explore(ecfg)
                _keep(out / robot, "explore", Path(res["explore"]["run_dir"]))
            common = [*ro, f"predictor={args.predictor}", f"out_dir={runs}", f"duration={args.duration}",
                      "progress=false", *args.overrides]
            if args.predictor != "analytic" and ("joint" in stages or "image" in stages):
                lcfg = compose("learn", [*ro, f"predictor={args.predictor}", f"out_dir={runs}",
                                         f"name={tag}", "progress=false"] + _learn_overrides(args.overrides))
                res["learn"] = run_learn(lcfg)
                _keep(out / robot, f"learn_{args.predictor}", runs / "learn" / tag)
                common.append(f"pretrained={runs / 'learn' / tag}")
            if "joint" in stages:
                cfg = compose("reach", [*common, f"goal.n_random={args.goals}", f"name={tag}_joint"])
                res["joint"] = run_reach(cfg)
                _keep(out / robot, f"reach_joint_{args.predictor}", runs / "reach" / f"{tag}_joint")
            if "image" in stages:
                cfg = compose("reach", [*common, "goal.kind=image", f"goal.n_random={args.image_goals}",
                                        f"name={tag}_image"])
                res["image"] = run_reach(cfg)
                _keep(out / robot, f"reach_image_{args.predictor}", runs / "reach" / f"{tag}_image")
            print(f"{robot}: done in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    # the table is made from the kept files, so stages run at different times (and robots run by
    # other invocations into the same folder) share one table
    for robot in _table_robots(out, args.robots.split(","), args.predictor):
        d = out / robot
        row = _row(robot, *(_load(d / f) for f in ("explore.json", f"reach_joint_{args.predictor}.json",
                                                    f"reach_image_{args.predictor}.json",
                                                    f"learn_{args.predictor}.json")))
        row["predictor"] = args.predictor
        rows.append(row)
    out.mkdir(parents=True, exist_ok=True)
    md = results_table(rows, out / f"table_{args.predictor}.md", out / f"table_{args.predictor}.csv")
    print(md)
    print(f"results: {out / f'table_{args.predictor}.md'}", file=sys.stderr)
    return 0


def _table_robots(out: Path, asked: list, predictor: str) -> list:
    """The robots of this run, then every other robot folder under ``out`` with kept results."""
    known = [r for r in ROBOTS if r not in asked]
    others = sorted(d.name for d in out.iterdir() if d.is_dir() and d.name not in ROBOTS) if out.is_dir() else []
    extra = [r for r in known + others if r not in asked and (out / r / f"reach_joint_{predictor}.json").is_file()]
    return list(asked) + extra


def _load(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def _learn_overrides(overrides):
    """The overrides that also apply to the learn run (robot, sim, models, learn settings)."""
    keep = ("robot", "sim", "g_v", "h", "learn", "seed", "dtype", "predictor")
    return [o for o in overrides if o.split("=", 1)[0].split(".")[0].lstrip("+~") in keep]


def _keep(dest: Path, stage: str, run_dir: Path) -> None:
    """Copy a run's small files (metrics.json, body.json) into the results folder."""
    dest.mkdir(parents=True, exist_ok=True)
    if (run_dir / "metrics.json").is_file():
        shutil.copyfile(run_dir / "metrics.json", dest / f"{stage}.json")
    if (run_dir / "body.json").is_file():
        shutil.copyfile(run_dir / "body.json", dest / "body.json")
