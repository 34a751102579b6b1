"""Typed config schemas for every experiment (OmegaConf structured configs behind Hydra).

Each YAML file in ``configs/`` is merged over one of these dataclasses, so an unknown key or a
value of the wrong type fails while the config is composed; each dataclass's ``check(prefix)``
then tests ranges and cross-field rules and raises :class:`~torch_aif.experiments.config.ConfigError`
with the key's full path, e.g. ``agent.precisions.q: must be > 0, got -1.0``.

Layout (one group per sub-tree, see ``configs/``)::

    <experiment>.yaml          name, out_dir, seed, dtype, ... and a defaults list:
      robot:  robot/*.yaml     RobotConfig     URDF, end-effector link, gravity, payload, camera
      sim:    sim/*.yaml       SimConfig       dt, integrator, sensor noise per modality, camera rate
      g_v:    g_v/*.yaml       PredictorConfig angles -> pixels  (kind mlp | gp | lwpr | projective | analytic)
      h:      h/*.yaml         PredictorConfig (a, q, qd) -> qdd (kind mlp | gp | lwpr | inertial | analytic)
      agent:  agent/*.yaml     torch_aif.inference.AgentConfig (precisions, rates, goal form)
      learn:                   LearnSettings   exploration + streaming + continual learning
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

from .config import ConfigError

PREDICTOR_KINDS = ("mlp", "gp", "lwpr", "inertial", "projective", "analytic")
INTEGRATORS = ("rk4", "semi_implicit_euler")
DTYPES = ("float32", "float64")


# ---------------------------------------------------------------------------- range helpers
def _num(prefix: str, name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{prefix}{name}: must be a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise ConfigError(f"{prefix}{name}: must be finite, got {v!r}")
    return float(v)


def gt0(prefix: str, name: str, v: Any) -> None:
    if _num(prefix, name, v) <= 0:
        raise ConfigError(f"{prefix}{name}: must be > 0, got {v!r}")


def ge0(prefix: str, name: str, v: Any) -> None:
    if _num(prefix, name, v) < 0:
        raise ConfigError(f"{prefix}{name}: must be >= 0, got {v!r}")


def ge(prefix: str, name: str, v: Any, lo: float) -> None:
    if _num(prefix, name, v) < lo:
        raise ConfigError(f"{prefix}{name}: must be >= {lo}, got {v!r}")


def one_of(prefix: str, name: str, v: Any, choices) -> None:
    if v not in choices:
        raise ConfigError(f"{prefix}{name}: must be one of {', '.join(map(str, choices))}, got {v!r}")


def length(prefix: str, name: str, v, n: int) -> None:
    if v is not None and len(v) != n:
        raise ConfigError(f"{prefix}{name}: must have {n} values, got {len(v)} ({list(v)})")


def check_device(prefix: str, device: str) -> None:
    """``cpu`` or ``cuda[:k]`` of a CUDA device this torch can use (one line otherwise)."""
    import re
    if device == "cpu":
        return
    m = re.fullmatch(r"cuda(?::(\d+))?", str(device))
    if m is None:
        raise ConfigError(f"{prefix}device: must be cpu or cuda[:k], got {device!r}")
    import torch
    if not torch.cuda.is_available():
        raise ConfigError(f"{prefix}device: {device!r} asked for, but this torch ({torch.__version__}) "
                          "sees no CUDA device; use device=cpu")
    k = int(m.group(1) or 0)
    if k >= torch.cuda.device_count():
        raise ConfigError(f"{prefix}device: {device!r} asked for, but only {torch.cuda.device_count()} "
                          "CUDA device(s) are visible")


def check_kwargs(prefix: str, fn, kwargs: Dict[str, Any], skip=()) -> None:
    """Options that are passed as ``fn(**kwargs)``: every name must be a parameter of ``fn``.

    This keeps the option lists in one place (the constructor) instead of a copy here that would
    go stale; values are checked by the constructor itself when the object is built.
    """
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):  # builtins without a signature: nothing to check
        return
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    names = [n for n in params if n not in skip and n != "self"]
    for k in kwargs:
        if k not in names:
            raise ConfigError(f"{prefix}{k}: unknown option for {getattr(fn, '__qualname__', fn)} "
                              f"(known: {', '.join(names)})")


# ---------------------------------------------------------------------------- the body
@dataclass
class PayloadConfig:
    """An extra point mass at the end-effector (``Arm.add_payload``)."""
    mass: float = 0.0                        # kg, 0 = no payload
    com_offset: Optional[List[float]] = None  # (3,) offset in the end-effector frame, m

    def check(self, prefix: str) -> None:
        ge0(prefix, "mass", self.mass)
        length(prefix, "com_offset", self.com_offset, 3)


CAMERA_MODES = ("default", "frame", "pose", "auto")


@dataclass
class CameraConfig:
    """The camera: where it is (``mode``) and its intrinsics. ``mode: null`` is inferred from the
    keys set: ``frame`` -> frame, ``xyz`` (``rpy`` / ``look_at`` / ``parent``) -> pose, none -> default.

    * ``default``: the URDF link ``camera_optical_frame`` when the arm has one (the camera of
      ``DEFAULT_URDF``, ``torch_aif.robot.default_camera``), else ``auto``.
    * ``frame``: the URDF link ``frame`` is the camera (its axes OpenCV: z forward, x right, y down).
    * ``pose``: on link ``parent`` (null = the root link, i.e. the world) at ``xyz``, turned by
      ``rpy`` (URDF convention ``Rz(yaw) Ry(pitch) Rx(roll)``) or looking at the point
      ``look_at`` with ``up`` up in the image; ``xyz``, ``look_at``, ``up`` in the parent's frame.
      A moving parent carries the camera: ``T_world_cam(q) = T_world_parent(q) @ T_parent_cam``.
    * ``auto``: ``torch_aif.robot.auto_camera``: a fixed camera that frames the whole sampled
      end-effector workspace (``samples`` FK samples) in ``fill`` of the image.

    Intrinsics: ``width`` x ``height`` (640x480); ``fx`` null = 500 (frame, pose) or ``width``
    (auto: a 53 deg horizontal field of view); ``fy`` null = ``fx``; ``cx, cy`` null = the image
    centre (auto always uses the centre).
    """
    mode: Optional[str] = None               # default | frame | pose | auto; null = inferred
    frame: Optional[str] = None              # frame mode: the URDF link that is the camera
    parent: Optional[str] = None             # pose mode: the link carrying the camera; null = root
    xyz: Optional[List[float]] = None        # pose mode: camera position in the parent frame, m
    rpy: Optional[List[float]] = None        # pose mode: orientation (URDF rpy), or ...
    look_at: Optional[List[float]] = None    # ... the point the optical axis goes through
    up: List[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])  # with look_at: image up
    fill: float = 0.8                        # auto: fraction of the image the workspace fills
    samples: int = 2048                      # auto: joint configurations sampled
    fx: Optional[float] = None
    fy: Optional[float] = None
    cx: Optional[float] = None
    cy: Optional[float] = None
    width: int = 640
    height: int = 480

    _POSE_KEYS = ("xyz", "rpy", "look_at", "parent")

    def resolved_mode(self) -> str:
        """``mode``, or the one the keys set imply (``default`` still depends on the arm)."""
        if self.mode is not None:
            return self.mode
        if self.frame is not None:
            return "frame"
        if any(getattr(self, k) is not None for k in self._POSE_KEYS):
            return "pose"
        return "default"

    def check(self, prefix: str) -> None:
        if self.mode is not None:
            one_of(prefix, "mode", self.mode, CAMERA_MODES)
        for k in ("xyz", "rpy", "look_at", "up"):
            v = getattr(self, k)
            length(prefix, k, v, 3)
            for x in v or ():
                _num(prefix, k, x)
        for k in ("fx", "fy"):
            if getattr(self, k) is not None:
                gt0(prefix, k, getattr(self, k))
        for k in ("cx", "cy"):
            if getattr(self, k) is not None:
                _num(prefix, k, getattr(self, k))
        gt0(prefix, "width", self.width)
        gt0(prefix, "height", self.height)
        f = _num(prefix, "fill", self.fill)
        if not 0.0 < f <= 1.0:
            raise ConfigError(f"{prefix}fill: must be in (0, 1], got {self.fill!r}")
        ge(prefix, "samples", self.samples, 16)
        pose_set = [k for k in self._POSE_KEYS if getattr(self, k) is not None]
        mode = self.resolved_mode()
        if mode in ("default", "auto"):
            for k in ["frame"] + pose_set:
                if getattr(self, k) is not None:
                    raise ConfigError(f"{prefix}{k}: not used with mode={mode}; drop it or choose "
                                      "mode=frame (frame) / mode=pose (xyz with rpy or look_at)")
            return
        if self.frame is not None and pose_set:
            raise ConfigError(f"{prefix}{pose_set[0]}: give frame (the camera is that URDF link) or "
                              "parent/xyz/rpy/look_at (a camera placed on a link), not both")
        if mode == "frame":
            if self.frame is None:
                raise ConfigError(f"{prefix}frame: mode=frame needs frame (a URDF link)")
            return
        # pose
        if self.rpy is not None and self.look_at is not None:
            raise ConfigError(f"{prefix}rpy: give rpy or look_at, not both")
        if self.xyz is None:
            raise ConfigError(f"{prefix}xyz: the camera position is needed in pose mode "
                              f"(with rpy or look_at{', given ' + ', '.join(pose_set) if pose_set else ''})")
        if self.rpy is None and self.look_at is None:
            raise ConfigError(f"{prefix}rpy: give rpy or look_at with xyz (the camera orientation)")
        if self.look_at is not None:
            d = [float(a) - float(b) for a, b in zip(self.look_at, self.xyz)]
            dn = math.sqrt(sum(x * x for x in d))
            if dn <= 1e-12 * max(1.0, math.sqrt(sum(float(x) ** 2 for x in self.xyz))):
                raise ConfigError(f"{prefix}look_at: equals the eye {prefix}xyz ({list(self.xyz)}); "
                                  "the viewing direction is undefined")
            u = [float(x) for x in self.up]
            un = math.sqrt(sum(x * x for x in u))
            cross = [d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2], d[0] * u[1] - d[1] * u[0]]
            if un == 0 or math.sqrt(sum(x * x for x in cross)) <= 1e-9 * dn * un:
                raise ConfigError(f"{prefix}up: {list(self.up)} is parallel to the viewing direction "
                                  f"look_at - xyz ({d}) or zero; choose another up")


@dataclass
class RobotConfig:
    """The body. ``urdf``: a URDF file, or the name of a robot of ``torch_aif.robot.zoo``
    (``panda``, ``ur5``, ...; from the ``example-robot-data`` package), null = ``DEFAULT_URDF``.
    For a zoo robot, ``ee_link: null`` and an empty ``locked_joints`` take the zoo entry's."""
    urdf: Optional[str] = None               # file path | zoo name | null = torch_aif.robot.DEFAULT_URDF
    ee_link: Optional[str] = None            # null = the zoo entry's, else the URDF default (Arm.from_urdf)
    locked_joints: Dict[str, float] = field(default_factory=dict)  # joint -> fixed position (rad or m)
    gravity: List[float] = field(default_factory=lambda: [0.0, 0.0, -9.81])
    payload: PayloadConfig = field(default_factory=PayloadConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def resolve(self, prefix: str = "robot."):
        """``(urdf path, ee_link, locked_joints)`` for ``Arm.from_urdf``; ConfigError naming
        ``<prefix>urdf`` for a missing file or an unknown robot name."""
        if self.urdf is None:
            from torch_aif.robot import DEFAULT_URDF
            return DEFAULT_URDF, self.ee_link, dict(self.locked_joints)
        p = Path(str(self.urdf)).expanduser()
        if p.is_file():
            return str(p), self.ee_link, dict(self.locked_joints)
        name = str(self.urdf)
        if "/" in name or "\\" in name or p.suffix.lower() in (".urdf", ".xml") or name.startswith("~"):
            raise ConfigError(f"{prefix}urdf: file not found: {self.urdf}")
        from torch_aif.robot import zoo
        try:
            path = zoo.zoo_urdf(name)
        except zoo.ZooError as e:
            raise ConfigError(f"{prefix}urdf: no file {name!r} here, and {str(e).splitlines()[0]}") from None
        entry = zoo.ZOO[name]
        ee = self.ee_link if self.ee_link is not None else entry.ee_link
        locked = dict(self.locked_joints) if self.locked_joints else dict(entry.locked_joints)
        return path, ee, locked

    def check(self, prefix: str) -> None:
        if self.urdf is not None:
            self.resolve(prefix)
        length(prefix, "gravity", self.gravity, 3)
        for k, v in self.locked_joints.items():
            _num(prefix, f"locked_joints.{k}", v)


# ---------------------------------------------------------------------------- the world
@dataclass
class NoiseConfig:
    """Standard deviation of the Gaussian sensor noise per modality (rad, rad/s, px, px/s), and
    glitches: with probability ``glitch_rate`` per element and sample a reading is multiplied by
    ``glitch_scale`` (``torch_aif.sim.SensorNoise``)."""
    q: float = 0.0
    qd: float = 0.0
    v: float = 0.0
    vd: float = 0.0
    glitch_rate: float = 0.0
    glitch_scale: float = 1e3

    def check(self, prefix: str) -> None:
        for k in ("q", "qd", "v", "vd", "glitch_rate", "glitch_scale"):
            ge0(prefix, k, getattr(self, k))
        if self.glitch_rate > 1:
            raise ConfigError(f"{prefix}glitch_rate: must be in [0, 1], got {self.glitch_rate}")


@dataclass
class MujocoSimConfig:
    """The MuJoCo world's own settings (``torch_aif.sim.MujocoWorld``; used when ``engine=mujoco``)."""
    render_scale: float = 0.5                # render at this fraction of the camera's width x height
    marker_radius: float = 0.02              # m: the magenta sphere at the end-effector
    link_radius: float = 0.01                # m: the capsule skeleton (< marker_radius)
    min_marker_area: float = 3.0             # render pixels the detector needs

    def check(self, prefix: str) -> None:
        gt0(prefix, "render_scale", self.render_scale)
        if self.render_scale > 4:
            raise ConfigError(f"{prefix}render_scale: must be <= 4, got {self.render_scale!r}")
        gt0(prefix, "marker_radius", self.marker_radius)
        gt0(prefix, "link_radius", self.link_radius)
        if self.link_radius >= self.marker_radius:
            raise ConfigError(f"{prefix}link_radius: must be < marker_radius ({self.marker_radius}), "
                              f"got {self.link_radius!r}")
        gt0(prefix, "min_marker_area", self.min_marker_area)


SIM_ENGINES = ("builtin", "mujoco")
JOINT_LIMITS = {"builtin": ("clamp", "none"), "mujoco": ("clamp", "none", "mujoco")}


@dataclass
class SimConfig:
    engine: str = "builtin"                  # builtin (torch_aif.sim.Simulator) | mujoco (MujocoWorld)
    dt: float = 1e-3
    integrator: str = "rk4"
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    camera_period: int = 1                   # camera sample every k steps
    joint_limits: str = "clamp"              # clamp | none; engine=mujoco also: mujoco (its soft limits)
    seed: Optional[int] = None               # null = the run's seed
    mujoco: MujocoSimConfig = field(default_factory=MujocoSimConfig)

    def check(self, prefix: str) -> None:
        one_of(prefix, "engine", self.engine, SIM_ENGINES)
        gt0(prefix, "dt", self.dt)
        one_of(prefix, "integrator", self.integrator, INTEGRATORS)
        ge(prefix, "camera_period", self.camera_period, 1)
        one_of(prefix, "joint_limits", self.joint_limits, JOINT_LIMITS[self.engine])
        if self.engine == "mujoco":
            self.mujoco.check(f"{prefix}mujoco.")


@dataclass
class OscillatorConfig:
    """Keyword arguments of ``torch_aif.sim.MatsuokaOscillator`` (beside n_joints, batch_shape, dt, seed).

    ``scaled`` (default): start from ``torch_aif.sim.scaled_exploration(arm, **rule)``, the options
    sized from the body (joint ranges, effort limits, mass matrix and gravity torques; ``rule``:
    that function's keyword arguments, e.g. ``max_speed``), and overlay ``options``;
    ``scaled: false``: ``options`` alone (empty = the oscillator's own defaults; ``rule`` unused).
    """
    scaled: bool = True
    options: Dict[str, Any] = field(default_factory=dict)
    rule: Dict[str, Any] = field(default_factory=dict)
    seed_offset: int = 0                     # oscillator seed = run seed + seed_offset

    def check(self, prefix: str) -> None:
        try:
            from torch_aif.sim import MatsuokaOscillator, scaled_exploration
        except ImportError:  # sim not built yet: nothing to check against
            return
        check_kwargs(prefix + "options.", MatsuokaOscillator.__init__, self.options,
                     skip=("n_joints", "batch_shape", "dt", "seed"))
        check_kwargs(prefix + "rule.", scaled_exploration, self.rule, skip=("arm", "seed"))


# ---------------------------------------------------------------------------- learners
@dataclass
class PredictorConfig:
    """One generative model: ``kind`` in mlp | gp | lwpr | inertial (``h`` only) | projective
    (``g_v`` only) | analytic, ``options`` for its
    constructor, ``gate`` for its outlier gate (``torch_aif.learners.gate.OutlierGate`` options:
    ``sigma``, ``hard``, ``open_rate``, ``horizon``, ``capacity``, ``min_rows``, ``enabled``;
    empty = the defaults)."""
    kind: str = "mlp"
    options: Dict[str, Any] = field(default_factory=dict)
    gate: Dict[str, Any] = field(default_factory=dict)

    def check(self, prefix: str) -> None:
        one_of(prefix, "kind", self.kind, PREDICTOR_KINDS)
        if self.kind == "analytic":
            if self.options or self.gate:
                raise ConfigError(f"{prefix}options: the analytic model takes no options and no "
                                  f"gate, got {sorted(self.options) + sorted(self.gate)}")
            return
        from torch_aif.learners.gate import OutlierGate
        check_kwargs(prefix + "gate.", OutlierGate.__init__, self.gate, skip=("num_features", "num_outputs"))
        if self.kind in ROBOT_KINDS:
            cls = robot_predictor(self.kind, prefix.rstrip(".").split(".")[-1], prefix)
            check_kwargs(prefix + "options.", cls.__init__, self.options, skip=("arm",))
            return
        cls = predictor_class(self.kind)
        if cls is not None:
            check_kwargs(prefix + "options.", cls.__init__, self.options,
                         skip=("in_features", "out_features"))
        if self.kind == "mlp":
            check_mlp_training(prefix + "options.", self.options)


def check_mlp_training(prefix: str, o: Dict[str, Any]) -> None:
    """The mlp's training-budget options (``MLPPredictor``): ``steps_per_update`` null (the
    replay-ratio rule) or an int >= 1, ``replay_ratio`` > 0, ``max_grad_norm`` >= 0 (0 = off),
    ``structure`` plain | rigid_body."""
    if o.get("steps_per_update") is not None:
        ge(prefix, "steps_per_update", o["steps_per_update"], 1)
    if "replay_ratio" in o:
        gt0(prefix, "replay_ratio", o["replay_ratio"])
    if "max_grad_norm" in o:
        ge0(prefix, "max_grad_norm", o["max_grad_norm"])
    if "structure" in o:   # plain | rigid_body (h only: checked when the model is built)
        from torch_aif.learners.mlp import STRUCTURES
        one_of(prefix, "structure", o["structure"], STRUCTURES)


#: learners that need the robot's kinematics: kind -> (the model they learn, module.class, what they learn)
ROBOT_KINDS = {
    "inertial": ("h", "torch_aif.learners.inertial.InertialPredictor",
                 "the inertial parameters of the URDF's bodies, by least squares on the torques"),
    "projective": ("g_v", "torch_aif.learners.projective.ProjectivePredictor",
                   "the camera's projection of the URDF's forward kinematics"),
}


def robot_predictor(kind: str, which: str, prefix: str):
    """The class of a learner in :data:`ROBOT_KINDS` (built with the arm as first argument), or a
    ConfigError (``<prefix>kind: ...``) when it does not model ``which`` (``g_v`` or ``h``)."""
    import importlib
    target, path, what = ROBOT_KINDS[kind]
    if which != target:
        raise ConfigError(f"{prefix}kind: {kind!r} models {target} only ({what}); choose mlp, gp, lwpr or analytic here")
    module, name = path.rsplit(".", 1)
    return getattr(importlib.import_module(module), name)


def predictor_class(kind: str):
    """The class ``make_predictor(kind, ...)`` builds (None if that learner is not importable)."""
    try:
        from torch_aif.learners import predictor_class as cls_of
        return cls_of(kind)
    except (ImportError, ValueError):
        return None


@dataclass
class LearnSettings:
    """Exploration with the oscillator, streamed to the learners, learned continually.

    The bounded replay memory belongs to the learner (``h.options.buffer_capacity`` /
    ``buffer_policy`` for mlp; the gp's support set and lwpr's receptive fields are bounded too).
    """
    duration: float = 60.0                   # s simulated
    batch: int = 8                           # arms explored in parallel
    sample_period: float = 0.01              # s between streamed samples (per arm)
    update_period: float = 0.05              # s between learner updates
    # auto: smoothed if sim.noise.qd > 0 else finite_difference | finite_difference (central
    # difference) | smoothed (local fit over qdd_window s, learners.smoothing) | true (simulator's)
    qdd_target: str = "auto"
    qdd_window: float = 0.05                 # smoothed: s of the local fit (learners.smoothing)
    eval_period: float = 5.0                 # s between held-out evaluations
    heldout_duration: float = 10.0           # s of held-out trajectory (other seed)
    heldout_seed_offset: int = 1000
    oscillator: OscillatorConfig = field(default_factory=OscillatorConfig)

    def check(self, prefix: str) -> None:
        gt0(prefix, "duration", self.duration)
        ge(prefix, "batch", self.batch, 1)
        for k in ("sample_period", "update_period", "eval_period", "heldout_duration"):
            gt0(prefix, k, getattr(self, k))
        one_of(prefix, "qdd_target", self.qdd_target, ("auto", "finite_difference", "smoothed", "true"))
        gt0(prefix, "qdd_window", self.qdd_window)


# ---------------------------------------------------------------------------- agent
# The agent section is the inference package's own AgentConfig (a plain dataclass, so OmegaConf
# types every field); its check(prefix) does the range checks. agent.dt follows sim.dt by an
# interpolation in configs/agent/*.yaml.
from torch_aif.inference import AgentConfig  # noqa: E402


# ---------------------------------------------------------------------------- experiments
#: how the agent step runs: the readable ActiveInferenceAgent, or FastAgent with that backend
AGENT_BACKENDS = ("eager", "inductor", "dynamo", "auto")


@dataclass
class RunConfig:
    """What every run has: where it writes, its seed, numerics and the models it is built from."""
    name: str = "default"                    # run directory: <out_dir>/<experiment>/<name>
    out_dir: str = "runs"
    seed: int = 0
    dtype: str = "float64"
    device: str = "cpu"
    threads: int = 0                         # torch.set_num_threads in the script; 0 = torch default
    agent_backend: str = "eager"             # eager | inductor | dynamo: FastAgent (same numbers) for the agent step; auto: inductor for mlp/gp models (build.resolve_agent_backend)
    scale_to_body: bool = True               # size agent precisions/gains to the body (experiments/scaling.py)
    resume: bool = True                      # continue from <run dir>/checkpoint.pt when present
    checkpoint_period: float = 10.0          # s simulated between checkpoints
    log_period: float = 0.01                 # s simulated between tensorboard scalar points
    progress: bool = True                    # tqdm progress bar
    tensorboard: bool = True
    figures: bool = True
    robot: RobotConfig = field(default_factory=RobotConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    g_v: PredictorConfig = field(default_factory=PredictorConfig)
    h: PredictorConfig = field(default_factory=PredictorConfig)

    def check(self, prefix: str) -> None:
        if not self.name or "/" in self.name or self.name in (".", ".."):
            raise ConfigError(f"{prefix}name: must be a non-empty directory name, got {self.name!r}")
        one_of(prefix, "dtype", self.dtype, DTYPES)
        ge(prefix, "threads", self.threads, 0)
        one_of(prefix, "agent_backend", self.agent_backend, AGENT_BACKENDS)
        if self.agent_backend == "inductor":
            for which in ("g_v", "h"):
                kind = getattr(self, which).kind
                if kind == "lwpr":
                    raise ConfigError(
                        f"{prefix}agent_backend: 'inductor' cannot trace {which}.kind={kind} "
                        f"(it branches on tensor values); use agent_backend=dynamo or eager")
        gt0(prefix, "checkpoint_period", self.checkpoint_period)
        gt0(prefix, "log_period", self.log_period)
        check_device(prefix, self.device)


@dataclass
class LearnConfig(RunConfig):
    learn: LearnSettings = field(default_factory=LearnSettings)

    def check(self, prefix: str) -> None:
        super().check(prefix)
        if self.g_v.kind == "analytic" and self.h.kind == "analytic":
            raise ConfigError(f"{prefix}h.kind: nothing to learn, g_v and h are both analytic")


def check_pretrained(prefix: str, pretrained: str) -> None:
    """``pretrained``: a ``learn`` run's directory or its ``checkpoint.pt``; empty = learn the
    models first in the same run with the ``learn`` settings. Analytic models ignore it."""
    if pretrained:
        p = Path(pretrained).expanduser()
        if p.is_dir():
            p = p / "checkpoint.pt"
        if not p.is_file():
            raise ConfigError(f"{prefix}pretrained: no learn checkpoint at {pretrained}")


@dataclass
class PerceiveConfig(RunConfig):
    """Paper Fig. 4: perception without action while the oscillator drives the arm."""
    duration: float = 2.0                    # s simulated
    batch: int = 4                           # arms (each its own oscillator seed)
    mu0_offset: float = 0.5                  # rad, initial belief error
    settle: float = 1.0                      # s: RMSEs are measured after this time
    stop_window: float = 0.1                 # s: free_* metrics skip arms that touched a joint stop this recently
    agent: AgentConfig = field(default_factory=AgentConfig)
    pretrained: str = ""                     # a learn run dir / checkpoint; "" = learn first
    learn: LearnSettings = field(default_factory=LearnSettings)
    oscillator: OscillatorConfig = field(default_factory=lambda: OscillatorConfig(seed_offset=500))

    def check(self, prefix: str) -> None:
        super().check(prefix)
        check_pretrained(prefix, self.pretrained)
        gt0(prefix, "duration", self.duration)
        ge(prefix, "batch", self.batch, 1)
        ge0(prefix, "settle", self.settle)
        ge0(prefix, "stop_window", self.stop_window)
        if self.settle >= self.duration:
            raise ConfigError(f"{prefix}settle: must be < duration ({self.duration}), got {self.settle}")


@dataclass
class GoalConfig:
    """A joint goal ``q`` (one value per joint), an image goal ``v`` (2 px), and/or ``n_random`` random
    reachable goals of ``kind`` (joint: ``q`` first, then the random ones; image: random replace ``v``).

    Random joint goals are drawn inside the joint limits shrunk by ``max(margin, margin_fraction *
    range)`` per joint; random image goals are the images of such joint configurations, so every
    goal is reachable. A joint goal without ``q`` is the robot's home goal (``reach.home_goal``:
    the home posture plus ``+-0.1`` rad alternating over the joints, inside the shrunk limits; the
    paper's ``[0.1, -0.1]`` on the default arm); an image goal without ``v`` and ``n_random = 0``
    is the home goal's image."""
    kind: str = "joint"                      # joint | image
    q: Optional[List[float]] = None          # null = the home goal
    v: Optional[List[float]] = None          # null = the home goal's image (when n_random = 0)
    n_random: int = 0                        # > 0: that many random goals instead of q / v
    margin: float = 0.0                      # rad inside the joint limits for random goals ...
    margin_fraction: float = 0.1             # ... or this fraction of each joint's range, the larger
    tolerance: Optional[float] = None        # success radius; null = 0.01 rad / 2 px

    def check(self, prefix: str) -> None:
        one_of(prefix, "kind", self.kind, ("joint", "image"))
        ge(prefix, "n_random", self.n_random, 0)
        ge0(prefix, "margin", self.margin)
        ge0(prefix, "margin_fraction", self.margin_fraction)
        if self.margin_fraction >= 0.5:
            raise ConfigError(f"{prefix}margin_fraction: must be < 0.5 (of each joint's range), "
                              f"got {self.margin_fraction}")
        if self.tolerance is not None:
            gt0(prefix, "tolerance", self.tolerance)
        if self.kind == "joint" and self.v is not None:
            raise ConfigError(f"{prefix}v: set for a joint goal (goal.kind=joint); use goal.kind=image or drop it")
        if self.kind == "image" and self.q is not None:
            raise ConfigError(f"{prefix}q: set for an image goal (goal.kind=image); use goal.kind=joint or drop it")
        if self.kind == "image" and self.n_random and self.v is not None:
            raise ConfigError(f"{prefix}v: random image goals (n_random > 0) replace v; drop one of them")
        length(prefix, "v", self.v, 2)
        if self.q is not None and len(self.q) == 0:
            raise ConfigError(f"{prefix}q: must not be empty")

    def check_robot(self, prefix: str, n_dof: int) -> None:
        """Shape checks that need the robot (called once the URDF is loaded, before any work)."""
        if self.q is not None and len(self.q) != n_dof:
            raise ConfigError(f"{prefix}q: must have {n_dof} values (one per joint), got {len(self.q)} ({list(self.q)})")


@dataclass
class OnlineLearning:
    """Learning while acting (adapt, reach with ``learn_online``): ``h`` is updated from the
    agent's own stream (``learn.OnlineH``)."""
    sample_period: float = 0.01
    update_period: float = 0.05
    recent_window: float = 2.0               # s of recent samples the h error is measured on
    # how a sample's qdd is made from the sensed stream (learn.OnlineH): smoothed = slope of a
    # line fitted to the sensed velocity over qdd_window s (learners.smoothing.WindowedAcceleration;
    # target noise / velocity noise = 1 / (dt sqrt(S)), 9.5 /s at 50 ms and 1 kHz), or
    # finite_difference = central difference (noise x 1 / (sqrt(2) dt) = 707 /s at 1 kHz);
    # auto = smoothed when sim.noise.qd > 0, else finite_difference
    qdd_target: str = "auto"
    qdd_window: float = 0.05
    # smoothed targets: a window holding a glitching q/qd reading (Hampel identifier) is dropped
    # (drop, what WindowedAcceleration and OnlineH do unless told) or the reading is replaced by
    # the window's median (replace, the default here): with 0.1 % glitches, dropping threw away
    # ~19 % of h's online samples and cost goals (results/noisy_online_g_v/: 56/66 -> 60/66, 61/66
    # on the same noise draws without the glitches)
    qdd_glitch: str = "replace"
    # while acting, optionally override the learner's own mix of new vs replayed samples and
    # its optimiser steps per update and its learning rate (mlp: MLPPredictor.new_fraction /
    # steps_per_update / lr, the last also lowering lr_min to it)
    new_fraction: Optional[float] = None
    steps_per_update: Optional[int] = None
    lr: Optional[float] = None
    # mlp only: the served weights are a running average of the trained ones with this time
    # constant (s; MLPPredictor.average = exp(-update_period / average_tau)); 0 = off
    average_tau: float = 0.0
    # g_v keeps learning too, from the sensed (q, v) pairs of the same stream, with the same knobs
    # (new_fraction, steps_per_update, lr); reach's default is on (configs/reach.yaml)
    learn_g_v: bool = False
    # mlp only: > 0 switches h to readout adaptation (MLPPredictor.enable_readout_adaptation):
    # hidden layers frozen, the last layer refit by ridge regression on the newest
    # readout_window seconds of samples, towards the readout it had before (weight readout_ridge)
    readout_window: float = 0.0
    readout_ridge: float = 1.0
    # change detection (learners.change.ChangeDetector): a change of the body is declared when
    # the mean prequential h error over the last change_window s exceeds change_factor x its mean
    # over the earlier updates (at least change_min_baseline s of them); h then forgets its
    # stored samples (mlp: the replay buffer); nothing is tested for change_holdoff s after.
    # change_factor: 0 = off.
    change_factor: float = 0.0
    change_window: float = 0.5
    change_min_baseline: float = 3.0
    change_holdoff: float = 5.0
    # mean | median of the window's and the baseline's update errors (ChangeDetector.statistic):
    # a median does not read a burst of one or two updates (a move's first samples) as a change,
    # but at the same change_factor it false-alarms more (results/sweep/adapt_seeds_median/)
    change_statistic: str = "mean"

    def check(self, prefix: str) -> None:
        for k in ("sample_period", "update_period", "recent_window", "readout_ridge",
                  "change_window", "change_min_baseline", "change_holdoff"):
            gt0(prefix, k, getattr(self, k))
        ge0(prefix, "readout_window", self.readout_window)
        one_of(prefix, "qdd_target", self.qdd_target, ("auto", "smoothed", "finite_difference"))
        one_of(prefix, "qdd_glitch", self.qdd_glitch, ("drop", "replace"))
        one_of(prefix, "change_statistic", self.change_statistic, ("mean", "median"))
        gt0(prefix, "qdd_window", self.qdd_window)
        if self.change_factor != 0 and not self.change_factor > 1:
            raise ConfigError(f"{prefix}change_factor: must be 0 (off) or > 1, got {self.change_factor}")
        if self.new_fraction is not None and not 0.0 <= self.new_fraction <= 1.0:
            raise ConfigError(f"{prefix}new_fraction: must be in [0, 1], got {self.new_fraction}")
        if self.steps_per_update is not None:
            ge(prefix, "steps_per_update", self.steps_per_update, 1)
        if self.lr is not None:
            gt0(prefix, "lr", self.lr)
        ge0(prefix, "average_tau", self.average_tau)


def check_readout(prefix: str, online: OnlineLearning, h_kind: str) -> None:
    """Readout adaptation is a mode of the mlp learner only."""
    if online.readout_window > 0 and h_kind != "mlp":
        raise ConfigError(f"{prefix}online.readout_window: readout adaptation needs h.kind=mlp, "
                          f"got h.kind={h_kind!r} (set it to 0)")


@dataclass
class ReachConfig(RunConfig):
    """Paper Fig. 6: active inference reaching a joint or image goal."""
    duration: float = 5.0
    goal: GoalConfig = field(default_factory=GoalConfig)
    q0: Optional[List[float]] = None         # start configuration; null = the home posture (reach.home_posture)
    learn_online: bool = False               # keep learning h from the agent's own stream
    online: OnlineLearning = field(default_factory=OnlineLearning)
    agent: AgentConfig = field(default_factory=AgentConfig)
    pretrained: str = ""                     # a learn run dir / checkpoint; "" = learn first
    learn: LearnSettings = field(default_factory=LearnSettings)

    def check(self, prefix: str) -> None:
        super().check(prefix)
        check_pretrained(prefix, self.pretrained)
        gt0(prefix, "duration", self.duration)
        if self.learn_online:
            check_readout(prefix, self.online, self.h.kind)


@dataclass
class AdaptConfig(RunConfig):
    """A payload is attached mid-run; the agent keeps learning ``h`` online and keeps reaching."""
    duration: float = 40.0
    attach_at: float = 10.0                  # s: payload attached
    payload: PayloadConfig = field(default_factory=lambda: PayloadConfig(mass=0.5))
    goal_period: float = 2.5                 # s per random joint goal
    goal_margin: float = 0.3                 # rad inside the joint limits for the random goals ...
    goal_margin_fraction: float = 0.1        # ... or this fraction of each joint's range, the larger
    tolerance: float = 0.01
    recovery_factor: float = 1.5
    agent: AgentConfig = field(default_factory=AgentConfig)
    pretrained: str = ""                     # a learn run dir / checkpoint; "" = learn first
    learn: LearnSettings = field(default_factory=LearnSettings)
    online: OnlineLearning = field(default_factory=OnlineLearning)

    def check(self, prefix: str) -> None:
        super().check(prefix)
        check_pretrained(prefix, self.pretrained)
        gt0(prefix, "duration", self.duration)
        gt0(prefix, "goal_period", self.goal_period)
        gt0(prefix, "tolerance", self.tolerance)
        ge(prefix, "recovery_factor", self.recovery_factor, 1.0)
        ge0(prefix, "goal_margin", self.goal_margin)
        if not 0 <= self.goal_margin_fraction < 0.5:
            raise ConfigError(f"{prefix}goal_margin_fraction: must be in [0, 0.5), got {self.goal_margin_fraction}")
        if not 0 < self.attach_at < self.duration:
            raise ConfigError(f"{prefix}attach_at: must be in (0, duration={self.duration}), got {self.attach_at}")
        if self.payload.mass <= 0:
            raise ConfigError(f"{prefix}payload.mass: must be > 0 for adapt, got {self.payload.mass}")
        if self.h.kind == "analytic":
            raise ConfigError(f"{prefix}h.kind: adapt learns h online, it cannot be analytic")
        check_readout(prefix, self.online, self.h.kind)


@dataclass
class PaperConfig(RunConfig):
    """Figs. 3-6 in one go: explore + learn (Figs. 3, 5), perceive (Fig. 4), reach (Fig. 6)."""
    learn: LearnSettings = field(default_factory=LearnSettings)
    perceive_duration: float = 2.0
    perceive_n_iter: int = 4                 # belief sub-steps per sample in the perceive stage
    reach_duration: float = 5.0
    reach_goal: Optional[List[float]] = None  # Fig. 6 goal of arm 0; null = the home goal ([0.1, -0.1] on the default arm)
    n_random_goals: int = 10
    image_goals: int = 5
    reach_learn_online: bool = True          # reach stages keep learning h (ReachConfig.learn_online)
    oscillator: OscillatorConfig = field(default_factory=lambda: OscillatorConfig(seed_offset=500))  # perceive's
    online: OnlineLearning = field(default_factory=OnlineLearning)
    agent: AgentConfig = field(default_factory=AgentConfig)

    def check(self, prefix: str) -> None:
        super().check(prefix)
        gt0(prefix, "perceive_duration", self.perceive_duration)
        ge(prefix, "perceive_n_iter", self.perceive_n_iter, 1)
        gt0(prefix, "reach_duration", self.reach_duration)
        ge(prefix, "n_random_goals", self.n_random_goals, 0)
        ge(prefix, "image_goals", self.image_goals, 0)


#: experiment name -> schema; each is stored in Hydra's ConfigStore as ``<name>_schema``
SCHEMAS = {
    "learn": LearnConfig,
    "perceive": PerceiveConfig,
    "reach": ReachConfig,
    "adapt": AdaptConfig,
    "paper": PaperConfig,
}
