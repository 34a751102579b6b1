"""Speed and acceleration caps of the goal's attractor (``goals.attractor_acceleration``): the
uncapped attractor is unchanged, the caps bound what the belief is asked to do, their gradients
match finite differences, and the experiments fill them from each body's limits."""
import math

import pytest
import torch

import torch_aif.learners as learners
import torch_aif.robot as robot
from torch_aif.inference import ActiveInferenceAgent, AgentConfig, JointGoal
from torch_aif.inference.free_energy import Belief
from torch_aif.inference.goals import ImageGoal, attractor_acceleration

DT = torch.float64


def test_uncapped_is_the_paper_attractor_bit_for_bit():
    g = torch.Generator().manual_seed(0)
    d, mu1 = torch.randn(5, 3, generator=g, dtype=DT), torch.randn(5, 3, generator=g, dtype=DT)
    assert torch.equal(attractor_acceleration(d, mu1, 25.0, 10.0), 25.0 * d - 10.0 * mu1)
    # caps that never bind give the same values, bit for bit
    big = (1e9, 1e9, math.inf)
    assert torch.equal(attractor_acceleration(d, mu1, 25.0, 10.0, big, big), 25.0 * d - 10.0 * mu1)


def test_caps_bound_the_reference_speed_and_the_acceleration():
    d = torch.tensor([[4.0, -3.0, 0.01]], dtype=DT)            # two joints far from the goal, one near
    mu1 = torch.zeros(1, 3, dtype=DT)
    vmax = (2.0, 1.0, 2.0)
    a = attractor_acceleration(d, mu1, 25.0, 10.0, max_speed=vmax)
    # far: a velocity servo toward the cruise speed, Kd (+-v_max - mu1); near: the plain attractor
    torch.testing.assert_close(a, torch.tensor([[20.0, -10.0, 0.25]], dtype=DT))
    # at the cruise speed the far joints are asked for no acceleration at all
    at_cruise = torch.tensor([[2.0, -1.0, 0.0]], dtype=DT)
    torch.testing.assert_close(attractor_acceleration(d, at_cruise, 25.0, 10.0, max_speed=vmax)[0, :2],
                               torch.zeros(2, dtype=DT))
    a2 = attractor_acceleration(d, mu1, 25.0, 10.0, max_speed=vmax, max_accel=(5.0, 50.0, 0.1))
    torch.testing.assert_close(a2, torch.tensor([[5.0, -10.0, 0.1]], dtype=DT))


def test_a_capped_double_integrator_cruises_at_the_cap_and_settles():
    """qdd = desired(q, qd) for a 5 rad step: the plain attractor peaks at ~1.84 x 5 rad x 5/s / e
    (9.2 rad/s); capped at 2 rad/s it cruises at 2 (+ rounding) and still settles."""
    out = {}
    for cap in (None, (2.0,)):
        q, qd, dt, peak = torch.zeros(1, dtype=DT), torch.zeros(1, dtype=DT), 1e-3, 0.0
        for _ in range(6000):
            qdd = attractor_acceleration(5.0 - q, qd, 25.0, 10.0, max_speed=cap)
            qd = qd + dt * qdd
            q = q + dt * qd
            peak = max(peak, float(qd.abs()))
        out[cap] = (peak, float((q - 5.0).abs()))
    assert out[None][0] > 8.0 and out[None][1] < 1e-6
    assert out[(2.0,)][0] <= 2.0 + 1e-9 and out[(2.0,)][1] < 1e-3


def test_capped_goal_energy_gradient_matches_finite_differences():
    """Gradient of the capped joint and image goal terms w.r.t. (mu, mu1, mu2), float64, at a point
    where some joints are capped and some are not (away from the clamps' kinks)."""
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    g_v = learners.analytic_g_v(arm, robot.default_camera(arm))
    mu = torch.tensor([[0.2, -0.3], [0.9, 0.4]], dtype=DT, requires_grad=True)
    mu1 = torch.tensor([[0.1, 0.5], [-0.4, 0.2]], dtype=DT, requires_grad=True)
    mu2 = torch.tensor([[1.0, -2.0], [0.3, 0.7]], dtype=DT, requires_grad=True)
    goals = [JointGoal(torch.tensor([2.0, -0.25], dtype=DT), max_speed=(1.0, 5.0), max_accel=(100.0, 3.0)),
             ImageGoal(g_v(torch.tensor([[1.2, -0.8]], dtype=DT)).detach()[0], max_speed=(0.5, 0.5),
                       max_accel=(4.0, 100.0))]
    for goal in goals:
        assert torch.autograd.gradcheck(lambda a, b, c: goal.energy(Belief(a, b, c), g_v), (mu, mu1, mu2))


