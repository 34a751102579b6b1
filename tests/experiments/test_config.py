"""Config loading: every bad config fails at load time with one line naming the key."""
import subprocess
import sys
from pathlib import Path

import pytest

from torch_aif.experiments.config import ConfigError, compose, expand_sweep, load_config
from torch_aif.experiments.schemas import SCHEMAS, LearnConfig

ROOT = Path(__file__).resolve().parents[2]

# (config name, overrides, the key the message must start with, a word it must contain)
BAD = [
    ("learn", ["foo=1"], "foo", "not in"),                                   # unknown top-level key
    ("learn", ["robot.foo.bar=1"], "robot.foo", "not in"),                   # unknown nested key
    ("learn", ["seed=abc"], "seed", "converted"),                            # wrong type
    ("learn", ["sim.camera_period=0.5"], "sim.camera_period", "converted"),  # float for an int
    ("learn", ["sim.dt=0"], "sim.dt", "> 0"),                                # dt <= 0
    ("learn", ["sim.dt=-0.001"], "sim.dt", "> 0"),
    ("learn", ["sim.integrator=euler"], "sim.integrator", "one of"),         # bad integrator
    ("learn", ["sim.noise.q=-0.1"], "sim.noise.q", ">= 0"),                  # negative noise
    ("explore", ["sim=mujoco", "sim.mujoco.link_radius=0.05"], "sim.mujoco.link_radius", "< marker_radius"),
    ("learn", ["+h.options.structure=lagrangian"], "h.options.structure", "one of"),
    ("reach", ["agent.p_q=-1.0"], "agent.p_q", ">= 0"),                      # negative precision
    ("reach", ["agent.k2=0"], "agent.k2", "> 0"),                            # zero belief rate
    ("reach", ["agent.goal_form=foo"], "agent.goal_form", "one of"),
    ("perceive", ["agent.scheme=rk4"], "agent.scheme", "one of"),            # unknown belief step
    ("perceive", ["agent.scheme=euler", "agent.predict_jerk=true"], "agent.predict_jerk", "euler"),
    ("reach", ["online.lr=0"], "online.lr", "> 0"),                          # online learning rate
    ("reach", ["online.average_tau=-1"], "online.average_tau", ">= 0"),      # served-weight averaging
    ("reach", ["online.qdd_glitch=median"], "online.qdd_glitch", "one of"),   # glitching windows: drop | replace
    ("adapt", ["online.change_statistic=mode"], "online.change_statistic", "one of"),
    ("learn", ["h.kind=transformer"], "h.kind", "one of"),                   # unknown predictor kind
    ("learn", ["h=transformer"], "h", "unknown choice"),                     # unknown predictor group
    ("learn", ["predictor=nn"], "predictor", "unknown choice"),
    ("learn", ["+h.options.depth=3"], "h.options.depth", "unknown option"),  # option the learner lacks
    ("learn", ["h.options.depth=3"], "h.options.depth", "+"),                # new option without the +
    ("learn", ["+h.options.replay_ratio=0"], "h.options.replay_ratio", "> 0"),  # mlp training budget
    ("learn", ["g_v.options.max_grad_norm=-1"], "g_v.options.max_grad_norm", ">= 0"),
    ("learn", ["h.options.steps_per_update=0"], "h.options.steps_per_update", ">= 1"),
    ("learn", ["robot.urdf=/no/such/arm.urdf"], "robot.urdf", "not found"),  # missing URDF
    ("learn", ["robot.gravity=[0,0]"], "robot.gravity", "3 values"),
    ("learn", ["robot.payload.mass=-1"], "robot.payload.mass", ">= 0"),
    ("learn", ["robot.urdf=no_such_robot"], "robot.urdf", "unknown zoo robot"),  # neither file nor zoo name
    ("learn", ["robot.urdf=arms/no_such.urdf"], "robot.urdf", "file not found"),
    ("learn", ["+robot.locked_joints.j1=abc"], "robot.locked_joints.j1", "converted"),
    # the camera (CameraConfig.check)
    ("learn", ["robot.camera.xyz=[1,0,1]", "robot.camera.look_at=[1,0,1]"], "robot.camera.look_at",
     "equals the eye robot.camera.xyz"),
    ("learn", ["robot.camera.xyz=[1,0,1]", "robot.camera.rpy=[0,0,0]", "robot.camera.look_at=[0,0,0]"],
     "robot.camera.rpy", "give rpy or look_at, not both"),
    ("learn", ["robot.camera.frame=camera_optical_frame", "robot.camera.xyz=[1,0,1]"], "robot.camera.xyz",
     "not both"),
    ("learn", ["robot.camera.frame=camera_optical_frame", "robot.camera.parent=forearm"], "robot.camera.parent",
     "not both"),
    ("learn", ["robot.camera.xyz=[1,0,1]"], "robot.camera.rpy", "orientation"),
    ("learn", ["robot.camera.look_at=[0,0,0]"], "robot.camera.xyz", "position is needed"),
    ("learn", ["robot.camera.xyz=[0,0,2]", "robot.camera.look_at=[0,0,0]"], "robot.camera.up", "parallel"),
    ("learn", ["robot.camera.xyz=[0,1,2]", "robot.camera.look_at=[0,0,0]", "robot.camera.up=[0,0,0]"],
     "robot.camera.up", "zero"),
    ("learn", ["robot.camera.xyz=[1,0]", "robot.camera.rpy=[0,0,0]"], "robot.camera.xyz", "3 values"),
    ("learn", ["robot.camera.mode=fisheye"], "robot.camera.mode", "one of"),
    ("learn", ["robot.camera.mode=auto", "robot.camera.frame=ee_link"], "robot.camera.frame", "mode=auto"),
    ("learn", ["robot.camera.mode=default", "robot.camera.xyz=[1,0,1]"], "robot.camera.xyz", "mode=default"),
    ("learn", ["robot.camera.mode=frame"], "robot.camera.frame", "needs frame"),
    ("learn", ["robot.camera.mode=pose", "robot.camera.rpy=[0,0,0]"], "robot.camera.xyz", "position is needed"),
    ("learn", ["robot.camera.fill=1.5"], "robot.camera.fill", "(0, 1]"),
    ("learn", ["robot.camera.fill=0"], "robot.camera.fill", "(0, 1]"),
    ("learn", ["robot.camera.fx=0"], "robot.camera.fx", "> 0"),
    ("learn", ["robot.camera.samples=3"], "robot.camera.samples", ">= 16"),
    ("reach", ["goal.v=[1,2,3]", "goal.kind=image"], "goal.v", "2 values"),  # bad goal shape
    ("reach", ["goal.kind=image", "goal.q=[0.1,-0.1]"], "goal.q", "set for an image goal"),
    ("reach", ["goal.v=[100,100]"], "goal.v", "set for a joint goal"),
    ("reach", ["goal.margin_fraction=0.5"], "goal.margin_fraction", "must be < 0.5"),
    ("reach", ["goal.kind=polar"], "goal.kind", "one of"),
    ("reach", ["pretrained=/no/such/run"], "pretrained", "no learn checkpoint"),
    ("perceive", ["settle=5", "duration=2"], "settle", "< duration"),
    ("adapt", ["attach_at=50", "duration=40"], "attach_at", "in (0"),
    ("adapt", ["h=analytic"], "h.kind", "analytic"),
    ("adapt", ["online.change_factor=0.5"], "online.change_factor", "> 1"),  # detector factor
    ("adapt", ["online.change_window=0"], "online.change_window", "> 0"),
    ("adapt", ["h=gp", "online.readout_window=2"], "online.readout_window", "h.kind=mlp"),
    ("reach", ["learn_online=true", "h=lwpr", "online.readout_window=2"], "online.readout_window", "h.kind=mlp"),
    ("adapt", ["online.readout_ridge=0"], "online.readout_ridge", "> 0"),
    ("learn", ["dtype=float16"], "dtype", "one of"),
    ("reach", ["agent_backend=jit"], "agent_backend", "one of"),
    ("reach", ["predictor=lwpr", "agent_backend=inductor"], "agent_backend", "g_v.kind=lwpr"),
    ("learn", ["learn.oscillator.options.b=1"], "learn.oscillator.options.b", "+"),
    ("learn", ["+learn.oscillator.options.zeta=1"], "learn.oscillator.options.zeta", "unknown option"),
    ("learn", ["+learn.oscillator.rule.speed=1"], "learn.oscillator.rule.speed", "unknown option"),
]


