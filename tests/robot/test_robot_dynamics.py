"""Rigid-body dynamics of torch_aif.robot.Arm against Pinocchio, closed forms and energy balance.

The Pinocchio comparison is ``_pinocchio_ref.compare_dynamics``; ``python bench/bench_pinocchio.py``
prints its errors at the same states (``N_STATES``, ``SEED_STATE``, ``SEED_TAU``) and writes them
to ``results/pinocchio/`` (the README's figures)."""
import pytest
import torch

from _robot_testlib import PLANAR_URDF, ROBOTS, random_state
from torch_aif.robot import DEFAULT_URDF, Arm

import pinocchio as pin  # test-only dependency (the [test] extra)
from _pinocchio_ref import compare_dynamics, ee_position_error, pin_model, rel_err

#: the states of the comparison: random_state(arm, (N_STATES,), seed=SEED_STATE) for (q, qd, qdd),
#: the third output of seed SEED_TAU for the torque of forward dynamics
N_STATES, SEED_STATE, SEED_TAU = 100, 1, 2


def _pin_model(path, gravity=(0.0, 0.0, -9.81)):
    return pin_model(path, gravity=gravity)


def _rel(a, b):
    return rel_err(a, b)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_dynamics_match_pinocchio(name):
    """M (CRBA), inverse dynamics (RNEA + damping) and forward dynamics at 100 random states,
    float64, relative error below 1e-6, on the default arm and the 4-joint general URDF
    (non-axis-aligned axes, rpy origins, rotated inertial frames, lumped fixed links)."""
    path = ROBOTS[name]
    arm = Arm.from_urdf(path, dtype=torch.float64)
    model, data = _pin_model(path)
    assert [model.names[i] for i in range(1, model.njoints)] == arm.joint_names
    q, qd, qdd = (x.numpy() for x in random_state(arm, (N_STATES,), seed=SEED_STATE))
    tau_rand = random_state(arm, (N_STATES,), seed=SEED_TAU)[2].numpy()
    errs = compare_dynamics(arm, model, data, q, qd, qdd, tau_rand)
    for kind in ("M", "ID", "FD"):
        assert errs[kind]["rel"] < 1e-6, (kind, errs)
    # and the end-effector position (FK through pytorch-kinematics)
    assert ee_position_error(arm, model, data, q[:10]) < 1e-9


def test_payload_matches_pinocchio_with_extra_link(tmp_path):
    """add_payload(m, r) equals a URDF with a point mass rigidly fixed at ee_link + r."""
    text = open(DEFAULT_URDF).read().replace("</robot>", """
  <joint name="payload_joint" type="fixed">
    <parent link="ee_link"/><child link="payload"/><origin xyz="0.01 -0.02 0.03" rpy="0 0 0"/>
  </joint>
  <link name="payload"><inertial><mass value="0.5"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
</robot>""")
    path = tmp_path / "with_payload.urdf"
    path.write_text(text)
    arm = Arm.from_urdf(DEFAULT_URDF)
    arm.add_payload(0.5, com_offset=(0.01, -0.02, 0.03))
    ref = Arm.from_urdf(str(path), ee_link="ee_link")
    model, data = _pin_model(str(path))
    q, qd, qdd = random_state(arm, (20,), seed=3)
    torch.testing.assert_close(arm.mass_matrix(q), ref.mass_matrix(q), rtol=1e-12, atol=1e-12)
    tau = arm.inverse_dynamics(q, qd, qdd)
    for i in range(20):
        tp = pin.rnea(model, data, q[i].numpy(), qd[i].numpy(), qdd[i].numpy()) + arm.damping.numpy() * qd[i].numpy()
        assert _rel(tau[i].numpy(), tp) < 1e-9
    arm.clear_payload()
    torch.testing.assert_close(arm.mass_matrix(q), Arm.from_urdf(DEFAULT_URDF).mass_matrix(q))


def _planar_closed_form(q, qd, qdd, g=9.81):
    """Textbook two-link planar arm (Spong, Hutchinson & Vidyasagar, Sec. 7.4), angles from +x,
    gravity along -y. Returns M, C qd, G."""
    m1, m2, l1, lc1, lc2, I1, I2 = 1.0, 0.8, 0.5, 0.25, 0.2, 0.03, 0.012
    q1, q2 = q[..., 0], q[..., 1]
    c2, s2 = torch.cos(q2), torch.sin(q2)
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    d12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    d22 = m2 * lc2**2 + I2 + 0 * q1
    M = torch.stack([torch.stack([d11, d12], -1), torch.stack([d12, d22], -1)], -2)
    h = -m2 * l1 * lc2 * s2
    Cqd = torch.stack([h * (2 * qd[..., 0] * qd[..., 1] + qd[..., 1] ** 2), -h * qd[..., 0] ** 2], -1)
    G = torch.stack([(m1 * lc1 + m2 * l1) * g * torch.cos(q1) + m2 * lc2 * g * torch.cos(q1 + q2),
                     m2 * lc2 * g * torch.cos(q1 + q2)], -1)
    return M, Cqd, G


