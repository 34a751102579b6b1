"""Sweep launchers (experiments/launchers.py), surviving sweeps and the statistics over seeds.

Most tests drive the real command line (``cli.main``) with a tiny fake experiment, ``fake_run``
(composed from the ``reach`` config, written through ``runs.Run`` like the real experiments, no
simulation); one compares the parallel and the sequential launcher on the real ``reach``. The
``launcher=ray`` tests start a local Ray (the launcher's own, or one ``ray.init`` here).
"""
import contextlib
import csv
import json
import math
import os
from pathlib import Path

import pytest

from torch_aif.experiments import cli, stats
from torch_aif.experiments import launchers
from torch_aif.experiments.launchers import parse_launcher, LocalLauncher, RayLauncher, SlurmLauncher

from .conftest import TINY


def fake_run(cfg):
    """A stand-in experiment: a run directory with a checkpoint and metrics.json; the job of
    seed 13 raises after its checkpoint until a file ``fixed`` is put into its run directory."""
    from torch_aif.experiments.runs import Run
    run = Run(cfg, "reach")
    resumed = run.load() is not None
    run.save({"step": 1})
    if cfg.seed == 13 and not (run.dir / "fixed").exists():
        raise RuntimeError("boom at seed 13\nsecond line")
    x = float(cfg.seed) ** 2 + (0.5 if cfg.goal.n_random else 0.0)
    return run.finish({"x": x, "resumed": resumed, "pid": os.getpid(), "seed": cfg.seed,
                       "trial_success": (cfg.seed % 2) / 2, "trial_n": 2, "flag_success": cfg.seed % 2 == 0},
                      None)


def crash_run(cfg):
    """fake_run, but the job of seed 13 kills its own process (a worker lost outside execute)."""
    if cfg.seed == 13:
        os._exit(3)
    return fake_run(cfg)