def test_agent_config_caps_are_checked():
    for bad in ([], [1.0, -1.0], [0.0]):
        with pytest.raises(ValueError, match="goal_max_speed"):
            AgentConfig(goal_max_speed=bad).check()
    with pytest.raises(ValueError, match="goal_speed_fraction"):
        AgentConfig(goal_speed_fraction=-1.0).check()
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    agent = ActiveInferenceAgent(g_v=learners.analytic_g_v(arm, robot.default_camera(arm)),
                                 h=learners.analytic_h(arm),
                                 config=AgentConfig(goal_max_accel=[1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="goal_max_accel has 3 entries, the arm has 2 joints"):
        agent.reset(torch.zeros(1, 2, dtype=DT))


@pytest.mark.parametrize("urdf", [robot.DEFAULT_URDF, "tests/assets/arm3dof_skew.urdf"])
def test_experiments_fill_the_caps_from_the_body(urdf):
    from torch_aif.experiments.build import agent_config
    from torch_aif.experiments.scaling import body_scales
    arm = robot.Arm.from_urdf(urdf, dtype=DT)
    c, _ = agent_config(AgentConfig(goal_speed_fraction=0.5, goal_accel_fraction=0.8), arm)
    assert c.goal_max_speed == pytest.approx((0.5 * arm.velocity_limit).tolist())
    assert c.goal_max_accel == pytest.approx([0.8 * x for x in body_scales(arm).qdd_max])
    # given caps are kept; fractions 0 (the default) leave the attractor uncapped
    c2, _ = agent_config(AgentConfig(goal_speed_fraction=0.5, goal_max_speed=[1.0] * arm.n_dof), arm)
    assert c2.goal_max_speed == [1.0] * arm.n_dof and c2.goal_max_accel is None
    c3, _ = agent_config(AgentConfig(), arm)
    assert c3.goal_max_speed is None and c3.goal_max_accel is None
    # and the agent's goals carry them
    agent = ActiveInferenceAgent(g_v=learners.analytic_g_v(arm, robot.auto_camera(arm)[0]),
                                 h=learners.analytic_h(arm), config=c)
    agent.reset(torch.zeros(1, arm.n_dof, dtype=DT))
    agent.set_goal(q_star=torch.zeros(arm.n_dof, dtype=DT))
    assert agent.goals[0].max_speed == tuple(c.goal_max_speed)


@pytest.mark.slow
def test_compiled_agent_with_caps_matches_eager():
    """The caps are part of the goal's static key (tuples of floats): traced, and the same numbers.
    Compiled without SIMD vectorisation (``SCALAR_LOOP_OPTIONS``: the same operations, about half
    the compile time of the analytic models' graph)."""
    from torch_aif.inference.fast import SCALAR_LOOP_OPTIONS, FastAgent
    arm = robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=DT)
    g_v, h = learners.analytic_g_v(arm, robot.default_camera(arm)), learners.analytic_h(arm)
    cfg = AgentConfig(torque_limit=[20.0, 8.0], goal_max_speed=[0.3, 5.0], goal_max_accel=[2.0, 50.0])
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg, options=SCALAR_LOOP_OPTIONS)
    q = torch.tensor([[0.2, -0.1], [-0.5, 0.4]], dtype=DT)
    for ag in (eager, fast):
        ag.reset(q.clone())
        ag.set_goal(q_star=torch.tensor([1.2, -0.9], dtype=DT))
    torch.set_num_threads(1)
    for k in range(6):
        obs = {"q": q + 0.01 * k, "qd": torch.full_like(q, 0.1)}
        a_e, a_f = eager.step(obs), fast.step(obs)
        torch.testing.assert_close(a_f, a_e, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.state.mu2, eager.state.mu2, rtol=1e-9, atol=1e-9)
    # the cap binds on joint 1 (2.5 x 1.0 rad > 0.3 rad/s): the uncapped agent asks for more
    free = ActiveInferenceAgent(g_v=g_v, h=h, config=AgentConfig(torque_limit=[20.0, 8.0]))
    free.reset(q.clone())
    free.set_goal(q_star=torch.tensor([1.2, -0.9], dtype=DT))
    free.step({"q": q, "qd": torch.full_like(q, 0.1)})
    e2 = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    e2.reset(q.clone())
    e2.set_goal(q_star=torch.tensor([1.2, -0.9], dtype=DT))
    e2.step({"q": q, "qd": torch.full_like(q, 0.1)})
    assert bool((free.state.mu2[:, 0] > e2.state.mu2[:, 0] + 1e-6).all())


