"""The log points of :class:`torch_aif.experiments.loop.StepLoop` (quick, no slow mark).

The loop is driven directly with a fake run (no simulation, no tensorboard): which steps it
logs, with and without ``log_at_end``, with the log after or before the step, and that a run
interrupted between checkpoints and resumed logs the same points as an uninterrupted one (the
fake writer purges on resume as :meth:`~torch_aif.experiments.runs.Run.open_writer` documents).
Then ``adapt`` and ``perceive`` on a few steps that ``log_period`` does not divide: their final
step is a log point, as ``reach``'s is (``test_loop_resume.py``, slow, resumes all three and ``learn``).
"""
from types import SimpleNamespace

import numpy as np
import pytest

from torch_aif.experiments import cli
from torch_aif.experiments.loop import StepLoop

from .conftest import TINY


class FakeRun:
    """What :class:`StepLoop` uses of a :class:`~torch_aif.experiments.runs.Run`: the log points
    written (``events``: ``(step, sc)``) and the last checkpoint, with the resume purge."""

    def __init__(self, every_log=2, every_ckpt=5, resume=False, events=(), ckpt=None):
        self.cfg = SimpleNamespace(log_period=every_log * 0.5, checkpoint_period=every_ckpt * 0.5,
                                   progress=False, resume=resume)
        self.events, self.ckpt = list(events), ckpt

    def load(self):
        return self.ckpt if self.cfg.resume else None

    def save(self, state):
        self.ckpt = dict(state)

    def open_writer(self, start_step=0, keep_start=True):
        if start_step > 0:
            purge = start_step + 1 if keep_start else start_step
            self.events = [e for e in self.events if e[0] < purge]

    def scalars(self, step, values):
        self.events.append((step, dict(values)))


class Crash(Exception):
    pass


def _drive(run, total, crash_at=None, **kw):
    """A run of ``total`` steps of 0.5 s whose state is the list of steps done; its log point
    ``k`` records ``k`` and the state's length. ``crash_at``: raise :class:`Crash` right after
    log point ``crash_at`` was written."""
    loop = StepLoop(run, total, 0.5, **kw)
    done = []

    def restore(ckpt):
        done[:] = ckpt["sim"]

    def log(k):
        return {"k": k, "done": len(done)}

    real_scalars = run.scalars

    def scalars(step, values):
        real_scalars(step, values)
        if step == crash_at:
            raise Crash
    run.scalars = scalars
    loop.start(restore)
    try:
        return loop.run("test", step=done.append, log=log, state=lambda: {"sim": list(done)})
    finally:
        del run.scalars                 # the class's method again


def _steps(run):
    return [s for s, _ in run.events]


@pytest.mark.parametrize("total, log_at_end, expected", [
    (6, False, [2, 4, 6]), (7, False, [2, 4, 6]),           # the cadence alone
    (6, True, [2, 4, 6]), (7, True, [2, 4, 6, 7]),          # ... and step total (reach, adapt)
    (1, True, [1]),
])
def test_log_after_the_step(total, log_at_end, expected):
    run = FakeRun()
    assert _drive(run, total, log_at_end=log_at_end) == total
    assert _steps(run) == expected
    # log point k comes after the step to k: the world has done k steps
    assert all(sc["done"] == k for k, sc in run.events)
    assert all("time/step_ms" in sc for _, sc in run.events)


@pytest.mark.parametrize("total, log_at_end, expected", [
    (7, False, [0, 2, 4, 6]), (8, False, [0, 2, 4, 6]),     # the cadence alone
    (7, True, [0, 2, 4, 6]), (8, True, [0, 2, 4, 6, 7]),    # ... and step total - 1 (perceive)
    (1, True, [0]), (2, True, [0, 1]),
])
def test_log_before_the_step(total, log_at_end, expected):
    run = FakeRun()
    assert _drive(run, total, log_before_step=True, log_at_end=log_at_end) == total
    assert _steps(run) == expected
    # log point k comes before the step from k: the world has done k steps
    assert all(sc["done"] == k for k, sc in run.events)