# one or two cases per config section run in the default selection (`-m "not slow"`); the rest
# (each a hydra compose, ~0.2 s) are marked slow
FAST_BAD = {"foo=1", "seed=abc", "sim.dt=0", "sim.integrator=euler", "sim=mujoco sim.mujoco.link_radius=0.05", "+h.options.structure=lagrangian",
            "agent.p_q=-1.0", "agent.scheme=rk4", "agent.scheme=euler agent.predict_jerk=true", "h.kind=transformer", "h=transformer", "+h.options.depth=3", "h.options.depth=3",
            "robot.urdf=/no/such/arm.urdf", "robot.urdf=no_such_robot",
            "robot.camera.xyz=[1,0,1] robot.camera.look_at=[1,0,1]", "robot.camera.mode=fisheye",
            "goal.v=[1,2,3] goal.kind=image", "goal.kind=polar", "pretrained=/no/such/run", "settle=5 duration=2",
            "attach_at=50 duration=40", "h=analytic", "online.change_factor=0.5", "dtype=float16",
            "agent_backend=jit", "learn.oscillator.options.b=1", "+learn.oscillator.rule.speed=1"}


@pytest.mark.parametrize("name,overrides,key,word",
                         [pytest.param(*b, marks=() if " ".join(b[1]) in FAST_BAD else pytest.mark.slow) for b in BAD],
                         ids=[" ".join(b[1]) for b in BAD])
