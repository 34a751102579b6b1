"""A second world: the same arms simulated by MuJoCo and seen through a rendered camera image.

:class:`MujocoWorld` has the interface of :class:`~torch_aif.sim.Simulator` (it is a subclass:
``reset``, ``step(tau)``, ``t``, ``steps``, ``q``, ``qd``, ``get_state`` / ``set_state``,
``batch_shape``, :class:`~torch_aif.sim.Observation`, :class:`~torch_aif.sim.SensorNoise`,
torque limits, joint limits). What differs is where the numbers come from:

* **dynamics**: MuJoCo integrates the arm (``mj_step``), built by MuJoCo's own URDF importer
  from the URDF the :class:`~torch_aif.robot.Arm` was read from, reduced the same way (the Arm's
  ``ee_link`` and every locked joint, fingers beyond ``ee_link`` included, made fixed:
  :func:`torch_aif.robot.urdf.resolve_chain`). The project adds one motor per joint
  (``tau = ctrl``, ``ctrlrange = +-torque_limit``), joint damping ``beta = arm.damping``,
  armature 0, no friction loss, no contacts, gravity ``arm.gravity``.
* **vision**: the camera is the Arm's :class:`~torch_aif.robot.PinholeCamera` (same pose, same
  intrinsics) rendered offscreen by ``mujoco.Renderer``; ``v`` is what a colour-blob detector
  (:func:`detect_marker`) finds in the RGB image, ``vd`` the finite difference of two successive
  detections. The pinhole projection (``camera.ee_pixels``) is only written to the ground-truth
  fields ``v_true, vd_true``; it never enters ``v, vd, visible``.

MODEL (what is added to MuJoCo's URDF import, ``fusestatic="false"`` so every link keeps its body)
    * geometry: the URDF's ``<visual>`` / ``<collision>`` elements are dropped (example-robot-data
      ships COLLADA visual meshes that MuJoCo cannot read, and the Panda's hand mesh would enclose
      the end-effector point) and every robot is drawn as a capsule skeleton: one capsule of radius
      ``link_radius`` per joint on the root-to-``ee_link`` path, from the parent link's origin to
      the joint's origin (the one ending at the marker stops 2 marker radii short of it). Capsules
      are light grey; they have no mass (``inertiafromgeom=false``:
      the inertias are the URDF's ``<inertial>`` blocks only) and no contacts.
    * marker: a sphere of radius ``marker_radius`` centred on the ``ee_link`` origin (the Arm's
      end-effector point), pure magenta ``(1, 0, 1)``, emissive and without specular light, so it
      renders as ``(255, 0, 255)`` whatever the lighting. Nothing else in the scene has
      ``min(r, b) > g`` (checked when the model is built).
    * camera: ``R_mj = R_cv diag(1, -1, -1)`` (MuJoCo cameras look down ``-z`` with ``y`` up; the
      optical frame looks down ``+z`` with ``y`` down); a camera on a moving link rides on that
      link's body with the offset ``T_frame_cam``. MuJoCo renders square pixels around the optical
      axis (``fovy``); any ``fx, fy, cx, cy`` is rendered on a slightly larger symmetric image and
      the detections mapped back exactly (:class:`RenderGeometry`).
    * lights: the headlight and one directional light from above, without shadows.
    * payloads: one jointless, massless body ``aif_payload_k`` per moving body, into which the
      Arm's payloads are written at runtime (:meth:`MujocoWorld._sync_body`); gravity likewise.

INTEGRATORS
    ``"semi_implicit_euler"`` is MuJoCo's ``Euler`` with ``mjDSBL_EULERDAMP`` (MuJoCo's Euler is
    otherwise implicit in the joint damping): ``qd' = qd + dt qdd(q, qd, tau)``,
    ``q' = q + dt qd'``, the built-in simulator's rule. ``"rk4"`` is MuJoCo's ``RK4`` (torque held
    over the step). Both then agree with :class:`~torch_aif.sim.Simulator` to integration round-off
    (``tests/sim/test_mujoco_world.py``).

JOINT LIMITS
    ``"clamp"`` and ``"none"`` are the built-in simulator's rules (MuJoCo's own limits off);
    ``"mujoco"`` uses MuJoCo's soft limit constraints instead (a joint may overshoot its limit a
    little, as in MuJoCo; the clamp is not applied).

BATCH
    ``B = prod(batch_shape)`` ``MjData`` of one ``MjModel``, stepped in a Python loop. The agent
    closes the loop every step (the torque of step ``k + 1`` depends on the observation of step
    ``k``), so every call advances one step; ``mujoco.rollout`` pays off for long open-loop
    horizons and threads, neither of which this has, and each camera frame needs a per-arm
    ``MjData`` for ``mjv_updateScene`` anyway. The state of record is the simulator's ``(q, qd)``
    tensors: each step writes them into the arm's ``MjData``, steps, and reads them back, so
    ``get_state`` / ``set_state`` are the built-in ones (plus the last detection).

CAMERA AND DETECTOR
    Every ``camera_period`` steps each arm is rendered at about ``render_scale`` times the
    camera's resolution (exactly ``render_scale * (W, H)`` for a centred camera)
    (the renderer's 4x multisampling is kept: edge pixels blend the marker's colour with what is
    behind it in proportion to coverage) and :func:`detect_marker` returns the weighted centroid.
    ``visible`` is True when the marker is detected in this frame *and* the previous one (``vd``
    needs both), so it is False for the first frame after ``reset``, when the marker leaves the
    image (a blob touching the border is rejected: its centroid would be biased) and when the arm
    hides it. A partly hidden marker still counts once at least ``min_marker_area`` render pixels
    of it are seen; its centroid is then biased towards the visible part (detection error "as it
    comes"). Detections are mapped to the camera's pixel units by :meth:`RenderGeometry.to_camera`
    (``1 / render_scale`` for a centred camera), and a blob must lie inside the camera's image.

The remaining ground-truth fields are those of :class:`~torch_aif.sim.Simulator`: ``qdd_true`` is
``arm.forward_dynamics`` (MuJoCo's mass matrix and bias forces agree with the Arm's to ~1e-15
relative, see the tests), ``v_true, vd_true`` the pinhole projection of the Arm's end-effector.

GL BACKEND
    ``import torch_aif`` sets ``MUJOCO_GL=egl`` when the user has not set it and ``libEGL`` is
    present (MuJoCo reads it once, when first imported; pytorch-kinematics imports it too);
    :func:`import_mujoco` does the same as a fallback. A renderer that cannot be created raises
    one line naming ``MUJOCO_GL`` and the fix.
"""
from __future__ import annotations

