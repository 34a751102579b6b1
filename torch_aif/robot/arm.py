"""The robot body: a serial arm from URDF with batched, differentiable kinematics and dynamics.

Forward kinematics runs through a pytorch-kinematics chain (``forward_kinematics_tensor`` with
``analytical_grad=False``, so autograd can take second derivatives). Rigid-body dynamics are our
own, in spatial-vector form (Featherstone, *Rigid Body Dynamics Algorithms*, 2008):
RNEA for inverse dynamics, CRBA for the mass matrix, and forward dynamics by a Cholesky solve
of ``M(q) qdd = tau - C(q, qd) qd - G(q) - beta qd`` (paper Eq. 22). They run in one fixed
reference frame, where a serial chain's velocities, accelerations and composite inertias are
prefix / suffix sums over the joints: ~60-90 torch ops per call whatever ``n``, which is what
costs at batch 1 (``bench/bench_dynamics.py``); forward dynamics shares one kinematic pass
between ``M`` and the bias.

CONVENTIONS
-----------
* Batch dimensions lead: ``q, qd, qdd, tau`` are ``(..., n)``; all methods accept any leading
  shape (including ``()``) and broadcast ``q, qd, ...`` against each other.
* Spatial motion vectors are ``(omega, v)`` (angular first), ``v`` the velocity of the point at
  the body-frame origin; spatial forces are ``(moment about the origin, force)``.
* ``T_world_link`` maps link coordinates to world coordinates; the URDF root link is the world.
* Gravity is the acceleration vector ``g`` (default ``(0, 0, -9.81)``); ``G(q) = dV/dq`` with
  ``V(q) = -sum_k m_k g . c_k(q)``.
* pytorch-kinematics parses URDF origins in float32 (~1e-8 error); we overwrite its per-frame
  static offsets and axes with our float64 parse, so FK and the dynamics share one exact
  geometry (tested to 1e-12 in float64, and against Pinocchio).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from .urdf import URDFError, build_pk_chain, parse_urdf, resolve_chain

__all__ = ["Arm"]


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with ``skew(a) @ b = a x b``."""
    z = torch.zeros_like(v[..., 0])
    return torch.stack([
        torch.stack([z, -v[..., 2], v[..., 1]], -1),
        torch.stack([v[..., 2], z, -v[..., 0]], -1),
        torch.stack([-v[..., 1], v[..., 0], z], -1),
    ], -2)


