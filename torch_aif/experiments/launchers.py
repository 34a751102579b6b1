"""Launchers of a sweep's jobs (``-m``): local processes (joblib / loky), SLURM (submitit) or Ray.

Choosing one (command line of the ``train/`` scripts, only with ``-m``)::

    python train/learn.py -m seed=0,1 predictor=mlp,gp                       # launcher=local, one job per core
    python train/learn.py -m seed=0,1 launcher.n_jobs=1                      # in this process, one after another
    python train/learn.py -m seed=0,1 launcher=slurm launcher.partition=gpu launcher.time=120
    python train/learn.py -m seed=0,1 launcher=ray                           # a local Ray, one job per core
    python train/learn.py -m seed=0,1 launcher=ray launcher.address=auto     # a running Ray cluster

``launcher=<kind>`` and ``launcher.<key>=<value>`` are taken out of the overrides by
:func:`parse_launcher` before the experiment's config is composed, so they are not part of any
job's config: a job's run directory, ``config.yaml`` included, is the same whatever launched it.
Their schema is :class:`LocalLauncher` / :class:`SlurmLauncher` / :class:`RayLauncher`; a bad
value is a :class:`~torch_aif.experiments.config.ConfigError` naming the key (exit code 2).

* ``local`` (default): ``joblib.Parallel(n_jobs, backend="loky")``, one fresh worker process per
  core (``n_jobs=0``: the cores this process may use); joblib caps each worker's BLAS/OpenMP
  threads at ``cores // n_jobs`` (a config's ``threads > 0`` still sets torch's). ``n_jobs=1``
  runs the jobs in this process, in turn. The workers' progress bars share the terminal
  (``progress=false`` for a clean log).
* ``slurm``: ``submitit.AutoExecutor``, one array job over the sweep (``partition``, ``time`` in
  minutes, ``cpus_per_task``, ``mem``, ``array_parallelism``); a job that SLURM preempts or
  times out is requeued by submitit's checkpoint hook and resumes from its own
  ``checkpoint.pt``. ``cluster=local`` swaps in submitit's ``LocalExecutor`` (every job a local
  process at once; the tests use it), ``cluster=debug`` its in-process executor. The command
  waits for the whole array (run it where it may stay, e.g. in tmux on the login node); killed and
  rerun while jobs of the array are still queued or running, it would submit those again.
* ``ray`` (extra ``ray``): one Ray task per job (``ray.remote(execute)``, ``num_cpus`` CPUs
  reserved for each, at most ``max_concurrent`` submitted at once, 0 = all: Ray runs as many as
  its CPUs take), gathered as they finish (``ray.wait``). ``address=null`` (default) starts a Ray
  on this machine with one CPU per core for the sweep and shuts it down at the end;
  ``address=auto`` (or ``host:port``) joins a running cluster (``ray start --head``), from which
  the sweep disconnects at the end; a Ray already initialised in this process (``ray.init`` by
  the caller, as the tests do) is used as it is and left running. Ray sets each worker's
  ``OMP_NUM_THREADS`` to its ``num_cpus`` (unless it is set already). The workers get this
  process's own ``sys.path`` first on their ``PYTHONPATH`` (the tasks' ``runtime_env``), so a
  checkout without install runs on them; on a cluster the checkout and ``out_dir`` must be at
  the same paths on every node (a shared file system), as with SLURM. A job whose worker dies
  (killed, out of memory, its node lost) is reported failed (``ray task: WorkerCrashedError:
  ...``), not retried (``max_retries=0``): a rerun of the sweep resumes it from its
  ``checkpoint.pt``. Killed (SIGKILL), the sweep takes its workers and the Ray it started with it
  (Ray's fate sharing; only two idle Ray agents, runtime env and dashboard, outlive it); SIGTERM
  or Ctrl-C cancels the unfinished tasks and shuts Ray down. Ray prints the workers' output
  prefixed with ``(execute pid=...)`` (``progress=false`` for a clean log). Its cost: an ~80 MB
  wheel (~250 MB installed) and ~5-10 s to start its daemons per sweep.

Why joblib, submitit and Ray are driven here and not through Hydra's launcher plugins
(``hydra-joblib-launcher``, ``hydra-submitit-launcher``, read at 1.2.0; ``hydra-ray-launcher``,
from its documentation): the plugins are called by Hydra's own multirun (``@hydra.main`` /
``Hydra.multirun``) with a ``HydraContext`` (config loader, callbacks) and a config holding the
``hydra:`` node, and each job goes through ``hydra.core.utils.run_job``, which re-composes the
config with Hydra's sweep config, changes into ``hydra.sweep.dir/subdir`` and writes ``.hydra/``
there. The experiments compose with Hydra's compose API (``config.compose``: no ``hydra:`` node,
no HydraContext) into typed dataclasses that are validated before any job starts, and their run
directories are ``<out_dir>/<experiment>/<name>`` with resumable checkpoints; going through the
plugins would mean faking Hydra's runtime and would put the jobs where Hydra wants them. The
joblib and submitit plugins are ~150 lines each around ``joblib.Parallel`` and
``submitit.AutoExecutor.map_array``, the Ray plugin ``ray.init`` and ``ray.remote`` around the
same ``run_job`` (or a cluster it first creates on AWS with Ray's autoscaler); this module calls
the same engines on the composed configs.

Sweeps survive (:func:`run_sweep`): a job that raises is caught in its worker, reported (one line:
the exception's type and first line, in the log and in ``results.md``; the traceback in the job's
``error.txt``) and the others go on; the exit code is nonzero at the end. A job whose run directory
already has a ``metrics.json`` written after its ``config.yaml``, with the saved config equal to
the job's (except ``resume``, ``progress``, ``threads``, ``tensorboard``, ``figures``), is
skipped (``skipped (done)`` in the log) and its metrics are read back; any other job is run, and
the experiments resume a half-done run from its ``checkpoint.pt`` (``resume=true``, the default).
The log goes to stderr and to ``<sweep dir>/sweep.log``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence

from .config import ConfigError

LAUNCHERS = ("local", "slurm", "ray")


# ============================================================================ schemas
@dataclass
class LocalLauncher:
    """``launcher=local``: jobs in parallel local processes (joblib, loky backend)."""
    n_jobs: int = 0               # worker processes; 0 = the cores this process may use; 1 = in-process, in turn

    def check(self) -> None:
        if self.n_jobs < 0:
            raise ConfigError(f"launcher.n_jobs: must be >= 0 (0 = one per core), got {self.n_jobs}")


@dataclass
class SlurmLauncher:
    """``launcher=slurm``: one SLURM array job through submitit's ``AutoExecutor``."""
    partition: Optional[str] = None   # SLURM partition (null: the cluster's default)
    time: int = 60                    # minutes per job (SLURM --time); submitit requeues on timeout
    cpus_per_task: int = 1
    mem: Optional[str] = None         # SLURM --mem, e.g. 4G or 16000M (null: the cluster's default)
    array_parallelism: int = 256      # jobs of the array running at once
    cluster: str = "slurm"            # submitit's executor: slurm | local (local processes: tests) | debug (in-process)
    folder: Optional[str] = None      # submitit's pickles and logs; null = <sweep dir>/.submitit

    def check(self) -> None:
        for k in ("time", "cpus_per_task", "array_parallelism"):
            if getattr(self, k) < 1:
                raise ConfigError(f"launcher.{k}: must be >= 1, got {getattr(self, k)}")
        if not _installed("submitit"):
            raise ConfigError("launcher: slurm needs submitit (pip install 'torch_aif[cluster]')")
        if self.cluster not in ("slurm", "local", "debug"):
            raise ConfigError(f"launcher.cluster: must be one of slurm, local, debug, got {self.cluster!r}")
        if self.mem is not None:
            import re
            if not re.fullmatch(r"[0-9]+[KMGT]?", str(self.mem)):
                raise ConfigError(f"launcher.mem: must be a SLURM size such as 4G or 16000M, got {self.mem!r}")


