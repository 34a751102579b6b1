"""Atomic checkpoints and resume after SIGKILL (a real subprocess that kills itself after its
N-th checkpoint, see _kill_after_checkpoint.py)."""
import pickle
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_aif.experiments import runs
from torch_aif.experiments.runs import load_checkpoint, save_checkpoint

from .conftest import MLP, TINY

ROOT = Path(__file__).resolve().parents[2]


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "checkpoint.pt"
    save_checkpoint(p, {"step": 1, "x": torch.arange(3.0)})
    assert load_checkpoint(p)["step"] == 1

    def boom(src, dst):
        raise OSError("disk full")
    monkeypatch.setattr(runs.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(p, {"step": 2, "x": torch.arange(4.0)})
    monkeypatch.undo()
    ck = load_checkpoint(p)                       # the previous checkpoint, intact
    assert ck["step"] == 1 and torch.equal(ck["x"], torch.arange(3.0))
    assert sorted(f.name for f in tmp_path.iterdir()) == ["checkpoint.pt"]   # no temp file left


class _NotAllowed:
    pass


def test_checkpoint_loads_weights_only(tmp_path):
    p = tmp_path / "c.pt"
    save_checkpoint(p, {"g": torch.Generator().get_state(), "nested": {"a": [1, 2.5, "s", None]}})
    assert load_checkpoint(p)["nested"]["a"] == [1, 2.5, "s", None]

    torch.save({"x": _NotAllowed()}, p)
    with pytest.raises(pickle.UnpicklingError, match="weights_only"):   # refuses arbitrary objects
        load_checkpoint(p)


def _args(out, name, extra=()):
    return [sys.executable, "train/learn.py", f"out_dir={out}", f"name={name}", *TINY, *MLP,
            "learn.duration=0.3", "checkpoint_period=0.02", "tensorboard=false", "figures=false", *extra]


def _outputs(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    m.pop("wall_time_s")
    traj = dict(np.load(run_dir / "trajectory.npz"))
    ck = load_checkpoint(run_dir / "checkpoint.pt")
    return m, traj, ck


# learn.duration=0.3 at sim.dt=0.002: 150 steps, a checkpoint every 10 (checkpoint_period=0.02)
TOTAL_STEPS, CKPT_EVERY, KILL_AFTER = 150, 10, 3


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    ref = subprocess.run(_args(tmp_path, "ref"), cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert ref.returncode == 0, ref.stderr[-2000:]

    # the run kills itself (SIGKILL) right after writing its 3rd checkpoint: a known point, so
    # the test can never pass because the run happened to finish before a poll saw a checkpoint
    run_dir = tmp_path / "learn" / "kill"
    args = _args(tmp_path, "kill")
    killed = subprocess.run([sys.executable, str(Path(__file__).with_name("_kill_after_checkpoint.py")),
                             str(KILL_AFTER), *args[1:]], cwd=ROOT, env=env, capture_output=True,
                            text=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    assert not (run_dir / "metrics.json").exists(), "the run finished instead of being killed"
    assert not (run_dir / "trajectory.npz").exists()
    assert load_checkpoint(run_dir / "checkpoint.pt")["step"] == KILL_AFTER * CKPT_EVERY

    res = subprocess.run(_args(tmp_path, "kill"), cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]

    m_ref, tr_ref, ck_ref = _outputs(tmp_path / "learn" / "ref")
    m_res, tr_res, ck_res = _outputs(run_dir)
    assert m_res == m_ref
    assert tr_res.keys() == tr_ref.keys()
    for k in tr_ref:
        np.testing.assert_array_equal(tr_res[k], tr_ref[k], err_msg=k)
    for which in ("g_v", "h"):
        for k, v in ck_ref[which].items():
            if torch.is_tensor(v):
                assert torch.equal(v, ck_res[which][k]), f"{which}.{k}"
    assert ck_res["step"] == ck_ref["step"] == TOTAL_STEPS


def _tb_scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    ea = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    return {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}


@pytest.mark.slow
def test_sigkill_then_resume_gives_the_same_tensorboard_scalars(tmp_path):
    """Issue 14: the resumed run's event files read back as the uninterrupted run's (every tag,
    step and value; the killed run's events past its last checkpoint purged)."""
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    tb = ("tensorboard=true",)
    ref = subprocess.run(_args(tmp_path, "ref", tb), cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert ref.returncode == 0, ref.stderr[-2000:]
    args = _args(tmp_path, "kill", tb)
    killed = subprocess.run([sys.executable, str(Path(__file__).with_name("_kill_after_checkpoint.py")),
                             str(KILL_AFTER), *args[1:]], cwd=ROOT, env=env, capture_output=True,
                            text=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    res = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    a, b = _tb_scalars(tmp_path / "learn" / "ref"), _tb_scalars(tmp_path / "learn" / "kill")
    assert sorted(a) == sorted(b) and "heldout/nmse_h" in a
    for tag in a:
        assert [s for s, _ in b[tag]] == [s for s, _ in a[tag]], tag
        if not (tag.startswith("time/") or tag.endswith("_ms")):   # wall-clock timings differ
            assert b[tag] == a[tag], tag


def test_resume_with_a_different_config_is_refused(tmp_path):
    from torch_aif.experiments.config import ConfigError, compose
    from torch_aif.experiments.runs import Run
    cfg = compose("learn", [f"out_dir={tmp_path}", "name=x"])
    run = Run(cfg, "learn")
    run.save({"step": 1})
    cfg2 = compose("learn", [f"out_dir={tmp_path}", "name=x", "seed=5"])
    with pytest.raises(ConfigError, match=r"^seed: differs from the checkpointed run"):
        Run(cfg2, "learn")
    Run(compose("learn", [f"out_dir={tmp_path}", "name=x", "seed=5", "resume=false"]), "learn")
    assert not (tmp_path / "learn" / "x" / "checkpoint.pt").exists()
