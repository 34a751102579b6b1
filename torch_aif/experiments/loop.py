"""The step loop that ``reach``, ``adapt``, ``perceive`` and ``learn`` share (:class:`StepLoop`).

Each of these experiments advances its simulation one step at a time, from step 0 (or from the
step of its checkpoint) to ``total``, logs every ``log_period`` s of simulated time (``reach``,
``adapt`` and ``perceive`` also at their last step: they pass ``log_at_end=True``), and
checkpoints every ``checkpoint_period`` s and at the end. The loop holds what is the same in all
four: the step counter, the two cadences, the wall-clock time per step (the tensorboard scalar
``time/step_ms``), the progress bar, and resuming from / writing the checkpoint. The experiment
passes in what is its own, as plain callables: what one step does, what it does after a step
(untimed; ``learn``: its held-out evaluation every ``eval_period`` and at the end), what a log
point records and returns as scalars, and what its checkpoint holds (and how to put it back).

It lives in its own module, next to :mod:`.runs` (run directories, tensorboard, checkpoint
files), which it uses: ``runs`` knows nothing of steps.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Mapping

from .runs import Run, progress


class StepLoop:
    """Steps ``k = start, ..., total - 1`` of one run; iteration ``k`` takes the world from step ``k``
    to step ``k + 1``.

    Args:
        run: the :class:`~.runs.Run` (checkpoint file, tensorboard writer, ``cfg.progress``,
            ``cfg.log_period``, ``cfg.checkpoint_period``).
        total: the number of steps of the run.
        dt: the simulation step [s]. Log points come every
            ``every_log = max(1, round(cfg.log_period / dt))`` steps, checkpoints every
            ``every_ckpt = max(1, round(cfg.checkpoint_period / dt))`` steps and at step ``total``.
        log_before_step: log step ``k`` inside iteration ``k``, between ``before(k)`` and
            ``step(k)``, when ``k % every_log == 0`` (``perceive``: the belief the agent inferred
            at step ``k``, before the world moves). Default: log after ``step``, at the step
            ``k + 1`` the world reached, when ``every_log`` divides it.
        log_at_end: also log the run's last step when the cadence skips it (``reach``,
            ``adapt``, ``perceive``; not ``learn``): with the log after the step, step ``total``
            (the world's final state) when ``every_log`` does not divide it; with
            ``log_before_step``, step ``total - 1`` (the last belief inferred: nothing is
            inferred at ``total``) when ``every_log`` does not divide that.

    :meth:`start` resumes from the checkpoint (or not) and opens the tensorboard writer;
    :meth:`run` then does, in iteration ``k`` (``log`` etc. are the experiment's callables)::

        t0 = perf_counter()
        before(k)                            # when given
        log point k                          # if log_before_step and
                                             #    (k % every_log == 0 or log_at_end and k == total - 1)
        step(k)
        k += 1
        step time += perf_counter() - t0
        after(k)                             # when given (not timed)
        log point k                          # if not log_before_step and
                                             #    (k % every_log == 0 or log_at_end and k == total)
        run.save({"step": k, **state()})     # if k % every_ckpt == 0 or k == total
        progress bar + 1

    A log point ``k``: ``sc = log(k)`` (the experiment records what it keeps and returns its
    scalars, a dict), then ``sc["time/step_ms"]`` is set to ``1e3 * step time / every_log`` (the
    step time summed since the previous log point; with ``log_before_step`` it includes the log
    points in between), the step time is reset to 0 and ``run.scalars(k, sc)`` writes them.
    The step time starts at 0 in every process (also when resuming); the divisor stays
    ``every_log`` at a ``log_at_end`` point too, which closes a shorter period.

    While :meth:`run` runs, :attr:`bar` is its progress bar (else ``None``), for a callable that
    shows a value on it (``learn``: ``loop.bar.set_postfix(...)`` with its held-out nMSE).
    """

    def __init__(self, run: Run, total: int, dt: float, *, log_before_step: bool = False,
                 log_at_end: bool = False):
        self._run, self.total = run, total
        self.every_log = max(1, round(run.cfg.log_period / dt))
        self.every_ckpt = max(1, round(run.cfg.checkpoint_period / dt))
        self.log_before_step, self.log_at_end = log_before_step, log_at_end
        self.k = 0   # the step the world is at
        self.bar = None

    def start(self, restore: Callable[[dict], None]) -> dict | None:
        """Resume, then open the tensorboard writer at step :attr:`k`.

        With ``cfg.resume`` and a checkpoint of this loop in the run directory (a dict with
        ``"sim"``, as every ``state()`` of these experiments has) ``restore(ckpt)`` puts the
        experiment's state back and :attr:`k` becomes ``ckpt["step"]``. The writer then drops the
        events of the steps after :attr:`k`, and with ``log_before_step`` those of :attr:`k` too
        (they are logged again in iteration :attr:`k`; see :meth:`~.runs.Run.open_writer`). Returns the
        checkpoint it resumed from, ``None`` for a fresh start (``k = 0``)."""
        ckpt = self._run.load()
        if ckpt is None or "sim" not in ckpt:
            ckpt = None
        else:
            restore(ckpt)
            self.k = int(ckpt["step"])
        self._run.open_writer(self.k, keep_start=not self.log_before_step)
        return ckpt

    def run(self, desc: str, *, step: Callable[[int], None], log: Callable[[int], dict],
            state: Callable[[], Mapping[str, Any]], before: Callable[[int], None] | None = None,
            after: Callable[[int], None] | None = None) -> int:
        """Run the iterations from :attr:`k` to ``total`` in the order of the class docstring
        (``desc``: the progress bar's label); returns the final step (``total``)."""
        run, total, k = self._run, self.total, self.k
        t_step = 0.0

        def log_point(k):
            nonlocal t_step
            sc = log(k)
            sc["time/step_ms"] = 1e3 * t_step / self.every_log
            t_step = 0.0
            run.scalars(k, sc)

        with progress(total, run.cfg.progress, desc, initial=k) as bar:
            self.bar = bar
            while k < total:
                t0 = time.perf_counter()
                if before is not None:
                    before(k)
                if self.log_before_step and (k % self.every_log == 0 or (self.log_at_end and k == total - 1)):
                    log_point(k)
                step(k)
                k += 1
                t_step += time.perf_counter() - t0
                if after is not None:
                    after(k)
                if not self.log_before_step and (k % self.every_log == 0 or (self.log_at_end and k == total)):
                    log_point(k)
                if k % self.every_ckpt == 0 or k == total:
                    run.save({"step": k, **state()})
                bar.update(1)
        self.k, self.bar = k, None
        return k
