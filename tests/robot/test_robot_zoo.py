"""Real arms from example-robot-data load unedited and their reduced-chain dynamics match
Pinocchio's reduced model (``pin.buildReducedModel`` with the same locked joints)."""
import warnings

import pytest
import torch

from _robot_testlib import random_state
from torch_aif.robot import ZOO, Arm, URDFWarning, ZooError, load_zoo_arm, zoo_names, zoo_urdf

pin = pytest.importorskip("pinocchio")  # test-only dependency (the [test] extra)
from _pinocchio_ref import PIN_RENAME, compare_dynamics, ee_position_error, pin_model  # noqa: E402


def _load(name, **kw):
    """load_zoo_arm with every warning recorded: (arm, [URDFWarning messages])."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        arm = load_zoo_arm(name, **kw)
    assert all(issubclass(w.category, URDFWarning) for w in rec), [str(w.message) for w in rec]
    return arm, [str(w.message) for w in rec]


# ------------------------------------------------------------------------------------- loading
def test_zoo_paths_are_in_the_installed_package():
    assert zoo_names() == sorted(ZOO) and {"panda", "ur3", "ur5", "ur10", "double_pendulum"} <= set(ZOO)
    for name in zoo_names():
        path = zoo_urdf(name)
        assert path.endswith(ZOO[name].urdf) and "example-robot-data" in path


def test_unknown_zoo_name_lists_the_known_ones():
    with pytest.raises(ZooError, match=r"unknown zoo robot 'pandaa'; known: .*panda.*ur5") as e:
        zoo_urdf("pandaa")
    assert "\n" not in str(e.value)


def test_missing_package_names_the_extra(monkeypatch):
    import importlib.metadata as md

    def missing(name):
        raise md.PackageNotFoundError(name)
    monkeypatch.setattr(md, "distribution", missing)
    with pytest.raises(ZooError, match=r'pip install "torch_aif\[robots\]"'):
        zoo_urdf("panda")


def test_panda_loads_unedited_quietly(capfd):
    arm, msgs = _load("panda")
    assert arm.n_dof == 7 and arm.ee_link == "panda_hand"
    assert arm.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert arm.locked_joints == {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    assert len(msgs) <= 1
    if msgs:
        assert "panda.urdf" in msgs[0] and "mu_viscous" in msgs[0]
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    # the finger masses are lumped into the hand body: total mass = sum of all link masses
    from torch_aif.robot.urdf import parse_urdf
    model = parse_urdf(zoo_urdf("panda"))
    assert float(arm.body_mass.sum()) == pytest.approx(
        sum(lk.mass for nm, lk in model.links.items() if nm != "panda_link0"), rel=1e-12)


def test_default_ee_link_of_the_unedited_panda_is_the_hand():
    with pytest.warns(URDFWarning, match="mu_viscous"):
        arm = Arm.from_urdf(zoo_urdf("panda"))  # no zoo defaults
    assert arm.ee_link == "panda_hand" and sorted(arm.locked_joints) == [
        "panda_finger_joint1", "panda_finger_joint2"]


def test_locking_one_panda_finger_keeps_the_hand_as_ee_link():
    with pytest.warns(URDFWarning):
        arm = Arm.from_urdf(zoo_urdf("panda"), locked_joints={"panda_finger_joint1": 0.03})
    assert arm.ee_link == "panda_hand" and arm.n_dof == 7
    assert arm.locked_joints == {"panda_finger_joint1": 0.03, "panda_finger_joint2": 0.0}


def test_ur5_loads():
    arm, _ = _load("ur5")
    assert arm.n_dof == 6 and arm.locked_joints == {} and arm.ee_link == "tool0"


def test_double_pendulum_loads_with_one_warning(capfd):
    arm, msgs = _load("double_pendulum")
    assert arm.n_dof == 2 and len(msgs) == 1
    assert "double_pendulum.urdf" in msgs[0] and "'joint1', 'joint2'" in msgs[0]
    assert torch.isinf(arm.q_lower).all() and torch.isinf(arm.q_upper).all()
    assert torch.isinf(arm.effort_limit).all()
    assert capfd.readouterr() == ("", "")


@pytest.mark.parametrize("name", sorted(ZOO))
def test_every_zoo_arm_loads_with_at_most_one_warning_per_kind(name, capfd):
    arm, msgs = _load(name)
    assert arm.n_dof >= 2 and len(msgs) <= 2 and len(set(m.split(":")[1][:8] for m in msgs)) == len(msgs)
    q = torch.zeros(arm.n_dof, dtype=torch.float64)
    assert torch.isfinite(arm.forward_kinematics(q)).all()
    assert capfd.readouterr() == ("", "")


# ------------------------------------------------------------------ Pinocchio's reduced model
#: the states of the comparison: random_state(arm, (N_STATES,), seed=SEED_STATE) for (q, qd, x),
#: qdd = x for inverse dynamics, tau = TAU_SCALE * x for forward dynamics
#: (``bench/bench_pinocchio.py`` prints the errors at the same states)
N_STATES, SEED_STATE, TAU_SCALE = 50, 3, 10.0
CASES = [pytest.param(name, {}, id=f"{name}-default") for name in sorted(ZOO)] + [
    pytest.param("panda", {"panda_joint7": 0.3}, id="panda-joint7"),
    pytest.param("panda", {"panda_joint4": -1.2, "panda_finger_joint1": 0.03}, id="panda-joint4-finger1"),
    pytest.param("ur5", {"wrist_3_joint": -1.0}, id="ur5-wrist3"),
    pytest.param("ur5", {"elbow_joint": 0.7}, id="ur5-elbow"),
    pytest.param("kinova", {"j2s6s200_joint_4": 2.0}, id="kinova-continuous4"),
]


@pytest.mark.parametrize("name,locked", CASES)
def test_reduced_dynamics_match_pinocchio(name, locked):
    """M (CRBA), inverse dynamics (RNEA + URDF damping) and forward dynamics (ABA) at 50 random
    states inside the limits, float64, relative error <= 1e-9."""
    arm, _ = _load(name, locked_joints=locked)
    for nm, v in locked.items():
        assert arm.locked_joints[nm] == v and nm not in arm.joint_names
    rename = PIN_RENAME.get(name, {})
    model, data = pin_model(zoo_urdf(name), arm.locked_joints, rename)
    assert model.nv == arm.n_dof
    q, qd, x = (t.numpy() for t in random_state(arm, (N_STATES,), seed=SEED_STATE))
    errs = compare_dynamics(arm, model, data, q, qd, x, TAU_SCALE * x)
    print(f"\n{name} locked={arm.locked_joints}: max rel err M {errs['M']['rel']:.2e}, "
          f"ID {errs['ID']['rel']:.2e}, FD {errs['FD']['rel']:.2e}")
    assert max(e["rel"] for e in errs.values()) <= 1e-9, errs
    # end-effector position against Pinocchio's frame placement
    assert ee_position_error(arm, model, data, q[:10], rename) < 1e-9
