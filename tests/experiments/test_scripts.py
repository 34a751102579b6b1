"""Each experiment end to end on a tiny config, through the scripts' entry point (in-process).

Checks the outputs every run must write: config.yaml, metrics.json with the documented keys,
trajectory.npz with the documented arrays, PNG figures, tensorboard events.
"""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_aif.experiments import cli

from .conftest import MLP, TINY

TRAJ = {"t", "q", "qd", "qdd", "mu", "mu1", "mu2", "a", "v", "v_hat", "visible", "F", "goal"}
COMMON = {"experiment", "g_v", "h", "seed", "wall_time_s"}


def _run(experiment, out, *overrides, name="default"):
    from importlib import import_module
    fn = getattr(import_module(f"torch_aif.experiments.{experiment}"), f"run_{experiment}")
    argv = [f"out_dir={out}", f"name={name}", "threads=0", *TINY, *overrides]
    assert cli.main(experiment, fn, argv) == 0
    d = Path(out) / experiment / name
    assert (d / "config.yaml").is_file()
    assert list((d / "tb").glob("events.out.tfevents.*")), "no tensorboard events"
    return d, json.loads((d / "metrics.json").read_text())


def _traj(d):
    with np.load(d / "trajectory.npz") as z:
        return {k: z[k] for k in z.files}


def _crash_at_checkpoint(n, monkeypatch, experiment, out, *args):
    """Run ``experiment`` as ``name=crash`` and kill it (KeyboardInterrupt) right after its n-th
    checkpoint was written."""
    from torch_aif.experiments import runs
    real_save, calls = runs.Run.save, []

    def crashing_save(self, state):
        real_save(self, state)
        calls.append(state["step"])
        if len(calls) == n:
            raise KeyboardInterrupt("simulated crash")
    monkeypatch.setattr(runs.Run, "save", crashing_save)
    with pytest.raises(KeyboardInterrupt):
        _run(experiment, out, *args, name="crash")
    monkeypatch.undo()


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    d, m = _run("learn", out, *MLP)
    return d, m


@pytest.mark.slow
def test_learn(learned):
    d, m = learned
    assert COMMON | {"nmse_h", "nmse_g_v", "samples_h", "samples_g_v", "eval_t", "eval_nmse_h"} <= m.keys()
    assert m["samples_h"] > 0 and np.isfinite(m["nmse_h"]) and np.isfinite(m["nmse_g_v"])
    assert {"fig3_exploration.png", "fig5_predictions.png"} <= {p.name for p in d.glob("*.png")}
    assert {"t", "q", "p_ee", "v", "visible"} <= _traj(d).keys()
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    assert ck["kinds"] == {"g_v": "mlp", "h": "mlp"} and "h" in ck and "g_v" in ck


@pytest.mark.slow
def test_learn_with_smoothed_targets_resumes_exactly(tmp_path, monkeypatch):
    # learn.qdd_target=smoothed: the h samples come from the local fit (learners.smoothing); its
    # ring buffer is part of the checkpoint, so a crash and resume ends as an uninterrupted run
    args = [*MLP, "learn.qdd_target=smoothed", "learn.qdd_window=0.02", "checkpoint_period=0.05"]
    d, m = _run("learn", tmp_path, *args, name="ref")
    assert m["samples_h"] > 0 and np.isfinite(m["nmse_h"]) and m["qdd_target"] == "smoothed"
    _crash_at_checkpoint(2, monkeypatch, "learn", tmp_path, *args)
    assert torch.load(tmp_path / "learn" / "crash" / "checkpoint.pt", weights_only=True)["smoother"]["count"] > 0
    d2, m2 = _run("learn", tmp_path, *args, name="crash")
    for k in ("samples_h", "nmse_h", "nmse_g_v", "eval_nmse_h"):
        assert m2[k] == m[k], k


