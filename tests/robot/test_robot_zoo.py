"""Real arms from example-robot-data load unedited and their reduced-chain dynamics match
Pinocchio's reduced model (``pin.buildReducedModel`` with the same locked joints)."""
import math
import warnings

import numpy as np
import pytest
import torch

from _robot_testlib import random_state
from torch_aif.robot import ZOO, Arm, URDFWarning, ZooError, load_zoo_arm, zoo_names, zoo_urdf

pin = pytest.importorskip("pinocchio")  # test-only dependency (the [test] extra)


def _load(name, **kw):
    """load_zoo_arm with every warning recorded: (arm, [URDFWarning messages])."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        arm = load_zoo_arm(name, **kw)
    assert all(issubclass(w.category, URDFWarning) for w in rec), [str(w.message) for w in rec]
    return arm, [str(w.message) for w in rec]


def _rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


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
def _renamed_links(path, rename):
    """URDF text of ``path`` with links renamed (old -> new), references included."""
    import xml.etree.ElementTree as ET
    root = ET.parse(path).getroot()
    for e in root.iter():
        for key in ("name", "link"):
            if e.tag in ("link", "parent", "child") and e.get(key) in rename:
                e.set(key, rename[e.get(key)])
    return ET.tostring(root, encoding="unicode")


def _pin_reduced(path, locked, rename=None):
    """Pinocchio model of ``path`` with the joints in ``locked`` (name -> value) made fixed;
    ``rename`` (old -> new link names) for files where a joint and a link share a name, on which
    pin.buildReducedModel stops at an ambiguous frame."""
    full = pin.buildModelFromXML(_renamed_links(path, rename)) if rename else pin.buildModelFromUrdf(path)
    q_ref = pin.neutral(full)
    ids = []
    for name, v in locked.items():
        jid = full.getJointId(name)
        jm = full.joints[jid]
        if jm.nq == 2:  # continuous: (cos, sin)
            q_ref[jm.idx_q:jm.idx_q + 2] = [math.cos(v), math.sin(v)]
        else:
            q_ref[jm.idx_q] = v
        ids.append(jid)
    model = pin.buildReducedModel(full, ids, q_ref) if ids else full
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model, model.createData()


def _pin_q(model, arm, q):
    """Our q (n,) in arm.joint_names order -> Pinocchio configuration (nq,)."""
    out = np.zeros(model.nq)
    for k, name in enumerate(arm.joint_names):
        jm = model.joints[model.getJointId(name)]
        out[jm.idx_q:jm.idx_q + jm.nq] = [math.cos(q[k]), math.sin(q[k])] if jm.nq == 2 else [q[k]]
    return out


def _perm(model, arm):
    """idx_v of each of our joints in the Pinocchio model."""
    return np.array([model.joints[model.getJointId(nm)].idx_v for nm in arm.joint_names])


# so100 names a joint and a link "gripper": Pinocchio gets the link renamed
_PIN_RENAME = {"so100": {"gripper": "gripper_link"}}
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
    rename = _PIN_RENAME.get(name, {})
    model, data = _pin_reduced(zoo_urdf(name), arm.locked_joints, rename)
    assert model.nv == arm.n_dof
    P = _perm(model, arm)
    q, qd, x = (t.numpy() for t in random_state(arm, (50,), seed=3))
    tau_rand = 10.0 * x
    beta = arm.damping.numpy()
    M_pin, tau_pin, qdd_pin = [], [], []
    for i in range(len(q)):
        qp = _pin_q(model, arm, q[i])
        v = np.zeros(model.nv)
        v[P] = qd[i]
        a = np.zeros(model.nv)
        a[P] = x[i]
        M = pin.crba(model, data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        M_pin.append(M[np.ix_(P, P)])
        # Pinocchio's RNEA/ABA have no joint damping: add / subtract beta * qd ourselves
        tau_pin.append(pin.rnea(model, data, qp, v, a)[P] + beta * qd[i])
        u = np.zeros(model.nv)
        u[P] = tau_rand[i] - beta * qd[i]
        qdd_pin.append(pin.aba(model, data, qp, v, u)[P])
    t = torch.from_numpy
    errs = (_rel(arm.mass_matrix(t(q)).numpy(), np.stack(M_pin)),
            _rel(arm.inverse_dynamics(t(q), t(qd), t(x)).numpy(), np.stack(tau_pin)),
            _rel(arm.forward_dynamics(t(q), t(qd), t(tau_rand)).numpy(), np.stack(qdd_pin)))
    print(f"\n{name} locked={arm.locked_joints}: max rel err M {errs[0]:.2e}, "
          f"ID {errs[1]:.2e}, FD {errs[2]:.2e}")
    assert max(errs) <= 1e-9, errs
    # end-effector position against Pinocchio's frame placement
    fid = model.getFrameId(rename.get(arm.ee_link, arm.ee_link), pin.FrameType.BODY)
    p_pin = []
    for i in range(10):
        pin.framesForwardKinematics(model, data, _pin_q(model, arm, q[i]))
        p_pin.append(data.oMf[fid].translation.copy())
    assert np.abs(arm.forward_kinematics(t(q[:10])).numpy() - np.stack(p_pin)).max() < 1e-9