def _sweep(tmp, *args, fn=fake_run, experiment="reach", name=None):
    argv = [f"out_dir={tmp}", "threads=0", "progress=false", "tensorboard=false", "figures=false", *args]
    if name:
        argv.append(f"name={name}")
    return cli.main(experiment, fn, argv)


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _strip_times(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_time_s", "pid")} for r in rows]


@pytest.mark.slow
def test_local_parallel_equals_sequential_on_reach(tmp_path, capsys):
    from torch_aif.experiments.reach import run_reach
    base = [*TINY, "threads=1", "predictor=analytic", "duration=0.02", "-m", "seed=0,1", "goal.n_random=1"]
    assert cli.main("reach", run_reach, [f"out_dir={tmp_path / 'par'}", *base, "launcher.n_jobs=2"]) == 0
    err = capsys.readouterr().err
    assert "launcher=local, n_jobs=2" in err and "speed-up" in err
    assert cli.main("reach", run_reach, [f"out_dir={tmp_path / 'seq'}", *base, "launcher.n_jobs=1"]) == 0
    par = _rows(tmp_path / "par" / "reach" / "sweep" / "results.csv")
    seq = _rows(tmp_path / "seq" / "reach" / "sweep" / "results.csv")
    assert len(par) == 2 and [r["status"] for r in par] == ["ok", "ok"]
    assert _strip_times(par) == _strip_times(seq)                 # identical metrics, same order
    assert float(par[0]["final_error_max"]) > 0
    # the job's run directory does not depend on the launcher (out_dir aside)
    cp = (tmp_path / "par" / "reach" / "sweep" / "seed=1" / "config.yaml").read_text()
    cs = (tmp_path / "seq" / "reach" / "sweep" / "seed=1" / "config.yaml").read_text()
    assert cp.replace(str(tmp_path / "par"), "") == cs.replace(str(tmp_path / "seq"), "")
    assert "launcher" not in cp


@pytest.mark.slow
def test_parallel_jobs_run_in_worker_processes(tmp_path):
    assert _sweep(tmp_path, "-m", "seed=0,1,2", "launcher.n_jobs=2") == 0
    rows = _rows(tmp_path / "reach" / "sweep" / "results.csv")
    pids = {int(r["pid"]) for r in rows}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert _sweep(tmp_path / "seq", "-m", "seed=0,1,2", "launcher.n_jobs=1") == 0
    seq = _rows(tmp_path / "seq" / "reach" / "sweep" / "results.csv")
    assert {int(r["pid"]) for r in seq} == {os.getpid()}          # n_jobs=1: in this process
    assert _strip_times(rows) == _strip_times(seq)


@pytest.mark.slow
def test_submitit_local_executor_gives_the_same_results(tmp_path):
    pytest.importorskip("submitit")
    args = ["-m", "seed=0,1"]
    assert _sweep(tmp_path / "ref", *args, "launcher.n_jobs=1") == 0
    assert _sweep(tmp_path / "sub", *args, "launcher=slurm", "launcher.cluster=local", "launcher.time=5") == 0
    ref = (tmp_path / "ref" / "reach" / "sweep")
    sub = (tmp_path / "sub" / "reach" / "sweep")
    assert _strip_times(_rows(sub / "results.csv")) == _strip_times(_rows(ref / "results.csv"))
    assert {int(r["pid"]) for r in _rows(sub / "results.csv")}.isdisjoint({os.getpid()})
    s_ref, s_sub = _rows(ref / "results_summary.csv"), _rows(sub / "results_summary.csv")
    drop = ("wall_time_s", "pid")
    assert [r for r in s_sub if r["metric"] not in drop] == [r for r in s_ref if r["metric"] not in drop]
    assert (sub / ".submitit").is_dir()
    job = sub / "seed=1"
    assert (job / "metrics.json").is_file() and "launcher" not in (job / "config.yaml").read_text()


@pytest.mark.slow
def test_ray_gives_the_same_results_and_shuts_down_its_ray(tmp_path, capsys):
    import ray
    assert not ray.is_initialized()
    args = ["-m", "seed=0,1,2"]
    assert _sweep(tmp_path / "ref", *args, "launcher.n_jobs=1") == 0
    assert _sweep(tmp_path / "ray", *args, "launcher=ray") == 0
    assert "launcher=ray, address=a new local Ray, num_cpus=1 per job" in capsys.readouterr().err
    assert not ray.is_initialized()                                   # the Ray it started is shut down
    ref = (tmp_path / "ref" / "reach" / "sweep")
    sub = (tmp_path / "ray" / "reach" / "sweep")
    assert _strip_times(_rows(sub / "results.csv")) == _strip_times(_rows(ref / "results.csv"))
    assert {int(r["pid"]) for r in _rows(sub / "results.csv")}.isdisjoint({os.getpid()})
    s_ref, s_sub = _rows(ref / "results_summary.csv"), _rows(sub / "results_summary.csv")
    drop = ("wall_time_s", "pid")
    assert [r for r in s_sub if r["metric"] not in drop] == [r for r in s_ref if r["metric"] not in drop]
    for s in (0, 1, 2):                        # the same run directory (out_dir aside) and metrics
        cr, cs = ((d / f"seed={s}" / "config.yaml").read_text() for d in (ref, sub))
        assert cs.replace(str(tmp_path / "ray"), "") == cr.replace(str(tmp_path / "ref"), "")
        assert "launcher" not in cs
        mr, ms = (json.loads((d / f"seed={s}" / "metrics.json").read_text()) for d in (ref, sub))
        assert {k: v for k, v in ms.items() if k not in ("wall_time_s", "pid", "run_dir")} == \
            {k: v for k, v in mr.items() if k not in ("wall_time_s", "pid", "run_dir")}


@pytest.fixture
def ray_here():
    """A Ray initialised in this process (2 CPUs): the launcher uses it and leaves it running."""
    import ray
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    try:
        yield ray
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_ray_a_failing_job_is_reported_and_the_rerun_skips_finished_jobs(tmp_path, capsys, ray_here):
    args = ["-m", "seed=0,13,2", "launcher=ray"]
    assert _sweep(tmp_path, *args) == 1
    err = capsys.readouterr().err
    sweep = tmp_path / "reach" / "sweep"
    assert "[2/3] seed=13: failed: RuntimeError: boom at seed 13" in err and "second line" not in err
    assert "[1/3] seed=0: done" in err and "[3/3] seed=2: done" in err
    assert "Traceback" in (sweep / "seed=13" / "error.txt").read_text()
    assert [r["status"] for r in _rows(sweep / "results.csv")] == ["ok", "failed", "ok"]
    assert ray_here.is_initialized()                                  # a Ray it did not start: left running
    mtimes = {s: (sweep / f"seed={s}" / "metrics.json").stat().st_mtime_ns for s in (0, 2)}
    (sweep / "seed=13" / "fixed").touch()
    assert _sweep(tmp_path, *args) == 0
    err = capsys.readouterr().err
    assert "[1/3] seed=0: skipped (done)" in err and "[3/3] seed=2: skipped (done)" in err
    assert "launching 1 of 3 jobs with launcher=ray" in err and "[2/3] seed=13: done" in err
    assert {s: (sweep / f"seed={s}" / "metrics.json").stat().st_mtime_ns for s in (0, 2)} == mtimes
    rows = _rows(sweep / "results.csv")
    assert [r["status"] for r in rows] == ["ok"] * 3 and rows[1]["resumed"] == "True"
    # a worker that dies outside execute: that job is reported (not retried), the others finish
    assert _sweep(tmp_path / "crash", "-m", "seed=0,13,2", "launcher=ray", fn=crash_run) == 1
    err = capsys.readouterr().err
    assert "[2/3] seed=13: failed: ray task: WorkerCrashedError: The worker died unexpectedly" in err
    assert "[1/3] seed=0: done" in err and "[3/3] seed=2: done" in err


def test_ray_without_a_cluster_to_join_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    # ray.init(address="auto") raises this ConnectionError (ray 2.61) where no cluster runs; it is
    # raised here by a stand-in, so that the test never joins a cluster running on this machine
    import ray

    def no_cluster(address=None, **kwargs):
        assert address == "auto"
        raise ConnectionError("Could not find any running Ray instance. Please specify the one to connect to "
                              "by setting `--address` flag or `RAY_ADDRESS` environment variable.")
    monkeypatch.setattr(ray, "init", no_cluster)
    assert not ray.is_initialized()
    assert _sweep(tmp_path, "-m", "seed=0,1", "launcher=ray", "launcher.address=auto") == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == ("error: launcher.address: cannot join the Ray cluster at 'auto' (ConnectionError: Could not "
                   "find any running Ray instance. Please specify the one to connect to by setting `--address` "
                   "flag or `RAY_ADDRESS` environment variable.)")
    assert not any((tmp_path / "reach" / "sweep").glob("seed=*/metrics.json"))


def test_ray_not_installed_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(launchers, "_installed", lambda module: module != "ray")
    assert _sweep(tmp_path, "-m", "seed=0,1", "launcher=ray") == 2
    assert capsys.readouterr().err.strip() == "error: launcher: ray needs ray (pip install 'torch_aif[ray]')"
    assert not (tmp_path / "reach").exists()


def test_ray_is_imported_only_for_launcher_ray():
    import subprocess
    import sys
    code = ("import sys; from torch_aif.experiments.launchers import parse_launcher; "
            "parse_launcher(['launcher=ray', 'launcher.num_cpus=1']); parse_launcher(['launcher=local']); "
            "print('ray' in sys.modules)")
    root = str(Path(__file__).resolve().parents[2])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_a_failing_job_is_reported_and_the_rerun_skips_finished_jobs(tmp_path, capsys):
    args = ["-m", "seed=0,13,2", "launcher.n_jobs=2"]
    assert _sweep(tmp_path, *args) == 1                            # nonzero at the end
    err = capsys.readouterr().err
    sweep = tmp_path / "reach" / "sweep"
    assert "[2/3] seed=13: failed: RuntimeError: boom at seed 13" in err and "second line" not in err
    assert "[1/3] seed=0: done" in err and "[3/3] seed=2: done" in err
    assert "failed: RuntimeError: boom at seed 13" in (sweep / "sweep.log").read_text()
    md = (sweep / "results.md").read_text().splitlines()
    assert md[0].startswith("| seed | status | error | ")
    assert md[3].startswith("| 13 | failed | RuntimeError: boom at seed 13 |")
    assert "Traceback" in (sweep / "seed=13" / "error.txt").read_text()
    assert not (sweep / "seed=13" / "metrics.json").exists()
    rows = _rows(sweep / "results.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"] and rows[2]["x"] == "4.0"
    mtimes = {s: (sweep / f"seed={s}" / "metrics.json").stat().st_mtime_ns for s in (0, 2)}

    # the same command again: the finished jobs are skipped; the failed one (half done: it left a
    # checkpoint) is run again, resumes from that checkpoint and now finishes
    (sweep / "seed=13" / "fixed").touch()
    assert _sweep(tmp_path, *args) == 0
    err = capsys.readouterr().err
    assert "[1/3] seed=0: skipped (done)" in err and "[3/3] seed=2: skipped (done)" in err
    assert "launching 1 of 3 jobs" in err and "[2/3] seed=13: done" in err
    assert {s: (sweep / f"seed={s}" / "metrics.json").stat().st_mtime_ns for s in (0, 2)} == mtimes
    rows2 = _rows(sweep / "results.csv")
    assert [r["status"] for r in rows2] == ["ok"] * 3 and "error" not in rows2[0]
    assert rows2[1]["resumed"] == "True" and rows2[0]["resumed"] == "False"
    assert _strip_times([rows2[0], rows2[2]]) == _strip_times([{k: v for k, v in r.items() if k != "error"}
                                                               for r in (rows[0], rows[2])])
    # a third time everything is skipped; a changed config is not "done": it is run again
    assert _sweep(tmp_path, *args) == 0
    assert capsys.readouterr().err.count("skipped (done)") == 3
    assert _sweep(tmp_path, *args, "goal.n_random=1") == 2          # resume=true: the checkpoint's config differs
    err = capsys.readouterr().err
    assert "[1/3] seed=0: failed: ConfigError: goal.n_random: differs from the checkpointed run" in err
    assert _sweep(tmp_path, *args, "resume=false", "goal.n_random=1") == 0
    assert "skipped (done)" not in capsys.readouterr().err


def test_stats_against_a_hand_computation():
    rows = [{"h": "mlp", "seed": s, "status": "ok", "e": e, "hit_success": hs, "hit_n": 4, "b_success": b}
            for s, e, hs, b in [(0, 1.0, 0.75, True), (1, 2.0, 0.5, False), (2, 4.0, 1.0, True)]]
    rows += [{"h": "gp", "seed": 0, "status": "ok", "e": 3.0, "hit_success": 0.3, "hit_n": 4, "b_success": True},
             {"h": "gp", "seed": 1, "status": "failed", "error": "x"},
             {"h": "gp", "seed": 2, "status": "ok", "e": float("nan"), "hit_success": 0.3, "hit_n": 4,
              "b_success": False}]
    out = {(r["h"], r["metric"]): r for r in stats.seed_summary(rows, ["h"])}
    e = out[("mlp", "e")]
    # mean 7/3; sample std sqrt(((4/3)^2 + (1/3)^2 + (5/3)^2) / 2) = sqrt(7/3); t_{0.975,2} = 4.3027
    assert e["n"] == 3 and e["seeds"] == "0,1,2"
    assert math.isclose(e["mean"], 7 / 3, rel_tol=1e-12)
    assert math.isclose(e["std"], math.sqrt(7 / 3), rel_tol=1e-12)
    half = 4.3027 * math.sqrt(7 / 3) / math.sqrt(3)
    assert math.isclose(e["ci95_low"], 7 / 3 - half, rel_tol=1e-12)
    assert math.isclose(e["ci95_high"], 7 / 3 + half, rel_tol=1e-12)
    assert e["successes"] is None
    assert out[("mlp", "hit_success")]["successes"] == "9/12"       # 3 + 2 + 4 of 4 each
    assert out[("mlp", "b_success")]["successes"] == "2/3"
    g = out[("gp", "e")]                                             # failed and nan values left out
    assert g["n"] == 1 and g["mean"] == 3.0 and g["std"] is None and g["ci95_low"] is None and g["seeds"] == "0"
    assert out[("gp", "hit_success")]["successes"] is None           # 0.3 of 4 trials is not a count
    assert ("mlp", "hit_n") in out and ("mlp", "seed") not in out and ("mlp", "h") not in out


def test_t_quantiles():
    assert stats.t975(1) == 12.7062 and stats.t975(30) == 2.0423
    assert abs(stats.t975(31) - 2.0395) < 1e-4 and abs(stats.t975(10 ** 6) - 1.95996) < 1e-4
    scipy_stats = pytest.importorskip("scipy.stats")
    for df in [*range(1, 31), 31, 40, 60, 120, 1000]:
        assert abs(stats.t975(df) - scipy_stats.t.ppf(0.975, df)) < 1e-4, df


@pytest.mark.slow
def test_the_sweep_summary_table(tmp_path):
    assert _sweep(tmp_path, "-m", "seed=1,2,3", "goal.n_random=0,1", "launcher.n_jobs=1") == 0
    sweep = tmp_path / "reach" / "sweep"
    md = (sweep / "results.md").read_text()
    assert "## Over seeds" in md
    summ = {(r["goal.n_random"], r["metric"]): r for r in _rows(sweep / "results_summary.csv")}
    x = summ[("1", "x")]                                              # 1.5, 4.5, 9.5
    assert x["n"] == "3" and x["seeds"] == "1,2,3"
    # deviations -11/3, -2/3, 13/3: sample variance (121 + 4 + 169) / 9 / 2 = 49/3
    assert math.isclose(float(x["mean"]), 31 / 6) and math.isclose(float(x["std"]), 7 / math.sqrt(3))
    assert math.isclose(float(x["ci95_high"]) - float(x["mean"]), 4.3027 * 7 / 3)
    assert summ[("0", "trial_success")]["successes"] == "2/6"         # seeds 1 and 3: 1 of 2 each
    assert summ[("0", "flag_success")]["successes"] == "1/3"
    assert len(_rows(sweep / "results.csv")) == 6                     # the per-job table stays


@pytest.mark.parametrize("args, key", [
    (["launcher=mpi"], "launcher: unknown choice 'mpi' (choose from local, slurm, ray)"),
    (["launcher.n_jobs=-1"], "launcher.n_jobs: must be >= 0"),
    (["launcher.n_jobs=two"], "launcher.n_jobs: must be an integer"),
    (["launcher.n_jobs=1,2"], "launcher.n_jobs: the launcher cannot be swept"),
    (["launcher.partition=gpu"], "launcher.partition: unknown key for launcher=local"),
    (["launcher=slurm", "launcher.n_jobs=2"], "launcher.n_jobs: unknown key for launcher=slurm"),
    (["launcher=slurm", "launcher.time=0"], "launcher.time: must be >= 1"),
    (["launcher=slurm", "launcher.mem=lots"], "launcher.mem: must be a SLURM size"),
    (["launcher=slurm", "launcher.cluster=aws"], "launcher.cluster: must be one of"),
    (["+launcher.n_jobs=2"], "launcher.n_jobs: the launcher takes no '+'"),
    (["launcher=ray", "launcher.n_jobs=2"], "launcher.n_jobs: unknown key for launcher=ray (keys: address, num_cpus, "),
    (["launcher=ray", "launcher.num_cpus=0"], "launcher.num_cpus: must be >= 1"),
    (["launcher=ray", "launcher.num_cpus=1.5"], "launcher.num_cpus: must be an integer"),
    (["launcher=ray", "launcher.num_cpus=100000"], "launcher.num_cpus: 100000 per job, but the Ray started"),
    (["launcher=ray", "launcher.max_concurrent=-1"], "launcher.max_concurrent: must be >= 0"),
    (["launcher=ray", "launcher.address=auto,local"], "launcher.address: the launcher cannot be swept"),
])
def test_bad_launcher_values_are_one_line_errors(tmp_path, capsys, args, key):
    assert _sweep(tmp_path, "-m", "seed=0,1", *args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {key}") and "\n" not in err, err
    assert not (tmp_path / "reach").exists()                           # nothing ran


def test_a_launcher_needs_a_sweep(tmp_path, capsys):
    assert _sweep(tmp_path, "launcher.n_jobs=2") == 2
    assert capsys.readouterr().err.strip() == "error: launcher: only a sweep (-m/--multirun) has a launcher"


def test_parse_launcher():
    cfg, rest, given = parse_launcher(["seed=0,1", "launcher=slurm", "launcher.partition=gpu", "launcher.mem=16G",
                                       "launcher.time=90", "h=gp"])
    assert given and rest == ["seed=0,1", "h=gp"]
    assert cfg == SlurmLauncher(partition="gpu", mem="16G", time=90)
    assert parse_launcher(["seed=1"]) == (LocalLauncher(), ["seed=1"], False)
    assert parse_launcher(["launcher.n_jobs=3", "launcher=local"])[0] == LocalLauncher(n_jobs=3)
    assert parse_launcher(["launcher=ray"])[0] == RayLauncher(address=None, num_cpus=1, max_concurrent=0)
    assert parse_launcher(["launcher=ray", "launcher.address=auto", "launcher.num_cpus=8", "launcher.max_concurrent=4",
                           "seed=1"]) == (RayLauncher(address="auto", num_cpus=8, max_concurrent=4), ["seed=1"], True)
    assert parse_launcher(["launcher=ray", "launcher.address=10.0.0.1:6379"])[0].address == "10.0.0.1:6379"


SLEEPY = '''
import os, sys, time
sys.path.insert(0, {root!r})
from torch_aif.experiments import cli

def sleepy(cfg):
    from torch_aif.experiments.runs import Run
    run = Run(cfg, "reach")
    (run.dir / "pid").write_text(str(os.getpid()))
    time.sleep(120)
    return run.finish({{"x": 1.0}})

sys.exit(cli.main("reach", sleepy, sys.argv[1:]))
'''


def _dead(pid):
    try:
        with open(f"/proc/{pid}/status") as fh:
            return any(line.startswith("State:") and "Z" in line for line in fh)
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["launcher.n_jobs=2", "launcher=ray"])
def test_killed_sweep_leaves_no_workers_behind(tmp_path, launcher):
    # SIGKILL of the sweep's process: its loky workers notice and end within ~1 s (Ray's: the
    # Ray it started goes with it), instead of writing on into run directories that a rerun of
    # the sweep would resume
    import signal
    import subprocess
    import sys
    import time
    script = tmp_path / "sleepy.py"
    script.write_text(SLEEPY.format(root=str(Path(__file__).resolve().parents[2])))
    proc = subprocess.Popen([sys.executable, str(script), f"out_dir={tmp_path}", "progress=false",
                             "tensorboard=false", "-m", "seed=0,1", launcher],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        try:
            pid_files = [tmp_path / "reach" / "sweep" / f"seed={s}" / "pid" for s in (0, 1)]
            deadline = time.time() + 120
            while not all(p.is_file() and p.read_text() for p in pid_files):
                assert time.time() < deadline and proc.poll() is None, "the workers did not start"
                time.sleep(0.2)
            workers = [int(p.read_text()) for p in pid_files]
            assert proc.pid not in workers and not any(_dead(w) for w in workers)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        deadline = time.time() + 10
        while not all(_dead(w) for w in workers) and time.time() < deadline:
            time.sleep(0.2)
        alive = [w for w in workers if not _dead(w)]
        for w in alive:   # do not leave them behind when the test fails
            os.kill(w, signal.SIGKILL)
        assert not alive, "orphaned workers still running"
    finally:
        # what else is left in the sweep's own session (Ray's two idle agents, runtime env and
        # dashboard, outlive a SIGKILLed driver) is killed here
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