@pytest.mark.slow
def test_perceive_analytic(tmp_path):
    d, m = _run("perceive", tmp_path, "predictor=analytic", "duration=0.06", "settle=0.02", "batch=2")
    assert COMMON | {"rmse_q", "rmse_qd", "rmse_qdd", "nrmse_qdd", "pass_q", "pass_qd"} <= m.keys()
    tr = _traj(d)
    assert TRAJ <= tr.keys()
    T = tr["t"].shape[0]
    assert tr["mu"].shape == (T, 2, 2) and tr["v_hat"].shape == (T, 2, 2) and tr["F"].shape == (T, 2)
    assert (d / "fig4_perception.png").is_file()


@pytest.mark.slow
def test_perceive_with_pretrained_models(tmp_path, learned):
    d, m = _run("perceive", tmp_path, *MLP, f"pretrained={learned[0]}", "duration=0.04", "settle=0.02", "batch=1")
    assert np.isfinite(m["rmse_q"]) and not (d / "learn").exists()


@pytest.mark.parametrize("goal", [["goal.q=[0.1,-0.1]", "goal.n_random=2"],
                                  pytest.param(["goal.kind=image", "goal.n_random=2"], marks=pytest.mark.slow)],
                         ids=["joint", "image"])
def test_reach_analytic(tmp_path, goal):
    d, m = _run("reach", tmp_path, "predictor=analytic", "duration=0.04", *goal)
    assert COMMON | {"goal_kind", "success_fraction", "final_errors", "n_goals", "tolerance"} <= m.keys()
    tr = _traj(d)
    assert TRAJ <= tr.keys()
    assert m["n_goals"] == (3 if "goal.q=[0.1,-0.1]" in goal else 2)
    assert tr["goal"].shape == ((3, 2) if m["goal_kind"] == "joint" else (2, 2))
    assert (d / "fig6_reach.png").is_file()
    if m["goal_kind"] == "joint":
        # the default arm holds every goal in its range with its URDF efforts (at most ~28 %)
        assert m["joint_infeasible"] == 0 and m["joint_infeasible_goals"] == []
        assert m["joint_success_feasible"] == m["success_fraction"] and m["torque_limit"] == [20.0, 8.0]
        assert len(m["joint_hold_torque_ratio"]) == 3 and 0 < max(m["joint_hold_torque_ratio"]) < 0.35
    else:   # image goals are not classified (reach.py says why)
        assert not {k for k in m if k.startswith("joint_")} and "torque_limit" not in m


@pytest.mark.slow
def test_reach_with_learned_models_learning_online(tmp_path, learned):
    d, m = _run("reach", tmp_path, *MLP, f"pretrained={learned[0]}", "duration=0.06", "learn_online=true",
                "online.sample_period=0.004", "online.update_period=0.02")
    assert m["learn_online"] is True and m["n_goals"] == 1
    ck = torch.load(d / "checkpoint.pt", weights_only=True)
    learned_h = torch.load(learned[0] / "checkpoint.pt", weights_only=True)["h"]
    # every online row reached h: learned, or counted by its outlier gate (the tiny exploration of
    # this test spans a narrow range, so the reach's rows can all lie outside it)
    seen = lambda s: int(s["n_seen"]) + int(s.get("gate.n_gated", torch.tensor(0)))  # noqa: E731
    assert seen(ck["h"]) > seen(learned_h)
    # with the gate off, h kept learning while reaching
    d2, _ = _run("reach", tmp_path, *MLP, f"pretrained={learned[0]}", "duration=0.06", "learn_online=true",
                 "online.sample_period=0.004", "online.update_period=0.02", "+h.gate.enabled=false",
                 name="nogate")
    ck2 = torch.load(d2 / "checkpoint.pt", weights_only=True)
    assert int(ck2["h"]["n_seen"]) > int(learned_h["n_seen"])