def test_noisy_agent_config_caps_the_goal_at_the_velocity_limits():
    """``agent=noisy`` (and ``AgentConfig.for_noise``) cruise at the URDF velocity limits; the
    default config does not cap."""
    from torch_aif.experiments.build import agent_config, build_arm
    from torch_aif.experiments.config import compose
    assert AgentConfig.for_noise().goal_speed_fraction == 1.0
    for over, want in ((["agent=noisy"], True), ([], False)):
        cfg = compose("reach", over)
        arm, cam = build_arm(cfg.robot, DT, "cpu")
        c, _ = agent_config(cfg.agent, arm, camera=cam, scale=cfg.scale_to_body)
        if want:
            assert c.goal_max_speed == arm.velocity_limit.tolist() and c.goal_max_accel is None
        else:
            assert c.goal_max_speed is None


# --------------------------------------------------------------- image goals near joint limits
def test_weighted_pseudo_inverse_leaves_a_down_weighted_joint_out_of_the_task():
    from torch_aif.inference.goals import damped_pseudo_inverse_direction as dpi
    g = torch.Generator().manual_seed(1)
    J, e = torch.randn(4, 2, 5, generator=g, dtype=DT), torch.randn(4, 2, generator=g, dtype=DT)
    assert torch.equal(dpi(J, e, 1e-3, torch.ones(4, 5, dtype=DT)), dpi(J, e, 1e-3))
    w = torch.ones(4, 5, dtype=DT)
    w[:, 2] = 1e-3
    d = dpi(J, e, 1e-6, w)
    assert float(d[:, 2].abs().max()) < 1e-2 * float(d.abs().max())        # joint 2 barely moves
    torch.testing.assert_close(J @ d.unsqueeze(-1), e.unsqueeze(-1), rtol=1e-4, atol=1e-4)   # the task is met


def _image_goal_setup():
    arm = robot.Arm.from_urdf("tests/assets/arm3dof_skew.urdf", dtype=DT)
    cam, _ = robot.auto_camera(arm)
    g_v = learners.analytic_g_v(arm, cam)
    limits = (arm.q_lower.tolist(), arm.q_upper.tolist())
    return arm, g_v, limits


def test_limit_weights_and_unchanged_direction_away_from_the_limits():
    arm, g_v, limits = _image_goal_setup()
    v_star = g_v(torch.tensor([[0.3, 0.2, -0.4]], dtype=DT)).detach()[0]
    rest = torch.zeros(3, dtype=DT)
    plain = ImageGoal(v_star, rest=rest, null_gain=1.0)
    guarded = ImageGoal(v_star, rest=rest, null_gain=1.0, limits=limits, limit_margin=0.2)
    mu = torch.tensor([[0.1, -0.2, 0.5], [2.45, 1.1, -1.95]], dtype=DT)   # inside; near the upper/upper/lower limits
    w = guarded.limit_weights(mu)
    torch.testing.assert_close(w[0], torch.ones(3, dtype=DT))
    lo, hi = arm.q_lower, arm.q_upper
    torch.testing.assert_close(w[1], torch.minimum(mu[1] - lo, hi - mu[1]) / 0.2)
    # away from every limit the direction is the unweighted one, bit for bit
    assert torch.equal(guarded.direction(mu[:1], g_v, "reverse"), plain.direction(mu[:1], g_v, "reverse"))
    assert not torch.allclose(guarded.direction(mu[1:], g_v, "reverse"), plain.direction(mu[1:], g_v, "reverse"))
    # off by default, and checked
    assert ImageGoal(v_star, limits=limits).limit_weights(mu) is None
    with pytest.raises(ValueError, match="limit_margin"):
        ImageGoal(v_star, limits=limits, limit_margin=-1.0)
    with pytest.raises(ValueError, match="lower < upper"):
        ImageGoal(v_star, limits=([0.0, 1.0], [1.0, 0.5]), limit_margin=0.1)


