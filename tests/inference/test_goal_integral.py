"""Integral action of the joint goal: the offset's update rule, its checkpoint, and what it is
for: a biased ``h`` leaves the proportional attractor ``b / Kp`` off the goal, the integral not."""
import pytest
import torch

import torch_aif.learners as learners
import torch_aif.robot as robot
import torch_aif.sim as sim_mod
from torch_aif.inference import ActiveInferenceAgent, AgentConfig, JointGoal

DT = torch.float64


def test_offset_integrates_inside_the_band_and_is_clamped():
    g = JointGoal(torch.tensor([0.0, 0.0], dtype=DT), ki=2.0, band=0.05, limit=0.1)
    assert g.tensors() == (g.target,)                    # no state before prepare
    mu = torch.tensor([[0.02, 0.3], [-0.04, 0.0]], dtype=DT)
    g.prepare(mu)
    assert g.offset.shape == (2, 2) and len(g.tensors()) == 2
    buf = g.offset
    g.integrate(0.5, mu)
    # joint 2 of arm 1 is 0.3 rad away (outside the band): it does not integrate
    torch.testing.assert_close(g.offset, torch.tensor([[-0.02, 0.0], [0.04, 0.0]], dtype=DT))
    assert g.offset is buf                               # in place: a compiled step reads it as an input
    for _ in range(20):
        g.integrate(0.5, mu)
    torch.testing.assert_close(g.offset, torch.tensor([[-0.1, 0.0], [0.1, 0.0]], dtype=DT))
    # the attractor's direction uses the shifted reference
    torch.testing.assert_close(g.direction(mu, None, "reverse"), g.target + g.offset - mu)
    # off: ki = 0, or the static form
    for h in (JointGoal(g.target, ki=0.0), JointGoal(g.target, form="static", ki=1.0)):
        h.prepare(mu)
        assert h.offset is None and not h.integrating
    with pytest.raises(ValueError, match="ki"):
        JointGoal(g.target, ki=-1.0)


def test_agent_resets_the_offset_per_goal_and_checkpoints_it():
    from torch_aif.experiments.build import agent_state, load_agent_state
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    g_v = learners.analytic_g_v(arm, robot.default_camera(arm))
    agent = ActiveInferenceAgent(g_v=g_v, h=learners.analytic_h(arm), config=AgentConfig(goal_ki=1.0))
    agent.reset(torch.zeros(3, 2, dtype=DT))
    agent.set_goal(q_star=torch.tensor([0.01, -0.02], dtype=DT))
    for _ in range(5):
        agent.step({"q": torch.zeros(3, 2, dtype=DT), "qd": torch.zeros(3, 2, dtype=DT)})
    off = agent.goals[0].offset.clone()
    assert bool((off != 0).all())
    saved = agent_state(agent)
    agent.set_goal(q_star=torch.tensor([0.01, -0.02], dtype=DT))
    assert bool((agent.goals[0].offset == 0).all())      # a new goal starts without an offset
    load_agent_state(agent, saved)
    torch.testing.assert_close(agent.goals[0].offset, off)


class _Biased(torch.nn.Module):
    """The true ``h`` plus a constant acceleration bias ``b`` (what a learned model leaves)."""

    def __init__(self, h, b):
        super().__init__()
        self.h = h
        self.register_buffer("b", b)

    def forward(self, x):
        return self.h(x) + self.b


@pytest.mark.slow
def test_integral_removes_the_steady_state_error_of_a_biased_h():
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    cam = robot.default_camera(arm)
    g_v = learners.analytic_g_v(arm, cam)
    h = _Biased(learners.analytic_h(arm), torch.tensor([0.5, -0.5], dtype=DT))
    goals = torch.tensor([[0.1, -0.1], [0.8, 0.6], [-0.9, 1.2], [1.5, -0.7]], dtype=DT)
    final = {}
    # steps per run: the proportional arms have settled at ~b / Kp by 2.5 s (0.021 rad from 2.0 s
    # on, measured); the integral needs its ~3 s (the largest error 2.5e-3 rad at 3.5 s, 4e-4 at 4 s)
    for ki, steps in ((0.0, 2500), (1.0, 4000)):
        sim = sim_mod.Simulator(arm, cam, batch_shape=(4,), integrator="semi_implicit_euler",
                                true_acceleration=False, seed=1)
        obs = sim.reset()
        cfg = AgentConfig(torque_limit=arm.effort_limit.tolist(), goal_ki=ki).check()
        agent = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
        agent.reset(obs.q.clone())
        agent.set_goal(q_star=goals)
        for _ in range(steps):
            obs = sim.step(agent.step(obs))
        final[ki] = (obs.q_true - goals).abs().max(-1).values
    # proportional only: the bias shows as ~ b / Kp = 0.02 rad; with the integral it is gone
    assert bool((final[0.0] > 0.01).all()), final[0.0]
    assert bool((final[1.0] < 2e-3).all()), final[1.0]
