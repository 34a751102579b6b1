"""Objects built from a config: arm, camera, simulator, oscillator, predictors, agent.

Every builder turns a library error caused by a config value into a one-line
:class:`ConfigError` naming the key (for example ``h.options.hidden: ...``), so the scripts can
report it and exit with code 2 before any work is done.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys

import torch

from .config import ConfigError
from .schemas import ROBOT_KINDS, robot_predictor


def torch_dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "float64": torch.float64}[name]


def _msg(e: Exception) -> str:
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


_PRINTED: set = set()


def build_arm(robot, dtype=torch.float64, device="cpu", prefix: str = "robot."):
    """``(arm, camera)`` from a :class:`~torch_aif.experiments.schemas.RobotConfig`.

    ``robot.urdf`` is a file or a zoo robot name (:meth:`RobotConfig.resolve`); the camera is
    built in the mode of :class:`~torch_aif.experiments.schemas.CameraConfig` (default -> the
    URDF's ``camera_optical_frame`` or auto; frame; pose on a parent link; auto). A camera that
    sees none of the sampled end-effector workspace is a ConfigError. The chosen camera is
    described by ``torch_aif.robot.camera_summary(camera)`` (its ``placement`` says the mode;
    for auto, the whole ``auto_camera`` info); an auto camera also prints one line.
    """
    from torch_aif.robot import DEFAULT_CAMERA_FRAME, Arm, PinholeCamera, auto_camera, workspace_visibility
    from torch_aif.robot.camera import look_at_transform
    from torch_aif.robot.urdf import make_transform
    path, ee_link, locked = robot.resolve(prefix)
    kw = dict(ee_link=ee_link, dtype=dtype, device=device, gravity=tuple(float(g) for g in robot.gravity))
    if locked:
        kw["locked_joints"] = {str(k): float(v) for k, v in locked.items()}
    try:
        arm = Arm.from_urdf(path, **kw)
    except FileNotFoundError as e:
        raise ConfigError(f"{prefix}urdf: {_msg(e)}") from None
    except (ValueError, TypeError, KeyError) as e:
        msg = _msg(e)
        if "locked_joints" in msg:
            key = "locked_joints"
        elif ee_link is not None and str(ee_link) in msg:
            key = "ee_link"
        else:
            key = "urdf"
        raise ConfigError(f"{prefix}{key}: {msg}") from None
    if robot.payload.mass > 0:
        try:
            arm.add_payload(robot.payload.mass, robot.payload.com_offset)
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{prefix}payload: {_msg(e)}") from None

    cam = robot.camera
    cp = prefix + "camera."
    mode = cam.resolved_mode()
    frame = cam.frame
    if mode == "default":
        mode, frame = ("frame", DEFAULT_CAMERA_FRAME) if DEFAULT_CAMERA_FRAME in arm.link_names else ("auto", None)
    W, H = int(cam.width), int(cam.height)
    key = {"frame": "frame", "pose": "xyz", "auto": "mode"}[mode]
    try:
        if mode == "auto":
            for k in ("cx", "cy"):
                if getattr(cam, k) is not None:
                    raise ConfigError(f"{cp}{k}: the auto camera puts the principal point at the image "
                                      "centre; drop cx / cy")
            camera, info = auto_camera(arm, width=W, height=H, fx=cam.fx, fy=cam.fy, fill=cam.fill,
                                       n_samples=int(cam.samples))
            eye = ", ".join(f"{x:.3f}" for x in info["eye"])
            tgt = ", ".join(f"{x:.3f}" for x in info["target"])
            line = (f"{cp.rstrip('.')}: auto camera at [{eye}] looking at [{tgt}] (fx {camera.fx:g}, "
                    f"{W}x{H}, fills {info['fill']:.2f} of the image, "
                    f"{100 * info['visible_fraction']:.1f} % of {info['n_samples']} workspace samples visible)")
            if line not in _PRINTED:  # once per process (a paper run builds the arm per stage)
                _PRINTED.add(line)
                print(line, file=sys.stderr)
        else:
            fx = 500.0 if cam.fx is None else float(cam.fx)
            fy = fx if cam.fy is None else float(cam.fy)
            cx = W / 2.0 if cam.cx is None else float(cam.cx)
            cy = H / 2.0 if cam.cy is None else float(cam.cy)
            intr = dict(fx=fx, fy=fy, cx=cx, cy=cy, width=W, height=H)
            if mode == "frame":
                camera = PinholeCamera.from_frame(arm, frame, **intr)
            else:
                parent = arm.root_link if cam.parent is None else cam.parent
                if parent not in arm.link_names:
                    raise ConfigError(f"{cp}parent: unknown link {parent!r}; URDF links: {arm.link_names}")
                if cam.look_at is not None:
                    T_pc = look_at_transform(cam.xyz, cam.look_at, cam.up)
                else:
                    T_pc = torch.as_tensor(make_transform(cam.xyz, cam.rpy))
                camera = PinholeCamera.from_frame(arm, parent, T_frame_cam=T_pc, **intr)
                camera.placement = {"mode": "pose", "parent": parent, "moving": camera.frame_name is not None,
                                    "xyz": [float(x) for x in cam.xyz],
                                    "rpy": None if cam.rpy is None else [float(x) for x in cam.rpy],
                                    "look_at": None if cam.look_at is None else [float(x) for x in cam.look_at],
                                    "up": [float(x) for x in cam.up], "T_parent_cam": T_pc.tolist()}
    except ConfigError:
        raise
    except (ValueError, TypeError, KeyError) as e:
        raise ConfigError(f"{cp}{key}: {_msg(e)}") from None
    camera.placement["config_mode"] = cam.resolved_mode()
    camera = camera.to(dtype=dtype, device=device)
    n_check = 1000
    if workspace_visibility(arm, camera, n_check) == 0.0:
        raise ConfigError(f"{cp}{key}: the {mode} camera sees none of the end-effector workspace (0 of "
                          f"{n_check} sampled joint configurations project into the image); move or "
                          f"turn it, or use {cp}mode=auto")
    return arm, camera


def camera_size(camera) -> tuple[int, int]:
    return int(getattr(camera, "width", 320)), int(getattr(camera, "height", 240))


def build_sim(sim_cfg, arm, camera, batch_shape, seed: int, prefix: str = "sim.", true_acceleration: bool = True):
    """The world of ``sim_cfg.engine``: ``builtin`` -> :class:`torch_aif.sim.Simulator`,
    ``mujoco`` -> :class:`torch_aif.sim.MujocoWorld` (same interface; ``sim.mujoco.*`` options).
    ``true_acceleration=False`` skips the ground-truth ``qdd_true`` (one ``forward_dynamics`` a step)."""
    from torch_aif.sim import MujocoWorld, SensorNoise, Simulator
    n = sim_cfg.noise
    engine = getattr(sim_cfg, "engine", "builtin")
    kw = {}
    if engine == "mujoco":
        mj = sim_cfg.mujoco
        kw = dict(render_scale=float(mj.render_scale), marker_radius=float(mj.marker_radius),
                  link_radius=float(mj.link_radius), min_marker_area=float(mj.min_marker_area))
    world = MujocoWorld if engine == "mujoco" else Simulator
    try:
        return world(arm, camera, batch_shape=tuple(batch_shape), dt=float(sim_cfg.dt),
                     integrator=sim_cfg.integrator,
                     noise=SensorNoise(q=float(n.q), qd=float(n.qd), v=float(n.v), vd=float(n.vd),
                                       glitch_rate=float(n.glitch_rate),
                                       glitch_scale=float(n.glitch_scale)),
                     camera_period=int(sim_cfg.camera_period), joint_limits=sim_cfg.joint_limits,
                     seed=int(seed if sim_cfg.seed is None else sim_cfg.seed),
                     true_acceleration=bool(true_acceleration), **kw)
    except (ImportError, RuntimeError) as e:  # no mujoco package / no GL backend: one line each
        raise ConfigError(f"{prefix}engine: {_msg(e)}") from None
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{prefix.rstrip('.')}: {_msg(e)}") from None


def oscillator_options(osc_cfg, arm) -> dict:
    """The oscillator's options: ``torch_aif.sim.scaled_exploration(arm, **osc_cfg.rule)`` (the
    rule that sizes it from the body) when ``osc_cfg.scaled``, overlaid by ``osc_cfg.options`` (a
    given option wins; per-joint lists must then have ``n`` values)."""
    opts = {}
    if getattr(osc_cfg, "scaled", False):
        from torch_aif.sim import scaled_exploration
        opts = {k: (list(v) if isinstance(v, (list, tuple)) else v)
                for k, v in scaled_exploration(arm, **dict(getattr(osc_cfg, "rule", {}) or {})).items()}
    opts.update(dict(osc_cfg.options))
    return opts


def build_oscillator(osc_cfg, arm, batch_shape, dt: float, seed: int, dtype, device="cpu",
                     prefix: str = "learn.oscillator."):
    """A :class:`MatsuokaOscillator` for ``arm`` with :func:`oscillator_options` (kept as
    ``osc.options`` for ``body.json``)."""
    from torch_aif.sim import MatsuokaOscillator
    try:
        opts = oscillator_options(osc_cfg, arm)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{prefix}rule: {_msg(e)}") from None
    try:
        osc = MatsuokaOscillator(arm.n_dof, batch_shape=tuple(batch_shape), dt=float(dt),
                                 seed=int(seed) + int(osc_cfg.seed_offset), dtype=dtype, device=device,
                                 **opts)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{prefix}options: {_msg(e)}") from None
    osc.options = opts
    return osc


def build_predictor(pcfg, which: str, arm, camera, dtype, device="cpu", seed: int = 0):
    """``g_v`` (n -> 2) or ``h`` (3n -> n) from a :class:`PredictorConfig`."""
    from torch_aif.learners import analytic_g_v, analytic_h, make_predictor
    n = arm.n_dof
    if pcfg.kind == "analytic":
        p = analytic_g_v(arm, camera) if which == "g_v" else analytic_h(arm)
        return p.to(dtype=dtype, device=device)
    d_in, d_out = (n, 2) if which == "g_v" else (3 * n, n)
    opts = dict(pcfg.options)
    if pcfg.kind in ROBOT_KINDS:                   # learners that need the robot's kinematics
        cls = robot_predictor(pcfg.kind, which, f"{which}.")
        try:
            p = cls(arm, **opts)
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{which}.options: {_msg(e)}") from None
        return _gated(p, pcfg, which).to(dtype=dtype, device=device)
    if pcfg.kind == "mlp" and "seed" not in opts:
        opts["seed"] = int(seed) + (0 if which == "g_v" else 1)
    if pcfg.kind == "mlp" and opts.get("structure") == "rigid_body" and "revolute" not in opts:
        opts["revolute"] = [bool(r) for r in arm.is_revolute.detach().cpu().tolist()]   # the URDF's joint types
    if "hidden" in opts and isinstance(opts["hidden"], (list, tuple)):
        opts["hidden"] = tuple(int(x) for x in opts["hidden"])
    try:
        p = make_predictor(pcfg.kind, d_in, d_out, **opts)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{which}.options: {_msg(e)}") from None
    return _gated(p, pcfg, which).to(dtype=dtype, device=device)


def _gated(p, pcfg, which: str):
    """``p`` with the outlier gate of ``pcfg.gate`` (empty: the learner's default gate)."""
    if pcfg.gate:
        try:
            p.set_gate(**dict(pcfg.gate))
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{which}.gate: {_msg(e)}") from None
    return p


def _goal_caps(c, arm, scales=None):
    """Fill ``goal_max_speed`` / ``goal_max_accel`` (when not given) from the fractions:
    ``goal_speed_fraction`` x the URDF velocity limits, ``goal_accel_fraction`` x ``qdd_max``, the
    acceleration each joint's effort limit leaves after holding the arm against gravity, at its
    worst sampled configuration (``scaling.body_scales``; measured here when the run does not
    scale the config). A joint without a finite limit stays uncapped (``inf``)."""
    def cap(values, fraction):
        return [float(x) * fraction if math.isfinite(x) and x > 0 else math.inf for x in values]

    out = {}
    if c.goal_max_speed is None and c.goal_speed_fraction > 0:
        out["goal_max_speed"] = cap(arm.velocity_limit.detach().double().cpu().tolist(), c.goal_speed_fraction)
    if c.goal_max_accel is None and c.goal_accel_fraction > 0:
        if scales is None:
            from .scaling import body_scales
            scales = body_scales(arm)
        out["goal_max_accel"] = cap(scales.qdd_max, c.goal_accel_fraction)
    return dataclasses.replace(c, **out) if out else c


def agent_config(cfg_agent, arm, act: bool | None = None, camera=None, scale: bool = False,
                 world=None):
    """The run's AgentConfig: with ``scale``, ``experiments.scaling.scaled_agent_config`` sizes
    the precisions and gains to the body (``body_scales(arm, camera)``; the values written in the
    config are read as the default arm's); ``torque_limit`` defaults to the URDF effort limits;
    ``vd_window: null`` is the world's (``world.vd_window``: 0 in the built-in simulator, the
    camera's frame period in the MuJoCo world; 0 without a world).
    Returns ``(config, scales)`` (``scales`` None without ``scale``)."""
    c = cfg_agent
    if c.vd_window is None:
        c = dataclasses.replace(c, vd_window=float(getattr(world, "vd_window", 0.0)))
    scales = None
    if scale:
        from .scaling import body_scales, scaled_agent_config
        scales = body_scales(arm, camera)
        try:
            c = scaled_agent_config(c, scales)
        except ValueError as e:
            raise ConfigError(f"agent: {_msg(e)}") from None
    if c.torque_limit is None:
        lim = arm.effort_limit.detach().cpu().tolist()
        if all(math.isfinite(x) and x > 0 for x in lim):
            c = dataclasses.replace(c, torque_limit=[float(x) for x in lim])
    c = _goal_caps(c, arm, scales)
    if act is not None:
        c = dataclasses.replace(c, act=bool(act))
    try:
        return c.check("agent."), scales
    except ValueError as e:
        raise ConfigError(_msg(e)) from None


#: predictor kinds for which ``agent_backend=auto`` compiles the agent step (``FastAgent``, inductor
#: backend): their forward traces and one step graph compiles in ~10-20 s cold on 2 cores, repaid
#: within a few thousand steps (``paper``: 1.4-1.6x less wall time cold, 2.0-2.4x with Inductor's
#: cache warm, the same success counts, metrics within 7e-4; README, paper_backend). ``projective``
#: and ``inertial`` trace too, but a graph takes ~45 s to compile (linear solves); ``lwpr`` does
#: not trace (it branches on tensor values); ``analytic`` is left eager (not measured).
AUTO_COMPILED_KINDS = ("mlp", "gp")


def cxx_compiler() -> str | None:
    """The C++ compiler Inductor's CPU backend would find (``$CXX``, ``g++``, ``c++``,
    ``clang++``), or None."""
    import shutil
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and shutil.which(name):
            return name
    return None


def resolve_agent_backend(cfg) -> str:
    """The agent backend a run uses: ``cfg.agent_backend``, with ``auto`` read as ``inductor``
    when both models are of :data:`AUTO_COMPILED_KINDS`, the device is the CPU and a C++ compiler
    is present, else ``eager`` (printed once when only the compiler is missing)."""
    backend = cfg.agent_backend
    if backend != "auto":
        return backend
    if cfg.g_v.kind not in AUTO_COMPILED_KINDS or cfg.h.kind not in AUTO_COMPILED_KINDS \
            or not str(cfg.device).startswith("cpu"):
        return "eager"
    if cxx_compiler() is None:
        print("agent_backend=auto: no C++ compiler found ($CXX, g++, c++, clang++), so the agent "
              "step runs eagerly (same numbers, slower); install g++ to compile it", file=sys.stderr)
        return "eager"
    return "inductor"


def build_agent(cfg_agent, g_v, h, arm, act: bool | None = None, backend: str = "eager",
                camera=None, scale: bool = False, world=None):
    """``ActiveInferenceAgent`` (``backend="eager"``) or ``FastAgent(backend=...)``: same numbers
    (to rounding), the compiled step costs seconds once per static key (batch, dtype, config).
    ``scale``: size the config to the body (:func:`agent_config`). The config used and the body
    scales are kept as ``agent.run_config`` / ``agent.body_scales`` (for ``body.json``).
    ``world``: the simulator the agent observes (fills ``vd_window: null``)."""
    from torch_aif.inference import ActiveInferenceAgent
    config, scales = agent_config(cfg_agent, arm, act, camera, scale, world)
    if backend == "eager":
        agent = ActiveInferenceAgent(g_v=g_v, h=h, config=config)
    else:
        from torch_aif.inference.fast import SCALAR_LOOP_OPTIONS, FastAgent
        # scalar C++ loops (Inductor's SIMD vectoriser off): a perceive graph of the gp models
        # compiled cold in 28-50 s instead of 60-66 s (float64, n_iter=4, two runs each; not kept),
        # and at batch 21 the step was not slower (bench_agent.py: 0.73 vs 0.89 ms gp, 0.19 vs 0.29 mlp)
        options = dict(SCALAR_LOOP_OPTIONS) if backend == "inductor" else None
        agent = FastAgent(g_v=g_v, h=h, config=config, backend=backend, options=options)
    object.__setattr__(agent, "run_config", config)
    object.__setattr__(agent, "body_scales", scales)
    return agent


def body_extras(agent=None, osc_options=None) -> dict:
    """``body.json`` entries of what was sized from the body: the agent config in use (and the
    measured scales), the oscillator options."""
    out = {}
    if agent is not None:
        out["agent_config"] = dataclasses.asdict(agent.run_config)
        if agent.body_scales is not None:
            out["body_scales"] = agent.body_scales.to_dict()
    if osc_options is not None:
        out["oscillator_options"] = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in osc_options.items()}
    return out


def agent_state(agent) -> dict:
    """Everything of the agent a checkpoint needs (belief, action, flags, step counter)."""
    s = agent.state
    offsets = [None if getattr(g, "offset", None) is None else g.offset.clone() for g in agent.goals]
    return {"fields": list(s._fields), "values": [x.clone() for x in s], "steps": int(agent._steps),
            "goal_offsets": offsets}


def load_agent_state(agent, d: dict) -> None:
    from torch_aif.inference import AgentState
    agent.state = AgentState(*[x.clone() for x in d["values"]])
    agent._steps = int(d["steps"])
    load_goal_state(agent, d)


def load_goal_state(agent, d: dict) -> None:
    """Restore the goals' own state (a joint goal's integral offset) into the goals set now."""
    for g, o in zip(agent.goals, d.get("goal_offsets", [])):
        if o is not None and getattr(g, "offset", None) is not None:
            g.offset.copy_(o)
