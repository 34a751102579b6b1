"""The linear-in-parameters form of the dynamics (``Arm.inertial_regressor``, ``Arm.dynamics_with``),
checked against the arm's own RNEA / CRBA (themselves checked against Pinocchio) on five bodies:
the default arm, the 3-DOF skew arm, the 4-DOF arm with prismatic joints, the UR5 and the Panda."""
import copy
import warnings

import pytest
import torch

from torch_aif.robot import DEFAULT_URDF, Arm

from _robot_testlib import ASSETS, GENERAL_URDF, random_state


def _arm(name, dtype=torch.float64):
    if name in ("ur5", "panda"):
        from torch_aif.robot.zoo import load_zoo_arm
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return load_zoo_arm(name, dtype=dtype)
    path = {"default": DEFAULT_URDF, "skew3": str(ASSETS / "arm3dof_skew.urdf"), "general4": GENERAL_URDF}[name]
    return Arm.from_urdf(path, dtype=dtype)


BODIES = ["default", "skew3", "general4", "ur5", "panda"]


@pytest.mark.parametrize("name", BODIES)
def test_regressor_times_true_parameters_is_inverse_dynamics(name):
    arm = _arm(name)
    q, qd, qdd = random_state(arm, (6,), seed=3)
    theta = arm.inertial_parameters()
    assert theta.shape == (arm.n_dof, 10)
    Y = arm.inertial_regressor(q, qd, qdd)
    assert Y.shape == (6, arm.n_dof, arm.n_dof, 10)
    tau = torch.einsum("bikp,kp->bi", Y, theta)
    ref = arm.inverse_dynamics(q, qd, qdd) - arm.damping * qd
    torch.testing.assert_close(tau, ref, rtol=1e-12, atol=1e-12 * float(ref.abs().max()))
    Y0 = arm.inertial_regressor(q, qd, qdd, gravity=False)
    ref0 = ref - arm.gravity_torques(q)
    torch.testing.assert_close(torch.einsum("bikp,kp->bi", Y0, theta), ref0, rtol=1e-12,
                               atol=1e-12 * float(ref.abs().max()))
    # a body never moves the joints after it: Y[i, k] = 0 for k < i
    for i in range(arm.n_dof):
        assert float(Y[:, i, :i].abs().max() if i else 0.0) == 0.0


@pytest.mark.parametrize("name", BODIES)
def test_dynamics_with_true_parameters_equals_crba_and_rnea(name):
    arm = _arm(name)
    q, qd, _ = random_state(arm, (5,), seed=4)
    M, bias = arm.dynamics_with(arm.inertial_parameters(), q, qd)
    torch.testing.assert_close(M, arm.mass_matrix(q), rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(bias, arm.bias_forces(q, qd) - arm.damping * qd, rtol=1e-12, atol=1e-12)


def test_regressor_reads_no_inertial_buffer_and_dynamics_with_is_linear():
    arm = _arm("general4")
    q, qd, qdd = random_state(arm, (4,), seed=5)
    blank = copy.deepcopy(arm)
    with torch.no_grad():
        for name in ("body_mass", "body_first_moment", "body_inertia", "damping"):
            getattr(blank, name).zero_()
    torch.testing.assert_close(blank.inertial_regressor(q, qd, qdd), arm.inertial_regressor(q, qd, qdd),
                               rtol=0, atol=0)
    # M and the bias are linear in theta (any theta, physical or not)
    g = torch.Generator().manual_seed(0)
    t1, t2 = (torch.randn(arm.n_dof, 10, generator=g, dtype=torch.float64) for _ in range(2))
    M1, b1 = blank.dynamics_with(t1, q, qd)
    M2, b2 = blank.dynamics_with(t2, q, qd)
    M3, b3 = blank.dynamics_with(2 * t1 - 3 * t2, q, qd)
    torch.testing.assert_close(M3, 2 * M1 - 3 * M2)
    torch.testing.assert_close(b3, 2 * b1 - 3 * b2)
    # and dynamics_with agrees with the regressor for a random theta: M qdd + bias = Y theta
    Y = blank.inertial_regressor(q, qd, qdd)
    torch.testing.assert_close(torch.einsum("bij,bj->bi", M1, qdd) + b1, torch.einsum("bikp,kp->bi", Y, t1))


@pytest.mark.parametrize("name", BODIES)
def test_forward_dynamics_with_and_its_analytic_jacobian(name):
    """``forward_dynamics_with`` at the true body is ``forward_dynamics``; at another body (with
    armature) its analytic ``d qdd / d(tau, q, qd)`` equals autograd through it."""
    arm = _arm(name)
    n = arm.n_dof
    q, qd, tau = random_state(arm, (4,), seed=7)
    theta = arm.inertial_parameters()
    ref = arm.forward_dynamics(q, qd, tau)
    out = arm.forward_dynamics_with(theta, arm.damping, q, qd, tau)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12 * float(ref.abs().max()))
    g = torch.Generator().manual_seed(1)
    theta = theta * (1 + 0.3 * torch.rand(n, 10, generator=g, dtype=torch.float64))
    beta = torch.rand(n, generator=g, dtype=torch.float64)
    x = torch.cat([tau, q, qd], -1)
    fd = lambda x: arm.forward_dynamics_with(theta, beta, x[..., n:2 * n], x[..., 2 * n:], x[..., :n],   # noqa: E731
                                             armature=0.01)
    y, J = arm.forward_dynamics_with(theta, beta, q, qd, tau, armature=0.01, jacobian=True)
    assert J.shape == (4, n, 3 * n)
    J_ref = torch.autograd.functional.jacobian(fd, x).diagonal(dim1=0, dim2=2).permute(2, 0, 1)
    torch.testing.assert_close(y, fd(x), rtol=0, atol=0)
    torch.testing.assert_close(J, J_ref, rtol=1e-10, atol=1e-10 * float(J_ref.abs().max()))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("shape", [(), (2, 3)])
def test_leading_shapes_and_dtypes(dtype, shape):
    arm = _arm("skew3", dtype)
    q, qd, qdd = random_state(arm, shape, seed=6)
    Y = arm.inertial_regressor(q, qd, qdd)
    M, bias = arm.dynamics_with(arm.inertial_parameters(), q, qd)
    assert Y.shape == (*shape, 3, 3, 10) and Y.dtype == dtype
    assert M.shape == (*shape, 3, 3) and bias.shape == (*shape, 3) and M.dtype == dtype
    tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else {}
    torch.testing.assert_close(M, arm.mass_matrix(q), **tol)


def test_wrong_theta_shape_is_a_one_line_error():
    arm = _arm("default")
    q = torch.zeros(2, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"theta must be a tensor of shape \(2, 10\).*got \(2, 9\)"):
        arm.dynamics_with(torch.zeros(2, 9, dtype=torch.float64), q, q)