import math
import os
import sys
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch
from torch import Tensor

from .simulator import SensorNoise, Simulator

__all__ = ["MujocoWorld", "CameraFrames", "draw_cross", "detect_marker", "build_mujoco_model", "render_geometry", "RenderGeometry", "import_mujoco", "MARKER_RGBA",
           "JOINT_LIMIT_MODES_MUJOCO"]

#: the marker's colour; the detector keys on ``min(R, B) - G``
MARKER_RGBA = (1.0, 0.0, 1.0, 1.0)
LINK_RGBA = (0.70, 0.72, 0.70, 1.0)
#: MuJoCo geom groups of the skeleton and of the marker (a scene option can hide either)
LINK_GROUP, MARKER_GROUP = 1, 2
JOINT_LIMIT_MODES_MUJOCO = ("clamp", "none", "mujoco")
_GL_CHOSEN_BEFORE = False  # mujoco was imported before MUJOCO_GL was set (then it is not egl)


def import_mujoco():
    """``import mujoco`` with ``MUJOCO_GL=egl`` unless the user chose a backend; one-line error
    naming the extra when it is not installed."""
    global _GL_CHOSEN_BEFORE
    if "MUJOCO_GL" not in os.environ:
        if "mujoco" in sys.modules:  # imported already: its GL backend was chosen without us
            _GL_CHOSEN_BEFORE = True
        os.environ["MUJOCO_GL"] = "egl"
    try:
        import mujoco
    except ImportError as e:
        if e.name == "mujoco":
            raise ImportError(f"the MuJoCo world needs the mujoco package: pip install \"torch_aif[mujoco]\" ({e})") from None
        raise ImportError(f"MuJoCo could not load its GL backend MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} ({e}); "
                          "use MUJOCO_GL=egl with EGL installed (apt install libegl1)") from None
    except RuntimeError as e:  # e.g. an unknown MUJOCO_GL value
        raise RuntimeError(f"MuJoCo could not start with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
                           f"({str(e).strip()}); use MUJOCO_GL=egl (or osmesa, glfw)") from None
    return mujoco


# ============================================================================ the model
def _strip_geometry(model) -> str:
    """The reduced URDF text (locks applied) without ``<visual>`` / ``<collision>`` and with the
    MuJoCo extension that keeps every link as its own body."""
    root = ET.fromstring(model.to_xml_string())
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", {"discardvisual": "false", "fusestatic": "false", "angle": "radian"})
    return ET.tostring(root, encoding="unicode")


def _mat_to_quat(R) -> list:
    mujoco = import_mujoco()
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q.tolist()


def _camera_pose_mj(T_cv) -> tuple[list, list]:
    """OpenCV camera pose (4, 4) -> MuJoCo camera ``pos`` (3,) and ``quat`` (4,) in the same parent."""
    T = np.asarray(T_cv, dtype=np.float64)
    R_mj = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    return T[:3, 3].tolist(), _mat_to_quat(R_mj)


