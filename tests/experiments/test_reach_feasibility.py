"""Infeasible joint goals in ``reach`` (issue 10): a goal whose static holding torque ``G(q*)``
exceeds the run's torque limit on some joint is reported as infeasible, not as a miss."""
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_aif.experiments.reach import (HOLD_LIMIT_FRACTION, effective_torque_limit, joint_goal_feasibility,
                                         random_joint_goals)
from torch_aif.robot import DEFAULT_URDF, Arm

from .test_scripts import _run

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def _planar():
    # joints about z, gravity along -y: G is largest with the links horizontal (q = 0) and
    # vanishes with them vertical (q = [pi/2, 0])
    return Arm.from_urdf(str(ASSETS / "planar2link.urdf"), gravity=(0.0, -9.81, 0.0), dtype=torch.float64)


def test_holding_torque_is_the_inverse_dynamics_at_rest_and_decides_feasibility():
    arm = _planar()
    q = torch.tensor([[0.0, 0.0], [math.pi / 2, 0.0], [math.pi / 2, -math.pi / 2], [0.3, 1.0]], dtype=torch.float64)
    G_ref = arm.inverse_dynamics(q, torch.zeros_like(q), torch.zeros_like(q))   # tau at qd = qdd = 0
    G0_max, G1_max = float(G_ref[0, 0].abs()), float(G_ref[0, 1].abs())
    assert G0_max > 5 and G1_max > 1 and float(G_ref[1].abs().max()) < 1e-9   # horizontal vs vertical
    # limits between |G| of the postures: joint 0 can hold q[1] and q[2] but not q[0]
    lim = torch.tensor([0.5 * G0_max, 100.0], dtype=torch.float64)
    f = joint_goal_feasibility(arm, q, lim)
    torch.testing.assert_close(f["hold_torque"], G_ref, rtol=1e-12, atol=1e-12)
    expected = (G_ref.abs() > lim).any(-1)
    assert f["infeasible"].tolist() == expected.tolist() and f["infeasible"].tolist()[:3] == [True, False, False]
    torch.testing.assert_close(f["ratio"], (G_ref.abs() / lim).max(-1).values, rtol=1e-12, atol=0)
    # joint 1 alone: the forearm horizontal (q[0], q[2]) needs more than 0.8 |G1| there
    f1 = joint_goal_feasibility(arm, q, torch.tensor([100.0, 0.8 * G1_max], dtype=torch.float64))
    assert f1["infeasible"].tolist()[:3] == [True, False, True]
    # unlimited joints are never the reason, and a payload makes a goal heavier to hold
    assert not joint_goal_feasibility(arm, q, torch.tensor([math.inf, math.inf]))["infeasible"].any()
    lim_ok = torch.tensor([1.01 * G0_max, 1.01 * G1_max], dtype=torch.float64)
    assert not joint_goal_feasibility(arm, q[:1], lim_ok)["infeasible"].any()
    arm.add_payload(1.0)
    assert joint_goal_feasibility(arm, q[:1], lim_ok)["infeasible"].all()
    assert HOLD_LIMIT_FRACTION == 1.0


def test_effective_limit_is_the_lower_of_agent_and_effort_limits():
    arm = Arm.from_urdf(DEFAULT_URDF, dtype=torch.float64)          # efforts [20, 8]
    assert effective_torque_limit(arm).tolist() == [20.0, 8.0]
    assert effective_torque_limit(arm, [5.0, 50.0]).tolist() == [5.0, 8.0]
    assert effective_torque_limit(arm, [5.0, 50.0], torch.tensor([math.inf, math.inf])).tolist() == [5.0, 50.0]
    assert effective_torque_limit(arm, None, torch.tensor([math.inf, 3.0])).tolist() == [math.inf, 3.0]


def test_default_arm_goals_are_all_feasible_with_its_effort_limits():
    # over its whole goal box the default arm needs at most ~28 % of its URDF efforts to hold
    arm = Arm.from_urdf(DEFAULT_URDF, dtype=torch.float64)
    q = random_joint_goals(arm, 2000, 0.0, torch.Generator().manual_seed(0))
    f = joint_goal_feasibility(arm, q, effective_torque_limit(arm))
    assert not f["infeasible"].any() and 0.2 < float(f["ratio"].max()) < 0.35


def _check_feasibility_metrics(m, arm, torque_limit):
    q_star = torch.tensor(np.load(Path(m["run_dir"]) / "trajectory.npz")["goal_q"], dtype=torch.float64)
    G = arm.inverse_dynamics(q_star, torch.zeros_like(q_star), torch.zeros_like(q_star))
    bad = (G.abs() > torch.tensor(torque_limit, dtype=torch.float64)).any(-1)
    assert m["torque_limit"] == torque_limit
    assert m["joint_infeasible"] == int(bad.sum())
    assert m["joint_infeasible_goals"] == torch.nonzero(bad).flatten().tolist()
    ok = np.asarray(m["final_errors"]) < m["tolerance"]
    assert m["n_success"] == int(ok.sum())                     # the success metrics count every goal
    feasible = ~bad.numpy()
    assert m["joint_success_feasible"] == pytest.approx(float(ok[feasible].mean()), abs=0)
    return bad, ok


@pytest.mark.slow
def test_reach_reports_infeasible_joint_goals(tmp_path):
    # [5, 0.5] N m instead of the URDF's [20, 8]: the home goal [0.1, -0.1] (G = [-4.46, 0.014]
    # N m) can be held, random goals with the forearm far from upright (|G_1| up to 1.2 N m) or
    # the upper arm near q_0 ~ 0.3 (|G_0| up to 5.6 N m) cannot. Tolerance 0.5 rad at 0.04 s
    # (the arms start at q = 0) so that some goals count as reached and some not.
    args = ("predictor=analytic", "duration=0.04", "goal.n_random=7", "goal.tolerance=0.5")
    d, m = _run("reach", tmp_path, *args, "agent.torque_limit=[5.0,0.5]", name="weak")
    m["run_dir"] = str(d)
    arm = Arm.from_urdf(DEFAULT_URDF, dtype=torch.float64)
    bad, ok = _check_feasibility_metrics(m, arm, [5.0, 0.5])
    assert 0 < m["joint_infeasible"] < m["n_goals"] == 8 and not bad[0]
    assert len(m["joint_hold_torque_ratio"]) == 8 and max(m["joint_hold_torque_ratio"]) > 1
    assert 0 < m["n_success"] < 8, m["final_errors"]             # a mix: the test can tell the two fractions apart
    assert m["success_fraction"] == pytest.approx(ok.mean(), abs=0)   # unchanged definition