# after the step: 13 steps, log points 2, 4, ..., 12 and 13 (the end), checkpoints at 5, 10, 13;
# before the step: 14 steps, log points 0, 2, ..., 12 and 13 (the last), checkpoints at 5, 10, 14
@pytest.mark.parametrize("before, total, crash_at", [
    (False, 13, 6), (False, 13, 10), (False, 13, 12), (False, 13, 13),
    (True, 14, 6), (True, 14, 10), (True, 14, 12), (True, 14, 13),
])
def test_interrupted_and_resumed_logs_the_same_points(before, total, crash_at):
    """A crash right after log point ``crash_at`` (10: with the log after the step, before the
    checkpoint of step 10 is written; with it before, after; 13: the log_at_end point, before the
    final checkpoint), then a resume from the last checkpoint: the same log points as a run that
    was not interrupted, each once, with the same values."""
    ref = FakeRun()
    _drive(ref, total, log_before_step=before, log_at_end=True)
    assert crash_at in _steps(ref) and _steps(ref)[-1] == 13
    run = FakeRun()
    with pytest.raises(Crash):
        _drive(run, total, crash_at=crash_at, log_before_step=before, log_at_end=True)
    resumed = FakeRun(resume=True, events=run.events, ckpt=run.ckpt)
    assert _drive(resumed, total, log_before_step=before, log_at_end=True) == total

    def values(r):
        return [(k, {t: v for t, v in sc.items() if t != "time/step_ms"}) for k, sc in r.events]
    assert values(resumed) == values(ref)


# ---------------------------------------------------------------------------- the drivers
def _logged_steps(monkeypatch, tmp_path, experiment, *args):
    """Run ``experiment`` (dt 0.002, a log point every 2 steps) and return the steps of its log
    points (the calls of its own ``Run.scalars`` with the loop's ``time/step_ms``, not those of a
    ``learn`` stage before it) and its trajectory's times."""
    from importlib import import_module

    from torch_aif.experiments import runs
    real, steps = runs.Run.scalars, []

    def scalars(self, step, values):
        if self.experiment == experiment and "time/step_ms" in values:
            steps.append(step)
        real(self, step, values)
    monkeypatch.setattr(runs.Run, "scalars", scalars)
    fn = getattr(import_module(f"torch_aif.experiments.{experiment}"), f"run_{experiment}")
    argv = [f"out_dir={tmp_path}", "name=t", "threads=0", *TINY, "tensorboard=false", "figures=false", *args]
    assert cli.main(experiment, fn, argv) == 0
    with np.load(tmp_path / experiment / "t" / "trajectory.npz") as z:
        return steps, z["t"]


def test_perceive_logs_its_last_step(monkeypatch, tmp_path):
    # 4 steps: the beliefs of steps 0 and 2 by the cadence, and of step 3, the last one
    steps, t = _logged_steps(monkeypatch, tmp_path, "perceive", "predictor=analytic", "duration=0.008",
                             "settle=0.002", "batch=1")
    assert steps == [0, 2, 3]
    np.testing.assert_allclose(t, [0.0, 0.004, 0.006])


def test_adapt_logs_its_final_step(monkeypatch, tmp_path):
    # 5 steps: steps 2 and 4 by the cadence and step 5, the end (after a learn stage of 10 steps;
    # h is updated online at step 4, the first update with samples)
    steps, t = _logged_steps(monkeypatch, tmp_path, "adapt", "h=inertial", "duration=0.01", "attach_at=0.004",
                             "goal_period=0.004", "online.sample_period=0.002", "online.update_period=0.004",
                             "online.recent_window=0.004", "learn.duration=0.02", "learn.update_period=0.008",
                             "learn.eval_period=0.02", "learn.heldout_duration=0.008")
    assert steps == [2, 4, 5]
    np.testing.assert_allclose(t, [0.004, 0.008, 0.01])