def test_limit_weighted_image_goal_gradient_matches_finite_differences():
    arm, g_v, limits = _image_goal_setup()
    goal = ImageGoal(g_v(torch.tensor([[0.3, 0.2, -0.4]], dtype=DT)).detach()[0], rest=torch.zeros(3, dtype=DT),
                     null_gain=1.0, limits=limits, limit_margin=0.3)
    mu = torch.tensor([[2.35, 0.1, -1.85]], dtype=DT, requires_grad=True)   # joints 1 and 3 inside the margin
    mu1 = torch.tensor([[0.1, -0.2, 0.3]], dtype=DT, requires_grad=True)
    mu2 = torch.tensor([[0.5, 0.1, -0.2]], dtype=DT, requires_grad=True)
    assert bool((goal.limit_weights(mu.detach()) < 1).sum() == 2)
    assert torch.autograd.gradcheck(lambda a, b, c: goal.energy(Belief(a, b, c), g_v), (mu, mu1, mu2))


def test_agent_passes_limits_to_image_goals_only():
    arm, g_v, limits = _image_goal_setup()
    agent = ActiveInferenceAgent(g_v=g_v, h=learners.analytic_h(arm), config=AgentConfig(image_limit_margin=0.1))
    agent.reset(torch.zeros(1, 3, dtype=DT))
    agent.set_goal(v_star=torch.tensor([300.0, 200.0], dtype=DT), limits=limits)
    assert agent.goals[0].limits == tuple(tuple(x) for x in limits) and agent.goals[0].limit_margin == 0.1
    with pytest.raises(ValueError, match="limits go with an image goal"):
        agent.set_goal(q_star=torch.zeros(3, dtype=DT), limits=limits)
    with pytest.raises(ValueError, match="image_limit_margin"):
        AgentConfig(image_limit_margin=-0.1).check()


@pytest.mark.slow
def test_compiled_agent_with_limit_weighted_image_goal_matches_eager():
    """The limit weighting traced into the compiled step, on the 3-DOF arm's joint limits. The
    models are small tanh networks instead of the analytic ones: what is checked here is the
    goal's part of the step (the weights of :func:`test_limit_weights_and_unchanged_direction_away_from_the_limits`
    in the pseudo-inverse), and the analytic models' graph took ~2 minutes to compile. Compiled
    without Inductor's SIMD vectorisation (the same operations as scalar loops): 44 s instead of
    84 s here, most of it the image goal's own graph."""
    from torch_aif.inference.fast import SCALAR_LOOP_OPTIONS, FastAgent
    arm, _, limits = _image_goal_setup()
    torch.manual_seed(0)
    g_v = torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2)).to(DT)
    h = torch.nn.Sequential(torch.nn.Linear(9, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3)).to(DT)
    cfg = AgentConfig(torque_limit=arm.effort_limit.tolist(), image_limit_margin=0.3)
    eager = ActiveInferenceAgent(g_v=g_v, h=h, config=cfg)
    fast = FastAgent(g_v=g_v, h=h, config=cfg, options=SCALAR_LOOP_OPTIONS)
    q = torch.tensor([[2.35, 0.1, -1.85], [0.2, -0.3, 0.4]], dtype=DT)      # arm 0 inside the margins
    v_star = g_v(torch.tensor([[0.3, 0.2, -0.4]], dtype=DT)).detach()[0]
    for ag in (eager, fast):
        ag.reset(q.clone())
        ag.set_goal(v_star=v_star, rest=torch.zeros(3, dtype=DT), limits=limits)
    torch.set_num_threads(1)
    for k in range(4):
        obs = {"q": q + 0.01 * k, "qd": torch.full_like(q, 0.05)}
        torch.testing.assert_close(fast.step(obs), eager.step(obs), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.state.mu2, eager.state.mu2, rtol=1e-9, atol=1e-9)