def test_bad_config_one_line_error_naming_key(name, overrides, key, word):
    with pytest.raises(ConfigError) as ei:
        compose(name, overrides, ROOT / "configs")
    msg = str(ei.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{key}:"), msg
    assert word in msg, msg


def test_unknown_key_inside_a_yaml_file(tmp_path):
    cdir = tmp_path / "configs"
    import shutil
    shutil.copytree(ROOT / "configs", cdir)
    (cdir / "sim" / "default.yaml").write_text("dt: 0.001\nintegrater: rk4\n")   # typo in a group file
    with pytest.raises(ConfigError) as ei:
        compose("learn", [], cdir)
    assert str(ei.value).startswith("sim.integrater:"), str(ei.value)
    (cdir / "sim" / "default.yaml").write_text("dt: fast\n")
    with pytest.raises(ConfigError) as ei:
        compose("learn", [], cdir)
    assert str(ei.value).startswith("sim.dt:"), str(ei.value)


def test_unknown_config_name():
    with pytest.raises(ConfigError, match="no config 'nope'"):
        compose("nope", [], ROOT / "configs")


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_shipped_config_composes(name):
    cfg = compose(name, [], ROOT / "configs")
    assert isinstance(cfg, SCHEMAS[name])


def test_groups_and_overrides():
    cfg = compose("reach", ["predictor=gp", "h=analytic", "sim=noisy", "agent=noisy", "sim.dt=0.002",
                            "goal.q=[0.2,-0.2]"], ROOT / "configs")
    assert (cfg.g_v.kind, cfg.h.kind) == ("gp", "analytic")
    assert cfg.sim.noise.q == 0.01 and cfg.agent.p_q == 20.0
    assert cfg.agent.dt == 0.002            # agent.dt follows sim.dt (interpolation)
    assert cfg.goal.q == [0.2, -0.2]


def test_load_config_plain_yaml(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("seed: 3\nsim: {dt: 0.002}\n")
    cfg = load_config(LearnConfig, p, ["learn.duration=5"])
    assert cfg.seed == 3 and cfg.sim.dt == 0.002 and cfg.learn.duration == 5
    p.write_text("sim: {dt: -1}\n")
    with pytest.raises(ConfigError, match=r"^sim\.dt: must be > 0"):
        load_config(LearnConfig, p)


def test_expand_sweep():
    jobs = expand_sweep(["seed=0,1", "predictor=mlp,gp,lwpr", "learn.duration=5"])
    assert len(jobs) == 6 and jobs[0] == ["seed=0", "predictor=mlp", "learn.duration=5"]
    assert jobs[-1] == ["seed=1", "predictor=lwpr", "learn.duration=5"]


@pytest.mark.slow
def test_script_exits_2_with_one_line():
    r = subprocess.run([sys.executable, "train/learn.py", "agent.p_q=1", "sim.dt=-1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [lines[-1]] and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr


# ---------------------------------------------------------------- the robot and its camera, built
GENERAL_URDF = str(ROOT / "tests" / "assets" / "arm4dof_general.urdf")


def _build(overrides):
    from torch_aif.experiments.build import build_arm
    return build_arm(compose("learn", overrides, ROOT / "configs").robot)


# (overrides, the key the message must start with, a word it must contain): errors that need the arm
BAD_BUILD = [
    ([f"robot.urdf={GENERAL_URDF}", "+robot.locked_joints.nope=0.0"], "robot.locked_joints", "nope"),
    ([f"robot.urdf={GENERAL_URDF}", "+robot.locked_joints.j1=5.0"], "robot.locked_joints", "outside"),
    (["robot.camera.frame=no_such_link"], "robot.camera.frame", "unknown camera frame"),
    (["robot.camera.xyz=[0,-2,1]", "robot.camera.look_at=[0,0,1]", "robot.camera.parent=nope"],
     "robot.camera.parent", "unknown link"),
    (["robot.camera.xyz=[0,2.5,1.0]", "robot.camera.look_at=[0,5,0.8]"], "robot.camera.xyz",
     "sees none of the end-effector workspace"),            # looking away from the arm
    (["robot.camera.frame=ee_link"], "robot.camera.frame", "sees none"),  # a link whose axes see nothing
    (["robot.camera.mode=auto", "robot.camera.cx=100"], "robot.camera.cx", "image centre"),
]


@pytest.mark.parametrize("overrides,key,word", BAD_BUILD, ids=[" ".join(b[0][-2:]) for b in BAD_BUILD])
def test_bad_robot_build_one_line_error_naming_key(overrides, key, word):
    with pytest.raises(ConfigError) as ei:
        _build(overrides)
    msg = str(ei.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{key}:"), msg
    assert word in msg, msg


def test_default_camera_mode_is_the_urdf_camera():
    import torch
    from torch_aif.robot import default_camera
    arm, cam = _build([])
    ref = default_camera(arm)
    assert cam.placement["mode"] == "frame" and cam.placement["frame"] == "camera_optical_frame"
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (500.0, 500.0, 320.0, 240.0, 640, 480)
    assert torch.equal(cam.T_world_cam, ref.T_world_cam)


def test_urdf_without_camera_frame_builds_an_auto_camera(capsys):
    import json
    from torch_aif.experiments import build
    from torch_aif.robot import camera_summary, workspace_visibility
    build._PRINTED.clear()          # the placement line is printed once per process
    arm, cam = _build([f"robot.urdf={GENERAL_URDF}"])
    assert arm.n_dof == 4 and cam.frame_name is None
    assert cam.placement["mode"] == "auto" and cam.placement["config_mode"] == "default"
    assert (cam.width, cam.height, cam.fx, cam.fy) == (640, 480, 640.0, 640.0)
    assert cam.placement["visible_fraction"] == 1.0 and 0.5 <= cam.placement["fill"] <= 0.95
    assert workspace_visibility(arm, cam, 1000, seed=99) >= 0.99
    cap = capsys.readouterr()
    out = cap.err.strip().splitlines()
    assert cap.out == "" and len(out) == 1 and out[0].startswith("robot.camera: auto camera at [") \
        and "looking at" in out[0]
    _build([f"robot.urdf={GENERAL_URDF}"])
    assert capsys.readouterr().err == ""                 # not again for the same placement
    s = json.loads(json.dumps(camera_summary(cam)))
    assert s["placement"]["mode"] == "auto" and len(s["placement"]["eye"]) == 3
    # options reach auto_camera
    arm, cam = _build([f"robot.urdf={GENERAL_URDF}", "robot.camera.fill=0.6", "robot.camera.width=320",
                       "robot.camera.height=240", "robot.camera.fx=300"])
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx) == (320, 240, 300.0, 300.0, 160.0)
    assert abs(cam.placement["fill"] - 0.6) < 0.02


def test_xyz_look_at_and_rpy_pose_modes_build():
    import math
    import torch
    from torch_aif.robot import PinholeCamera
    arm, cam = _build(["robot.camera.xyz=[0.3,-2.5,1.2]", "robot.camera.look_at=[0.2,0.0,0.8]"])
    assert cam.placement["mode"] == "pose" and cam.frame_name is None
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (500.0, 500.0, 320.0, 240.0)
    pix, vis = cam.project(torch.tensor([0.2, 0.0, 0.8], dtype=torch.float64))
    torch.testing.assert_close(pix, torch.tensor([320.0, 240.0], dtype=torch.float64), rtol=0, atol=1e-9)
    above, _ = cam.project(torch.tensor([0.2, 0.0, 0.9], dtype=torch.float64))
    assert above[1] < 240.0                                  # world z is up in the image
    # rpy: the same pose as PinholeCamera.from_pose
    arm, cam = _build(["robot.camera.xyz=[0.0,-2.0,0.8]", f"robot.camera.rpy=[{-math.pi / 2},0,0]"])
    ref = PinholeCamera.from_pose([0.0, -2.0, 0.8], [-math.pi / 2, 0, 0], fx=500.0, fy=500.0, cx=320.0,
                                  cy=240.0, width=640, height=480)
    torch.testing.assert_close(cam.T_world_cam, ref.T_world_cam, rtol=0, atol=1e-12)
    # on a moving parent link: the camera follows it (T_world_cam(q) = T_world_forearm(q) T_forearm_cam)
    arm, cam = _build(["robot.camera.parent=upper_arm", "robot.camera.xyz=[0.0,-0.8,0.2]",
                       "robot.camera.look_at=[0.35,0.0,-0.1]"])
    assert cam.frame_name == "upper_arm" and cam.placement["moving"]
    q = torch.tensor([[0.3, -0.4], [1.0, 0.5]], dtype=torch.float64)
    T_wc = arm.frame_pose(q, "upper_arm") @ torch.tensor(cam.placement["T_parent_cam"], dtype=torch.float64)
    torch.testing.assert_close(cam.ee_pixels(arm, q)[0], cam.project(arm.forward_kinematics(q), T_wc)[0])


@pytest.mark.parametrize("robot,n_dof", [("panda", 7), ("ur5", 6)])
@pytest.mark.slow
def test_zoo_robot_groups(robot, n_dof):
    pytest.importorskip("torch_aif.robot.zoo")
    from torch_aif.robot.zoo import ZooError, zoo_urdf
    try:
        zoo_urdf(robot)
    except ZooError as e:
        pytest.skip(str(e))
    cfg = compose("reach", [f"robot={robot}"], ROOT / "configs")
    assert cfg.robot.urdf == robot and cfg.robot.camera.mode == "auto"
    compose("learn", [f"robot.urdf={robot}"], ROOT / "configs")   # a zoo name is not "file not found"
    from torch_aif.experiments.build import build_arm
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm, cam = build_arm(cfg.robot)
    assert arm.n_dof == n_dof and cam.placement["mode"] == "auto" and cam.placement["visible_fraction"] == 1.0


# ---------------------------------------------------------------- one-line errors (issue 14)
@pytest.mark.parametrize("experiment", ["reach", "explore"])
def test_yaml_syntax_error_is_one_line_exit_2(tmp_path, capsys, experiment):
    # every script (explore included) takes --config-dir / --config-name; a broken YAML is one line
    import importlib
    import shutil
    from torch_aif.experiments import cli
    run_fn = getattr(importlib.import_module(f"torch_aif.experiments.{experiment}"), f"run_{experiment}")
    cdir = tmp_path / "configs"
    shutil.copytree(ROOT / "configs", cdir)
    with open(cdir / f"{experiment}.yaml", "a") as fh:
        fh.write("oops: [\n")
    assert cli.main(experiment, run_fn, [f"--config-dir={cdir}", f"out_dir={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{experiment}.yaml:" in err and "YAML syntax error" in err, err


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a CPU-only torch")
def test_cuda_device_on_cpu_torch_is_one_line_exit_2(tmp_path, capsys):
    from torch_aif.experiments import cli
    from torch_aif.experiments.reach import run_reach
    assert cli.main("reach", run_reach, ["device=cuda", f"out_dir={tmp_path}", "predictor=analytic"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("error: device: 'cuda' asked for, but this torch "
                   f"({__import__('torch').__version__}) sees no CUDA device; use device=cpu"), err


def test_oscillator_rule_reaches_the_oscillator_and_a_bad_value_is_one_line():
    """``oscillator.rule`` are ``scaled_exploration``'s keyword arguments: ``max_speed`` adds the
    speed governor; a bad value is a one-line error naming ``...rule``."""
    import torch
    from torch_aif.experiments.build import build_arm, build_oscillator
    cfg = compose("learn", ["+learn.oscillator.rule.max_speed=0.5"], ROOT / "configs")
    arm, _ = build_arm(cfg.robot, torch.float64)
    osc = build_oscillator(cfg.learn.oscillator, arm, (1,), 1e-3, 0, torch.float64)
    torch.testing.assert_close(osc.speed_limit, 0.5 * arm.velocity_limit.double())
    cfg = compose("learn", ["+learn.oscillator.rule.max_speed=-1"], ROOT / "configs")
    with pytest.raises(ConfigError, match=r"^learn\.oscillator\.rule: max_speed must be None or a positive"):
        build_oscillator(cfg.learn.oscillator, arm, (1,), 1e-3, 0, torch.float64)
