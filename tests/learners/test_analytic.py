"""Analytic ground-truth predictors: equal the robot model, batch shapes, no learning."""
import pytest
import torch

import torch_aif.robot as robot
from torch_aif.learners import AnalyticPredictor, analytic_g_v, analytic_h  # noqa: E402


@pytest.fixture(scope="module")
def arm():
    return robot.Arm.from_urdf(robot.DEFAULT_URDF, dtype=torch.float64)


def _state(arm, shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    n = arm.n_dof
    q = 0.5 * (arm.q_lower + arm.q_upper) + 0.3 * (torch.rand(*shape, n, generator=g, dtype=torch.float64) - 0.5)
    return q, torch.randn(*shape, n, generator=g, dtype=torch.float64), torch.randn(*shape, n, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("shape", [(), (1,), (3,), (7,)])
def test_equal_robot_model(arm, shape):
    cam = robot.default_camera(arm)
    q, qd, a = _state(arm, shape)
    g_v, h = analytic_g_v(arm, cam), analytic_h(arm)
    assert isinstance(g_v, AnalyticPredictor) and (g_v.in_features, g_v.out_features) == (arm.n_dof, 2)
    assert (h.in_features, h.out_features) == (3 * arm.n_dof, arm.n_dof)
    torch.testing.assert_close(g_v(q), cam.ee_pixels(arm, q)[0])
    torch.testing.assert_close(h(torch.cat([a, q, qd], -1)), arm.forward_dynamics(q, qd, a))


def test_h_input_layout_is_a_q_qd(arm):
    # x = cat([a, q, qd]): M(q) h = a - bias(q, qd), so h is affine in a with slope M^-1
    q, qd, a = _state(arm, (4,))
    h = analytic_h(arm)
    x = torch.cat([a, q, qd], -1)
    M = arm.mass_matrix(q)
    lhs = (M @ h(x)[..., None])[..., 0]
    torch.testing.assert_close(lhs, a - arm.bias_forces(q, qd))


def test_update_learns_nothing(arm):
    h = analytic_h(arm)
    q, qd, a = _state(arm, (5,))
    x = torch.cat([a, q, qd], -1)
    before = h(x)
    y = torch.zeros(5, arm.n_dof, dtype=torch.float64)
    y[0, 0] = float("nan")
    stats = h.update(x, y)
    assert stats == {"n": 4.0, "rejected": 1.0, "gated": 0.0, "n_gated": 0.0, "n_seen": 4.0}
    torch.testing.assert_close(h(x), before, rtol=0, atol=0)


def test_bad_arguments(arm):
    with pytest.raises(TypeError, match="Arm"):
        analytic_h(object())
    with pytest.raises(TypeError, match="ee_pixels"):
        analytic_g_v(arm, object())
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        analytic_h(arm)(torch.zeros(3, 4, dtype=torch.float64))
