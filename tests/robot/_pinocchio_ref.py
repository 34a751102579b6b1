"""Pinocchio as the reference for :class:`torch_aif.robot.Arm`'s dynamics: one comparison shared
by the tests (``test_robot_dynamics.py``, ``test_robot_zoo.py``, which assert on it) and by
``bench/bench_pinocchio.py`` (which prints it and writes ``results/pinocchio/``), so the printed
errors are the ones the tests check.

Pinocchio (``pin`` on PyPI) is a test-only dependency (the ``[test]`` extra). Its RNEA/ABA have
no joint damping: the comparison adds / subtracts ``beta * qd`` itself.
"""
from __future__ import annotations

import math

import numpy as np
import torch

import pinocchio as pin

#: robots whose URDF names a joint and a link alike: Pinocchio gets the link renamed (old -> new),
#: since pin.buildReducedModel stops at an ambiguous frame
PIN_RENAME = {"so100": {"gripper": "gripper_link"}}


def rel_err(a, b) -> float:
    """``max |a - b| / max |b|`` (the denominator at least 1e-12)."""
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))


def abs_err(a, b) -> float:
    """``max |a - b|``."""
    return float(np.abs(a - b).max())


def renamed_links(path, rename) -> str:
    """URDF text of ``path`` with links renamed (old -> new), references included."""
    import xml.etree.ElementTree as ET
    root = ET.parse(path).getroot()
    for e in root.iter():
        for key in ("name", "link"):
            if e.tag in ("link", "parent", "child") and e.get(key) in rename:
                e.set(key, rename[e.get(key)])
    return ET.tostring(root, encoding="unicode")


def pin_model(path, locked=None, rename=None, gravity=(0.0, 0.0, -9.81)):
    """``(model, data)`` of the URDF ``path``, with the joints of ``locked`` (name -> value) made
    fixed by ``pin.buildReducedModel`` and the links of ``rename`` renamed."""
    if rename:
        full = pin.buildModelFromXML(renamed_links(path, rename))
    else:
        with open(path) as f:
            full = pin.buildModelFromXML(f.read())
    ids = []
    q_ref = pin.neutral(full)
    for name, v in (locked or {}).items():
        jid = full.getJointId(name)
        jm = full.joints[jid]
        if jm.nq == 2:  # continuous: (cos, sin)
            q_ref[jm.idx_q:jm.idx_q + 2] = [math.cos(v), math.sin(v)]
        else:
            q_ref[jm.idx_q] = v
        ids.append(jid)
    model = pin.buildReducedModel(full, ids, q_ref) if ids else full
    model.gravity.linear = np.asarray(gravity, dtype=float)
    return model, model.createData()


def pin_q(model, arm, q) -> np.ndarray:
    """Our ``q`` (n,) in ``arm.joint_names`` order -> Pinocchio's configuration (nq,)
    (continuous joints are (cos, sin) there)."""
    out = np.zeros(model.nq)
    for k, name in enumerate(arm.joint_names):
        jm = model.joints[model.getJointId(name)]
        out[jm.idx_q:jm.idx_q + jm.nq] = [math.cos(q[k]), math.sin(q[k])] if jm.nq == 2 else [q[k]]
    return out


def perm(model, arm) -> np.ndarray:
    """``idx_v`` of each of our joints in the Pinocchio model."""
    return np.array([model.joints[model.getJointId(nm)].idx_v for nm in arm.joint_names])


def compare_dynamics(arm, model, data, q, qd, qdd, tau) -> dict:
    """Our ``M(q)``, ``inverse_dynamics(q, qd, qdd)`` and ``forward_dynamics(q, qd, tau)`` against
    Pinocchio's CRBA, RNEA (+ damping) and ABA (of ``tau - damping``) at the states ``(B, n)``
    (numpy, float64). Returns ``{"M" | "ID" | "FD": {"rel": ..., "abs": ...}}`` (max over states
    and entries; ``rel`` is :func:`rel_err`)."""
    assert model.nv == arm.n_dof, (model.nv, arm.n_dof)
    P = perm(model, arm)
    beta = arm.damping.numpy()
    M_pin, tau_pin, qdd_pin = [], [], []
    for i in range(len(q)):
        qp = pin_q(model, arm, q[i])
        v = np.zeros(model.nv)
        v[P] = qd[i]
        a = np.zeros(model.nv)
        a[P] = qdd[i]
        M = pin.crba(model, data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        M_pin.append(M[np.ix_(P, P)])
        tau_pin.append(pin.rnea(model, data, qp, v, a)[P] + beta * qd[i])
        u = np.zeros(model.nv)
        u[P] = tau[i] - beta * qd[i]
        qdd_pin.append(pin.aba(model, data, qp, v, u)[P])
    t = torch.from_numpy
    ours = {"M": arm.mass_matrix(t(q)).numpy(),
            "ID": arm.inverse_dynamics(t(q), t(qd), t(qdd)).numpy(),
            "FD": arm.forward_dynamics(t(q), t(qd), t(tau)).numpy()}
    ref = {"M": np.stack(M_pin), "ID": np.stack(tau_pin), "FD": np.stack(qdd_pin)}
    return {k: {"rel": rel_err(ours[k], ref[k]), "abs": abs_err(ours[k], ref[k])} for k in ours}


def ee_position_error(arm, model, data, q, rename=None) -> float:
    """Max coordinate error of our end-effector position against Pinocchio's frame placement
    (``rename``: the links renamed in ``model``, as for :func:`pin_model`)."""
    name = (rename or {}).get(arm.ee_link, arm.ee_link)
    fid = model.getFrameId(name, pin.FrameType.BODY)
    p_pin = []
    for qi in q:
        pin.framesForwardKinematics(model, data, pin_q(model, arm, qi))
        p_pin.append(data.oMf[fid].translation.copy())
    return abs_err(arm.forward_kinematics(torch.from_numpy(q)).numpy(), np.stack(p_pin))
