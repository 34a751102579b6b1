"""Command line of the ``train/`` scripts: Hydra-style overrides, one-line config errors, sweeps.

    python train/<experiment>.py [--config-name NAME] [--config-dir DIR] [-m|--multirun] key=value ...

* ``key=value`` overrides a value, ``group=choice`` picks a config group file (``h=gp``,
  ``predictor=lwpr``, ``sim=noisy``), ``+key=value`` adds a key to an options mapping.
* ``-m`` / ``--multirun`` expands Hydra's sweep syntax (``seed=0,1,2 predictor=mlp,gp``) into the
  cartesian product, runs each job in turn into ``<out_dir>/<experiment>/<sweep>/<job>`` and
  gathers every job's ``metrics.json`` into ``results.md`` and ``results.csv`` there.
* A config error prints one line (``error: <key>: <what is wrong>``) and exits with code 2.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import re
import sys
from pathlib import Path
from typing import Callable, Sequence

from .config import ConfigError, compose, expand_sweep


def _parser(experiment: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f"train/{experiment}.py",
        description=f"Run the {experiment!r} experiment from configs/<config-name>.yaml plus overrides.",
        epilog="Overrides: key=value (e.g. seed=3 sim.dt=0.002), group=choice (h=gp, predictor=lwpr, "
               "sim=noisy). Sweeps: -m seed=0,1,2 predictor=mlp,gp.")
    p.add_argument("--config-name", "-cn", default=experiment, help="config file (without .yaml) in the config dir")
    p.add_argument("--config-dir", "-cd", default=None, help="config directory (default: ./configs)")
    p.add_argument("--multirun", "-m", action="store_true", help="expand sweeps (a,b,c) into one job per combination")
    p.add_argument("--cfg", action="store_true", help="print the resolved config and exit")
    p.add_argument("overrides", nargs="*", help="key=value overrides")
    return p


def _job_name(overrides: Sequence[str], swept_keys: Sequence[str]) -> str:
    parts = []
    for o in overrides:
        k, v = o.split("=", 1)
        if k.lstrip("+~") in swept_keys:
            parts.append(f"{k.lstrip('+~')}={v}")
    name = ",".join(parts) or "job"
    return re.sub(r"[^A-Za-z0-9_.,=+-]", "_", name)


def results_table(rows: list[dict], path_md: Path, path_csv: Path) -> str:
    """Write the sweep's rows (``overrides + metrics``) as markdown and CSV; return the markdown."""
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    md = io.StringIO()
    md.write("| " + " | ".join(keys) + " |\n|" + "|".join("---" for _ in keys) + "|\n")
    for r in rows:
        md.write("| " + " | ".join(fmt(r.get(k)) for k in keys) + " |\n")
    path_md.write_text(md.getvalue())
    with open(path_csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in keys})
    return md.getvalue()


def _scalar_metrics(metrics: dict) -> dict:
    out = {}
    for k, v in metrics.items():
        if isinstance(v, bool):
            out[k] = v
        elif isinstance(v, (int, float, str)) or v is None:
            out[k] = v
    return out


def main(experiment: str, run_fn: Callable, argv: Sequence[str] | None = None) -> int:
    """Entry point of ``train/<experiment>.py``; returns the process exit code."""
    args = _parser(experiment).parse_intermixed_args(argv)
    try:
        if not args.multirun:
            cfg = compose(args.config_name, args.overrides, args.config_dir)
            if args.cfg:
                from .config import to_yaml
                print(to_yaml(cfg), end="")
                return 0
            _threads(cfg)
            metrics = run_fn(cfg)  # may raise ConfigError for checks that need the robot
            print(json.dumps(_scalar_metrics(metrics), indent=1, sort_keys=True))
            if metrics.get("run_dir"):
                print(f"run dir: {metrics['run_dir']}  (metrics.json, config.yaml, tb/, figures)")
            return 0
        jobs = expand_sweep(args.overrides)
        swept = [o.split("=", 1)[0].lstrip("+~") for i, o in enumerate(args.overrides)
                 if len({job[i] for job in jobs}) > 1]
        sweep_name = next((o.split("=", 1)[1] for o in args.overrides if o.startswith("name=")), "sweep")
        cfgs = []
        for job in jobs:  # compose everything first: a bad value fails before any job runs
            name = f"{sweep_name}/{_job_name(job, swept)}"
            job = [o for o in job if not o.startswith("name=")] + [f"name={name}"]
            cfgs.append((job, _compose_job(args, job)))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = []
    for i, (job, cfg) in enumerate(cfgs):
        print(f"[{i + 1}/{len(cfgs)}] {' '.join(job)}", file=sys.stderr)
        _threads(cfg)
        try:
            metrics = run_fn(cfg)
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        row = {k.split("=", 1)[0]: k.split("=", 1)[1] for k in job if k.split("=", 1)[0] in swept}
        row.update(_scalar_metrics(metrics))
        rows.append(row)
    out = Path(cfgs[0][1].out_dir) / experiment / sweep_name
    out.mkdir(parents=True, exist_ok=True)
    print(results_table(rows, out / "results.md", out / "results.csv"))
    print(f"results: {out / 'results.md'}", file=sys.stderr)
    return 0


def _compose_job(args, job):
    # a job name holds a '/', which RunConfig.check rejects for user input; sweeps nest on purpose
    job_wo = [o for o in job if not o.startswith("name=")]
    cfg = compose(args.config_name, job_wo, args.config_dir)
    return dataclasses.replace(cfg, name=[o for o in job if o.startswith("name=")][0].split("=", 1)[1])


def _threads(cfg) -> None:
    if getattr(cfg, "threads", 0):
        import torch
        torch.set_num_threads(int(cfg.threads))


def run_script(experiment: str, run_fn: Callable) -> None:
    """``sys.exit(main(experiment, run_fn))`` for the ``train/`` scripts."""
    sys.exit(main(experiment, run_fn))