@dataclass
class RayLauncher:
    """``launcher=ray``: one Ray task per job, on a Ray started here or on a running cluster."""
    address: Optional[str] = None     # null: a Ray started on this machine for the sweep; auto | host:port: a running cluster
    num_cpus: int = 1                 # CPUs Ray reserves per job (its OMP_NUM_THREADS, unless set)
    max_concurrent: int = 0           # jobs submitted at once; 0 = all (Ray runs as many as its CPUs take)

    def check(self) -> None:
        if self.num_cpus < 1:
            raise ConfigError(f"launcher.num_cpus: must be >= 1, got {self.num_cpus}")
        if self.max_concurrent < 0:
            raise ConfigError(f"launcher.max_concurrent: must be >= 0 (0 = all), got {self.max_concurrent}")
        if not _installed("ray"):
            raise ConfigError("launcher: ray needs ray (pip install 'torch_aif[ray]')")
        if self.address is None and self.num_cpus > _cores():
            raise ConfigError(f"launcher.num_cpus: {self.num_cpus} per job, but the Ray started on this "
                              f"machine has {_cores()} CPUs (no job could start)")


SCHEMAS = {"local": LocalLauncher, "slurm": SlurmLauncher, "ray": RayLauncher}


def _installed(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it)."""
    import importlib.util
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _typed(kind: str, key: str, ftype: Any, raw: str):
    """Parse ``raw`` (YAML scalar) as the field's type, or raise a one-line ConfigError."""
    import yaml
    if "," in raw and not raw.startswith("["):
        raise ConfigError(f"launcher.{key}: the launcher cannot be swept, got {raw!r}")
    try:
        v = yaml.safe_load(raw) if raw != "" else None
    except yaml.YAMLError:
        v = raw
    optional = "Optional" in str(ftype) or "None" in str(ftype)
    base = str(ftype).replace("Optional[", "").replace("]", "")
    if v is None:
        if optional:
            return None
        raise ConfigError(f"launcher.{key}: must not be null")
    if "int" in base:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"launcher.{key}: must be an integer, got {raw!r}")
        return v
    if "str" in base:
        if isinstance(v, (dict, list)):
            raise ConfigError(f"launcher.{key}: must be a string, got {raw!r}")
        return raw
    return v


