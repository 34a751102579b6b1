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
    ("reach", ["agent.p_q=-1.0"], "agent.p_q", ">= 0"),                      # negative precision
    ("reach", ["agent.k2=0"], "agent.k2", "> 0"),                            # zero belief rate
    ("reach", ["agent.goal_form=foo"], "agent.goal_form", "one of"),
    ("learn", ["h.kind=transformer"], "h.kind", "one of"),                   # unknown predictor kind
    ("learn", ["h=transformer"], "h", "unknown choice"),                     # unknown predictor group
    ("learn", ["predictor=nn"], "predictor", "unknown choice"),
    ("learn", ["+h.options.depth=3"], "h.options.depth", "unknown option"),  # option the learner lacks
    ("learn", ["h.options.depth=3"], "h.options.depth", "+"),                # new option without the +
    ("learn", ["robot.urdf=/no/such/arm.urdf"], "robot.urdf", "not found"),  # missing URDF
    ("learn", ["robot.gravity=[0,0]"], "robot.gravity", "3 values"),
    ("learn", ["robot.payload.mass=-1"], "robot.payload.mass", ">= 0"),
    ("reach", ["goal.v=[1,2,3]", "goal.kind=image"], "goal.v", "2 values"),  # bad goal shape
    ("reach", ["goal.kind=image", "goal.v=null"], "goal.v", "needs v"),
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
    ("reach", ["predictor=gp", "agent_backend=inductor"], "agent_backend", "g_v.kind=gp"),
    ("learn", ["learn.oscillator.options.b=1"], "learn.oscillator.options.b", "+"),
    ("learn", ["+learn.oscillator.options.zeta=1"], "learn.oscillator.options.zeta", "unknown option"),
]


@pytest.mark.parametrize("name,overrides,key,word", BAD, ids=[" ".join(b[1]) for b in BAD])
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


def test_script_exits_2_with_one_line():
    r = subprocess.run([sys.executable, "train/learn.py", "agent.p_q=1", "sim.dt=-1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [lines[-1]] and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