@dataclass(frozen=True)
class RenderGeometry:
    """The rendered image of a pinhole camera and the map from its pixels to the camera's.

    MuJoCo renders square pixels with the principal point at the image centre (``fovy``; its
    intrinsic-camera attributes changed sign conventions between releases, so they are not used).
    A camera ``(fx, fy, cx, cy, W, H)`` is rendered with focal ``f = render_scale * fy`` render
    pixels on a ``width x height`` image centred on the optical axis and just large enough to hold
    the camera's image: ``width = ceil(2 f max(cx, W - cx) / fx)``, ``height = ceil(2 f max(cy, H - cy) / fy)``,
    ``fovy = 2 atan(height / (2 f))``. A render pixel ``(u_r, v_r)`` is the camera pixel
    ``u = cx + (u_r - width / 2) fx / f``, ``v = cy + (v_r - height / 2) fy / f`` (affine, so a
    weighted centroid maps exactly). A centred camera with ``fx = fy`` renders exactly
    ``render_scale * (W, H)`` (rounded up).
    """
    width: int
    height: int
    focal: float
    fovy: float
    fx: float
    fy: float
    cx: float
    cy: float
    W: int
    H: int

    def to_render(self, uv):
        """Camera pixels (..., 2) -> render pixels (..., 2), the inverse of :meth:`to_camera`."""
        uv = np.asarray(uv, dtype=np.float64)
        u = self.width / 2.0 + (uv[..., 0] - self.cx) * self.focal / self.fx
        v = self.height / 2.0 + (uv[..., 1] - self.cy) * self.focal / self.fy
        return np.stack([u, v], -1)

    def to_camera(self, uv):
        """Render pixels (..., 2) -> camera pixels (..., 2) (numpy)."""
        uv = np.asarray(uv, dtype=np.float64)
        u = self.cx + (uv[..., 0] - self.width / 2.0) * self.fx / self.focal
        v = self.cy + (uv[..., 1] - self.height / 2.0) * self.fy / self.focal
        return np.stack([u, v], -1)


def render_geometry(camera, render_scale: float) -> RenderGeometry:
    """:class:`RenderGeometry` of ``camera`` rendered at ``render_scale`` (see there)."""
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    W, H = int(camera.width), int(camera.height)
    f = float(render_scale) * fy
    # the small tolerance keeps a centred camera at exactly render_scale * (W, H)
    width = max(1, math.ceil(2.0 * f * max(cx, W - cx) / fx - 1e-9))
    height = max(1, math.ceil(2.0 * f * max(cy, H - cy) / fy - 1e-9))
    fovy = math.degrees(2.0 * math.atan(height / (2.0 * f)))
    return RenderGeometry(width, height, f, fovy, fx, fy, cx, cy, W, H)


def build_mujoco_model(arm, camera=None, urdf=None, render_scale: float = 1.0, marker_radius: float = 0.02,
                       link_radius: float = 0.01):
    """The ``MjSpec`` of ``arm`` (see the module docstring for what is added), not yet compiled.

    Args:
        arm: a :class:`torch_aif.robot.Arm` (its ``source``, ``ee_link``, ``locked_joints``,
            ``damping``, ``gravity``, ``q_lower`` / ``q_upper`` are used).
        camera: a :class:`torch_aif.robot.PinholeCamera` or ``None`` (no camera, no renderer).
        urdf: the URDF file or XML text; default ``arm.source`` (must then be a file).
        render_scale: the camera is rendered at ``round(render_scale * (width, height))``.
        marker_radius, link_radius: sphere and capsule radii [m]; ``link_radius < marker_radius``
            so that the skeleton's last capsule ends inside the marker.
    """
    mujoco = import_mujoco()
    from torch_aif.robot.urdf import parse_urdf, resolve_chain

    src = arm.source if urdf is None else urdf
    if urdf is None and not os.path.isfile(str(src)):
        raise ValueError(f"MujocoWorld: the arm was not read from a file (source {src!r}); pass urdf= (path or XML)")
    for name, val in (("marker_radius", marker_radius), ("link_radius", link_radius)):
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
            raise ValueError(f"MujocoWorld: {name} must be a positive length in m, got {val!r}")
    if link_radius >= marker_radius:
        raise ValueError(f"MujocoWorld: link_radius ({link_radius}) must be < marker_radius ({marker_radius})")
    model = parse_urdf(src)
    chain = resolve_chain(model, arm.ee_link, dict(arm.locked_joints))
    names = [j.name for j in chain.joints]
    if names != list(arm.joint_names):
        raise ValueError(f"MujocoWorld: the URDF's chain {names} differs from the arm's joints {arm.joint_names}")
    spec = mujoco.MjSpec.from_string(_strip_geometry(model))
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.gravity = arm.gravity.detach().double().cpu().numpy()

    # capsule skeleton along the root-to-ee path, in the parent link's frame
    # (group LINK_GROUP); the capsule that ends at the marker stops 2 marker radii short of its
    # centre, so that it does not cover the marker's rim from most viewpoints
    link, gap = chain.ee_link, 2.0 * marker_radius
    while link != model.root:
        j = model.parent_joint(link)
        p = j.origin[:3, 3]
        length = float(np.linalg.norm(p))
        if gap > 0 and length > 1e-9:
            p = p * max(0.0, 1.0 - gap / length)
            gap = 0.0
        if float(np.linalg.norm(p)) > 1e-9:
            spec.body(j.parent).add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, *p.tolist()],
                                         size=[link_radius, 0, 0], rgba=LINK_RGBA, contype=0, conaffinity=0,
                                         group=LINK_GROUP, name=f"aif_link_{j.name}")
        link = j.parent
    mat = spec.add_material(name="aif_marker", rgba=MARKER_RGBA, emission=1.0, specular=0.0, shininess=0.0,
                            reflectance=0.0)
    spec.body(chain.ee_link).add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[marker_radius, 0, 0],
                                      rgba=MARKER_RGBA, material=mat.name, contype=0, conaffinity=0,
                                      group=MARKER_GROUP, name="aif_marker")
    # a directional light without shadows (a shadow map costs ~10x the frame in software GL)
    kind = (dict(type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL) if hasattr(mujoco, "mjtLightType")
            else dict(directional=True))  # MuJoCo < 3.3.3
    spec.worldbody.add_light(name="aif_sun", pos=[0, 0, 5], dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.5],
                             castshadow=False, **kind)

    # one jointless, massless body per moving body: MujocoWorld writes the Arm's payloads into it
    for k, j in enumerate(chain.joints):
        spec.body(j.child).add_body(name=f"aif_payload_{k}")

    # motors: tau = ctrl; the project's torque limit is applied by the simulator and by ctrlrange
    for j in chain.joints:
        spec.joint(j.name).actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        spec.add_actuator(name=f"aif_motor_{j.name}", target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)

    if camera is not None:
        g = render_geometry(camera, render_scale)
        if camera.frame_name is None:
            parent, T = spec.worldbody, camera.T_world_cam
        else:
            parent, T = spec.body(camera.frame_name), camera.T_frame_cam
        pos, quat = _camera_pose_mj(T.detach().double().cpu().numpy())
        parent.add_camera(name="aif_camera", pos=pos, quat=quat, fovy=g.fovy)
        spec.visual.global_.offwidth = max(int(spec.visual.global_.offwidth), g.width)
        spec.visual.global_.offheight = max(int(spec.visual.global_.offheight), g.height)
    return spec