@pytest.mark.slow
@pytest.mark.parametrize("online", [False, True])
def test_reach_with_the_compiled_agent_equals_eager(tmp_path, learned, online):
    # agent_backend=inductor runs FastAgent. With the true models and no learning the
    # trajectories equal the eager agent's to rounding. With the tiny learned models of this
    # test the closed loop is chaotic (the belief swings by ~1 rad between log points), so the
    # step's 1e-16 rounding differences grow (1e-10 by the 7th log point; with online learning,
    # whose Adam updates amplify them further, 1e-3 by the 11th): there only the first log points
    # are compared, and the agent-level tests (tests/inference/test_fast.py) cover in-place learning
    models = (*MLP, f"pretrained={learned[0]}") if online else ("predictor=analytic",)
    args = (*models, "duration=0.06", f"learn_online={str(online).lower()}", "goal.n_random=2",
            "online.sample_period=0.004", "online.update_period=0.02")
    d_e, m_e = _run("reach", tmp_path, *args, name="eager")
    d_f, m_f = _run("reach", tmp_path, *args, "agent_backend=inductor", name="fast")
    t_e, t_f = _traj(d_e), _traj(d_f)
    upto = None if not online else 5
    for k in ("mu", "mu1", "mu2", "a", "q"):
        assert t_f[k].shape == t_e[k].shape
        np.testing.assert_allclose(t_f[k][:upto], t_e[k][:upto], rtol=1e-9, atol=1e-9, err_msg=k)
    assert m_f["n_goals"] == m_e["n_goals"] == 3
    if online:
        ck_e = torch.load(d_e / "checkpoint.pt", weights_only=True)["h"]
        ck_f = torch.load(d_f / "checkpoint.pt", weights_only=True)["h"]
        assert int(ck_f["n_seen"]) == int(ck_e["n_seen"]) > int(
            torch.load(learned[0] / "checkpoint.pt", weights_only=True)["h"]["n_seen"])