def parse_launcher(overrides: Sequence[str]) -> tuple[Any, list[str], bool]:
    """Split ``launcher=...`` / ``launcher.<key>=...`` off ``overrides``.

    Returns ``(launcher config, the other overrides, whether any launcher override was given)``.
    Raises :class:`ConfigError` (one line, naming the key) for an unknown launcher, key or value.
    """
    kind, settings, rest, given = "local", [], [], False
    for o in overrides:
        key = o.split("=", 1)[0]
        bare = key.lstrip("+~")
        if bare == "launcher" or bare.startswith("launcher."):
            given = True
            if key != bare:
                raise ConfigError(f"{bare}: the launcher takes no '+' or '~' (write {bare}=...)")
            if "=" not in o:
                raise ConfigError(f"{bare}: give a value ({bare}=...)")
            value = o.split("=", 1)[1]
            if bare == "launcher":
                if value not in SCHEMAS:
                    raise ConfigError(f"launcher: unknown choice {value!r} (choose from {', '.join(LAUNCHERS)})")
                kind = value
            else:
                settings.append((bare.split(".", 1)[1], value))
        else:
            rest.append(o)
    cls = SCHEMAS[kind]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, raw in settings:
        if key not in fields:
            raise ConfigError(f"launcher.{key}: unknown key for launcher={kind} (keys: {', '.join(fields)})")
        values[key] = _typed(kind, key, fields[key].type, raw)
    cfg = cls(**values)
    cfg.check()
    return cfg, rest, given


def launcher_name(cfg) -> str:
    return next(k for k, c in SCHEMAS.items() if isinstance(cfg, c))


# ============================================================================ jobs
@dataclass
class SweepJob:
    """One job of a sweep: its swept values, its composed config and its run directory."""
    index: int
    label: str                      # the swept key=value pairs, e.g. "seed=1,predictor=gp"
    swept: dict                     # swept key -> value (as given on the command line)
    cfg: Any
    run_dir: Path


@dataclass
class Outcome:
    """What came of one job."""
    index: int
    status: str                     # ok | failed
    metrics: dict = field(default_factory=dict)
    error: Optional[str] = None     # one line: "<ExceptionType>: <first line>"
    config_error: bool = False      # the failure was a ConfigError (a bad value found at run time)
    skipped: bool = False           # finished before, not run again
    time_s: float = 0.0


def scalar_metrics(metrics: dict) -> dict:
    """The scalar entries of a run's metrics (the table's columns), without ``run_dir``."""
    return {k: v for k, v in metrics.items()
            if k != "run_dir" and (v is None or isinstance(v, (bool, int, float, str)))}


