"""Pinhole camera: projects world points (the end-effector) to pixels, flags what it cannot see.

CONVENTIONS (OpenCV)
--------------------
* Camera frame: ``z`` forward along the optical axis, ``x`` right, ``y`` down.
* ``T_world_cam`` (4, 4) maps camera coordinates to world coordinates.
* Pixel ``(u, v) = (fx x / z + cx, fy y / z + cy)``; ``u`` grows to the right, ``v`` downward;
  the image covers ``0 <= u < width``, ``0 <= v < height``.
* ``visible`` is False for a point behind the camera (``z <= near``), outside the image, or
  non-finite. Its pixel value stays finite (depth clamped to ``near``) but means nothing.

PLACING A CAMERA (any arm, no URDF edit)
----------------------------------------
* :meth:`PinholeCamera.looking_at` ``(eye, target, up)``: optical axis ``z = (target - eye) / |.|``,
  image down ``y = -(up - (up . z) z) / |.|`` (so world ``up`` points up in the image), ``x = y x z``.
* :meth:`PinholeCamera.from_pose` ``(xyz, rpy)``: URDF convention, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
* :meth:`PinholeCamera.from_frame` ``(arm, link, T_frame_cam=...)``: the camera rides on ``link``
  with the offset ``T_frame_cam``: ``T_world_cam(q) = T_world_link(q) @ T_frame_cam``.
* :func:`auto_camera`: a fixed camera that sees the whole sampled end-effector workspace.
* :func:`camera_summary`: intrinsics and pose as a JSON-serialisable dict (saved with a run);
  :func:`workspace_visibility`: the fraction of sampled configurations whose end-effector is seen.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .urdf import make_transform

__all__ = ["PinholeCamera", "default_camera", "DEFAULT_CAMERA_FRAME", "DEFAULT_INTRINSICS",
           "auto_camera", "camera_summary", "workspace_visibility", "sample_joint_configurations",
           "look_at_transform", "joint_sampling_ranges", "PRISMATIC_SAMPLING_RANGE"]

#: The camera frame shipped in DEFAULT_URDF and its intrinsics (a 640x480 VGA sensor).
DEFAULT_CAMERA_FRAME = "camera_optical_frame"
DEFAULT_INTRINSICS = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)


class PinholeCamera(nn.Module):
    """Pinhole camera with intrinsics ``(fx, fy, cx, cy, width, height)`` and a pose.

    The pose is either fixed (``T_world_cam``, a buffer) or, when built by :meth:`from_frame` on
    a frame that moves with the joints, read from the arm at each call (``frame_name``).

    Args:
        fx, fy: focal lengths in pixels (> 0). cx, cy: principal point in pixels.
        width, height: image size in pixels (positive integers).
        T_world_cam: (4, 4) rigid transform camera -> world.
        near: smallest depth (m) counted as in front of the camera.
    """

    def __init__(self, fx, fy, cx, cy, width, height, T_world_cam, near: float = 1e-6):
        super().__init__()
        for name, val in (("fx", fx), ("fy", fy)):
            if not (math.isfinite(float(val)) and float(val) > 0):
                raise ValueError(f"{name} must be a finite positive focal length in pixels, got {val}")
        for name, val in (("cx", cx), ("cy", cy)):
            if not math.isfinite(float(val)):
                raise ValueError(f"{name} must be finite, got {val}")
        for name, val in (("width", width), ("height", height)):
            if isinstance(val, bool) or int(val) != val or int(val) <= 0:
                raise ValueError(f"{name} must be a positive integer number of pixels, got {val}")
        T = torch.as_tensor(T_world_cam)
        if not T.is_floating_point():
            T = T.double()
        if T.shape != (4, 4):
            raise ValueError(f"T_world_cam must have shape (4, 4), got {tuple(T.shape)}")
        if not torch.isfinite(T).all():
            raise ValueError("T_world_cam must be finite")
        Rd = T[:3, :3].double()
        bottom = T[3].double()
        if (not torch.allclose(Rd.T @ Rd, torch.eye(3, dtype=torch.float64), atol=1e-5)
                or float(torch.det(Rd)) < 0
                or not torch.allclose(bottom, torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))):
            raise ValueError("T_world_cam must be a rigid transform: orthonormal rotation with det +1 "
                             "and last row [0, 0, 0, 1]")
        self.width, self.height = int(width), int(height)
        self.near = float(near)
        self.frame_name = None  # set by from_frame for a camera on a moving link
        #: how the camera was placed (a JSON-serialisable dict; see camera_summary)
        self.placement = {"mode": "T_world_cam"}
        self.register_buffer("T_world_cam", T.clone())
        # the camera in its moving frame (from_frame): T_world_cam(q) = T_world_frame(q) @ T_frame_cam
        self.register_buffer("T_frame_cam", torch.eye(4, dtype=T.dtype), persistent=False)
        self._frame_offset = False
        self.register_buffer("K", T.new_tensor([float(fx), float(fy), float(cx), float(cy)]))
        self.register_buffer("_size", T.new_tensor([float(width), float(height)]), persistent=False)

    @property
    def fx(self):
        return float(self.K[0])

    @property
    def fy(self):
        return float(self.K[1])

    @property
    def cx(self):
        return float(self.K[2])

    @property
    def cy(self):
        return float(self.K[3])

    @classmethod
    def from_frame(cls, arm, frame_name: str, fx, fy, cx, cy, width, height, near: float = 1e-6,
                   T_frame_cam=None):
        """Camera on URDF link ``frame_name`` of ``arm``, at the offset ``T_frame_cam`` (4, 4)
        (camera -> link; default identity, i.e. the link itself is the camera frame and must
        follow the OpenCV convention: z forward, x right, y down).

        ``T_world_cam(q) = T_world_frame(q) @ T_frame_cam``. A frame fixed to the root gets a
        constant pose; a frame on a moving link is re-read from ``arm.frame_pose(q, frame_name)``
        at each call, so the camera follows the link.
        """
        if frame_name not in arm.link_names:
            raise ValueError(f"unknown camera frame {frame_name!r}; URDF links: {arm.link_names}")
        q0 = arm.gravity.new_zeros(arm.n_dof)
        T = arm.dynamics_frame_pose(q0, frame_name).detach().double()
        offset = T_frame_cam is not None
        if offset:
            T_fc = torch.as_tensor(T_frame_cam, dtype=torch.float64)
            if T_fc.shape != (4, 4):
                raise ValueError(f"T_frame_cam must have shape (4, 4), got {tuple(T_fc.shape)}")
            cls._check_rigid(T_fc, "T_frame_cam")
            T = T @ T_fc
        cam = cls(fx, fy, cx, cy, width, height, T.to(arm.dtype), near=near)
        if offset:
            cam.T_frame_cam = T_fc.to(arm.dtype)
        moving = arm._link_body[frame_name] >= 0
        if moving:
            cam.frame_name = frame_name
            cam._frame_offset = offset
        cam.placement = {"mode": "frame", "frame": frame_name, "moving": bool(moving),
                         "T_frame_cam": _as_list(T_fc) if offset else None}
        return cam

    @classmethod
    def looking_at(cls, eye, target, up=(0.0, 0.0, 1.0), *, fx, fy, cx, cy, width, height,
                   near: float = 1e-6):
        """Fixed camera at ``eye`` (3,) whose optical axis passes through ``target`` (3,), rolled
        so that the world direction ``up`` (3,) points up in the image (``-y``). See
        :func:`look_at_transform` for the equations. ``target`` projects to ``(cx, cy)``.

        Raises ValueError (one line) if ``target == eye`` or ``up`` is parallel to ``target - eye``.
        """
        T = look_at_transform(eye, target, up)
        cam = cls(fx, fy, cx, cy, width, height, T, near=near)
        cam.placement = {"mode": "look_at", "eye": _as_list(T[:3, 3]),
                         "target": _as_list(torch.as_tensor(target, dtype=torch.float64)),
                         "up": _as_list(torch.as_tensor(up, dtype=torch.float64))}
        return cam

    @classmethod
    def from_pose(cls, xyz, rpy, *, fx, fy, cx, cy, width, height, near: float = 1e-6):
        """Fixed camera whose frame (OpenCV axes) has the pose ``xyz`` (3,), ``rpy`` (3,) in the
        world, in the URDF ``<origin>`` convention: ``T_world_cam = [Rz(yaw) Ry(pitch) Rx(roll), xyz]``."""
        T = torch.as_tensor(make_transform(_vec3(xyz, "xyz"), _vec3(rpy, "rpy")))
        cam = cls(fx, fy, cx, cy, width, height, T, near=near)
        cam.placement = {"mode": "pose", "xyz": _as_list(T[:3, 3]), "rpy": [float(v) for v in rpy]}
        return cam

    @staticmethod
    def _check_rigid(T, name):
        Rd = T[:3, :3].double()
        if (not torch.isfinite(T).all()
                or not torch.allclose(Rd.T @ Rd, torch.eye(3, dtype=torch.float64), atol=1e-5)
                or float(torch.det(Rd)) < 0
                or not torch.allclose(T[3].double(), torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))):
            raise ValueError(f"{name} must be a finite rigid transform: orthonormal rotation with det +1 "
                             "and last row [0, 0, 0, 1]")

    def extra_repr(self) -> str:
        return (f"fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}, width={self.width}, "
                f"height={self.height}, frame={self.frame_name or 'fixed'}")

    # ------------------------------------------------------------------ projection
    def project(self, points: torch.Tensor, T_world_cam: torch.Tensor | None = None):
        """World points (..., 3) -> pixels (..., 2) and ``visible`` (...,) bool.

        ``u = fx x_c / z_c + cx``, ``v = fy y_c / z_c + cy`` with ``p_c = R^T (p - t)``,
        ``(R, t)`` from ``T_world_cam`` (this camera's, or the (..., 4, 4) one passed).
        """
        pix, visible, _ = self._project(points, T_world_cam, need_jacobian=False)
        return pix, visible

    def _project(self, points, T_world_cam=None, need_jacobian=True):
        """Pixels, visibility and ``d pixels / d points`` (..., 2, 3) (None unless asked)."""
        if not torch.is_tensor(points):
            raise TypeError(f"points must be a torch.Tensor of shape (..., 3), got {type(points).__name__}")
        if points.dim() == 0 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {tuple(points.shape)}")
        if not points.is_floating_point():
            raise TypeError(f"points must be floating point, got {points.dtype}")
        T = self.T_world_cam if T_world_cam is None else T_world_cam
        if T.shape[-2:] != (4, 4):
            raise ValueError(f"T_world_cam must have shape (..., 4, 4), got {tuple(T.shape)}")
        T = T.to(dtype=points.dtype, device=points.device)
        R, t = T[..., :3, :3], T[..., :3, 3]
        pc = ((points - t).unsqueeze(-1) * R).sum(-2)            # R^T (p - t), (..., 3)
        x, y, z = pc.unbind(-1)
        in_front = z > self.near
        z_safe = torch.where(in_front, z, z.new_full((), self.near))
        K = self.K.to(dtype=points.dtype, device=points.device)
        u = K[0] * x / z_safe + K[2]
        v = K[1] * y / z_safe + K[3]
        pix = torch.stack([u, v], -1)
        visible = (in_front & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)
                   & torch.isfinite(pix).all(-1))
        # keep the unusable values finite (never NaN / inf), as documented
        pix = torch.nan_to_num(pix, nan=0.0, posinf=1e12, neginf=-1e12)
        D = None
        if need_jacobian:
            # d(u, v)/d p_c = [[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]], then d p_c / d p = R^T
            zero = torch.zeros_like(x)
            dpc = torch.stack([torch.stack([K[0] / z_safe, zero, -K[0] * x / z_safe ** 2], -1),
                               torch.stack([zero, K[1] / z_safe, -K[1] * y / z_safe ** 2], -1)], -2)
            D = (dpc.unsqueeze(-1) * R.transpose(-1, -2).unsqueeze(-3)).sum(-2)  # (..., 2, 3)
        return pix, visible, D

    def _pixels_and_velocity(self, p, pdot):
        """Fixed camera, trusted world point ``p`` (..., 3) and its velocity ``pdot``: pixels,
        pixel velocity and visibility in few ops (the simulator calls this every step). Same
        values as :meth:`_project` and ``D @ pdot``: with ``r = (x, y) / z``,
        ``pix = f r + c`` and ``d pix/dt = f ((xdot, ydot) - r zdot) / z``. Non-finite pixels fail
        the bounds test (NaN compares false, +-inf leaves the image), so need no extra check."""
        T = self.T_world_cam.to(dtype=p.dtype, device=p.device)
        R = T[:3, :3]
        pc = torch.matmul(p - T[:3, 3], R)                       # R^T (p - t), (..., 3)
        pcd = torch.matmul(pdot, R)
        z = pc[..., 2:]
        in_front = z > self.near
        z_safe = torch.where(in_front, z, self.near)
        r = pc[..., :2] / z_safe
        K = self.K.to(dtype=p.dtype, device=p.device)
        f = K[:2]
        pix = torch.addcmul(K[2:], r, f)
        vel = f * (pcd[..., :2] - r * pcd[..., 2:]) / z_safe
        visible = in_front[..., 0] & ((pix >= 0) & (pix < self._size)).all(-1)
        pix = torch.nan_to_num(pix, nan=0.0, posinf=1e12, neginf=-1e12)
        return pix, vel, visible

    def _pose(self, arm, q):
        """``None`` (the fixed ``T_world_cam``) or ``T_world_frame(q) @ T_frame_cam`` (..., 4, 4)."""
        if self.frame_name is None:
            return None
        T = arm.frame_pose(q, self.frame_name)
        if self._frame_offset:
            T = torch.matmul(T, self.T_frame_cam.to(dtype=T.dtype, device=T.device))
        return T

    def ee_pixels(self, arm, q: torch.Tensor):
        """End-effector pixels ``v = g_v(q)``: (..., n) -> (..., 2) and ``visible`` (...,)."""
        return self.project(arm.forward_kinematics(q), self._pose(arm, q))

    def ee_pixel_jacobian(self, arm, q: torch.Tensor) -> torch.Tensor:
        """``dv/dq``: (..., n) -> (..., 2, n), differentiable again.

        Fixed camera: chain rule ``(d pix / d p) J_ee(q)`` in closed form; camera on a moving
        link: autograd through ``ee_pixels`` (the camera pose depends on ``q`` too).
        """
        if self.frame_name is None:
            p, J = arm.ee_position_and_jacobian(q)
            _, _, D = self._project(p)
            return (D.unsqueeze(-1) * J.unsqueeze(-3)).sum(-2)
        return self._autograd_pixel_jacobian(arm, q)

    def _autograd_pixel_jacobian(self, arm, q):
        arm._check(q, "q")
        with torch.enable_grad():
            graph = q.requires_grad
            qq = q if graph else q.detach().clone().requires_grad_(True)
            v, _ = self.ee_pixels(arm, qq)
            # batch elements are independent, so the gradient of the sum is the per-element row
            rows = [torch.autograd.grad(v[..., i].sum(), qq, create_graph=True, retain_graph=True)[0]
                    for i in range(2)]
        J = torch.stack(rows, -2)
        return J if graph else J.detach()

    def ee_pixel_velocity(self, arm, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``vdot = (dv/dq) qd``: (..., n) x2 -> (..., 2). Differentiable to second order in ``q``
        (and linear in ``qd``); equals the autograd Jacobian-vector product (tested)."""
        return self.ee_pixels_and_velocity(arm, q, qd)[1]

    def ee_pixels_and_velocity(self, arm, q: torch.Tensor, qd: torch.Tensor):
        """``v, vdot, visible`` from one FK pass (what a simulator step needs):
        (..., n) x2 -> (..., 2), (..., 2), (...,) bool."""
        q, qd = arm._broadcast(q=q, qd=qd)
        if self.frame_name is None:
            p, J = arm.ee_position_and_jacobian(q)
            pdot = (J * qd.unsqueeze(-2)).sum(-1)                 # (..., 3) = J_ee qd
            return self._pixels_and_velocity(p, pdot)
        pix, visible = self.ee_pixels(arm, q)
        Jv = self._autograd_pixel_jacobian(arm, q)
        return pix, (Jv * qd.unsqueeze(-2)).sum(-1), visible


def default_camera(arm) -> PinholeCamera:
    """The camera that ships with ``DEFAULT_URDF``: frame ``camera_optical_frame``, 640x480,
    ``fx = fy = 500``, principal point at the image centre."""
    if DEFAULT_CAMERA_FRAME not in arm.link_names:
        raise ValueError(f"default_camera needs a link {DEFAULT_CAMERA_FRAME!r} (as in DEFAULT_URDF); "
                         f"this arm has {arm.link_names}. Build a PinholeCamera yourself.")
    return PinholeCamera.from_frame(arm, DEFAULT_CAMERA_FRAME, **DEFAULT_INTRINSICS)


# ============================================================================ placing a camera
#: half-range (m) sampled for a prismatic joint without limits (a one-sided limit: 2x this from it)
PRISMATIC_SAMPLING_RANGE = 0.5


def _as_list(x):
    return torch.as_tensor(x).detach().double().cpu().tolist()


def _vec3(v, name: str) -> torch.Tensor:
    t = torch.as_tensor(v, dtype=torch.float64).detach().cpu()
    if t.shape != (3,) or not torch.isfinite(t).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return t


def look_at_transform(eye, target, up=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """``T_world_cam`` (4, 4) float64 of an OpenCV camera at ``eye`` looking at ``target``.

    ``z = (target - eye) / |target - eye|`` (forward), ``y = -(up - (up . z) z) / |...|`` (image
    down, so ``up`` is up in the image), ``x = y x z`` (image right); ``R = [x y z]``, ``t = eye``.
    Raises ValueError (one line) if ``target == eye`` or ``up`` is parallel to ``target - eye``.
    """
    e, t, u = _vec3(eye, "eye"), _vec3(target, "target"), _vec3(up, "up")
    d = t - e
    dn = float(torch.linalg.norm(d))
    if dn <= 1e-12 * max(1.0, float(torch.linalg.norm(e))):
        raise ValueError(f"looking_at: target {t.tolist()} equals eye {e.tolist()}; the viewing direction is undefined")
    z = d / dn
    u_perp = u - (u @ z) * z
    un = float(torch.linalg.norm(u_perp))
    if un <= 1e-9 * max(float(torch.linalg.norm(u)), 1e-300):
        raise ValueError(f"looking_at: up {u.tolist()} is parallel to the viewing direction target - eye "
                         f"{d.tolist()} (or zero); choose another up")
    y = -u_perp / un
    x = torch.linalg.cross(y, z)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, e
    return T


def joint_sampling_ranges(arm):
    """``(lo, hi)`` (n,) float64: the joint limits, where finite. A revolute / continuous joint
    without limits samples ``[-pi, pi]`` (one finite bound ``b``: a ``2 pi`` range from ``b``); a
    prismatic one ``[-PRISMATIC_SAMPLING_RANGE, +PRISMATIC_SAMPLING_RANGE]`` m (one bound: twice
    that range from it)."""
    lo = arm.q_lower.detach().double().cpu().clone()
    hi = arm.q_upper.detach().double().cpu().clone()
    rev = arm.is_revolute.detach().cpu() > 0.5
    half = torch.where(rev, torch.full_like(lo, math.pi), torch.full_like(lo, PRISMATIC_SAMPLING_RANGE))
    lo_inf, hi_inf = ~torch.isfinite(lo), ~torch.isfinite(hi)
    both = lo_inf & hi_inf
    lo = torch.where(both, -half, torch.where(lo_inf, hi - 2 * half, lo))
    hi = torch.where(both, half, torch.where(hi_inf, lo + 2 * half, hi))
    return lo, hi


def sample_joint_configurations(arm, n_samples: int, seed: int = 0) -> torch.Tensor:
    """``n_samples`` configurations (n_samples, n), uniform in :func:`joint_sampling_ranges`, in
    the arm's dtype and device (a private generator: the global RNG is left alone)."""
    if isinstance(n_samples, bool) or int(n_samples) != n_samples or int(n_samples) < 1:
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    lo, hi = joint_sampling_ranges(arm)
    g = torch.Generator().manual_seed(int(seed))
    u = torch.rand(int(n_samples), arm.n_dof, generator=g, dtype=torch.float64)
    return (lo + (hi - lo) * u).to(dtype=arm.dtype, device=arm.device)


def workspace_visibility(arm, camera, n_samples: int = 1000, seed: int = 0, *,
                         raise_if_blind: bool = False) -> float:
    """Fraction in [0, 1] of ``n_samples`` sampled configurations (:func:`sample_joint_configurations`)
    whose end-effector the camera sees (any camera mode: a moving camera is posed at each sample).

    ``raise_if_blind``: raise ValueError (one line) when the camera sees none of them.
    """
    q = sample_joint_configurations(arm, n_samples, seed)
    with torch.no_grad():
        _, vis = camera.ee_pixels(arm, q)
    frac = float(vis.double().mean())
    if raise_if_blind and frac == 0.0:
        raise ValueError(f"the camera sees none of the end-effector workspace (0 of {int(n_samples)} "
                         "sampled joint configurations project into the image); move or turn it")
    return frac


def _pixel_jacobian_stats(J: torch.Tensor) -> dict:
    """Conditioning of ``J = d pixel / d q`` (N, 2, n) over N samples: quantiles of its smallest
    singular value ``sigma_2`` (px/rad, px/m for prismatic joints), of
    ``cond(J J^T) = (sigma_1 / sigma_2)^2``, and the fraction with ``sigma_2 <= 1e-6 sigma_1``."""
    sv = torch.linalg.svdvals(J.detach().double())                 # (N, 2), descending
    s_min, s_max = sv[:, -1], sv[:, 0]
    cond = (s_max / s_min.clamp_min(1e-300)) ** 2
    qs = torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64)
    smq, cq = torch.quantile(s_min, qs).tolist(), torch.quantile(cond, qs).tolist()
    return {"sigma_min_p10": smq[0], "sigma_min_median": smq[1], "sigma_min_p90": smq[2],
            "cond_JJT_median": cq[1], "cond_JJT_p90": cq[2],
            "singular_fraction": float((s_min <= 1e-6 * s_max.clamp_min(1e-300)).double().mean())}


def auto_camera(arm, width: int = 640, height: int = 480, fx=None, fy=None, fill: float = 0.8,
                n_samples: int = 2048, seed: int = 0, near: float = 1e-6):
    """A fixed camera that sees the whole reachable end-effector workspace of ``arm``.

    1. ``P`` (N, 3): end-effector positions ``arm.forward_kinematics(q)`` of ``N = n_samples``
       configurations uniform in :func:`joint_sampling_ranges` (limits; unlimited revolute
       ``[-pi, pi]``, unlimited prismatic ``+-PRISMATIC_SAMPLING_RANGE`` m).
    2. Viewing direction ``d``: the eigenvector of the covariance of ``P`` with the smallest
       eigenvalue (PCA), so the image plane holds the two directions of largest spread. Sign:
       looking down (``d_z < 0``) unless ``d`` is horizontal (``|d_z| < 1e-3``), then ``d_x < 0``,
       then ``d_y < 0``. Image up: world ``z`` unless ``|d . z| > 0.99`` (a near-vertical view),
       then world ``x``.
    3. With ``R = [x y d]`` from :func:`look_at_transform` and ``a_i = R^T (P_i - target)``, a
       point projects to ``u - cx = fx a_x / (a_z + D)`` at eye distance ``D``; the smallest
       ``D`` keeping every sample within ``fill`` of the image is
       ``D = max_i(max(fx |a_x| / (fill W / 2), fy |a_y| / (fill H / 2)) - a_z)``, and never less than
       ``-min_i a_z + 0.1 * extent`` (every sample in front with a margin; ``extent`` = the
       cloud's largest side). ``target`` starts at the centre of the cloud's bounding box in
       these axes and is moved sideways 3 times to centre the projected box on ``(cx, cy)``.

    Intrinsics: ``fx = fy = width`` when both are None (a horizontal field of view of
    ``2 atan(1/2) = 53.1 deg``), one given = both; principal point at the image centre.

    Returns:
        ``(camera, info)``: a fixed :class:`PinholeCamera` (arm's dtype and device; its
        ``placement`` holds ``info``), and ``info`` (JSON-serialisable): ``eye``, ``target``,
        ``up``, ``view_direction``, ``distance``, ``T_world_cam``, ``visible_fraction`` (of the
        samples), ``fill`` (achieved: the projected box over the image size, the larger of
        ``fill_u``, ``fill_v``), ``min_depth``, ``jacobian`` (quantiles of the smallest singular
        value of ``d pixel / d q`` (px/rad) and of ``cond(J J^T)``, ``singular_fraction``),
        ``n_samples``, ``seed``, ``q_lower`` / ``q_upper`` (the sampled ranges).
    """
    fill = float(fill)
    if not 0.0 < fill <= 1.0:
        raise ValueError(f"fill must be in (0, 1], got {fill}")
    if fx is None and fy is None:
        fx = fy = float(width)
    elif fx is None:
        fx = fy
    elif fy is None:
        fy = fx
    fx, fy = float(fx), float(fy)
    cx, cy = width / 2.0, height / 2.0
    # validate the intrinsics once (the constructor's one-line errors)
    PinholeCamera(fx, fy, cx, cy, width, height, torch.eye(4, dtype=torch.float64), near=near)
    q = sample_joint_configurations(arm, n_samples, seed)
    with torch.no_grad():  # one FK pass for the positions and (below) the image Jacobian
        p_arm, J_ee = arm.ee_position_and_jacobian(q)
    P = p_arm.detach().double().cpu()
    if not torch.isfinite(P).all():
        raise ValueError("auto_camera: forward kinematics gave non-finite end-effector positions")
    extent = float((P.max(0).values - P.min(0).values).max())
    if extent <= 1e-9:
        raise ValueError("auto_camera: the end-effector does not move over the joint ranges; "
                         "there is no workspace to frame")
    mean = P.mean(0)
    C = (P - mean).T @ (P - mean) / P.shape[0]
    _, V = torch.linalg.eigh(C)                                    # ascending eigenvalues
    d = V[:, 0].clone()
    for k in (2, 0, 1):                                            # look down, else along -x, else -y
        if abs(float(d[k])) >= 1e-3:
            if d[k] > 0:
                d = -d
            break
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    if abs(float(d @ up)) > 0.99:
        up = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    R = look_at_transform(torch.zeros(3), d, up)[:3, :3]           # [x y d]
    a = (P - mean) @ R
    target = mean + R @ (0.5 * (a.max(0).values + a.min(0).values))
    half_w, half_h = fill * width / 2.0, fill * height / 2.0
    margin = 0.1 * extent

    def place(target):
        """Eye distance D for ``target``, sample depths z (N,) and pixels u, v (N,) about (cx, cy)."""
        a = (P - target) @ R                                       # (N, 3) in camera axes
        D_fill = float((torch.maximum(fx * a[:, 0].abs() / half_w, fy * a[:, 1].abs() / half_h) - a[:, 2]).max())
        D = max(D_fill, float(-a[:, 2].min()) + margin)
        z = a[:, 2] + D
        return D, z, fx * a[:, 0] / z, fy * a[:, 1] / z

    for _ in range(3):                                             # centre the projected box on (cx, cy)
        D, z, u, v = place(target)
        du, dv = 0.5 * float(u.max() + u.min()), 0.5 * float(v.max() + v.min())
        target = target + R[:, 0] * (du * D / fx) + R[:, 1] * (dv * D / fy)
    D, z, u, v = place(target)
    eye = target - D * d
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = R, eye
    cam = PinholeCamera(fx, fy, cx, cy, width, height, T, near=near).to(dtype=arm.dtype, device=arm.device)
    with torch.no_grad():
        # what cam.ee_pixels / cam.ee_pixel_jacobian compute for a fixed camera, reusing the FK
        # pass: pixels of p_arm, and J = (d pixel / d p) J_ee (closed form)
        _, vis, dpix_dp = cam._project(p_arm)
        J_pix = (dpix_dp.unsqueeze(-1) * J_ee.unsqueeze(-3)).sum(-2)
    vis_frac = float(vis.double().mean())
    if vis_frac == 0.0:  # pragma: no cover - the construction frames every sample
        raise ValueError("auto_camera: the camera sees none of the sampled end-effector workspace")
    fill_u = float(u.max() - u.min()) / width
    fill_v = float(v.max() - v.min()) / height
    lo, hi = joint_sampling_ranges(arm)
    info = {"eye": eye.tolist(), "target": target.tolist(), "up": up.tolist(), "view_direction": d.tolist(),
            "distance": float(D), "T_world_cam": T.tolist(), "fx": fx, "fy": fy, "cx": cx, "cy": cy,
            "width": int(width), "height": int(height),
            "visible_fraction": vis_frac, "fill": max(fill_u, fill_v), "fill_u": fill_u, "fill_v": fill_v,
            "fill_requested": fill, "min_depth": float(z.min()),
            "jacobian": _pixel_jacobian_stats(J_pix),
            "n_samples": int(n_samples), "seed": int(seed), "q_lower": lo.tolist(), "q_upper": hi.tolist()}
    cam.placement = {"mode": "auto", **info}
    return cam, info


def camera_summary(camera) -> dict:
    """Intrinsics and pose of ``camera`` as a JSON-serialisable dict (saved with a run):
    ``fx, fy, cx, cy, width, height, near``, ``frame`` (the moving link it rides on, or None for
    a fixed camera), ``T_world_cam`` (4x4 list; for a moving camera its pose at ``q = 0``),
    ``T_frame_cam`` (the offset on that link) and ``placement`` (how it was placed: mode and
    its arguments; for ``auto_camera`` the whole ``info``)."""
    return {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
            "width": int(camera.width), "height": int(camera.height), "near": float(camera.near),
            "frame": camera.frame_name, "T_world_cam": _as_list(camera.T_world_cam),
            "T_frame_cam": _as_list(camera.T_frame_cam), "placement": dict(getattr(camera, "placement", {}))}