def test_reach_goal_of_wrong_size_exits_2(tmp_path, capsys):
    from torch_aif.experiments.reach import run_reach
    assert cli.main("reach", run_reach, [f"out_dir={tmp_path}", *TINY, "goal.q=[0.1,0.2,0.3]"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: goal.q: must have 2 values") and "\n" not in err


@pytest.mark.slow
def test_adapt_and_crash_resume(tmp_path, learned, monkeypatch):
    args = [*MLP, f"pretrained={learned[0]}", "duration=0.2", "attach_at=0.1", "goal_period=0.1",
            "online.sample_period=0.004", "online.update_period=0.02", "online.recent_window=0.04",
            "checkpoint_period=0.04", "tensorboard=true",
            # change detection with windows short enough to run (and be checkpointed) here
            "online.change_window=0.02", "online.change_min_baseline=0.04", "online.change_holdoff=0.04",
            # the noise-aware online targets (auto picks them for noisy velocities): their window resumes too
            "online.qdd_target=smoothed", "online.qdd_window=0.02"]
    d, m = _run("adapt", tmp_path, *args, name="ref")
    assert m["online_qdd_target"] == "smoothed"
    assert isinstance(m["changes_detected_at_s"], list)
    assert COMMON | {"h_err_pre", "recovery_time_s", "reach_success_before", "reach_success_after"} <= m.keys()
    assert TRAJ | {"h_err", "t_h_err"} <= _traj(d).keys()
    assert (d / "fig_adapt.png").is_file()

    # crash right after the second checkpoint (the payload is attached by then), then resume
    _crash_at_checkpoint(3, monkeypatch, "adapt", tmp_path, *args)
    d2, m2 = _run("adapt", tmp_path, *args, name="crash")
    for k in m:
        if k != "wall_time_s":
            assert m2[k] == m[k], k
    t1, t2 = _traj(d), _traj(d2)
    for k in t1:
        np.testing.assert_array_equal(t1[k], t2[k], err_msg=k)


@pytest.mark.slow
def test_paper_tiny(tmp_path, learned):
    # agent_backend=eager: three cold compiles would cost ~60 s here; the compiled path of the
    # experiments is test_reach_with_the_compiled_agent's, paper's default `auto` is checked below
    d, m = _run("paper", tmp_path, *MLP, "perceive_duration=0.04", "reach_duration=0.04", "n_random_goals=1",
                "image_goals=1", "agent_backend=eager")
    for png in ("fig3_exploration.png", "fig4_perception.png", "fig5_predictions.png", "fig6_reach.png"):
        assert (d / png).is_file(), png
    assert {"learn_nmse_h", "perceive_rmse_q", "reach_joint_success", "reach_image_success"} <= m.keys()
    assert (d / "results.md").read_text().startswith("| quantity | value |")
    # each success fraction is over the trials its *_n counts (the paper's goal, arm 0, is
    # reach_fig6_*: not among the random joint goals)
    joint = json.loads((d / "reach_joint" / "metrics.json").read_text())
    assert (m["reach_joint_n"], joint["n_goals"]) == (1, 2)
    assert m["reach_joint_success"] * m["reach_joint_n"] == joint["n_success"] - int(m["reach_fig6_success"])
    assert m["reach_image_n"] == 1
    assert m["agent_backend"] == joint["agent_backend"] == "eager"
    # paper's default agent_backend=auto compiles the agent step for the mlp (a C++ compiler here)
    from torch_aif.experiments.build import cxx_compiler, resolve_agent_backend
    from torch_aif.experiments.config import compose
    cfg = compose("paper", list(MLP))
    assert cfg.agent_backend == "auto"
    assert resolve_agent_backend(cfg) == ("inductor" if cxx_compiler() else "eager")


def test_agent_backend_auto_is_inductor_for_mlp_and_gp_models_only(monkeypatch, capsys):
    from types import SimpleNamespace as NS
    from torch_aif.experiments import build
    monkeypatch.setattr(build, "cxx_compiler", lambda: "g++")

    def cfg(g_v="mlp", h="mlp", backend="auto", device="cpu"):
        return NS(agent_backend=backend, g_v=NS(kind=g_v), h=NS(kind=h), device=device)
    assert build.resolve_agent_backend(cfg()) == "inductor"
    assert build.resolve_agent_backend(cfg("gp", "gp")) == "inductor"
    assert build.resolve_agent_backend(cfg("mlp", "lwpr")) == "eager"        # lwpr does not trace
    assert build.resolve_agent_backend(cfg("projective", "inertial")) == "eager"
    assert build.resolve_agent_backend(cfg(device="cuda")) == "eager"
    for b in ("eager", "inductor", "dynamo"):                             # explicit: as given
        assert build.resolve_agent_backend(cfg("lwpr", "lwpr", backend=b)) == b
    monkeypatch.setattr(build, "cxx_compiler", lambda: None)
    assert build.resolve_agent_backend(cfg()) == "eager"
    assert "no C++ compiler" in capsys.readouterr().err


@pytest.mark.slow
def test_multirun_sweep_table(tmp_path):
    from torch_aif.experiments.reach import run_reach
    argv = [f"out_dir={tmp_path}", "threads=0", *TINY, "predictor=analytic", "duration=0.02", "-m", "seed=0,1",
            "goal.n_random=0,1"]
    assert cli.main("reach", run_reach, argv) == 0
    table = (tmp_path / "reach" / "sweep" / "results.md").read_text().splitlines()
    assert table[0].startswith("| seed | goal.n_random | status |") and table[6] == ""   # 4 jobs, then the summary
    assert table[7].startswith("## Over seeds") and table[9].startswith("| goal.n_random | metric | n | mean |")
    assert (tmp_path / "reach" / "sweep" / "results.csv").is_file()
    assert (tmp_path / "reach" / "sweep" / "seed=1,goal.n_random=1" / "metrics.json").is_file()