def test_planar_two_link_closed_form():
    arm = Arm.from_urdf(PLANAR_URDF, gravity=(0.0, -9.81, 0.0))
    q, qd, qdd = random_state(arm, (50,), seed=4, scale=2.0)
    M, Cqd, G = _planar_closed_form(q, qd, qdd)
    beta = torch.tensor([0.15, 0.05], dtype=torch.float64)
    torch.testing.assert_close(arm.mass_matrix(q), M, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(arm.gravity_torques(q), G, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(arm.coriolis_forces(q, qd), Cqd, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(arm.bias_forces(q, qd), Cqd + G + beta * qd, rtol=1e-10, atol=1e-12)
    tau = (M @ qdd.unsqueeze(-1)).squeeze(-1) + Cqd + G + beta * qd
    torch.testing.assert_close(arm.inverse_dynamics(q, qd, qdd), tau, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(arm.forward_dynamics(q, qd, tau), qdd, rtol=1e-9, atol=1e-9)
    # gravity is settable: with g = 0 only M and C remain
    arm.set_gravity((0.0, 0.0, 0.0))
    torch.testing.assert_close(arm.gravity_torques(q), torch.zeros_like(q))
    # the energies: T = 1/2 qd^T M qd, V = sum m g y_c (y up)
    arm.set_gravity((0.0, -9.81, 0.0))
    T = 0.5 * (qd.unsqueeze(-2) @ M @ qd.unsqueeze(-1)).squeeze(-1).squeeze(-1)
    torch.testing.assert_close(arm.kinetic_energy(q, qd), T, rtol=1e-10, atol=1e-12)
    yc = 1.0 * 0.25 * torch.sin(q[:, 0]) + 0.8 * (0.5 * torch.sin(q[:, 0]) + 0.2 * torch.sin(q[:, 0] + q[:, 1]))
    torch.testing.assert_close(arm.potential_energy(q), 9.81 * yc, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ROBOTS))
@pytest.mark.parametrize("damped", [False, True])
def test_power_balance(name, damped):
    """dE/dt = qd . (tau - beta qd) along the flow (q, qd)' = (qd, FD(q, qd, tau)), checked by a
    central difference of E along that direction. Without damping and torque, dE/dt = 0."""
    arm = Arm.from_urdf(ROBOTS[name])
    q, qd, tau = random_state(arm, (30,), seed=5)
    if not damped:
        arm.damping.zero_()
        tau = torch.zeros_like(tau)
    qdd = arm.forward_dynamics(q, qd, tau)
    h = 1e-5
    dE = (arm.total_energy(q + h * qd, qd + h * qdd) - arm.total_energy(q - h * qd, qd - h * qdd)) / (2 * h)
    power = (qd * (tau - arm.damping * qd)).sum(-1)
    scale = (qd * (arm.mass_matrix(q) @ qdd.unsqueeze(-1)).squeeze(-1)).abs().sum(-1) + power.abs() + 1.0
    assert ((dE - power).abs() / scale).max() < 1e-7
    # G is the gradient of the potential energy, and the energies are consistent with M
    qg = q.clone().requires_grad_(True)
    (dV,) = torch.autograd.grad(arm.potential_energy(qg).sum(), qg)
    torch.testing.assert_close(dV, arm.gravity_torques(q), rtol=1e-10, atol=1e-10)
    T = 0.5 * (qd.unsqueeze(-2) @ arm.mass_matrix(q) @ qd.unsqueeze(-1)).reshape(-1)
    torch.testing.assert_close(arm.kinetic_energy(q, qd), T, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_mass_matrix_symmetric_positive_definite(name):
    arm = Arm.from_urdf(ROBOTS[name])
    q = random_state(arm, (200,), seed=6)[0]
    M = arm.mass_matrix(q)
    torch.testing.assert_close(M, M.transpose(-1, -2), rtol=0, atol=1e-15)
    assert torch.linalg.eigvalsh(M).min() > 0


def test_default_arm_design():
    """The shipped robot has what DESIGN.md section 2 asks for: gravity loads a joint, the
    inertial coupling varies with q, the paper's goal is inside the limits, the efforts hold the
    arm against gravity with margin (also with a 0.5 kg payload), the end-effector moves in 3-D."""
    arm = Arm.from_urdf(DEFAULT_URDF)
    assert arm.n_dof == 2
    grid = torch.stack(torch.meshgrid(torch.linspace(-1.5, 1.5, 31, dtype=torch.float64),
                                      torch.linspace(-1.3, 1.3, 27, dtype=torch.float64),
                                      indexing="ij"), -1).reshape(-1, 2)
    torch.testing.assert_close(arm.q_lower, torch.tensor([-1.5, -1.3], dtype=torch.float64))
    torch.testing.assert_close(arm.q_upper, torch.tensor([1.5, 1.3], dtype=torch.float64))
    goal = torch.tensor([0.1, -0.1], dtype=torch.float64)
    assert bool(((goal > arm.q_lower + 0.5) & (goal < arm.q_upper - 0.5)).all())
    G = arm.gravity_torques(grid)
    assert G[:, 0].abs().max() > 1.0
    arm.add_payload(0.5)
    G_payload = arm.gravity_torques(grid).abs().max(0).values
    arm.clear_payload()
    assert bool((arm.effort_limit > 2 * G_payload).all())
    M12 = arm.mass_matrix(grid)[:, 0, 1]
    assert M12.max() - M12.min() > 0.02
    p = arm.forward_kinematics(grid)
    spread = p.max(0).values - p.min(0).values
    assert bool((spread > 0.05).all())   # not confined to a coordinate plane
    # not confined to any plane: the smallest principal extent is well above zero
    sv = torch.linalg.svdvals(p - p.mean(0))
    assert sv[-1] / sv[0] > 0.02
    assert bool((arm.damping > 0).all())