# ============================================================================ the detector
def detect_marker(images, min_area: float = 3.0, threshold: float = 0.1, return_box: bool = False):
    """Sub-pixel centroid of the magenta marker in RGB images, vectorised over the batch.

    Each pixel gets the weight ``w = clip((min(R, B) - G) / 255, 0, 1)``, zeroed below
    ``threshold``: 1 on the marker, 0 on grey or black, and (with multisampling) the covered
    fraction on the marker's rim, so the weighted centroid is sub-pixel. Pixel ``(i, j)`` (row,
    column) has its centre at ``(u, v) = (j + 0.5, i + 0.5)`` (the image covers ``0 <= u < W``).

    Args:
        images: (N, H, W, 3) uint8 (numpy or torch).
    Returns:
        ``uv`` (N, 2) float64 numpy ``(sum w u, sum w v) / sum w`` (0 where nothing is found),
        ``area`` (N,) ``sum w`` [px], ``found`` (N,) bool: ``area >= min_area`` and no weight on
        the image border (a marker cut by the border has a biased centroid); with
        ``return_box`` also ``box`` (N, 4) ``(u_min, v_min, u_max, v_max)``, the pixel edges
        around every pixel with weight (zeros where nothing is found).
    """
    img = images.cpu().numpy() if torch.is_tensor(images) else np.asarray(images)
    if img.ndim != 4 or img.shape[-1] != 3 or img.dtype != np.uint8:
        raise ValueError(f"images must be (N, H, W, 3) uint8, got {img.shape} {img.dtype}")
    x = img.astype(np.int16)
    w = np.clip(np.minimum(x[..., 0], x[..., 2]) - x[..., 1], 0, 255).astype(np.float64) / 255.0
    w[w < threshold] = 0.0
    N, H, W = w.shape
    area = w.sum((1, 2))
    safe = np.where(area > 0, area, 1.0)
    u = w.sum(1) @ (np.arange(W) + 0.5) / safe
    v = w.sum(2) @ (np.arange(H) + 0.5) / safe
    border = (w[:, 0, :].any(-1) | w[:, -1, :].any(-1) | w[:, :, 0].any(-1) | w[:, :, -1].any(-1))
    found = (area >= min_area) & ~border
    uv = np.stack([u, v], -1)
    if not return_box:
        return uv, area, found
    cols, rows = w.any(1), w.any(2)                      # (N, W), (N, H)
    box = np.zeros((N, 4))
    any_ = area > 0
    box[any_, 0] = cols[any_].argmax(-1)
    box[any_, 1] = rows[any_].argmax(-1)
    box[any_, 2] = W - cols[any_, ::-1].argmax(-1)
    box[any_, 3] = H - rows[any_, ::-1].argmax(-1)
    return uv, area, found, box


# ============================================================================ the world
def _set_scalar(obj, name: str, value: float) -> None:
    """Set a joint's scalar property: a float in MuJoCo 3; in MuJoCo 4 ``damping`` and
    ``stiffness`` are arrays whose first entry is the linear coefficient (the rest set to 0)."""
    cur = getattr(obj, name)
    if isinstance(cur, np.ndarray):
        new = np.zeros_like(cur)
        new.flat[0] = value
        setattr(obj, name, new)
    else:
        setattr(obj, name, value)


