"""Resume between two checkpoints: reach, adapt, perceive and learn (the experiments of
``torch_aif.experiments.loop.StepLoop``) are interrupted after a log point that follows a
checkpoint, then resumed; the resumed run's tensorboard scalars equal an uninterrupted run's
(every tag, step and value; wall-clock timings compared by step only), as issue 14 asks, the
final log point (``log_at_end``) included: for reach, adapt and perceive the cadence alone skips
the last step logged (step 25). learn has no ``log_at_end`` (its last log point is step 24, by
the cadence); its held-out evaluation comes every 6 steps and at the end (step 25), its learner
updates every 10 steps, and the crash (at the log point of step 12) comes after the checkpoint
of step 10, before the update of step 20, with the evaluation of step 12 logged or not.

The interruption is a ``KeyboardInterrupt`` raised inside ``Run.scalars`` right after the writer
was flushed, the worst case of a real crash: the killed run's events past its last checkpoint are
on disk and must be purged, not duplicated. Analytic models, except adapt's ``h``, which it
learns online (``h=inertial``, after a short learning stage), and learn's two small mlps (with
their Adam states and replay buffers in the checkpoint).
"""
import pytest

from torch_aif.experiments import cli

from .conftest import MLP, TINY

# 0.05 s at dt 0.002: 25 steps, a log point every 2 steps and at step 25 (reach, adapt: log_at_end), a
# checkpoint every 5; perceive 0.052 s: 26 steps, its beliefs of steps 0, 2, ..., 24 and 25 (log_at_end)
COMMON = [*TINY, "predictor=analytic", "tensorboard=true", "checkpoint_period=0.01"]
CASES = {
    "reach": ["duration=0.05", "goal.q=[0.1,-0.1]", "goal.n_random=1"],
    "perceive": ["duration=0.052", "settle=0.02", "batch=2"],
    "adapt": ["h=inertial", "duration=0.05", "attach_at=0.02", "goal_period=0.02", "online.sample_period=0.004",
              "online.update_period=0.02", "online.recent_window=0.008"],
    "learn": ["g_v=mlp", "h=mlp", *MLP, "learn.duration=0.05", "learn.eval_period=0.012"],
    # reach with both models learned in the run and learned online while acting (h and g_v:
    # their Adam states and replay buffers in the checkpoint)
    # (the models from a short learn run first: pretrained=...); adapt the same
    "reach_online": ["duration=0.05", "goal.q=[0.1,-0.1]", "goal.n_random=1", "predictor=mlp", *MLP,
                     "online.sample_period=0.004", "online.update_period=0.01", "online.learn_g_v=true"],
    "adapt_online": ["predictor=mlp", *MLP, "duration=0.05", "attach_at=0.02", "goal_period=0.02",
                     "online.sample_period=0.004", "online.update_period=0.01", "online.recent_window=0.008",
                     "online.learn_g_v=true"],
    # the belief step at speed: predict_jerk reads the previous step's action (the state's a)
    "reach_implicit": ["duration=0.05", "goal.q=[0.1,-0.1]", "goal.n_random=1", "agent.scheme=implicit",
                       "agent.predict_jerk=true"],
    "perceive_implicit": ["duration=0.052", "settle=0.02", "batch=2", "agent.scheme=implicit",
                          "agent.predict_jerk=true"],
}
#: the step of the last ``time/step_ms`` point
LAST_LOG = {"reach": 25, "perceive": 25, "adapt": 25, "learn": 24, "reach_online": 25, "adapt_online": 25,
            "reach_implicit": 25, "perceive_implicit": 25}


def _run(case, out, name, args):
    from importlib import import_module
    experiment = case.split("_")[0]
    fn = getattr(import_module(f"torch_aif.experiments.{experiment}"), f"run_{experiment}")
    return cli.main(experiment, fn, [f"out_dir={out}", f"name={name}", "threads=0", *COMMON, *args])


def _tb_scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    ea = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    return {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}


@pytest.mark.slow
@pytest.mark.parametrize("experiment", sorted(CASES))
def test_interrupted_between_checkpoints_resumes_the_same_tensorboard_stream(tmp_path, monkeypatch, crash_after,
                                                                              experiment):
    args = CASES[experiment]
    if experiment.endswith("_online"):
        assert _run("learn", tmp_path, "models", CASES["learn"]) == 0
        args = [*args, f"pretrained={tmp_path / 'learn' / 'models'}"]
    assert _run(experiment, tmp_path, "ref", args) == 0

    # the crash: at the first log point at or after the 2nd checkpoint's step, once it is on disk
    crash_after(lambda saved, step, values: len(saved) == 2 and step > saved[-1] - 1
                and any(k.startswith("time/") for k in values))
    with pytest.raises(KeyboardInterrupt):
        _run(experiment, tmp_path, "crash", args)
    monkeypatch.undo()
    crashed = tmp_path / experiment.split("_")[0] / "crash"
    assert not (crashed / "metrics.json").exists()
    assert _run(experiment, tmp_path, "crash", args) == 0

    a, b = _tb_scalars(tmp_path / experiment.split("_")[0] / "ref"), _tb_scalars(crashed)
    if experiment.endswith("_online"):     # both models learned while acting
        assert "learn/h/loss" in a and "learn/g_v/loss" in a
    assert sorted(a) == sorted(b)
    assert a["time/step_ms"][-1][0] == LAST_LOG[experiment]   # reach, adapt, perceive: by log_at_end
    if experiment == "learn":
        assert [s for s, _ in a["heldout/nmse_h"]] == [6, 12, 18, 24, 25]
        assert [s for s, _ in a["learn/h/update_ms"]] == [10, 20]
    for tag in a:
        assert [s for s, _ in b[tag]] == [s for s, _ in a[tag]], tag
        if not (tag.startswith("time/") or tag.endswith("_ms")):
            assert b[tag] == a[tag], tag