def one_line_error(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _exit_with_parent(parent: int, period_s: float = 1.0) -> None:
    """In a worker process: a daemon thread that ends this process when ``parent`` is gone (the
    sweep was killed with SIGKILL, or died), so that no orphan goes on writing into a run
    directory that a rerun of the sweep resumes (its checkpoints are atomic: an abrupt end is safe)."""
    import threading

    def watch():
        while True:
            time.sleep(period_s)
            if os.getppid() != parent:
                os._exit(1)
    if not getattr(_exit_with_parent, "started", False):
        threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
        _exit_with_parent.started = True


def execute(run_fn: Callable, cfg: Any, index: int, run_dir: Optional[Path] = None,
            parent: Optional[int] = None) -> Outcome:
    """Run one job (in whatever process the launcher put it); never raises an ``Exception``.

    Sets ``torch.set_num_threads(cfg.threads)`` when ``threads > 0``; a failure is returned as
    ``status="failed"`` with its one-line error, its traceback written to ``<run_dir>/error.txt``.
    ``parent``: the sweep's process id, when this runs in a worker process that must end with it.
    """
    t0 = time.perf_counter()
    if parent is not None and parent != os.getpid():
        _exit_with_parent(parent)
    try:
        if getattr(cfg, "threads", 0):
            import torch
            torch.set_num_threads(int(cfg.threads))
        metrics = run_fn(cfg)
        return Outcome(index, "ok", scalar_metrics(dict(metrics or {})), time_s=time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001 - a sweep survives any failing job
        err = one_line_error(e)
        try:
            from .runs import atomic_write_bytes
            if run_dir is not None:
                atomic_write_bytes(Path(run_dir) / "error.txt", traceback.format_exc().encode())
        except Exception:  # noqa: BLE001
            pass
        return Outcome(index, "failed", error=err, config_error=isinstance(e, ConfigError),
                       time_s=time.perf_counter() - t0)


def job_run_dir(cfg, experiment: str) -> Path:
    """``<out_dir>/<experiment>/<name>``: where :class:`~torch_aif.experiments.runs.Run` puts a run."""
    return Path(cfg.out_dir).expanduser() / experiment / cfg.name


def finished(job: SweepJob) -> Optional[dict]:
    """The job's saved metrics if it finished before with the same config, else ``None``."""
    import json
    from .runs import config_difference
    m, c = job.run_dir / "metrics.json", job.run_dir / "config.yaml"
    if not (m.is_file() and c.is_file()) or m.stat().st_mtime_ns < c.stat().st_mtime_ns:
        return None   # never finished, or started again after it had (a newer config.yaml)
    if config_difference(job.run_dir, job.cfg) is not None:
        return None
    try:
        return json.loads(m.read_text())
    except (OSError, ValueError):
        return None


# ============================================================================ the engines
def _cores() -> int:
    import joblib
    return max(1, int(joblib.cpu_count(only_physical_cores=False)))


def _launch_local(lcfg: LocalLauncher, run_fn, jobs: Sequence[SweepJob]) -> Iterator[Outcome]:
    n_jobs = min(lcfg.n_jobs or _cores(), len(jobs))
    if n_jobs <= 1:
        for j in jobs:
            yield execute(run_fn, j.cfg, j.index, j.run_dir)
        return
    from joblib import Parallel, delayed
    done = set()
    me = os.getpid()
    try:
        with _sigterm_as_interrupt():
            par = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")
            for out in par(delayed(execute)(run_fn, j.cfg, j.index, j.run_dir, me) for j in jobs):
                done.add(out.index)
                yield out
    except Exception as e:  # noqa: BLE001 - a worker died (killed, out of memory): the rest is lost
        err = f"worker process lost ({one_line_error(e)})"
        for j in jobs:
            if j.index not in done:
                yield Outcome(j.index, "failed", error=err)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (``kill``, a scheduler) raises KeyboardInterrupt in the sweep's process while its
    workers run, so that joblib stops them as it does on Ctrl-C instead of leaving orphans."""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")
    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class _SubmititJob:
    """The callable submitit pickles: runs :func:`execute`; on preemption or timeout submitit
    calls :meth:`checkpoint`, which requeues the same job (it resumes from its checkpoint.pt)."""

    def __call__(self, run_fn, cfg, index, run_dir):
        return execute(run_fn, cfg, index, run_dir)

    def checkpoint(self, run_fn, cfg, index, run_dir):
        import submitit
        return submitit.helpers.DelayedSubmission(self, run_fn, cfg, index, run_dir)


def _own_sys_path() -> list[str]:
    """This process's own ``sys.path`` entries: those outside the Python installation (a checkout
    run without install, the script's directory, the tests' root), in order, as absolute paths."""
    prefixes = {str(Path(p).resolve()) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    own = []
    for entry in sys.path:
        path = Path(entry or os.getcwd()).resolve()
        if path.is_dir() and not any(str(path).startswith(pre + os.sep) or str(path) == pre for pre in prefixes):
            if str(path) not in own:
                own.append(str(path))
    return own


def _pythonpath_with_own_sys_path() -> str:
    old = os.environ.get("PYTHONPATH")
    return os.pathsep.join(_own_sys_path() + ([old] if old else []))


@contextlib.contextmanager
def _sys_path_on_pythonpath():
    """Put this process's own ``sys.path`` entries (:func:`_own_sys_path`) first on
    ``PYTHONPATH`` while jobs are submitted: submitit's jobs are new interpreters that inherit
    the environment (sbatch exports it) and must unpickle the run function and import this
    package from where this process did."""
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = _pythonpath_with_own_sys_path()
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def _launch_slurm(scfg: SlurmLauncher, run_fn, jobs: Sequence[SweepJob], sweep_dir: Path,
                  name: str) -> Iterator[Outcome]:
    import submitit
    folder = Path(scfg.folder).expanduser() if scfg.folder else sweep_dir / ".submitit"
    ex = submitit.AutoExecutor(folder=str(folder / "%j"), cluster=scfg.cluster)
    params: dict[str, Any] = {"timeout_min": scfg.time, "cpus_per_task": scfg.cpus_per_task, "name": name,
                              "slurm_array_parallelism": scfg.array_parallelism}
    if scfg.partition is not None:
        params["slurm_partition"] = scfg.partition
    if scfg.mem is not None:
        params["slurm_mem"] = scfg.mem
    ex.update_parameters(**params)
    with _sys_path_on_pythonpath():
        sub = ex.map_array(_SubmititJob(), [run_fn] * len(jobs), [j.cfg for j in jobs], [j.index for j in jobs],
                           [j.run_dir for j in jobs])
    by_job = {id(s): j for s, j in zip(sub, jobs)}
    for s in submitit.helpers.as_completed(sub):
        try:
            yield s.result()
        except Exception as e:  # noqa: BLE001 - the job died outside execute (killed, out of time)
            yield Outcome(by_job[id(s)].index, "failed", error=f"submitit job {s.job_id}: {one_line_error(e)}")


def _launch_ray(rcfg: RayLauncher, run_fn, jobs: Sequence[SweepJob]) -> Iterator[Outcome]:
    """One ``ray.remote`` task per job running :func:`execute`, yielded as they finish. The Ray
    this initialised is shut down at the end (a Ray started here stops; from a joined cluster this
    process disconnects), also when the sweep is interrupted (unfinished tasks cancelled first);
    a cluster that cannot be joined is a :class:`ConfigError` naming ``launcher.address``."""
    import ray
    started = False
    if not ray.is_initialized():
        if rcfg.address is None:
            # "local": a new Ray on this machine, even when RAY_ADDRESS or a running one is found
            ray.init(address="local", num_cpus=_cores(), include_dashboard=False)
        else:
            try:
                ray.init(address=rcfg.address)
            except ConnectionError as e:
                raise ConfigError(f"launcher.address: cannot join the Ray cluster at {rcfg.address!r} "
                                  f"({one_line_error(e)})") from None
        started = True
    # the workers are new interpreters: they import this package (execute, the run function's
    # module) from this process's sys.path, put on their PYTHONPATH. max_retries=0: a job whose
    # worker died is reported, as with the other launchers (a rerun of the sweep resumes it from
    # its checkpoint), not run again up to 3 times (Ray's default)
    env = {"env_vars": {"PYTHONPATH": _pythonpath_with_own_sys_path()}}
    task = ray.remote(execute).options(num_cpus=rcfg.num_cpus, max_retries=0, runtime_env=env)
    limit = rcfg.max_concurrent or len(jobs)
    queue, pending = list(jobs), {}
    try:
        with _sigterm_as_interrupt():
            while queue or pending:
                while queue and len(pending) < limit:
                    j = queue.pop(0)
                    pending[task.remote(run_fn, j.cfg, j.index, j.run_dir)] = j
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    j = pending.pop(ref)
                    try:
                        out = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - the task failed outside execute
                        out = Outcome(j.index, "failed", error=f"ray task: {_ray_error(e)}")
                    yield out
    finally:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _ray_error(e: BaseException) -> str:
    """One line for a Ray task that failed outside :func:`execute`: a worker that died
    (``WorkerCrashedError: The worker died unexpectedly ...``) or a task whose arguments the
    worker could not unpickle (``RaySystemError: System error: No module named ...``, the cause
    of Ray's ``RayTaskError``, whose own first line only names the task)."""
    import re
    cause = getattr(e, "cause", None)
    line = one_line_error(cause if isinstance(cause, BaseException) else e)
    return re.sub(r"\x1b\[[0-9;]*m", "", line)


# ============================================================================ the sweep
class SweepLog:
    """Lines to stderr and appended to ``<sweep dir>/sweep.log`` (with a time stamp)."""

    def __init__(self, path: Path, stream=None):
        self.path = path
        self.stream = stream if stream is not None else sys.stderr
        path.parent.mkdir(parents=True, exist_ok=True)

    def __call__(self, line: str) -> None:
        print(line, file=self.stream, flush=True)
        with open(self.path, "a") as fh:
            fh.write(time.strftime("%Y-%m-%d %H:%M:%S ") + line + "\n")


def run_sweep(run_fn: Callable, jobs: Sequence[SweepJob], launcher, sweep_dir: Path,
              name: str = "sweep", log: Optional[Callable[[str], None]] = None) -> list[Outcome]:
    """Run ``jobs`` with ``launcher`` (a :class:`LocalLauncher` / :class:`SlurmLauncher` /
    :class:`RayLauncher`); return one :class:`Outcome` per job, in the jobs' order. Finished jobs
    are skipped (module docstring). An ok job's metrics are read back from its ``metrics.json``
    (the same numbers whatever ran it), falling back to what ``run_fn`` returned when it wrote none."""
    import json
    log = log or SweepLog(sweep_dir / "sweep.log")
    n = len(jobs)
    outcomes: dict[int, Outcome] = {}
    todo = []
    for j in jobs:
        prev = finished(j)
        if prev is not None:
            outcomes[j.index] = Outcome(j.index, "ok", scalar_metrics(prev), skipped=True)
            log(f"[{j.index + 1}/{n}] {j.label}: skipped (done)")
        else:
            todo.append(j)
    if todo:
        kind = launcher_name(launcher)
        extra = ""
        if kind == "local":
            extra = f", n_jobs={min(launcher.n_jobs or _cores(), len(todo))}"
        elif kind == "ray":
            extra = f", address={launcher.address or 'a new local Ray'}, num_cpus={launcher.num_cpus} per job"
        log(f"launching {len(todo)} of {n} jobs with launcher={kind}{extra} into {sweep_dir}")
        if kind == "local":
            stream = _launch_local(launcher, run_fn, todo)
        elif kind == "ray":
            stream = _launch_ray(launcher, run_fn, todo)
        else:
            stream = _launch_slurm(launcher, run_fn, todo, sweep_dir, name)
        by_index = {j.index: j for j in todo}
        for out in stream:
            j = by_index[out.index]
            if out.status == "ok":
                mpath = j.run_dir / "metrics.json"
                if mpath.is_file():
                    out.metrics = scalar_metrics(json.loads(mpath.read_text()))
                log(f"[{j.index + 1}/{n}] {j.label}: done in {out.time_s:.1f} s")
            else:
                log(f"[{j.index + 1}/{n}] {j.label}: failed: {out.error}")
            outcomes[out.index] = out
    return [outcomes[j.index] for j in jobs]


def speedup_line(outcomes: Sequence[Outcome], wall_s: float) -> str:
    """The parallel speed-up of this launch: the sum of the jobs' own times (each job's
    ``wall_time_s`` from its metrics, else the time its call took) over the sweep's wall time.
    The jobs' times are measured beside each other, so on a machine they share (or that other
    work shares) this is an upper bound of the speed-up over running them in turn."""
    ran = [o for o in outcomes if not o.skipped]
    own = [o.metrics.get("wall_time_s") if isinstance(o.metrics.get("wall_time_s"), (int, float))
           else o.time_s for o in ran]
    total = float(sum(own))
    if not ran or wall_s <= 0 or not math.isfinite(total):
        return f"sweep wall time {wall_s:.1f} s"
    return (f"sweep wall time {wall_s:.1f} s for {len(ran)} jobs whose own times sum to {total:.1f} s "
            f"(speed-up {total / wall_s:.2f}x, if each job ran as fast alone as beside the others)")