class MujocoWorld(Simulator):
    """``B`` arms simulated by MuJoCo, observed through encoders and a rendered camera.

    Args (beyond :class:`~torch_aif.sim.Simulator`'s ``arm, camera, batch_shape, dt, integrator,
    noise, camera_period, torque_limit, seed, true_acceleration``):
        integrator: as the Simulator's, but the default is ``"semi_implicit_euler"`` (MuJoCo's
            Euler, one dynamics evaluation per step; ``"rk4"`` costs four).
        joint_limits: ``"clamp"`` | ``"none"`` (the built-in rules) | ``"mujoco"`` (MuJoCo's
            soft limit constraints).
        urdf: the URDF (path or XML text) if ``arm.source`` is not a file.
        render_scale: render at about ``render_scale`` times the camera's resolution
            (:class:`RenderGeometry`); detections are mapped back to the camera's pixel units.
        marker_radius, link_radius: [m], see :func:`build_mujoco_model`.
        min_marker_area: render pixels the detector needs to report the marker.

    Attributes: ``mj_model``, ``mj_data`` (list of ``B`` MjData, flattened batch order),
    ``images`` ((B, h, w, 3) uint8 numpy, the last camera frame, or None), ``marker_area``
    ((*B,) float64, the detector's blob area in render pixels, last frame).

    Payloads and gravity follow the arm: a payload added to (or cleared from) ``arm``, at any
    time, and ``arm.set_gravity`` are written into the MuJoCo model before the next step
    (:meth:`_sync_body`), so ``adapt`` runs on this world too.

    Raises ``ValueError`` / ``TypeError`` (one line) for bad arguments.
    """

    def __init__(self, arm, camera=None, batch_shape: Sequence[int] | int = (), dt: float = 1e-3,
                 integrator: str = "semi_implicit_euler", noise: Optional[SensorNoise] = None,
                 camera_period: int = 1, torque_limit=None, joint_limits: str = "clamp", seed: int = 0,
                 true_acceleration: bool = True, urdf=None, render_scale: float = 1.0,
                 marker_radius: float = 0.02, link_radius: float = 0.01, min_marker_area: float = 3.0):
        mujoco = import_mujoco()
        if camera is not None:
            for attr in ("ee_pixels_and_velocity", "width", "height", "K", "T_world_cam", "frame_name"):
                if not hasattr(camera, attr):
                    raise TypeError(f"camera has no attribute {attr!r}; expected a PinholeCamera or None")
        if joint_limits not in JOINT_LIMIT_MODES_MUJOCO:
            raise ValueError(f"joint_limits must be one of {JOINT_LIMIT_MODES_MUJOCO}, got {joint_limits!r}")
        if (isinstance(render_scale, bool) or not isinstance(render_scale, (int, float))
                or not math.isfinite(render_scale) or not 0 < render_scale <= 4):
            raise ValueError(f"render_scale must be in (0, 4], got {render_scale!r}")
        if not (isinstance(min_marker_area, (int, float)) and min_marker_area > 0):
            raise ValueError(f"min_marker_area must be > 0 render pixels, got {min_marker_area!r}")
        for attr in ("source", "ee_link", "locked_joints", "joint_names", "damping", "body_mass", "_base_mass"):
            if not hasattr(arm, attr):
                raise TypeError(f"arm has no attribute {attr!r}; MujocoWorld needs a torch_aif.robot.Arm")
        # the Simulator checks every shared argument (same messages) and sets up noise and state;
        # its reset is a no-op for the camera until MuJoCo is built (self._ready)
        self._ready, self.renderer, self.images, self.marker_area, self._det_prev = False, None, None, None, None
        super().__init__(arm, camera, batch_shape=batch_shape, dt=dt, integrator=integrator, noise=noise,
                         camera_period=camera_period, torque_limit=torque_limit,
                         joint_limits="none" if joint_limits == "mujoco" else joint_limits, seed=seed,
                         true_acceleration=true_acceleration)
        self.joint_limits = joint_limits
        self._mj = mujoco
        self.render_scale = float(render_scale)
        self.min_marker_area = float(min_marker_area)
        self.mj_model = self._compile(mujoco, build_mujoco_model(arm, camera, urdf, render_scale, marker_radius,
                                                                 link_radius))
        m = self.mj_model
        self._qadr = np.array([m.joint(nm).qposadr[0] for nm in arm.joint_names])
        self._vadr = np.array([m.joint(nm).dofadr[0] for nm in arm.joint_names])
        self._aadr = np.array([m.actuator(f"aif_motor_{nm}").id for nm in arm.joint_names])
        self._check_marker_colour()
        self._sync_body()
        n_arms = math.prod(self.batch_shape)
        self.mj_data = [mujoco.MjData(m) for _ in range(n_arms)]
        if camera is not None:
            self._cam_id = m.camera("aif_camera").id
            self.render_geometry = render_geometry(camera, self.render_scale)
            self.renderer = self._make_renderer(mujoco)
        self._ready = True
        self.reset(seed=seed)  # again, now with the camera; re-seeded: the Simulator's noise stream

    def _compile(self, mujoco, spec):
        """Options, joints and motors of the spec from the validated arguments, then compile."""
        arm, opt, dis = self.arm, spec.option, mujoco.mjtDisableBit
        opt.timestep = self.dt
        opt.disableflags |= int(dis.mjDSBL_CONTACT)
        if self.integrator == "semi_implicit_euler":
            opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
            opt.disableflags |= int(dis.mjDSBL_EULERDAMP)   # damping explicit, as in the Simulator
        else:
            opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        if self.joint_limits != "mujoco":
            opt.disableflags |= int(dis.mjDSBL_LIMIT)
        lo, hi = self.q_lower.double().cpu().numpy(), self.q_upper.double().cpu().numpy()
        lim = self.torque_limit.double().cpu().numpy()
        for k, name in enumerate(arm.joint_names):
            j = spec.joint(name)
            _set_scalar(j, "damping", float(arm.damping[k]))
            _set_scalar(j, "stiffness", 0.0)
            j.armature, j.frictionloss = 0.0, 0.0
            finite = bool(np.isfinite(lo[k]) and np.isfinite(hi[k]))
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE if finite else mujoco.mjtLimited.mjLIMITED_FALSE
            if finite:
                j.range = [float(lo[k]), float(hi[k])]
            if math.isfinite(lim[k]):
                a = spec.actuator(f"aif_motor_{name}")
                a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                a.ctrlrange = [-float(lim[k]), float(lim[k])]
        try:
            model = spec.compile()
        except Exception as e:  # mujoco.FatalError / ValueError with a multi-line text
            raise ValueError(f"MujocoWorld: MuJoCo could not compile the model: {str(e).strip().splitlines()[0]}") from None
        if model.nq != arm.n_dof or model.nv != arm.n_dof:
            raise ValueError(f"MujocoWorld: MuJoCo model has nq={model.nq}, nv={model.nv}, the arm n={arm.n_dof}")
        return model

    def _make_renderer(self, mujoco):
        g = self.render_geometry
        try:
            return mujoco.Renderer(self.mj_model, height=g.height, width=g.width)
        except Exception as e:
            import torch_aif
            late = _GL_CHOSEN_BEFORE or torch_aif._MUJOCO_GL_LATE
            gl = ("unset when mujoco was first imported (before torch_aif)" if late
                  else repr(os.environ.get("MUJOCO_GL")))
            why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise RuntimeError(
                f"MujocoWorld: no OpenGL context for offscreen rendering with MUJOCO_GL={gl} ({why}); set "
                "MUJOCO_GL=egl in the environment (or import torch_aif before mujoco) with EGL installed "
                "(apt install libegl1), or OSMesa (libosmesa6, MUJOCO_GL=osmesa), or run with camera=None") from None

    def close(self) -> None:
        """Free the renderer's GL context (also done by the garbage collector)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    # ------------------------------------------------------------------ internals
    def _check_marker_colour(self) -> None:
        m = self.mj_model
        marker = m.geom("aif_marker").id
        rgba = np.asarray(m.geom_rgba)
        bad = [m.geom(i).name for i in range(m.ngeom)
               if i != marker and min(rgba[i, 0], rgba[i, 2]) - rgba[i, 1] >= 0.1]
        if bad:
            raise ValueError(f"MujocoWorld: geoms {bad} have the marker's colour (min(r, b) - g >= 0.1)")

    def _sync_body(self) -> None:
        """Carry the Arm's payloads (``arm.add_payload`` / ``clear_payload``) and gravity
        (``arm.set_gravity``) into the MuJoCo model, whenever they changed.

        Per moving body ``k`` (Arm body frame = the child link's frame = MuJoCo body
        ``aif_payload_k``'s frame): ``dm = m - m_urdf``, ``dh = h - h_urdf`` (first moment),
        ``dI = I_o - I_o,urdf`` (about the origin). The payload body gets mass ``dm``, centre
        ``c = dh / dm`` and the inertia about ``c``, ``dI - dm [c]x [c]x^T`` (a point mass: 0),
        as principal moments (clipped at 0) and axes (``body_inertia``, ``body_iquat``).
        """
        arm = self.arm
        now = (arm.body_mass.detach(), arm.body_first_moment.detach(), arm.body_inertia.detach(),
               arm.gravity.detach())
        last = getattr(self, "_body_synced", None)
        if last is not None and all(torch.equal(a, b) for a, b in zip(now, last)):
            return
        mj, m = self._mj, self.mj_model
        f64 = lambda t: t.double().cpu().numpy()  # noqa: E731
        dm = f64(now[0] - arm._base_mass)
        dh = f64(now[1] - arm._base_first_moment)
        dI = f64(now[2] - arm._base_inertia)
        for k in range(arm.n_dof):
            b = m.body(f"aif_payload_{k}").id
            m.body_sameframe[b] = 0  # compiled massless at the origin; its inertial frame moves now
            if dm[k] <= 0:
                m.body_mass[b], m.body_ipos[b], m.body_inertia[b] = 0.0, 0.0, 0.0
                m.body_iquat[b] = [1.0, 0.0, 0.0, 0.0]
                continue
            c = dh[k] / dm[k]
            S = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
            Ic = dI[k] - dm[k] * (S @ S.T)
            ev, V = np.linalg.eigh(0.5 * (Ic + Ic.T))
            if np.linalg.det(V) < 0:
                V[:, 0] = -V[:, 0]
            m.body_mass[b], m.body_ipos[b] = dm[k], c
            m.body_inertia[b] = np.clip(ev, 0.0, None)
            m.body_iquat[b] = _mat_to_quat(V)
        m.opt.gravity[:] = f64(now[3])
        mj.mj_setConst(m, mj.MjData(m))
        self._body_synced = tuple(t.clone() for t in now)

    def _flat(self, x: Tensor) -> np.ndarray:
        return x.detach().reshape(-1, x.shape[-1]).to(device="cpu", dtype=torch.float64).numpy()

    def _integrate(self, q: Tensor, qd: Tensor, tau: Tensor) -> tuple[Tensor, Tensor]:
        """One ``mj_step`` per arm from ``(q, qd)`` (*B, n) under ``tau`` (*B, n)."""
        self._sync_body()
        mj, m = self._mj, self.mj_model
        Q, QD, TAU = self._flat(q), self._flat(qd), self._flat(tau)
        Q1, QD1 = np.empty_like(Q), np.empty_like(QD)
        qa, va, aa = self._qadr, self._vadr, self._aadr
        for i, d in enumerate(self.mj_data):
            d.qpos[qa] = Q[i]
            d.qvel[va] = QD[i]
            d.ctrl[aa] = TAU[i]
            mj.mj_step(m, d)
            Q1[i] = d.qpos[qa]
            QD1[i] = d.qvel[va]
        as_t = lambda a: torch.as_tensor(a, device=self.device).to(self.dtype).reshape(q.shape)  # noqa: E731
        return as_t(Q1), as_t(QD1)

    def mujoco_dynamics(self, q, qd):
        """MuJoCo's mass matrix ``M(q)`` (N, n, n) (``mj_fullM``) and bias forces
        ``C(q, qd) qd + G(q)`` (N, n) (``qfrc_bias``; damping is not in it) at ``N`` states
        ``q, qd`` (N, n), float64 numpy, in the arm's joint order (for cross-checks)."""
        self._sync_body()
        mj, m = self._mj, self.mj_model
        Q, QD = np.atleast_2d(np.asarray(q, dtype=np.float64)), np.atleast_2d(np.asarray(qd, dtype=np.float64))
        d = mj.MjData(m)
        n = m.nv
        Ms, bias = np.zeros((len(Q), n, n)), np.zeros((len(Q), n))
        full = np.zeros((n, n))
        for i in range(len(Q)):
            d.qpos[self._qadr], d.qvel[self._vadr] = Q[i], QD[i]
            mj.mj_forward(m, d)
            try:
                mj.mj_fullM(m, d, full)          # MuJoCo >= 4: mj_fullM(m, d, dst)
            except TypeError:
                mj.mj_fullM(m, full, d.qM)       # MuJoCo 3: mj_fullM(m, dst, qM)
            Ms[i] = full[np.ix_(self._vadr, self._vadr)]
            bias[i] = d.qfrc_bias[self._vadr]
        return Ms, bias

    def render(self, q: Tensor, scene_option=None) -> np.ndarray:
        """Camera images (B, h, w, 3) uint8 of the arms at ``q`` (*B, n) (the MjData are posed
        there). ``scene_option``: a ``mujoco.MjvOption`` (e.g. ``geomgroup[LINK_GROUP] = 0``
        hides the arm)."""
        if self.renderer is None:
            raise ValueError("MujocoWorld.render: this world has no camera")
        mj, m = self._mj, self.mj_model
        Q = self._flat(q)
        r = self.renderer
        out = np.empty((len(self.mj_data), r.height, r.width, 3), dtype=np.uint8)
        for i, d in enumerate(self.mj_data):
            d.qpos[self._qadr] = Q[i]
            mj.mj_kinematics(m, d)
            mj.mj_camlight(m, d)
            r.update_scene(d, camera=self._cam_id, scene_option=scene_option)
            out[i] = r.render()
        return out

    def _sample_camera(self, q: Tensor, qd: Tensor) -> None:
        if self.camera is None or not self._ready:  # no camera, or still inside Simulator.__init__
            return
        # ground truth (evaluation only): the pinhole projection of the Arm's end-effector
        v_true, vd_true, _ = self.camera.ee_pixels_and_velocity(self.arm, q, qd)
        self._v_true, self._vd_true = v_true.detach(), vd_true.detach()
        # the observation: detections in the rendered image
        self.images = self.render(q)
        uv, area, found, box = detect_marker(self.images, self.min_marker_area, return_box=True)
        g = self.render_geometry
        lo, hi = g.to_camera(box[:, :2]), g.to_camera(box[:, 2:])
        # the blob must lie inside the camera's image (the render may be larger, see RenderGeometry)
        found = found & (lo >= 0).all(-1) & (hi[:, 0] <= g.W) & (hi[:, 1] <= g.H)
        pix = torch.as_tensor(g.to_camera(uv), device=self.device).to(self.dtype).reshape(self.batch_shape + (2,))
        found = torch.as_tensor(found, device=self.device).reshape(self.batch_shape)
        self.marker_area = area.reshape(self.batch_shape)
        period = self.camera_period * self.dt
        if self._steps == 0 or self._det_prev is None:
            prev_pix, prev_found = pix, torch.zeros_like(found)
        else:
            prev_pix, prev_found = self._det_prev
        vd = torch.where((found & prev_found)[..., None], (pix - prev_pix) / period, torch.zeros_like(pix))
        self._det_prev = (pix, found)
        self._cam_visible = found & prev_found
        self._v = self._noisy(pix, self.noise.v)
        self._vd = self._noisy(vd, self.noise.vd)

    @property
    def vd_window(self) -> float:
        """``vd`` is the difference of two detections one camera period apart:
        ``camera_period * dt`` seconds (``AgentConfig.vd_window``)."""
        return self.camera_period * self.dt

    def get_state(self) -> dict:
        """:meth:`Simulator.get_state` plus the last detection (``vd`` differences against it)."""
        s = super().get_state()
        if self._det_prev is not None:
            s["det_prev"] = (self._det_prev[0].clone(), self._det_prev[1].clone())
        return s

    def set_state(self, state: dict) -> None:
        super().set_state(state)
        prev = state.get("det_prev")
        self._det_prev = None if prev is None else (prev[0].to(self.dtype).clone(), prev[1].clone())


# ============================================================================ pictures
def draw_cross(image: np.ndarray, uv, rgb, half: int = 4) -> None:
    """Draw a ``+`` of half-size ``half`` px centred on render pixel ``uv`` (2,) into ``image``
    (h, w, 3) uint8, in place; parts outside the image are clipped."""
    h, w = image.shape[:2]
    if not np.all(np.isfinite(uv)):
        return
    c, r = int(math.floor(uv[0])), int(math.floor(uv[1]))
    if 0 <= r < h:
        image[r, max(0, c - half):max(0, min(w, c + half + 1))] = rgb
    if 0 <= c < w:
        image[max(0, r - half):max(0, min(h, r + half + 1)), c] = rgb


class CameraFrames:
    """Camera frames of one arm of a :class:`MujocoWorld`, annotated, for tensorboard and a GIF.

    Every ``period`` s of simulated time (at camera samples) :meth:`record` copies arm
    ``index``'s last rendered frame and draws the detection ``v`` (green ``+``; red when
    ``visible`` is False) and the agent's prediction ``g_v(mu)`` (cyan ``+``), both given in
    camera pixels. At most ``max_frames`` are kept (the first ones). :meth:`write_gif` writes them
    with Pillow (already installed with matplotlib). :meth:`state_dict` / :meth:`load_state_dict`
    carry the kept frames through a run's checkpoint, so that a resumed run's GIF is an
    uninterrupted run's.
    """

    GREEN, RED, CYAN = (0, 220, 0), (230, 30, 30), (0, 220, 230)

    def __init__(self, world: "MujocoWorld", period: float = 0.05, index: int = 0, max_frames: int = 200):
        if world.renderer is None:
            raise ValueError("CameraFrames: the world has no camera")
        self.world, self.index, self.max_frames = world, int(index), int(max_frames)
        self.every = max(world.camera_period, world.camera_period * round(period / (world.dt * world.camera_period)))
        self.frames: list = []

    def due(self, step: int) -> bool:
        """True at the steps :meth:`record` should be called (a camera sample every ``period``)."""
        return step % self.every == 0 and len(self.frames) < self.max_frames

    def record(self, obs, v_hat=None, writer=None, step: int = 0) -> np.ndarray:
        """Annotate and keep the current frame ((h, w, 3) uint8, returned); ``v_hat`` (*B, 2) or
        (2,) camera pixels; ``writer``: a tensorboard ``SummaryWriter`` (tag ``camera/frame``)."""
        w, i = self.world, self.index
        img = w.images[i].copy()
        g = w.render_geometry
        v = obs.v.detach().reshape(-1, 2)[i].cpu().numpy()
        seen = bool(obs.visible.reshape(-1)[i])
        draw_cross(img, g.to_render(v), self.GREEN if seen else self.RED)
        if v_hat is not None:
            vh = v_hat.detach().reshape(-1, 2)
            draw_cross(img, g.to_render(vh[min(i, vh.shape[0] - 1)].cpu().numpy()), self.CYAN)
        self.frames.append(img)
        if writer is not None:
            writer.add_image("camera/frame", img, step, dataformats="HWC")
        return img

    def state_dict(self) -> dict:
        """The kept frames, for a checkpoint (``torch.load(weights_only=True)`` loads it):
        ``{"shape": (3,) int64 tensor (h, w, 3), "frames": [1-D uint8 tensor, ...]}``, each frame
        zlib-compressed (lossless; the rendered scene is mostly flat colour: a 320 x 240 frame of
        230 KB takes a few KB)."""
        shape = self.frames[0].shape if self.frames else (self.world.renderer.height, self.world.renderer.width, 3)
        packed = [torch.from_numpy(np.frombuffer(zlib.compress(np.ascontiguousarray(f).tobytes(), 6),
                                                 dtype=np.uint8).copy()) for f in self.frames]
        return {"shape": torch.tensor(list(shape), dtype=torch.int64), "frames": packed}

    def load_state_dict(self, state: dict) -> None:
        """Replace the kept frames with those of :meth:`state_dict` (the same frame size)."""
        shape = tuple(int(x) for x in state["shape"])
        size = (self.world.renderer.height, self.world.renderer.width, 3)
        if state["frames"] and shape != size:
            raise ValueError(f"CameraFrames.load_state_dict: frames of {shape}, this world renders {size}")
        self.frames = [np.frombuffer(zlib.decompress(t.numpy().tobytes()), dtype=np.uint8).reshape(shape).copy()
                       for t in state["frames"]]

    def write_gif(self, path, fps: float | None = None) -> Optional[str]:
        """Write the kept frames as an animated GIF (real time by default); ``None`` if none."""
        if not self.frames:
            return None
        from PIL import Image
        fps = 1.0 / (self.every * self.world.dt) if fps is None else float(fps)
        ims = [Image.fromarray(f) for f in self.frames]
        ims[0].save(str(path), save_all=True, append_images=ims[1:], duration=max(20, round(1000.0 / fps)), loop=0)
        return str(path)
