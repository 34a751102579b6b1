"""Command line of the ``train/`` scripts: Hydra-style overrides, one-line config errors, sweeps.

    python train/<experiment>.py [--config-name NAME] [--config-dir DIR] [-m|--multirun] key=value ...

* ``key=value`` overrides a value, ``group=choice`` picks a config group file (``h=gp``,
  ``predictor=lwpr``, ``sim=noisy``), ``+key=value`` adds a key to an options mapping.
* ``-m`` / ``--multirun`` expands Hydra's sweep syntax (``seed=0,1,2 predictor=mlp,gp``) into the
  cartesian product, runs the jobs with a launcher (``launcher=local`` (default: one process per
  core; ``launcher.n_jobs=N``), ``launcher=slurm launcher.partition=... launcher.time=...`` or
  ``launcher=ray [launcher.address=auto]``: ``experiments/launchers.py``) into
  ``<out_dir>/<experiment>/<sweep>/<job>`` and gathers every job's ``metrics.json`` into
  ``results.md`` and ``results.csv`` there (one row per job, with its ``status`` and, for a failed
  job, its one-line ``error``), plus, when ``seed`` is swept, the statistics over seeds
  (``experiments/stats.py``) in ``results.md`` and ``results_summary.csv``. A failing job does
  not stop the others; jobs finished by an earlier run of the same command are skipped, half-done
  ones resume from their checkpoints.
* A config error prints one line (``error: <key>: <what is wrong>``) and exits with code 2; a
  sweep with failed jobs exits with 1 (2 when every failure was a config error found at run time).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import re
import sys
import time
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


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def _markdown(rows: list[dict], keys: list[str]) -> str:
    from .readme_tables import markdown    # one table writer ("|" in cells escaped there)
    return markdown(keys, [[_fmt(r.get(k)) for k in keys] for r in rows])


def _write_csv(path: Path, rows: list[dict], keys: list[str]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in keys})


def results_table(rows: list[dict], path_md: Path, path_csv: Path, summary: list[dict] | None = None,
                  path_summary_csv: Path | None = None) -> str:
    """Write the sweep's rows (``swept keys + status (+ error) + metrics``) as markdown and CSV,
    and, given, the ``summary`` over seeds (:func:`~torch_aif.experiments.stats.seed_summary`)
    below the rows in the markdown and as ``path_summary_csv``; return the markdown."""
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    text = _markdown(rows, keys)
    _write_csv(path_csv, rows, keys)
    if summary:
        skeys = list(summary[0].keys())
        text += ("\n## Over seeds: mean, sample std, 95 % Student-t interval of the mean\n\n"
                 + _markdown(summary, skeys))
        if path_summary_csv is not None:
            _write_csv(path_summary_csv, summary, skeys)
    path_md.write_text(text)
    return text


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
        from .launchers import parse_launcher
        launcher, args.overrides, given = parse_launcher(args.overrides)
        if given and not args.multirun:
            raise ConfigError("launcher: only a sweep (-m/--multirun) has a launcher")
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
        return _multirun(experiment, run_fn, args, launcher)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _multirun(experiment: str, run_fn: Callable, args, launcher) -> int:
    from .launchers import SweepJob, SweepLog, job_run_dir, run_sweep, speedup_line
    from .stats import seed_summary
    jobs = expand_sweep(args.overrides)
    swept = [o.split("=", 1)[0].lstrip("+~") for i, o in enumerate(args.overrides)
             if len({job[i] for job in jobs}) > 1]
    sweep_name = next((o.split("=", 1)[1] for o in args.overrides if o.startswith("name=")), "sweep")
    sweep_jobs = []
    for i, job in enumerate(jobs):  # compose everything first: a bad value fails before any job runs
        label = _job_name(job, swept)
        name = f"{sweep_name}/{label}"
        job = [o for o in job if not o.startswith("name=")] + [f"name={name}"]
        cfg = _compose_job(args, job)
        values = {k.split("=", 1)[0].lstrip("+~"): k.split("=", 1)[1] for k in job}
        sweep_jobs.append(SweepJob(i, label, {k: values[k] for k in swept}, cfg, job_run_dir(cfg, experiment)))
    out = Path(sweep_jobs[0].cfg.out_dir).expanduser() / experiment / sweep_name
    out.mkdir(parents=True, exist_ok=True)
    log = SweepLog(out / "sweep.log")
    log(f"sweep {experiment}/{sweep_name}: {len(sweep_jobs)} jobs over {', '.join(swept) or 'nothing'}")
    t0 = time.perf_counter()
    outcomes = run_sweep(run_fn, sweep_jobs, launcher, out, name=f"{experiment}-{sweep_name}", log=log)
    wall = time.perf_counter() - t0
    any_failed = any(o.status != "ok" for o in outcomes)
    rows = []
    for j, o in zip(sweep_jobs, outcomes):
        row = {**j.swept, "status": o.status}
        if any_failed:
            row["error"] = o.error
        row.update({k: v for k, v in o.metrics.items() if k not in row})
        rows.append(row)
    summary = None
    if "seed" in swept:
        group = [k for k in swept if k != "seed"]
        summary = seed_summary(rows, group)   # on the swept values as given (strings)
    print(results_table(rows, out / "results.md", out / "results.csv", summary, out / "results_summary.csv"))
    log(speedup_line(outcomes, wall))
    failed = [o for o in outcomes if o.status != "ok"]
    if failed:
        log(f"{len(failed)} of {len(outcomes)} jobs failed; results: {out / 'results.md'}")
        return 2 if all(o.config_error for o in failed) else 1
    log(f"results: {out / 'results.md'}")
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
