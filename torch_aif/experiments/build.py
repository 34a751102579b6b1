"""Objects built from a config: arm, camera, simulator, oscillator, predictors, agent.

Every builder turns a library error caused by a config value into a one-line
:class:`ConfigError` naming the key (for example ``h.options.hidden: ...``), so the scripts can
report it and exit with code 2 before any work is done.
"""
from __future__ import annotations

import dataclasses
import math

import torch

from .config import ConfigError


def torch_dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "float64": torch.float64}[name]


def _msg(e: Exception) -> str:
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


def build_arm(robot, dtype=torch.float64, device="cpu", prefix: str = "robot."):
    """``(arm, camera)`` from a :class:`~torch_aif.experiments.schemas.RobotConfig`."""
    from torch_aif.robot import DEFAULT_URDF, Arm, PinholeCamera, default_camera
    path = robot.urdf or DEFAULT_URDF
    try:
        arm = Arm.from_urdf(path, ee_link=robot.ee_link, dtype=dtype, device=device,
                            gravity=tuple(float(g) for g in robot.gravity))
    except FileNotFoundError as e:
        raise ConfigError(f"{prefix}urdf: {_msg(e)}") from None
    except (ValueError, TypeError, KeyError) as e:
        key = "ee_link" if robot.ee_link is not None and str(robot.ee_link) in str(e) else "urdf"
        raise ConfigError(f"{prefix}{key}: {_msg(e)}") from None
    if robot.payload.mass > 0:
        try:
            arm.add_payload(robot.payload.mass, robot.payload.com_offset)
        except (ValueError, TypeError) as e:
            raise ConfigError(f"{prefix}payload: {_msg(e)}") from None
    cam = robot.camera
    try:
        if cam.frame is None:
            camera = default_camera(arm)
        else:
            camera = PinholeCamera.from_frame(arm, cam.frame, fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy,
                                              width=cam.width, height=cam.height)
    except (ValueError, TypeError, KeyError) as e:
        raise ConfigError(f"{prefix}camera.frame: {_msg(e)}") from None
    camera = camera.to(dtype=dtype, device=device) if hasattr(camera, "to") else camera
    return arm, camera


def camera_size(camera) -> tuple[int, int]:
    return int(getattr(camera, "width", 320)), int(getattr(camera, "height", 240))


def build_sim(sim_cfg, arm, camera, batch_shape, seed: int, prefix: str = "sim."):
    from torch_aif.sim import SensorNoise, Simulator
    n = sim_cfg.noise
    try:
        return Simulator(arm, camera, batch_shape=tuple(batch_shape), dt=float(sim_cfg.dt),
                         integrator=sim_cfg.integrator,
                         noise=SensorNoise(q=float(n.q), qd=float(n.qd), v=float(n.v), vd=float(n.vd)),
                         camera_period=int(sim_cfg.camera_period), joint_limits=sim_cfg.joint_limits,
                         seed=int(seed if sim_cfg.seed is None else sim_cfg.seed))
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{prefix.rstrip('.')}: {_msg(e)}") from None


def build_oscillator(osc_cfg, n: int, batch_shape, dt: float, seed: int, dtype, device="cpu",
                     prefix: str = "learn.oscillator."):
    from torch_aif.sim import MatsuokaOscillator
    try:
        return MatsuokaOscillator(n, batch_shape=tuple(batch_shape), dt=float(dt),
                                  seed=int(seed) + int(osc_cfg.seed_offset), dtype=dtype, device=device,
                                  **dict(osc_cfg.options))
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{prefix}options: {_msg(e)}") from None


def build_predictor(pcfg, which: str, arm, camera, dtype, device="cpu", seed: int = 0):
    """``g_v`` (n -> 2) or ``h`` (3n -> n) from a :class:`PredictorConfig`."""
    from torch_aif.learners import analytic_g_v, analytic_h, make_predictor
    n = arm.n_dof
    if pcfg.kind == "analytic":
        p = analytic_g_v(arm, camera) if which == "g_v" else analytic_h(arm)
        return p.to(dtype=dtype, device=device)
    d_in, d_out = (n, 2) if which == "g_v" else (3 * n, n)
    opts = dict(pcfg.options)
    if pcfg.kind == "mlp" and "seed" not in opts:
        opts["seed"] = int(seed) + (0 if which == "g_v" else 1)
    if "hidden" in opts and isinstance(opts["hidden"], (list, tuple)):
        opts["hidden"] = tuple(int(x) for x in opts["hidden"])
    try:
        p = make_predictor(pcfg.kind, d_in, d_out, **opts)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{which}.options: {_msg(e)}") from None
    return p.to(dtype=dtype, device=device)


def agent_config(cfg_agent, arm, act: bool | None = None):
    """The run's AgentConfig: ``torque_limit`` defaults to the URDF effort limits."""
    c = cfg_agent
    if c.torque_limit is None:
        lim = arm.effort_limit.detach().cpu().tolist()
        if all(math.isfinite(x) and x > 0 for x in lim):
            c = dataclasses.replace(c, torque_limit=[float(x) for x in lim])
    if act is not None:
        c = dataclasses.replace(c, act=bool(act))
    try:
        return c.check("agent.")
    except ValueError as e:
        raise ConfigError(_msg(e)) from None


def build_agent(cfg_agent, g_v, h, arm, act: bool | None = None, backend: str = "eager"):
    """``ActiveInferenceAgent`` (``backend="eager"``) or ``FastAgent(backend=...)``: same numbers
    (to rounding), the compiled step costs seconds once per static key (batch, dtype, config)."""
    from torch_aif.inference import ActiveInferenceAgent
    config = agent_config(cfg_agent, arm, act)
    if backend == "eager":
        return ActiveInferenceAgent(g_v=g_v, h=h, config=config)
    from torch_aif.inference.fast import FastAgent
    return FastAgent(g_v=g_v, h=h, config=config, backend=backend)


def agent_state(agent) -> dict:
    """Everything of the agent a checkpoint needs (belief, action, flags, step counter)."""
    s = agent.state
    return {"fields": list(s._fields), "values": [x.clone() for x in s], "steps": int(agent._steps)}


def load_agent_state(agent, d: dict) -> None:
    from torch_aif.inference import AgentState
    agent.state = AgentState(*[x.clone() for x in d["values"]])
    agent._steps = int(d["steps"])
