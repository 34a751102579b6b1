import json
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def _explore(argv):
    """``train/explore.py argv`` in-process: the same command line as every script (cli.main)."""
    from torch_aif.experiments import cli
    from torch_aif.experiments.explore import run_explore
    return cli.main("explore", run_explore, argv)


@pytest.mark.slow
def test_explore_end_to_end(tmp_path, capsys):
    rc = _explore(["duration=1", "sim.dt=0.002", f"out_dir={tmp_path}", "name=t", "threads=0"])
    assert rc == 0
    run = tmp_path / "explore" / "t"
    png = run / "fig3_exploration.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((run / "tb").glob("events.out.tfevents.*"))
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["steps"] == 500
    # the coverage recomputed independently from the saved trajectory (numpy, every step): the
    # share of the 10 x 10 cells of the URDF box that q visited (1 s visits some, not all)
    with np.load(run / "trajectory.npz") as z:
        q = z["q"]
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    import torch_aif.robot as robot
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF)
    lo, hi = arm.q_lower.double().numpy(), arm.q_upper.double().numpy()   # finite on this arm
    bins = cfg["coverage_bins"]
    cells = np.clip(np.floor((q - lo) / (hi - lo) * bins).astype(int), 0, bins - 1)
    expected = len({tuple(c) for c in cells}) / bins ** 2
    assert 0.0 < expected < 1.0
    assert metrics["grid_fraction"] == pytest.approx(expected)
    # the speeds against the URDF velocity limits, recomputed from the saved trajectory
    with np.load(run / "trajectory.npz") as z:
        ratio = np.abs(z["qd"]) / arm.velocity_limit.double().numpy()
    assert metrics["peak_speed_ratio"] == pytest.approx(ratio.max(0).tolist())
    assert metrics["over_velocity_limit_fraction"] == pytest.approx(float((ratio > 1).any(-1).mean()))
    assert "duration: 1.0" in (run / "config.yaml").read_text()
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1].startswith(f"run dir: {run}")    # printed last, as by every script
    # the tensorboard file holds the q and tau scalars and the figure
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    tags = acc.Tags()
    assert {"q/shoulder", "q/elbow", "tau/shoulder", "tau/elbow"} <= set(tags["scalars"])
    assert any(t.startswith("fig3") for t in tags["images"])
    assert len(acc.Scalars("q/shoulder")) == 101  # every 10 ms (5 steps of 2 ms) of 1 s, both ends


@pytest.mark.parametrize("override,key", [("duration=-1", "duration"), ("sim.integrator=euler", "sim.integrator"),
                                          ("bogus=1", "bogus"), ("oscillator.options.gainz=1", "oscillator.options.gainz")])
def test_explore_config_errors_name_the_key(tmp_path, capsys, override, key):
    rc = _explore([override, f"out_dir={tmp_path}"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and key in err and len(err.strip().splitlines()) == 1


def test_explore_in_the_mujoco_world_records_what_the_detector_saw(tmp_path):
    """``explore sim=mujoco``: the image path is the rendered camera's detections, one per frame
    (every ``camera_period`` steps), written beside the projection they are checked against; the
    metrics are recomputed from the saved trajectory; the frames go to camera.gif."""
    pytest.importorskip("mujoco")
    import torch_aif  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
    rc = _explore(["sim=mujoco", "duration=0.5", f"out_dir={tmp_path}", "name=mj", "tensorboard=false"])
    assert rc == 0
    run = tmp_path / "explore" / "mj"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["steps"] == 500 and metrics["frames"] == 51      # 100 Hz camera, reset included
    with np.load(run / "trajectory.npz") as z:
        vd, vp, seen, tf, q = z["v_detected"], z["v_projected"], z["visible_detected"], z["t_frame"], z["q"]
    assert vd.shape == vp.shape == (51, 2) and seen.shape == (51,) and tf[1] == pytest.approx(0.01)
    assert len(q) == 501
    assert metrics["detected_fraction"] == pytest.approx(seen.mean())
    assert 0.5 < seen.mean() <= 1.0        # the default arm's marker is in view while it explores
    err = np.linalg.norm(vd[seen] - vp[seen], axis=-1)
    assert metrics["detection_error_px_rms"] == pytest.approx(np.sqrt((err ** 2).mean()))
    assert 0.0 < metrics["detection_error_px_rms"] < 1.0    # a detector, not the projection
    assert (run / "camera.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert (run / "fig3_exploration.png").exists()
