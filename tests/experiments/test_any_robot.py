"""The experiments on robots other than the default arm, with the one default config (issue 10):
n-agnostic goals and start posture, zoo robots and a URDF path, the scaled oscillator and agent
config recorded in body.json, the any-robot protocol script. Tiny runs: seconds, not minutes."""
import json
from pathlib import Path

import pytest
import torch

from torch_aif.experiments import cli
from torch_aif.experiments.reach import goal_box, home_goal, home_posture, run_reach
from torch_aif.robot import DEFAULT_URDF, Arm

from .conftest import MLP, TINY

ROOT = Path(__file__).resolve().parents[2]
ARM3 = str(ROOT / "tests" / "assets" / "arm3dof_skew.urdf")
pytest.importorskip("cmeel")  # example-robot-data (the [robots] extra, in [test])


def test_home_goal_is_the_papers_goal_on_the_default_arm():
    arm = Arm.from_urdf(DEFAULT_URDF)
    assert torch.equal(home_posture(arm), torch.zeros(2, dtype=torch.float64))
    assert torch.allclose(home_goal(arm), torch.tensor([0.1, -0.1], dtype=torch.float64))


def test_home_posture_and_goal_lie_inside_the_goal_box_of_the_panda():
    from torch_aif.robot import load_zoo_arm
    arm = load_zoo_arm("panda")
    lo, hi = goal_box(arm, 0.0, 0.1)
    q0, qg = home_posture(arm), home_goal(arm)
    # panda_joint4's range is [-3.07, -0.07]: 0 lies outside it, the home posture does not
    assert float(arm.q_upper[3]) < 0 and float(q0[3]) <= float(arm.q_upper[3]) - 0.1 * 3.0 + 1e-12
    for q in (q0, qg):
        assert bool(((q >= lo - 1e-12) & (q <= hi + 1e-12)).all())
    assert float((qg - q0).abs().max()) <= 0.1 + 1e-12


def test_goal_box_shrinks_by_the_larger_margin():
    arm = Arm.from_urdf(DEFAULT_URDF)             # ranges 3.0 and 2.6 rad
    lo, hi = goal_box(arm, 0.2, 0.1)
    assert torch.allclose(lo, torch.tensor([-1.2, -1.04], dtype=torch.float64))
    lo, hi = goal_box(arm, 0.5, 0.1)
    assert torch.allclose(hi, torch.tensor([1.0, 0.8], dtype=torch.float64))


def _run(experiment, fn, out, *overrides, name="t"):
    argv = [f"out_dir={out}", f"name={name}", "threads=0", *TINY, *overrides]
    assert cli.main(experiment, fn, argv) == 0
    d = Path(out) / experiment / name
    return d, json.loads((d / "metrics.json").read_text()), json.loads((d / "body.json").read_text())


@pytest.mark.slow
def test_reach_on_the_panda_as_shipped(tmp_path):
    d, m, body = _run("reach", run_reach, tmp_path, "robot=panda", "predictor=analytic", "duration=0.01",
                      "goal.n_random=1")
    assert m["n_goals"] == 2 and m["diverged"] == 0
    assert body["n_dof"] == 7 and body["ee_link"] == "panda_hand"
    assert set(body["locked_joints"]) == {"panda_finger_joint1", "panda_finger_joint2"}
    assert body["camera"]["placement"]["mode"] == "auto"
    # the agent config in use was sized to the body: the Panda's h term is far stiffer
    assert body["body_scales"]["n_dof"] == 7
    assert body["agent_config"]["p_h"] < 0.02 and body["agent_config"]["torque_limit"] == body["effort_limit"]


@pytest.mark.slow
def test_image_goal_without_v_is_the_home_goals_image(tmp_path):
    d, m, _ = _run("reach", run_reach, tmp_path, f"robot.urdf={ARM3}", "predictor=analytic", "duration=0.01",
                   "goal.kind=image")
    assert m["goal_kind"] == "image" and m["n_goals"] == 1


def test_learn_on_a_3dof_urdf_uses_the_scaled_oscillator(tmp_path):
    from torch_aif.experiments.learn import run_learn
    d, m, body = _run("learn", run_learn, tmp_path, f"robot.urdf={ARM3}", *MLP)
    opts = body["oscillator_options"]
    assert all(len(opts[k]) == 3 for k in ("gain", "kp", "kd", "bias", "tau_r"))
    assert m["samples_h"] > 0


def test_unscaled_two_joint_oscillator_on_a_3dof_arm_is_a_one_line_error(tmp_path, capsys):
    from torch_aif.experiments.learn import run_learn
    argv = [f"out_dir={tmp_path}", *TINY, f"robot.urdf={ARM3}", "oscillator@learn.oscillator=default_arm"]
    assert cli.main("learn", run_learn, argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the auto-camera line (printed once per process, so only if no earlier test built this arm's
    # camera) may come first; the error is the last line, and the only one
    assert [ln for ln in err if ln.startswith("error:")] == err[-1:], err
    assert err[-1].startswith("error: learn.oscillator.options:"), err
    assert all(ln.startswith(("error:", "robot.camera: auto camera")) for ln in err), err


@pytest.mark.slow
def test_any_robot_protocol_script(tmp_path):
    from torch_aif.experiments.robots import main
    out = tmp_path / "res"
    assert main(["--robots", "arm3dof", "--duration", "0.01", "--explore-duration", "0.05", "--goals", "1",
                 "--image-goals", "1", "--out", str(out), "sim.dt=0.002", "log_period=0.004"]) == 0
    assert {"explore.json", "reach_joint_analytic.json", "reach_image_analytic.json", "body.json"} <= \
        {p.name for p in (out / "arm3dof").iterdir()}
    table = (out / "table_analytic.md").read_text()
    assert table.splitlines()[2].startswith("| arm3dof |") and "2/2" not in table.splitlines()[0]