def _np_skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _spd_solve(M: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve ``M x = b`` for symmetric positive-definite (..., n, n), (..., n) -> (..., n), or
    ``M X = B`` for several right-hand sides, ``B (..., n, k)`` (``B.dim() == M.dim()``) -> (..., n, k).

    n <= 2 in closed form (batched LAPACK calls on tiny matrices are slow on CPU; at batch 1
    the two cost the same); otherwise Cholesky. Both are differentiable to any order.
    """
    n = M.shape[-1]
    cols = b.dim() == M.dim()                 # B (..., n, k): the rows of B are dim -2
    if n == 1:
        return b / (M if cols else M[..., 0])
    if n == 2:
        # x = adj(M) b / det(M) with M = [[a, c], [c, d]]; unbind gives all entries in one op
        a, c, _, d = M.reshape(*M.shape[:-2], 4).unbind(-1)
        det = a * d - c * c
        if cols:
            a, c, d, det = (t[..., None] for t in (a, c, d, det))
        b0, b1 = b.unbind(-2 if cols else -1)
        return torch.stack([d * b0 - c * b1, a * b1 - c * b0], -2 if cols else -1) / det.unsqueeze(-1)
    L = torch.linalg.cholesky(M)
    if cols:
        return torch.cholesky_solve(b, L)
    return torch.cholesky_solve(b.unsqueeze(-1), L).squeeze(-1)


def _solve_with_inverse(solve, M: torch.Tensor, rhs: torch.Tensor):
    """``(M^-1 rhs (N, n), M^-1 (N, n, n))`` by one ``solve(M, B)`` with ``B = [rhs, 1] (N, n, 1 + n)``."""
    eye = torch.eye(M.shape[-1], dtype=M.dtype, device=M.device).expand_as(M)
    X = solve(M, torch.cat([rhs.unsqueeze(-1), eye], -1))
    return X[..., 0], X[..., 1:]


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Broadcasting cross product over the last dim (3)."""
    a, b = torch.broadcast_tensors(a, b)
    return torch.linalg.cross(a, b)


def _np_crm(V):
    """Spatial motion cross product matrix ``crm(V)`` (6, 6) of ``V = (omega, v)`` (Featherstone Eq. 2.31)."""
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = _np_skew(V[:3])
    out[3:, :3] = _np_skew(V[3:])
    return out


def _np_inertia6(J):
    """Spatial inertia (6, 6) about the frame origin from the 4x4 pseudo-inertia
    ``J = [[Sigma, h], [h^T, m]]`` (``Sigma = int r r^T dm``): ``[[I_o, [h]x], [-[h]x, m 1]]`` with
    ``I_o = tr(Sigma) 1 - Sigma``. Reads only the upper-right ``h`` (``J`` is symmetric)."""
    Sig, h, m = J[:3, :3], J[:3, 3], J[3, 3]
    out = np.zeros((6, 6))
    out[:3, :3] = np.trace(Sig) * np.eye(3) - Sig
    out[:3, 3:] = _np_skew(h)
    out[3:, :3] = -_np_skew(h)
    out[3:, 3:] = m * np.eye(3)
    return out


def _np_pseudo_inertia(theta):
    """``theta = (m, m c, Ixx, Ixy, Ixz, Iyy, Iyz, Izz)`` (10,) -> the pseudo-inertia (4, 4)
    ``J = [[tr(I_o)/2 1 - I_o, m c], [m c^T, m]]`` (linear in ``theta``)."""
    m, h, (xx, xy, xz, yy, yz, zz) = theta[0], theta[1:4], theta[4:]
    I = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    out = np.zeros((4, 4))
    out[:3, :3] = 0.5 * np.trace(I) * np.eye(3) - I
    out[:3, 3] = out[3, :3] = h
    out[3, 3] = m
    return out


# Linear maps (built once, exact in float64) that turn a 6-vector into crm(V), a flattened
# pseudo-inertia into a spatial inertia and the 10 inertial parameters into a pseudo-inertia with
# one matmul each: far fewer torch ops than assembling skew blocks with stack/cat, which is what
# costs at small batch.
_CRM_MAP = np.stack([_np_crm(e).reshape(36) for e in np.eye(6)])                   # (6, 36)
_J_TO_I6_MAP = np.stack([_np_inertia6(e.reshape(4, 4)).reshape(36) for e in np.eye(16)])  # (16, 36)
_THETA_TO_J_MAP = np.stack([_np_pseudo_inertia(e).reshape(16) for e in np.eye(10)])        # (10, 16)


class _RNEAPass(NamedTuple):
    """The RNEA's forward pass in reference coordinates (:meth:`Arm._body_forces`), per body ``k``."""
    V: torch.Tensor      # (B, n, 6) spatial velocity
    CV: torch.Tensor     # (B, n, 6, 6) crm(V)
    c: torch.Tensor      # (B, n, 6) V_k x S_k qd_k
    A: torch.Tensor      # (B, n, 6) spatial acceleration (gravity as a base acceleration)
    IV: torch.Tensor     # (B, n, 6) I_k V_k
    f: torch.Tensor      # (B, n, 6) net spatial force


class Arm(nn.Module):
    """A serial robot arm (revolute, continuous, prismatic and fixed joints) from a URDF.

    Build with :meth:`from_urdf`. All constants are buffers, so ``arm.to(torch.float32)`` and
    ``arm.to("cuda")`` move everything (the pytorch-kinematics chain included).

    Attributes:
        n_dof (int): number of moving joints ``n``.
        joint_names (list[str]): moving joints in chain order (root to end-effector).
        link_names (list[str]): every URDF link (all are valid ``frame_pose`` names).
        ee_link (str), root_link (str).
        q_lower, q_upper (n,): position limits (``-inf/inf`` for continuous or unlimited joints).
        effort_limit (n,): ``|tau|`` limits from ``<limit effort=...>`` (``inf`` if absent).
        velocity_limit (n,): from ``<limit velocity=...>`` (``inf`` if absent).
        damping (n,): viscous damping ``beta`` from ``<dynamics damping=...>``.
        gravity (3,): gravity acceleration in the world frame; change with :meth:`set_gravity`.
        locked_joints (dict[str, float]): every URDF joint made fixed (given ``locked_joints=``
            and the moving joints beyond ``ee_link``), with the position used (rad or m).
    """

    def __init__(self, urdf_source, ee_link: str | None = None, locked_joints: dict | None = None,
                 dtype=torch.float64, device="cpu", gravity=(0.0, 0.0, -9.81)):
        super().__init__()
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise TypeError(f"dtype must be a floating torch.dtype, got {dtype!r}")
        if locked_joints is not None and not hasattr(locked_joints, "items"):
            raise TypeError("locked_joints must be a mapping joint name -> value, got "
                            f"{type(locked_joints).__name__}")
        model = parse_urdf(urdf_source)
        chain = resolve_chain(model, ee_link, locked_joints)
        self.locked_joints = dict(model.locked)
        self.source = model.source
        self.robot_name = model.name
        self.ee_link = chain.ee_link
        self.root_link = chain.root
        self.joint_names = [j.name for j in chain.joints]
        self.link_names = list(model.links)
        self.n_dof = len(chain.joints)

        # pytorch-kinematics chain of the whole tree (camera and tool frames included).
        pk_chain = build_pk_chain(model).to(dtype=dtype, device=device)
        pk_names = pk_chain.get_joint_parameter_names()
        if sorted(pk_names) != sorted(self.joint_names):  # pragma: no cover - defensive
            raise URDFError(f"{model.source}: pytorch-kinematics joints {pk_names} differ from "
                            f"the chain joints {self.joint_names}")
        self._pk = pk_chain
        self._frame_index = {name: pk_chain.frame_to_idx[name] for name in self.link_names}
        # pk parses origins in float32 (~1e-8 error). Replace its per-frame static offsets and
        # axes by our float64 parse, so that FK is exact in float64 and agrees with the dynamics.
        offsets = np.tile(np.eye(4), (len(pk_chain.idx_to_frame), 1, 1))
        for link, idx in pk_chain.frame_to_idx.items():
            j = model.parent_joint(link)
            if j is not None:
                offsets[idx] = j.origin
        axes = np.stack([model.joints[nm].axis for nm in pk_names])
        if (np.abs(pk_chain._static_offsets.double().cpu().numpy() - offsets).max() > 1e-5
                or np.abs(pk_chain.axes.double().cpu().numpy() - axes).max() > 1e-5):  # pragma: no cover
            raise URDFError(f"{model.source}: internal error: pytorch-kinematics frames do not match "
                            "our URDF parse")
        self._fk_offsets64, self._fk_axes64 = offsets, axes
        self._set_pk_geometry()
        f64 = dict(dtype=torch.float64)
        # q in chain order -> pk's joint order (they coincide for a serial tree, kept for safety)
        self.register_buffer("_pk_perm", torch.tensor([self.joint_names.index(nm) for nm in pk_names]),
                             persistent=False)
        self.register_buffer("_ee_fk_index", torch.tensor(self._frame_index[self.ee_link]), persistent=False)
        self.register_buffer("_joint_fk_index", torch.tensor(
            [self._frame_index[j.child] for j in chain.joints]), persistent=False)
        self._pk_identity_perm = self._pk_perm.tolist() == list(range(self.n_dof))
        self._ee_fk = self._frame_index[self.ee_link]             # python int: a select, not an index op
        self._all_revolute = all(j.revolute for j in chain.joints)

        def buf(name, value):
            self.register_buffer(name, torch.tensor(np.asarray(value), **f64).to(dtype=dtype, device=device))

        buf("q_lower", [j.lower for j in chain.joints])
        buf("q_upper", [j.upper for j in chain.joints])
        buf("effort_limit", [j.effort for j in chain.joints])
        buf("velocity_limit", [j.velocity for j in chain.joints])
        buf("damping", [j.damping for j in chain.joints])
        buf("gravity", list(gravity) if not torch.is_tensor(gravity) else gravity.detach().cpu().double())
        if self.gravity.shape != (3,) or not torch.isfinite(self.gravity).all():
            raise ValueError(f"gravity must be a finite vector of shape (3,), got {self.gravity.tolist()}")
        buf("axis", np.stack([j.axis for j in chain.joints]))                          # (n, 3)
        buf("is_revolute", [1.0 if j.revolute else 0.0 for j in chain.joints])         # (n,)
        self.register_buffer("_axis_fk", self.axis[:, None, None, :].clone(), persistent=False)  # (n, 1, 1, 3)
        self.register_buffer("_rev_fk", self.is_revolute[:, None, None].clone(), persistent=False)  # (n, 1, 1)
        buf("tree_R", chain.T_tree[:, :3, :3])                                          # (n, 3, 3)
        buf("tree_p", chain.T_tree[:, :3, 3])                                           # (n, 3)
        K = np.stack([_np_skew(j.axis) for j in chain.joints])
        RT = chain.T_tree[:, :3, :3]
        buf("_tree_RK", RT @ K)                       # constants of the Rodrigues formula
        buf("_tree_RKK", RT @ K @ K)
        buf("_tree_Ra", np.einsum("nij,nj->ni", RT, np.stack([j.axis for j in chain.joints])))
        # Inertial parameters per body (body frame): mass, first moment m*c, inertia about origin.
        buf("body_mass", chain.mass)
        buf("body_first_moment", chain.first_moment)
        buf("body_inertia", chain.inertia_origin)
        # Payload-free copies so that payloads can be cleared.
        buf("_base_mass", chain.mass)
        buf("_base_first_moment", chain.first_moment)
        buf("_base_inertia", chain.inertia_origin)
        # The end-effector frame in the last body's frame (payloads attach there).
        b_ee, T_b_ee = chain.T_body_link[self.ee_link]
        buf("_ee_in_body", T_b_ee)
        self._ee_body = b_ee
        # Fixed pose of every link in its body frame (for frames seen by the dynamics geometry).
        self._link_body = {name: b for name, (b, _) in chain.T_body_link.items()}
        buf("_link_in_body", np.stack([chain.T_body_link[name][1] for name in self.link_names]))
        self._build_fast_dynamics(chain)
        self._check_mass_matrix()

    # ------------------------------------------------------------------ construction / config
    @classmethod
    def from_urdf(cls, path, ee_link: str | None = None, locked_joints: dict | None = None,
                  dtype=torch.float64, device="cpu", gravity=(0.0, 0.0, -9.81)) -> "Arm":
        """Build an arm from a URDF file path (or XML string).

        Args:
            path: ``.urdf`` file (or XML text).
            ee_link: end-effector link; default: the last link of the serial part of the tree,
                or the first link where several branches hold moving joints (the Panda's
                ``panda_hand``), see :func:`torch_aif.robot.urdf.default_ee_link`.
            locked_joints: joint name -> position (rad or m) at which the joint is made fixed
                (its links are lumped into the body it is fixed to). Moving joints beyond
                ``ee_link`` (fingers, tools) are locked anyway, at ``clamp(0, lower, upper)``.
                ``arm.locked_joints`` holds every lock with the value used.
            dtype, device: of every buffer and of all results.
            gravity: (3,) gravity acceleration in the world (root-link) frame.

        Warns:
            URDFWarning: at most one per file for zero limits read as "no limit", and one for
            attributes / tags the kinematics parser ignores (nothing is printed).

        Raises:
            FileNotFoundError: missing file. URDFError (a ValueError): malformed XML, unsupported
            joint type, branching tree, massless moving subtree, a bad lock (unknown or fixed
            joint, value out of range), ... (the message names the culprit).
        """
        return cls(path, ee_link=ee_link, locked_joints=locked_joints, dtype=dtype, device=device,
                   gravity=gravity)

    def _apply(self, fn, recurse=True):
        # nn.Module.to/.double()/.cuda() move buffers; the pk chain is not a Module, move it too.
        super()._apply(fn, recurse)
        self._pk = self._pk.to(dtype=self.gravity.dtype, device=self.gravity.device)
        self._set_pk_geometry()
        return self

    def _set_pk_geometry(self):
        # (re)install the float64-parsed offsets, so float64 -> float32 -> float64 loses nothing
        kw = dict(dtype=self._pk.dtype, device=self._pk.device)
        self._pk._static_offsets = torch.as_tensor(self._fk_offsets64, **kw)
        self._pk.axes = torch.as_tensor(self._fk_axes64, **kw)

    @property
    def dtype(self) -> torch.dtype:
        return self.gravity.dtype

    @property
    def device(self) -> torch.device:
        return self.gravity.device

    def set_gravity(self, g) -> None:
        """Set the gravity acceleration (3,) in the world frame, e.g. ``(0, 0, -9.81)``."""
        g = torch.as_tensor(g, dtype=self.dtype, device=self.device)
        if g.shape != (3,) or not torch.isfinite(g).all():
            raise ValueError(f"gravity must be a finite vector of shape (3,), got {g.tolist()}")
        self.gravity.copy_(g)

    def add_payload(self, mass: float, com_offset=None) -> None:
        """Attach a point mass at the end-effector (cumulative; undo with :meth:`clear_payload`).

        Args:
            mass: kg, finite and >= 0.
            com_offset: (3,) position of the point mass in the ``ee_link`` frame (default origin).
        """
        mass = float(mass)
        if not (math.isfinite(mass) and mass >= 0):
            raise ValueError(f"payload mass must be finite and >= 0, got {mass}")
        r = torch.zeros(3, dtype=self.dtype, device=self.device) if com_offset is None else \
            torch.as_tensor(com_offset, dtype=self.dtype, device=self.device)
        if r.shape != (3,) or not torch.isfinite(r).all():
            raise ValueError(f"com_offset must be a finite vector of shape (3,), got {r.tolist()}")
        c = self._ee_in_body[:3, :3] @ r + self._ee_in_body[:3, 3]  # in the last body's frame
        b = self._ee_body
        S = _skew(c)
        self.body_mass[b] += mass
        self.body_first_moment[b] += mass * c
        self.body_inertia[b] += mass * (S @ S.T)

    def clear_payload(self) -> None:
        """Remove every payload added by :meth:`add_payload`."""
        self.body_mass.copy_(self._base_mass)
        self.body_first_moment.copy_(self._base_first_moment)
        self.body_inertia.copy_(self._base_inertia)

    def _check_mass_matrix(self) -> None:
        # A subtree can carry mass yet leave M singular (e.g. a point mass on the joint axis).
        q = torch.zeros(self.n_dof, dtype=torch.float64, device=self.device)
        M = self._mass_matrix_impl(q.to(self.dtype)).double()
        d = torch.linalg.eigvalsh(M)
        if not bool(d.min() > 1e-12 * max(1.0, float(d.abs().max()))):
            diag = torch.diagonal(M)
            k = int(torch.argmin(diag))
            raise URDFError(f"{self.source}: the mass matrix is singular at q = 0 (eigenvalues "
                            f"{d.tolist()}); joint {self.joint_names[k]!r} moves (almost) no inertia")

    def extra_repr(self) -> str:
        return (f"robot={self.robot_name!r}, n_dof={self.n_dof}, joints={self.joint_names}, "
                f"ee_link={self.ee_link!r}, dtype={self.dtype}")

    # ------------------------------------------------------------------ input checks
    def _check(self, x, name: str) -> torch.Tensor:
        if not torch.is_tensor(x):
            raise TypeError(f"{name} must be a torch.Tensor of shape (..., {self.n_dof}), got {type(x).__name__}")
        if x.dim() == 0 or x.shape[-1] != self.n_dof:
            raise ValueError(f"{name} must have shape (..., {self.n_dof}) (n_dof = {self.n_dof}), "
                             f"got {tuple(x.shape)}")
        if x.dtype != self.dtype:
            raise TypeError(f"{name} has dtype {x.dtype} but the Arm is {self.dtype}; "
                            f"convert one of them (arm.to({x.dtype}) or {name}.to(arm.dtype))")
        if x.device != self.device:
            raise ValueError(f"{name} is on {x.device} but the Arm is on {self.device}")
        return x

    def _broadcast(self, **named):
        xs = [self._check(v, k) for k, v in named.items()]
        shape = xs[0].shape
        if all(x.shape == shape for x in xs[1:]):  # the common case: nothing to expand
            return xs
        try:
            shape = torch.broadcast_shapes(*(v.shape for v in xs))
        except RuntimeError:
            shapes = ", ".join(f"{k} {tuple(v.shape)}" for k, v in zip(named, xs))
            raise ValueError(f"batch shapes do not broadcast: {shapes}") from None
        return [v.expand(shape) for v in xs]

    # ------------------------------------------------------------------ kinematics (pytorch-kinematics)
    def _fk_raw(self, q: torch.Tensor) -> torch.Tensor:
        """(..., n) -> (F, B, 4, 4) pk's ``T_world_frame`` of every frame, batch flattened."""
        th = q.reshape(-1, self.n_dof)
        if not self._pk_identity_perm:
            th = th[:, self._pk_perm]
        return self._pk.forward_kinematics_tensor(th, analytical_grad=False)  # (F, B, 4, 4)

    def _fk_all(self, q: torch.Tensor) -> torch.Tensor:
        """(..., n) -> (..., F, 4, 4) ``T_world_frame`` of every pk frame (second-order differentiable)."""
        T = self._fk_raw(q)
        return T.transpose(0, 1).reshape(*q.shape[:-1], T.shape[0], 4, 4)

    def frame_pose(self, q: torch.Tensor, name: str) -> torch.Tensor:
        """``T_world_frame`` of URDF link ``name``: (..., n) -> (..., 4, 4)."""
        if name not in self._frame_index:
            raise ValueError(f"unknown frame {name!r}; URDF links: {self.link_names}")
        q = self._check(q, "q")
        return self._fk_all(q)[..., self._frame_index[name], :, :]

    def forward_kinematics(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector position in the world frame: (..., n) -> (..., 3)."""
        q = self._check(q, "q")
        # select the end-effector frame before reshaping: no copy of the other frames
        return self._fk_raw(q)[self._ee_fk, :, :3, 3].reshape(*q.shape[:-1], 3)

    def ee_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Positional Jacobian ``d p_ee / d q``: (..., n) -> (..., 3, n).

        Column ``k`` is ``z_k x (p_ee - o_k)`` for a revolute joint and ``z_k`` for a prismatic
        one, with ``z_k, o_k`` the joint's world axis and origin (from FK, so it is
        differentiable again).
        """
        return self.ee_position_and_jacobian(q)[1]

    def ee_position_and_jacobian(self, q: torch.Tensor):
        """One FK pass for both: (..., n) -> position (..., 3), Jacobian (..., 3, n)."""
        q = self._check(q, "q")
        batch = q.shape[:-1]
        T = self._fk_raw(q)                                       # (F, B, 4, 4)
        p = T[self._ee_fk, :, :3, 3]                              # (B, 3)
        Tj = T[self._joint_fk_index, :, :3, :]                    # (n, B, 3, 4)
        z = (Tj[..., :3] * self._axis_fk).sum(-1)                 # (n, B, 3) world joint axes
        lever = p - Tj[..., 3]
        cols = _cross(z, lever) if self._all_revolute else self._rev_fk * _cross(z, lever) + (1 - self._rev_fk) * z
        p, cols = p.reshape(*batch, 3), cols.permute(1, 2, 0).reshape(*batch, 3, self.n_dof)
        return p, cols

    # ------------------------------------------------------------------ dynamics geometry (float64 parse)
    # All rigid-body dynamics run in one "reference" frame: the world frame translated to the
    # first joint's origin (short lever arms keep float32 accurate). There, velocities,
    # accelerations and composite inertias of a serial chain are prefix / suffix sums over the
    # joints (Featherstone Sec. 5.3 and 6.2 in "world coordinates"), so each quantity is a few
    # torch ops on (B, n, 6) or (B, n, 6, 6) tensors instead of a per-joint loop of 3-vector ops.
    def _build_fast_dynamics(self, chain) -> None:
        """Constants of the fast dynamics path (non-persistent buffers, in float64 then cast)."""
        n = self.n_dof
        rev = np.array([bool(j.revolute) for j in chain.joints])
        self._has_prismatic = not bool(rev.all())
        n_feat = 4 if self._has_prismatic else 3
        r0 = chain.T_tree[0, :3, 3].copy()
        # T_rel_k(q) = sum_f feat_f(q_k) basis[k, f] with feats (sin q, cos q, 1[, q]): Rodrigues
        # T_tree (I + K^2 + sin K - cos K^2) for revolute, T_tree [[I, a d], [0, 1]] for prismatic.
        basis = np.zeros((n, n_feat, 16))
        zo_sel = np.zeros((n, 16, 6))
        for k, j in enumerate(chain.joints):
            Tt = chain.T_tree[k].copy()
            if k == 0:
                Tt[:3, 3] -= r0
            a = np.asarray(j.axis, dtype=np.float64)
            if j.revolute:
                K = np.zeros((4, 4))
                K[:3, :3] = _np_skew(a)
                basis[k, 0] = (Tt @ K).reshape(16)
                basis[k, 1] = (-Tt @ K @ K).reshape(16)
                basis[k, 2] = (Tt @ (np.eye(4) + K @ K)).reshape(16)
            else:
                D = np.zeros((4, 4))
                D[:3, 3] = a
                basis[k, 2] = Tt.reshape(16)
                basis[k, 3] = (Tt @ D).reshape(16)
            for r in range(3):  # world axis z = R a and origin o = p, read from flat T (B, n, 16)
                zo_sel[k, 4 * r:4 * r + 3, r] = a
                zo_sel[k, 4 * r + 3, 3 + r] = 1.0
        shift = np.eye(4)
        shift[:3, 3] = r0

        def cbuf(name, value):
            self.register_buffer(name, torch.tensor(np.asarray(value), dtype=torch.float64)
                                 .to(dtype=self.gravity.dtype, device=self.gravity.device), persistent=False)

        cbuf("_T_basis", basis)                                  # (n, F, 16)
        cbuf("_feat_freq", [1.0, 1.0, 0.0])                       # sin(freq q + phase) = (sin q, cos q, 1)
        cbuf("_feat_phase", [0.0, math.pi / 2, math.pi / 2])
        cbuf("_zo_sel", zo_sel)                                   # (n, 16, 6)
        cbuf("_tril", np.tril(np.ones((n, n)))[:, :, None])       # (n, n, 1): body k >= joint i
        cbuf("_mask_mki", np.tril(np.ones((n, n))).T[:, :, None] * np.tril(np.ones((n, n)))[None])  # [k >= m, i]
        cbuf("_rev", rev.astype(np.float64)[:, None])             # (n, 1)
        cbuf("_pris", (~rev).astype(np.float64)[:, None])
        cbuf("_ref_to_world", shift)                              # (4, 4) reference frame -> world
        cbuf("_crm_map", _CRM_MAP)                                # (6, 36)
        cbuf("_J_to_I6", _J_TO_I6_MAP)                            # (16, 36)
        cbuf("_theta_to_J", _THETA_TO_J_MAP)                      # (10, 16)
        self.register_buffer("_triu", torch.ones(n, n, dtype=torch.bool, device=self.gravity.device).triu(),
                             persistent=False)
        self._consts_cache = None

    def _dyn_consts(self):
        """Constants derived from the inertial buffers and gravity, as a dict: ``J`` (n, 4, 4)
        pseudo-inertias, ``a0 = (0, -g)`` (6,), ``L`` (n, 3, 3) with ``L L^T`` the inertia about
        each centre of mass, ``sel`` (n, 16, 9) reading (z, o, c) from a flat pose, ``wmask``
        (n, n, 1) ``sqrt(m_k) [k >= i]``. Rebuilt only when a buffer changed (payloads,
        set_gravity, in-place edits, .to), detected by tensor version counters."""
        bufs = (self.body_mass, self.body_first_moment, self.body_inertia, self.gravity)
        try:
            key = tuple((b._version, b.data_ptr(), b.dtype, b.device) for b in bufs)
        except RuntimeError:  # inference-mode tensors carry no version counter: never cache
            key = None
        c = self._consts_cache
        if key is not None and c is not None and c[0] == key:
            return c[1]
        # built as normal tensors even inside torch.inference_mode, so that a cache filled there
        # still works in a later autograd call
        with torch.inference_mode(False):
            return self._build_dyn_consts(key)

    def _build_dyn_consts(self, key):
        m, h, I = self.body_mass, self.body_first_moment, self.body_inertia
        # Sigma = int r r^T dm = tr(I_o)/2 1 - I_o
        eye = torch.eye(3, dtype=m.dtype, device=m.device)
        Sig = 0.5 * torch.diagonal(I, dim1=-2, dim2=-1).sum(-1)[:, None, None] * eye - I
        J = torch.cat([torch.cat([Sig, h[:, :, None]], -1), torch.cat([h, m[:, None]], -1)[:, None, :]], -2)
        a0 = torch.cat([self.gravity.new_zeros(3), -self.gravity])
        # For the Jacobian-form CRBA: centre of mass c (body frame; 0 for a massless body),
        # a square root L L^T = I_c of the rotational inertia about it, sqrt(m) on body k >= joint i.
        c = torch.where(m[:, None] > 0, h / torch.where(m > 0, m, torch.ones_like(m))[:, None], torch.zeros_like(h))
        Ic = I - m[:, None, None] * ((c * c).sum(-1)[:, None, None] * eye - c[:, :, None] * c[:, None, :])
        lam, Q = torch.linalg.eigh(0.5 * (Ic + Ic.transpose(-1, -2)))
        L = Q * lam.clamp_min(0).sqrt()[:, None, :]
        sel = torch.cat([self._zo_sel, self._zo_sel.new_zeros(self.n_dof, 16, 3)], -1)
        for r in range(3):  # c_world = R c + p, read from flat T (B, n, 16)
            sel[:, 4 * r:4 * r + 3, 6 + r] = c
            sel[:, 4 * r + 3, 6 + r] = 1.0
        wmask = self._tril * m.sqrt()[:, None, None]
        consts = dict(J=J, a0=a0, L=L, sel=sel, wmask=wmask)
        self._consts_cache = (key, consts)
        return consts

    def _fast_geometry(self, q: torch.Tensor, sel: torch.Tensor | None = None):
        """q (B, n) -> body poses ``T`` (B, n, 4, 4) in the reference frame and the joints' motion
        subspaces ``S`` (B, n, 6) there: ``(z, o x z)`` revolute, ``(0, z)`` prismatic."""
        B, n = q.shape
        x = torch.sin(torch.addcmul(self._feat_phase, q.unsqueeze(-1), self._feat_freq))
        if self._has_prismatic:
            x = torch.cat([x, q.unsqueeze(-1)], -1)
        # joint-major bmm: n GEMMs of (B, F) @ (F, 16), fast at any B
        T = torch.bmm(x.transpose(0, 1), self._T_basis).transpose(0, 1).reshape(B, n, 4, 4)  # T_{k-1,k}
        if n > 1:
            Ts = T.unbind(1)
            acc = [Ts[0]]
            for k in range(1, n):
                acc.append(torch.bmm(acc[-1], Ts[k]))
            T = torch.stack(acc, 1)
        zo = torch.bmm(T.reshape(B, n, 16).transpose(0, 1),
                       self._zo_sel if sel is None else sel).transpose(0, 1)  # (B, n, 6 or 9)
        z, o = zo[..., :3], zo[..., 3:6]
        if self._has_prismatic:
            S = torch.cat([z * self._rev, torch.linalg.cross(o, z) * self._rev + z * self._pris], -1)
        else:
            S = torch.cat([z, torch.linalg.cross(o, z)], -1)
        if sel is not None:
            return T, S, z, o, zo[..., 6:]
        return T, S

    def _spatial_inertias(self, T: torch.Tensor, J_b: torch.Tensor) -> torch.Tensor:
        """(B, n, 4, 4) poses -> (B, n, 6, 6) spatial inertias in the reference frame, from the
        pseudo-inertia ``J = T J_b T^T`` (congruence, exact for rigid motions)."""
        B, n = T.shape[:2]
        T3 = T.reshape(B * n, 4, 4)
        # plain bmm on (B n, 4, 4): torch.matmul on 4-D operands dispatches 6 ops, bmm 1
        Jw = torch.bmm(torch.bmm(T3, J_b.expand(B, n, 4, 4).reshape(B * n, 4, 4)), T3.transpose(1, 2))
        return torch.mm(Jw.reshape(B * n, 16), self._J_to_I6).reshape(B, n, 6, 6)

    @staticmethod
    def _body_forces(S, I6, qd, qdd, a0, crm_map) -> "_RNEAPass":
        """The RNEA's forward pass (Featherstone Table 5.1) in reference coordinates:
        ``S (B, n, 6)``, ``I6 (B, n, 6, 6)``, ``qd, qdd (B, n)`` -> :class:`_RNEAPass` with the
        body velocities ``V_k = sum_{j<=k} S_j qd_j``, ``crm(V_k)``, ``c_k = V_k x S_k qd_k``,
        accelerations ``A_k = a_0 + sum_{j<=k} (S_j qdd_j + c_j)``, ``I_k V_k`` and the net
        spatial forces ``f_k = I_k A_k + V_k x* I_k V_k`` (``qdd=None``: 0; ``a0=None``: no
        gravity)."""
        # matrix-vector products as bmm on (B n, 6, 6) @ (B n, 6, 1): fewest ops at batch 1 and
        # faster than broadcast multiply + sum at large batch (torch 2.x CPU)
        B, n = qd.shape
        sq = S * qd.unsqueeze(-1)
        V = sq.cumsum(-2).reshape(B * n, 6, 1)
        Cm = torch.mm(V.reshape(B * n, 6), crm_map).reshape(B * n, 6, 6)      # crm(V_k)
        c = torch.bmm(Cm, sq.reshape(B * n, 6, 1)).reshape(B, n, 6)           # V_k x_m S_k qd_k
        A = (c if qdd is None else c + S * qdd.unsqueeze(-1)).cumsum(-2)
        if a0 is not None:
            A = A + a0
        I6 = I6.reshape(B * n, 6, 6)
        IV = torch.bmm(I6, V)
        # V x* (I V) = -crm(V)^T (I V)
        f = torch.bmm(I6, A.reshape(B * n, 6, 1)) - torch.bmm(Cm.transpose(1, 2), IV)
        return _RNEAPass(V.reshape(B, n, 6), Cm.reshape(B, n, 6, 6), c, A, IV.reshape(B, n, 6), f.reshape(B, n, 6))

    @staticmethod
    def _rnea_core(S, I6, qd, qdd, a0, crm_map):
        """RNEA in reference coordinates: (B, n) -> (B, n) ``M qdd + C qd (+ G when a0 is
        given)``, ``tau_k = S_k . sum_{j>=k} f_j`` with the body forces of :meth:`_body_forces`."""
        return Arm._joint_torques(S, Arm._body_forces(S, I6, qd, qdd, a0, crm_map).f)

    @staticmethod
    def _joint_torques(S, f):
        """``tau_k = S_k . sum_{j>=k} f_j``: (B, n, 6) x2 -> (B, n) (the RNEA's backward sweep)."""
        return (S * f.flip(-2).cumsum(-2).flip(-2)).sum(-1)

    def _crba_core(self, T, z, o, c, consts):
        """CRBA in Jacobian form: ``M = sum_k m_k Jv_k^T Jv_k + Jw_k^T R_k I_k R_k^T Jw_k``
        (``sum_k S_i^T I_k S_j`` over bodies ``k >= i, j``, split at each body's centre of mass),
        with ``Jv_k[:, i] = z_i x (c_k - o_i)`` (``z_i`` prismatic), ``Jw_k[:, i] = z_i`` (0).
        Levers from each joint, not from one origin, keep float32 as accurate as body-frame
        CRBA. All bodies at once: one ``W W^T`` bmm. (B, n, ...) -> (B, n, n)."""
        B, n = z.shape[:2]
        zw = z * self._rev if self._has_prismatic else z
        lever = c.unsqueeze(2) - o.unsqueeze(1)                               # (B, k, i, 3)
        Jv = torch.linalg.cross(zw.unsqueeze(1), lever)
        if self._has_prismatic:
            Jv = Jv + (z * self._pris).unsqueeze(1)
        G = torch.bmm(T[..., :3, :3].reshape(B * n, 3, 3),
                      consts["L"].expand(B, n, 3, 3).reshape(B * n, 3, 3))    # R_k L_k
        Y = torch.bmm(zw.unsqueeze(1).expand(B, n, n, 3).reshape(B * n, n, 3), G)  # z_i^T R_k L_k
        W = torch.cat([Jv * consts["wmask"], Y.reshape(B, n, n, 3) * self._tril], -1)
        W = W.transpose(1, 2).reshape(B, n, 6 * n)                            # (B, i, k * 6)
        P = torch.bmm(W, W.transpose(1, 2))
        return torch.where(self._triu, P, P.transpose(1, 2))                   # exactly symmetric

    def _rnea(self, q, qd, qdd, gravity: bool = True):
        """``M qdd + C qd (+ G)`` (no damping) for broadcast (..., n) inputs; ``qdd=None`` means 0."""
        n, shape = self.n_dof, q.shape[:-1]
        k = self._dyn_consts()
        T, S = self._fast_geometry(q.reshape(-1, n))
        I6 = self._spatial_inertias(T, k["J"])
        tau = self._rnea_core(S, I6, qd.reshape(-1, n), None if qdd is None else qdd.reshape(-1, n),
                              k["a0"] if gravity else None, self._crm_map)
        return tau.reshape(*shape, n)

    def _mass_matrix_impl(self, q):
        """CRBA mass matrix, (..., n) -> (..., n, n)."""
        n, shape = self.n_dof, q.shape[:-1]
        k = self._dyn_consts()
        T, _, z, o, c = self._fast_geometry(q.reshape(-1, n), k["sel"])
        return self._crba_core(T, z, o, c, k).reshape(*shape, n, n)

    def _body_poses(self, q: torch.Tensor) -> torch.Tensor:
        """World poses ``T_world_body`` (..., n, 4, 4) of every body frame."""
        n, shape = self.n_dof, q.shape[:-1]
        T, _ = self._fast_geometry(q.reshape(-1, n))
        return torch.matmul(self._ref_to_world, T).reshape(*shape, n, 4, 4)

    def dynamics_frame_pose(self, q: torch.Tensor, name: str) -> torch.Tensor:
        """``T_world_frame`` (..., 4, 4) of link ``name`` from the float64 dynamics geometry
        (the same frames as :meth:`frame_pose`, without pytorch-kinematics' float32 offsets)."""
        if name not in self._link_body:
            raise ValueError(f"unknown frame {name!r}; URDF links: {self.link_names}")
        q = self._check(q, "q")
        b = self._link_body[name]
        T_bl = self._link_in_body[self.link_names.index(name)]
        if b < 0:
            return T_bl.expand(*q.shape[:-1], 4, 4)
        return torch.matmul(self._body_poses(q)[..., b, :, :], T_bl)

    # ------------------------------------------------------------------ public dynamics
    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Joint-space inertia ``M(q)`` (CRBA): (..., n) -> (..., n, n), symmetric positive definite."""
        return self._mass_matrix_impl(self._check(q, "q"))

    def inverse_dynamics(self, q, qd, qdd) -> torch.Tensor:
        """``tau = M(q) qdd + C(q, qd) qd + G(q) + beta qd`` (RNEA): (..., n) x3 -> (..., n)."""
        q, qd, qdd = self._broadcast(q=q, qd=qd, qdd=qdd)
        return self._rnea(q, qd, qdd) + self.damping * qd

    def bias_forces(self, q, qd) -> torch.Tensor:
        """``C(q, qd) qd + G(q) + beta qd``: (..., n) x2 -> (..., n)."""
        q, qd = self._broadcast(q=q, qd=qd)
        return self._rnea(q, qd, None) + self.damping * qd

    def coriolis_forces(self, q, qd) -> torch.Tensor:
        """``C(q, qd) qd`` (centrifugal and Coriolis only): (..., n) x2 -> (..., n)."""
        q, qd = self._broadcast(q=q, qd=qd)
        return self._rnea(q, qd, None, gravity=False)

    def gravity_torques(self, q) -> torch.Tensor:
        """``G(q) = dV/dq``: (..., n) -> (...,n)."""
        q = self._check(q, "q")
        return self._rnea(q, torch.zeros_like(q), None)

    def forward_dynamics(self, q, qd, tau, jacobian: bool | str = False):
        """Paper Eq. 22: ``qdd = M(q)^-1 (tau - C(q, qd) qd - G(q) - beta qd)``.

        (..., n) x3 -> (..., n); one kinematic pass shared by CRBA (``M``) and RNEA (the bias),
        then a Cholesky solve (closed form for n <= 2), differentiable to any order. With
        ``jacobian="tau"`` also ``d qdd / d tau = M(q)^-1`` (..., n, n), from the same solve
        (:func:`_spd_solve` with the right-hand sides ``[rhs, 1]``).
        """
        if jacobian not in (False, "tau"):
            raise ValueError(f"forward_dynamics: jacobian must be False or 'tau', got {jacobian!r}")
        q, qd, tau = self._broadcast(q=q, qd=qd, tau=tau)
        n, shape = self.n_dof, q.shape[:-1]
        k, qd2, S, M, I6 = self._mass_matrix_pass(q, qd)
        rhs = tau.reshape(-1, n) - self._rnea_core(S, I6, qd2, None, k["a0"], self._crm_map) - self.damping * qd2
        if not jacobian:
            return _spd_solve(M, rhs).reshape(*shape, n)
        qdd, J = _solve_with_inverse(_spd_solve, M, rhs)
        return qdd.reshape(*shape, n), J.reshape(*shape, n, n)

    # ------------------------------------------------------------------ linear-in-parameters form
    #: names of a body's 10 standard inertial parameters, in the order of :meth:`inertial_parameters`
    INERTIAL_PARAMETER_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")

    def inertial_parameters(self) -> torch.Tensor:
        """The arm's inertial parameters ``theta (n, 10)``, per body in its own frame:
        ``(m, m c, I_o)`` with ``I_o = (Ixx, Ixy, Ixz, Iyy, Iyz, Izz)`` the inertia about the
        body-frame origin. ``M qdd + C qd + G`` is linear in them (:meth:`inertial_regressor`)."""
        I = self.body_inertia
        iu = torch.tensor([[0, 0], [0, 1], [0, 2], [1, 1], [1, 2], [2, 2]], device=I.device)
        return torch.cat([self.body_mass[:, None], self.body_first_moment, I[:, iu[:, 0], iu[:, 1]]], -1)

    def _pseudo_inertias(self, theta: torch.Tensor) -> torch.Tensor:
        """``theta (..., n, 10) -> J (..., n, 4, 4)``, ``J = [[tr(I_o)/2 1 - I_o, m c], [m c^T, m]]``
        (one product with a constant map: ``J`` is linear in ``theta``)."""
        return torch.matmul(theta, self._theta_to_J).reshape(*theta.shape[:-1], 4, 4)

    def _check_theta(self, theta: torch.Tensor) -> torch.Tensor:
        if not torch.is_tensor(theta) or theta.shape != (self.n_dof, 10):
            got = tuple(theta.shape) if torch.is_tensor(theta) else type(theta).__name__
            raise ValueError(f"theta must be a tensor of shape ({self.n_dof}, 10) (inertial_parameters), got {got}")
        return theta.to(dtype=self.dtype, device=self.device)

    def inertial_regressor(self, q, qd, qdd, gravity: bool = True) -> torch.Tensor:
        """The regressor ``Y (..., n, n, 10)`` of rigid-body inverse dynamics:
        ``M(q) qdd + C(q, qd) qd (+ G(q)) = sum_{k, p} Y[..., :, k, p] theta[k, p]`` for every
        ``theta`` of :meth:`inertial_parameters` form (without damping ``beta qd``).

        Built from the kinematics only (no inertial buffer is read): RNEA is linear in each
        body's pseudo-inertia, so with ``V_k``, ``A_k`` the body velocities and accelerations
        (reference frame) and ``I_kp`` body ``k``'s spatial inertia for the unit parameter ``p``,
        ``f_kp = I_kp A_k + V_k x* I_kp V_k`` and ``Y[i, k, p] = [k >= i] S_i . f_kp``.
        (..., n) x3 -> (..., n, n, 10).
        """
        q, qd, qdd = self._broadcast(q=q, qd=qd, qdd=qdd)
        n, shape = self.n_dof, q.shape[:-1]
        T, S = self._fast_geometry(q.reshape(-1, n))
        N = T.shape[0]
        basis = self._theta_to_J.reshape(10, 4, 4)                                       # J of each unit parameter
        T3 = T.reshape(N * n, 1, 4, 4)
        Jw = torch.matmul(torch.matmul(T3, basis), T3.transpose(-1, -2))                 # (N n, 10, 4, 4)
        I6 = torch.mm(Jw.reshape(-1, 16), self._J_to_I6).reshape(N, n, 10, 6, 6)
        sq = S * qd.reshape(N, n, 1)
        V = sq.cumsum(-2)                                                                # (N, n, 6)
        Cm = torch.mm(V.reshape(-1, 6), self._crm_map).reshape(N, n, 6, 6)              # crm(V_k)
        A = (torch.matmul(Cm, sq.unsqueeze(-1)).squeeze(-1) + S * qdd.reshape(N, n, 1)).cumsum(-2)
        if gravity:
            A = A + torch.cat([self.gravity.new_zeros(3), -self.gravity])
        IA = torch.matmul(I6, A[:, :, None, :, None]).squeeze(-1)                        # (N, n, 10, 6)
        IV = torch.matmul(I6, V[:, :, None, :, None])                                    # (N, n, 10, 6, 1)
        f = IA - torch.matmul(Cm.transpose(-1, -2).unsqueeze(2), IV).squeeze(-1)
        Y = torch.einsum("nid,nkpd->nikp", S, f) * self._tril.reshape(1, n, n, 1).transpose(1, 2)
        return Y.reshape(*shape, n, n, 10)

    def _dynamics_with(self, theta, q, qd):
        """One kinematic pass for :meth:`dynamics_with` and :meth:`forward_dynamics_with`:
        checked ``theta``, flat ``q, qd (N, n)`` -> ``S``, ``I6``, the :class:`_RNEAPass` at
        ``qdd = 0``, ``M (N, n, n)`` and the bias ``(N, n)``."""
        n = self.n_dof
        T, S = self._fast_geometry(q)
        N = T.shape[0]
        I6 = self._spatial_inertias(T, self._pseudo_inertias(theta))                      # (N, n, 6, 6)
        a0 = torch.cat([self.gravity.new_zeros(3), -self.gravity])
        rnea = self._body_forces(S, I6, qd, None, a0, self._crm_map)
        P = S.transpose(1, 2).unsqueeze(1) * self._tril.reshape(n, 1, n)                  # (N, k, 6, i)
        IP = torch.bmm(I6.reshape(N * n, 6, 6), P.reshape(N * n, 6, n))                   # (N k, 6, i)
        Pt = P.reshape(N, 6 * n, n).transpose(1, 2)                                        # (N, i, 6 k)
        M = torch.bmm(Pt, IP.reshape(N, 6 * n, n))
        bias = torch.bmm(Pt, rnea.f.reshape(N, 6 * n, 1)).squeeze(-1)
        return S, I6, rnea, M, bias

    def dynamics_with(self, theta: torch.Tensor, q, qd):
        """``M(q)`` (..., n, n) and ``C(q, qd) qd + G(q)`` (..., n) of this arm's kinematic tree
        with the inertial parameters ``theta (n, 10)`` in place of its own (no damping).

        One kinematic pass shared by both, in the reference frame: with ``S_i`` the joints'
        motion subspaces, ``I_k`` the bodies' spatial inertias (from ``theta``) and ``f_k`` the
        RNEA's body forces (:meth:`_body_forces`), and ``P_k = [S_i [i <= k]]_i (6, n)`` the
        columns of the joints that move body ``k``,

            M = sum_k P_k^T I_k P_k,   bias = sum_k P_k^T f_k

        (CRBA with the composite inertias expanded, and the RNEA's backward pass): two batched
        products over ``(6 n, n)``. Differentiable in ``theta``, ``q`` and ``qd``. For
        ``theta = inertial_parameters()`` they equal :meth:`mass_matrix` and
        ``bias_forces - damping qd`` (to rounding). ``theta`` need not be physical (a
        least-squares estimate); ``M`` is symmetric to rounding.
        """
        theta = self._check_theta(theta)
        q, qd = self._broadcast(q=q, qd=qd)
        n, shape = self.n_dof, q.shape[:-1]
        *_, M, bias = self._dynamics_with(theta, q.reshape(-1, n), qd.reshape(-1, n))
        return M.reshape(*shape, n, n), bias.reshape(*shape, n)

    def _forward_dynamics_with_parts(self, theta, damping, q, qd, tau, armature):
        """The shared start of :meth:`forward_dynamics_with` and :meth:`forward_dynamics_with_vjp`:
        ``(damping, batch shape, qd (B, n), S, I6, rnea, M + armature 1 (B, n, n),
        rhs = tau - bias - damping qd (B, n))`` from one kinematic pass."""
        theta = self._check_theta(theta)
        damping = damping.to(dtype=self.dtype, device=self.device)
        q, qd, tau = self._broadcast(q=q, qd=qd, tau=tau)
        n, shape = self.n_dof, q.shape[:-1]
        q2, qd2 = q.reshape(-1, n), qd.reshape(-1, n)
        S, I6, rnea, M, bias = self._dynamics_with(theta, q2, qd2)
        if armature:
            M = M + armature * torch.eye(n, dtype=M.dtype, device=M.device)
        return damping, shape, qd2, S, I6, rnea, M, tau.reshape(-1, n) - bias - damping * qd2

    def forward_dynamics_with(self, theta: torch.Tensor, damping: torch.Tensor, q, qd, tau,
                              armature: float = 0.0, jacobian: bool = False):
        """Forward dynamics of this arm's kinematic tree with the inertial parameters
        ``theta (n, 10)`` and viscous damping ``damping (n,)`` in place of its own:

            qdd = (M(q) + armature 1)^-1 (tau - C(q, qd) qd - G(q) - damping qd)

        (:meth:`dynamics_with`, then an LU solve: ``theta`` need not be physical), (..., n) x3 ->
        (..., n); differentiable in every input. With ``jacobian=True`` also the derivatives
        ``d qdd / d(tau, q, qd)`` (..., n, 3n), analytically from the same kinematic pass:

            (M + armature 1)^-1 [1, -d ID / d q, -(d ID / d qd + diag(damping))]

        with ``ID(q, qd, qdd) = M(q) qdd + C(q, qd) qd + G(q)`` at the solution
        (:meth:`_inverse_dynamics_derivatives`), themselves differentiable. With
        ``jacobian="tau"`` only the first block, ``d qdd / d tau = (M + armature 1)^-1`` (..., n, n),
        from the same LU solve (the agent's Gauss-Newton step needs no more).
        """
        if jacobian not in (False, True, "tau"):
            raise ValueError(f"forward_dynamics_with: jacobian must be False, True or 'tau', got {jacobian!r}")
        damping, shape, qd2, S, I6, rnea, M, rhs = self._forward_dynamics_with_parts(
            theta, damping, q, qd, tau, armature)
        n = self.n_dof
        if not jacobian:
            return torch.linalg.solve(M, rhs).reshape(*shape, n)
        qdd, Minv = _solve_with_inverse(torch.linalg.solve, M, rhs)                        # one solve
        if jacobian == "tau":
            return qdd.reshape(*shape, n), Minv.reshape(*shape, n, n)
        d_q, d_qd = self._inverse_dynamics_derivatives(S, I6, rnea, qd2, qdd)
        J = torch.cat([Minv, -Minv @ d_q, -Minv @ (d_qd + torch.diag(damping))], -1)
        return qdd.reshape(*shape, n), J.reshape(*shape, n, 3 * n)

    def _inverse_dynamics_derivatives(self, S, I6, rnea: "_RNEAPass", qd, qdd):
        """``d ID / d q`` and ``d ID / d qd`` (N, i, m) of ``ID = M(q) qdd + C(q, qd) qd + G(q)``
        from the RNEA pass at ``qdd = 0`` (:class:`_RNEAPass`), in reference coordinates.

        Joint ``m`` moves the bodies ``k >= m`` rigidly along ``S_m``, so (Lie derivatives)
        ``d S_j = S_m x S_j``, ``d I_k = S_m x* I_k - I_k S_m x``, and, with ``V^p_m = V_m - S_m qd_m``
        and ``A^p_m`` the parent's velocity and acceleration,

            d V_k / d q_m = S_m x (V_k - V^p_m),    d V_k / d qd_m = S_m
            d A_k / d q_m = S_m x (A_k - A^p_m) - (S_m x V^p_m) x (V_k - V^p_m)
            d A_k / d qd_m = S_m x (V_k - 2 V^p_m)

        (``k >= m``, else 0), ``d f_k = d I_k A_k + I_k d A_k + d V_k x* I_k V_k + V_k x* (d I_k V_k + I_k d V_k)``
        and ``d tau_i = [i >= m] (S_m x S_i) . F_i + sum_{k >= i} S_i . d f_k`` (``F_i = sum_{k >= i} f_k``).
        """
        N, n = qd.shape
        crm = lambda x: (x @ self._crm_map).unflatten(-1, (6, 6))                         # noqa: E731
        mv = lambda m, v: (m * v.unsqueeze(-2)).sum(-1)              # m v, broadcast   # noqa: E731
        mtv = lambda m, v: (m * v.unsqueeze(-1)).sum(-2)             # m^T v            # noqa: E731
        A = rnea.A + (S * qdd.unsqueeze(-1)).cumsum(-2)                                    # (N, k, 6)
        IA = mv(I6, A)
        F = (IA - mtv(rnea.CV, rnea.IV)).flip(-2).cumsum(-2).flip(-2)                      # f_k = I A + V x* I V
        Vp = rnea.V - S * qd.unsqueeze(-1)                                                  # (N, m, 6)
        Ap = A - S * qdd.unsqueeze(-1) - rnea.c
        CS = crm(S)                                                                         # (N, m, 6, 6)
        w = mv(CS, Vp)                                                                      # S_m x V^p_m
        # fields of (joint m, body k): (N, m, k, 6); the bodies' own terms broadcast over m
        CSm, V, CV, IV = CS.unsqueeze(2), rnea.V.unsqueeze(1), rnea.CV.unsqueeze(1), rnea.IV.unsqueeze(1)
        dV = V - Vp.unsqueeze(2)                                                            # V_k - V^p_m
        dV_q = mv(CSm, dV)
        sIA, sIV = -mtv(CSm, IA.unsqueeze(1)), -mtv(CSm, IV)                                # S_m x* I_k (A_k, V_k)
        # I_k applied to: S_m x A^p_m + w_m x dV (= S_m x A_k - d A_k / d q_m), w_m, d A_k / d qd_m, S_m
        fields = torch.stack(torch.broadcast_tensors(
            mv(CS, Ap).unsqueeze(2) + mv(crm(w).unsqueeze(2), dV), w.unsqueeze(2),
            mv(CSm, V - 2 * Vp.unsqueeze(2)), S.unsqueeze(2)), 1)                           # (N, 4, m, k, 6)
        Iz, Iw, IdA, IS = mv(I6[:, None, None], fields).unbind(1)
        df = torch.cat([sIA - Iz - mtv(crm(dV_q), IV) - mtv(CV, sIV - Iw),                  # d f_k / d q_m
                        IdA + sIV - mtv(CV, IS)], 1)                                        # d f_k / d qd_m
        # sum over the bodies k >= i, m of S_i . d f_k: (N, 2m, k, i) masked, summed over k
        D = (torch.bmm(df.reshape(N, 2 * n * n, 6), S.transpose(1, 2)).reshape(N, 2, n, n, n)
             * self._mask_mki).sum(3)                                                       # (N, 2, m, i)
        # the axis S_i (i >= m) moves with q_m: (S_m x S_i) . F_i
        SxS = torch.bmm(CS.reshape(N, 6 * n, 6), S.transpose(1, 2)).reshape(N, n, 6, n)    # (N, m, 6, i)
        E = (SxS * F.transpose(1, 2).unsqueeze(1)).sum(2) * self._tril.reshape(n, n).T     # (N, m, i)
        return (D[:, 0] + E).transpose(1, 2), D[:, 1].transpose(1, 2)

    def _inverse_dynamics_vjp(self, S, I6, rnea: "_RNEAPass", qd, qdd, lam):
        """``lam^T d ID / d q`` and ``lam^T d ID / d qd`` (N, n) of ``ID = M(q) qdd + C(q, qd) qd
        + G(q)`` at fixed ``qdd (N, n)``, for ``lam (N, n)``: the gradient of the scalar
        ``phi = lam . ID``, without forming ``d ID / d(q, qd)`` (N, n, n) as
        :meth:`_inverse_dynamics_derivatives` does (same RNEA pass at ``qdd = 0``, reference
        coordinates).

        With ``U_k = sum_{i <= k} lam_i S_i`` (the velocity of body ``k`` if the joints moved at the
        rates ``lam``), ``phi = sum_k U_k . f_k``, ``f_k = I_k A_k + V_k x* I_k V_k``. Each
        ``U_k . f_k`` is invariant when everything it is built from moves rigidly together, and
        joint ``m`` moves only what is attached to the bodies ``k >= m`` (not the parent's
        ``V^p_m``, ``A^p_m``, ``U^p_m = U_m - lam_m S_m``, nor gravity), so (``w_m = S_m x V^p_m``)

            d phi / d q_m  = -[(S_m x A^p_m - w_m x V^p_m) . Qs_m + w_m . Ks_m + (S_m x U^p_m) . F_m]
            d phi / d qd_m = S_m . Ks_m - 2 w_m . Qs_m

        with the suffix sums over the bodies ``k >= m`` of ``F`` (``f_k``), ``Qs`` (``Q_k = I_k U_k``)
        and ``Ks`` (``K_k = V_k x* Q_k + d(U_k . V_k x* I_k V_k) / d V_k``
        ``= -crm(V_k)^T Q_k + crm(U_k)^T I_k V_k - I_k (V_k x U_k)``). One pass of (N, n, 6)
        tensors: the same numbers as ``lam^T`` times the full derivatives (to rounding).
        """
        crm = lambda x: (x @ self._crm_map).unflatten(-1, (6, 6))                         # noqa: E731
        mv = lambda m, v: (m * v.unsqueeze(-2)).sum(-1)              # m v, broadcast   # noqa: E731
        mtv = lambda m, v: (m * v.unsqueeze(-1)).sum(-2)             # m^T v            # noqa: E731
        Sqdd, Slam = S * qdd.unsqueeze(-1), S * lam.unsqueeze(-1)
        A = rnea.A + Sqdd.cumsum(-2)                                                       # (N, k, 6)
        f = mv(I6, A) - mtv(rnea.CV, rnea.IV)                                              # f_k
        U = Slam.cumsum(-2)
        Q = mv(I6, U)                                                                       # I_k U_k
        K = mtv(crm(U), rnea.IV) - mv(I6, mv(rnea.CV, U)) - mtv(rnea.CV, Q)
        Fs, Qs, Ks = torch.stack([f, Q, K], 1).flip(-2).cumsum(-2).flip(-2).unbind(1)       # sums over k >= m
        Vp = rnea.V - S * qd.unsqueeze(-1)                                                  # (N, m, 6)
        Ap = A - Sqdd - rnea.c
        CS = crm(S)
        w = mv(CS, Vp)                                                                      # S_m x V^p_m
        d_q = -((mv(CS, Ap) - mv(crm(w), Vp)) * Qs + w * Ks + mv(CS, U - Slam) * Fs).sum(-1)
        d_qd = (S * Ks - 2 * w * Qs).sum(-1)
        return d_q, d_qd

    def _vjp_of_solution(self, S, I6, rnea, M, solve, damping, qd, qdd, shape):
        """The VJP of ``qdd = M^-1 (tau - ID_0(q, qd) - damping qd)`` (flat ``(N, n)`` pieces of
        one kinematic pass; ``solve(A, b)`` the solver of the forward): ``g (..., n) ->
        (g_tau, g_q, g_qd)``, each (..., n), with ``lam = M^-T g``:

            g^T d qdd / d(tau, q, qd) = (lam, -lam^T d ID / d q, -(lam^T d ID / d qd + damping lam))

        (:meth:`_inverse_dynamics_vjp`; ``ID`` at the solution ``qdd``)."""
        n = qd.shape[-1]

        def vjp(g):
            lam = solve(M.transpose(-1, -2), g.expand(*shape, n).reshape(-1, n))
            d_q, d_qd = self._inverse_dynamics_vjp(S, I6, rnea, qd, qdd, lam)
            return tuple(t.reshape(*shape, n) for t in (lam, -d_q, -(d_qd + damping * lam)))
        return vjp

    def _mass_matrix_pass(self, q, qd):
        """The kinematic pass :meth:`forward_dynamics` and :meth:`forward_dynamics_vjp` share:
        ``(dynamics constants, qd (B, n), joint motion subspaces S, M (B, n, n), spatial inertias)``
        for broadcast ``q, qd (..., n)``."""
        n = self.n_dof
        k = self._dyn_consts()
        T, S, z, o, c = self._fast_geometry(q.reshape(-1, n), k["sel"])
        return k, qd.reshape(-1, n), S, self._crba_core(T, z, o, c, k), self._spatial_inertias(T, k["J"])

    def forward_dynamics_vjp(self, q, qd, tau):
        """``(qdd, vjp)``: :meth:`forward_dynamics` ``qdd (..., n)`` (the same operations, the same
        numbers) and its vector-Jacobian product ``vjp(g (..., n)) -> (g_tau, g_q, g_qd)``, each
        (..., n), ``= g^T d qdd / d(tau, q, qd)`` by :meth:`_vjp_of_solution` (one more Cholesky
        solve and one pass over the bodies, no ``(n, 3n)`` Jacobian), from the forward's
        kinematic pass. Differentiable like the forward (plain tensor operations)."""
        q, qd, tau = self._broadcast(q=q, qd=qd, tau=tau)
        n, shape = self.n_dof, q.shape[:-1]
        k, qd2, S, M, I6 = self._mass_matrix_pass(q, qd)
        rnea = self._body_forces(S, I6, qd2, None, k["a0"], self._crm_map)
        bias = self._joint_torques(S, rnea.f)                                              # as _rnea_core
        qdd = _spd_solve(M, tau.reshape(-1, n) - bias - self.damping * qd2)
        vjp = self._vjp_of_solution(S, I6, rnea, M, _spd_solve, self.damping, qd2, qdd, shape)
        return qdd.reshape(*shape, n), vjp

    def forward_dynamics_with_vjp(self, theta: torch.Tensor, damping: torch.Tensor, q, qd, tau,
                                  armature: float = 0.0):
        """``(qdd, vjp)``: :meth:`forward_dynamics_with` ``qdd (..., n)`` (the same operations, the
        same numbers) and ``vjp(g (..., n)) -> (g_tau, g_q, g_qd)``, each (..., n),
        ``= g^T d qdd / d(tau, q, qd)``:

            lam = (M + armature 1)^-T g,
            g^T J = (lam, -lam^T d ID / d q, -(lam^T d ID / d qd + damping lam))

        from the forward's kinematic pass, one more LU solve and one pass over the bodies
        (:meth:`_inverse_dynamics_vjp`), instead of the ``(n, 3n)`` Jacobian ``J`` of
        ``jacobian=True`` (what a belief update needs: one cotangent per step).
        Differentiable like the forward (plain tensor operations)."""
        damping, shape, qd2, S, I6, rnea, M, rhs = self._forward_dynamics_with_parts(
            theta, damping, q, qd, tau, armature)
        qdd = torch.linalg.solve(M, rhs)
        vjp = self._vjp_of_solution(S, I6, rnea, M, torch.linalg.solve, damping, qd2, qdd, shape)
        return qdd.reshape(*shape, self.n_dof), vjp

    def kinetic_energy(self, q, qd) -> torch.Tensor:
        """``T = 1/2 sum_k V_k^T I_k V_k`` (= ``1/2 qd^T M qd``): (..., n) x2 -> (...,)."""
        q, qd = self._broadcast(q=q, qd=qd)
        n, shape = self.n_dof, q.shape[:-1]
        T, S = self._fast_geometry(q.reshape(-1, n))
        I6 = self._spatial_inertias(T, self._dyn_consts()["J"])
        V = (S * qd.reshape(-1, n, 1)).cumsum(-2)
        return (0.5 * (V * (I6 * V.unsqueeze(-2)).sum(-1)).sum((-1, -2))).reshape(shape)

    def potential_energy(self, q) -> torch.Tensor:
        """``V = -sum_k g . (m_k p_k + R_k h_k)`` (gravity potential, zero at the world origin):
        (..., n) -> (...,)."""
        q = self._check(q, "q")
        n, shape = self.n_dof, q.shape[:-1]
        J_b = self._dyn_consts()["J"]
        T, _ = self._fast_geometry(q.reshape(-1, n))
        # first moments m_k c_k about the world origin: T J_b's last column = (m c_ref, m), shifted by r0
        mc = torch.matmul(self._ref_to_world, torch.matmul(T, J_b[..., 3:]))[..., :3, 0]  # (B, n, 3)
        return -(mc * self.gravity).sum((-1, -2)).reshape(shape)

    def total_energy(self, q, qd) -> torch.Tensor:
        """Kinetic plus potential energy: (..., n) x2 -> (...,)."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)
