"""``learn``: explore with the Matsuoka oscillator, stream samples, learn ``g_v`` and ``h`` online.

The loop (all ``B = learn.batch`` arms in one batched simulator, each with its own oscillator):

1. ``tau = osc.step(q, qd); obs = sim.step(tau)`` every ``dt``;
2. every ``sample_period`` one sample per arm is streamed (what a real robot has: sensed values):
   ``h``:  ``x = cat([a, q, qd])``, ``y = qdd`` with ``qdd`` the central difference of the sensed
   velocity ``(qd[k+1] - qd[k-1]) / (2 dt)`` and ``a`` the mean torque over those two steps
   (``learn.qdd_target``: ``auto`` (default) = this central difference with noiseless velocities,
   ``smoothed`` with noisy ones (``sim.noise.qd > 0``: the local fit of
   :mod:`torch_aif.learners.smoothing`, ~74x less target noise); ``true``: the simulator's ``qdd``);
   ``g_v``: ``x = q``, ``y = v`` only when the camera saw the end-effector at that step;
3. every ``update_period`` the samples streamed since the last update go to ``update(x, y)``
   (each learner keeps its own bounded memory: the mlp's replay buffer, the gp's support set, the
   lwpr's receptive fields);
4. every ``eval_period`` and at the last step both models are scored on a held-out trajectory
   (another oscillator seed, noise-free truth): ``nMSE = mean_j MSE_j / Var_j(y)``.

The step counter, the log and checkpoint cadences, ``time/step_ms`` (1-3, the updates included;
not the evaluation), the progress bar and resuming are :class:`~.loop.StepLoop`'s, as in
``reach``, ``adapt`` and ``perceive``; a log point records arm 0's exploration path (Fig. 3).

Checkpoints (every ``checkpoint_period`` s simulated) hold the simulator and oscillator states
(RNGs included), the predictors' ``state_dict`` (mlp: with Adam's state and its replay buffer),
the streaming history and pending samples, the evaluation history and the step counter, so a
killed run resumes and ends exactly as an uninterrupted one.
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import torch

from . import figures
from .build import body_extras, build_arm, build_oscillator, build_predictor, build_sim, camera_size, torch_dtype
from .loop import StepLoop
from .runs import Recorder, Run, load_checkpoint

_OBS_KEYS = ("q", "qd", "v", "vd", "visible", "t", "qdd_true", "q_true", "qd_true", "v_true", "vd_true", "tau")


def obs_dict(obs) -> dict:
    """An ``Observation`` as a checkpointable dict (tensors cloned)."""
    return {k: (getattr(obs, k).clone() if torch.is_tensor(getattr(obs, k)) else getattr(obs, k)) for k in _OBS_KEYS}


def Observation(**kw):
    from torch_aif.sim import Observation as Obs
    return Obs(**kw)


def nmse(pred: torch.Tensor, y: torch.Tensor) -> float:
    """``mean_j  mean_t (pred - y)^2 / Var_t(y_j)`` for ``pred, y (T, d)``."""
    var = y.var(0, unbiased=False).clamp_min(1e-12)
    return float((((pred - y) ** 2).mean(0) / var).mean())


def make_heldout(cfg, arm, camera, settings) -> dict:
    """A noise-free held-out trajectory: ``x_h (T, 3n)``, ``y_h (T, n)``, ``x_g (Tv, n)``, ``y_g (Tv, 2)``.

    Another oscillator seed (``seed + heldout_seed_offset``), one arm, samples every ``sample_period``.
    """
    dtype = torch_dtype(cfg.dtype)
    sim_cfg = dataclasses.replace(cfg.sim, noise=dataclasses.replace(cfg.sim.noise, q=0.0, qd=0.0, v=0.0, vd=0.0),
                                  camera_period=1)
    seed = cfg.seed + settings.heldout_seed_offset
    sim = build_sim(sim_cfg, arm, camera, (), seed)
    osc = build_oscillator(settings.oscillator, arm, (), cfg.sim.dt, seed, dtype, cfg.device)
    obs = sim.reset()
    every = max(1, round(settings.sample_period / cfg.sim.dt))
    steps = max(every, round(settings.heldout_duration / cfg.sim.dt))
    rows = Recorder()
    for k in range(1, steps + 1):
        tau = osc.step(obs.q, obs.qd)
        obs = sim.step(tau)
        if k % every == 0:
            rows.append(t=obs.t, a=obs.tau, q=obs.q_true, qd=obs.qd_true, qdd=obs.qdd_true,
                        v=obs.v_true, visible=obs.visible, p=arm.forward_kinematics(obs.q_true))
    r = rows.stack()
    vis = r["visible"].bool()
    return {"t": r["t"].to(dtype), "x_h": torch.cat([r["a"], r["q"], r["qd"]], -1), "y_h": r["qdd"],
            "x_g": r["q"][vis], "y_g": r["v"][vis], "q": r["q"], "v": r["v"], "visible": vis}


@torch.no_grad()
def evaluate(g_v, h, held) -> dict:
    out = {"nmse_h": nmse(h(held["x_h"]), held["y_h"])}
    if held["x_g"].shape[0] > 1:
        out["nmse_g_v"] = nmse(g_v(held["x_g"]), held["y_g"])
    else:
        out["nmse_g_v"] = float("nan")
    return out


class StreamState:
    """The last two sensed observations and the samples not yet handed to the learners."""

    def __init__(self):
        self.prev = None      # dict of tensors at step k-1 (q, qd, tau, qdd_true, v, visible)
        self.prev2 = None     # at step k-2
        self.pending = {"xh": [], "yh": [], "xg": [], "yg": []}

    @staticmethod
    def snap(obs) -> dict:
        return {"q": obs.q.clone(), "qd": obs.qd.clone(), "tau": obs.tau.clone(), "qdd_true": obs.qdd_true.clone(),
                "v": obs.v.clone(), "visible": obs.visible.clone()}

    def state_dict(self) -> dict:
        return {"prev": self.prev, "prev2": self.prev2,
                "pending": {k: [x.clone() for x in v] for k, v in self.pending.items()}}

    def load_state_dict(self, d) -> None:
        self.prev, self.prev2 = d["prev"], d["prev2"]
        self.pending = {k: list(v) for k, v in d["pending"].items()}


def stream_sample(st: StreamState, obs, dt: float, target: str, q_lower=None, q_upper=None,
                  margin: float = 1e-3, smoother=None) -> None:
    """Append one sample per arm for the state of the *previous* step (central difference).

    ``h`` samples taken at a joint stop (sensed ``q`` within ``margin`` of a URDF limit at step
    k-2, k-1 or k) are dropped: the end stop is an impact, not the smooth dynamics of Eq. 22
    that ``h`` models, and its finite-difference acceleration is a spike. ``target="smoothed"``:
    the ``h`` sample is ``smoother.sample()`` instead (a
    :class:`~torch_aif.learners.smoothing.WindowedAcceleration` pushed every step; its sample
    describes the centre of its window), the ``g_v`` sample as before.
    """
    p, p2 = st.prev, st.prev2
    if p is None or p2 is None:
        return
    if target == "smoothed":
        got = smoother.sample()
        if got is not None:
            st.pending["xh"].append(got[0])
            st.pending["yh"].append(got[1])
        _append_g_v(st, p)
        return
    if target == "true":
        a, y = p["tau"], p["qdd_true"]
    else:
        y = (obs.qd - p2["qd"]) / (2.0 * dt)
        a = 0.5 * (p["tau"] + obs.tau)   # torque over [k-1, k] and [k, k+1]
    n = p["q"].shape[-1]
    keep = torch.ones(p["q"].shape[:-1], dtype=torch.bool, device=p["q"].device)
    if q_lower is not None:
        for q in (p2["q"], p["q"], obs.q):
            keep &= ((q > q_lower + margin) & (q < q_upper - margin)).all(-1)
    keep = keep.reshape(-1)
    st.pending["xh"].append(torch.cat([a, p["q"], p["qd"]], -1).reshape(-1, 3 * n)[keep])
    st.pending["yh"].append(y.reshape(-1, n)[keep])
    _append_g_v(st, p)


def _append_g_v(st: StreamState, p: dict) -> None:
    n = p["q"].shape[-1]
    vis = p["visible"].reshape(-1)
    if bool(vis.any()):
        st.pending["xg"].append(p["q"].reshape(-1, n)[vis])
        st.pending["yg"].append(p["v"].reshape(-1, 2)[vis])


def resolve_qdd_target(target: str, noise_qd: float) -> str:
    """``"auto"`` -> ``"smoothed"`` when the velocity sensor is declared noisy (``sim.noise.qd > 0``;
    for a real robot: its velocity noise), else ``"finite_difference"`` (noiseless velocities: the
    shortest window has the least bias); other values unchanged."""
    if target != "auto":
        return target
    return "smoothed" if noise_qd > 0 else "finite_difference"


def flush_updates(st: StreamState, g_v, h, kinds) -> dict:
    """Hand the pending samples to the learners; return their statistics (prefixed)."""
    stats = {}
    for name, model, xk, yk in (("h", h, "xh", "yh"), ("g_v", g_v, "xg", "yg")):
        xs, ys = st.pending[xk], st.pending[yk]
        st.pending[xk], st.pending[yk] = [], []
        if not xs or kinds[name] == "analytic":
            continue
        t0 = time.perf_counter()
        s = model.update(torch.cat(xs), torch.cat(ys))
        stats[f"learn/{name}/update_ms"] = 1e3 * (time.perf_counter() - t0)
        for k, v in s.items():
            if isinstance(v, (int, float)):
                stats[f"learn/{name}/{k}"] = float(v)
    return stats


def learn_config_from(cfg, name: str = "learn"):
    """A :class:`LearnConfig` that shares robot, sim, models and seed with ``cfg``."""
    from .schemas import LearnConfig
    common = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(LearnConfig)
              if hasattr(cfg, f.name) and f.name not in ("name",)}
    return LearnConfig(**{**common, "name": name})


def run_learn(cfg, run_dir: str | Path | None = None, experiment: str = "learn") -> dict:
    """Run the ``learn`` experiment; returns ``metrics`` (also written to ``metrics.json``)."""
    run = Run(cfg, experiment, run_dir=run_dir)
    s = cfg.learn
    dtype = torch_dtype(cfg.dtype)
    arm, camera = build_arm(cfg.robot, dtype, cfg.device)
    n = arm.n_dof
    g_v = build_predictor(cfg.g_v, "g_v", arm, camera, dtype, cfg.device, cfg.seed)
    h = build_predictor(cfg.h, "h", arm, camera, dtype, cfg.device, cfg.seed)
    kinds = {"g_v": cfg.g_v.kind, "h": cfg.h.kind}
    sim = build_sim(cfg.sim, arm, camera, (s.batch,), cfg.seed)
    osc = build_oscillator(s.oscillator, arm, (s.batch,), cfg.sim.dt, cfg.seed, dtype, cfg.device)
    run.save_body(arm, camera, **body_extras(osc_options=osc.options))
    held = make_heldout(cfg, arm, camera, s)

    dt = cfg.sim.dt
    total = max(1, round(s.duration / dt))
    every_sample = max(1, round(s.sample_period / dt))
    every_update = max(every_sample, round(s.update_period / dt))
    every_eval = max(1, round(s.eval_period / dt))

    st = StreamState()
    smoother = None
    qdd_target = resolve_qdd_target(s.qdd_target, cfg.sim.noise.qd)
    if qdd_target == "smoothed":
        from torch_aif.learners.smoothing import WindowedAcceleration
        smoother = WindowedAcceleration(dt, s.qdd_window, arm.q_lower, arm.q_upper)
    path = Recorder()     # arm 0's exploration path (Fig. 3)
    evals = Recorder()    # held-out nMSE over time
    obs = sim.reset()

    def restore(ckpt):
        nonlocal obs
        sim.set_state(ckpt["sim"])
        osc.set_state(ckpt["osc"])
        g_v.load_state_dict(ckpt["g_v"])
        h.load_state_dict(ckpt["h"])
        st.load_state_dict(ckpt["stream"])
        if smoother is not None:
            smoother.load_state_dict(ckpt["smoother"])
        path.load_state_dict(ckpt["path"])
        evals.load_state_dict(ckpt["evals"])
        torch.set_rng_state(ckpt["torch_rng"])
        obs = Observation(**ckpt["obs"])   # the oscillator's feedback reads the last observation

    def step(k):                 # the oscillators drive the arms to step k + 1; stream; update (timed)
        nonlocal obs
        tau = osc.step(obs.q, obs.qd)
        obs = sim.step(tau)
        k += 1
        if smoother is not None:
            smoother.push(obs.q, obs.qd, obs.tau)
        # the sample for step k-1 needs qd at k: stream it now
        if (k - 1) % every_sample == 0 and k >= 2:
            stream_sample(st, obs, dt, qdd_target, arm.q_lower, arm.q_upper, smoother=smoother)
        st.prev2, st.prev = st.prev, StreamState.snap(obs)
        if k % every_update == 0:
            run.scalars(k, flush_updates(st, g_v, h, kinds))

    def after(k):                # at step k: the held-out evaluation, every eval_period and at the end
        if k % every_eval == 0 or k == total:
            e = evaluate(g_v, h, held)
            evals.append(t=obs.t, nmse_h=e["nmse_h"], nmse_g_v=e["nmse_g_v"])
            run.scalars(k, {"heldout/nmse_h": e["nmse_h"], "heldout/nmse_g_v": e["nmse_g_v"]})
            loop.bar.set_postfix(nmse_h=f"{e['nmse_h']:.2e}", nmse_g_v=f"{e['nmse_g_v']:.2e}")

    def log(k):                  # arm 0's path; the only scalar of a log point is the loop's time/step_ms
        path.append(t=obs.t, p=arm.forward_kinematics(obs.q_true[0]), v=obs.v_true[0],
                    visible=obs.visible[0], q=obs.q_true[0])
        return {}

    def state():
        return {"sim": sim.get_state(), "osc": osc.get_state(), "g_v": g_v.state_dict(),
                "h": h.state_dict(), "stream": st.state_dict(),
                "smoother": None if smoother is None else smoother.state_dict(), "path": path.state_dict(),
                "evals": evals.state_dict(), "torch_rng": torch.get_rng_state(), "obs": obs_dict(obs),
                "kinds": dict(kinds), "n_dof": n, "dtype": cfg.dtype}

    loop = StepLoop(run, total, dt)   # no log_at_end: the last log point is the cadence's
    loop.start(restore)
    k = loop.run(f"learn {cfg.g_v.kind}/{cfg.h.kind}", step=step, log=log, state=state, after=after)

    final = evaluate(g_v, h, held)
    ev = evals.stack()
    metrics = {
        "experiment": "learn", "g_v": cfg.g_v.kind, "h": cfg.h.kind, "seed": cfg.seed,
        "sim_time_s": total * dt, "qdd_target": qdd_target, "samples_h": int(getattr(h, "n_seen", torch.tensor(0))),
        "samples_g_v": int(getattr(g_v, "n_seen", torch.tensor(0))),
        "nmse_h": final["nmse_h"], "nmse_g_v": final["nmse_g_v"],
        "eval_t": ev["t"].tolist() if ev else [], "eval_nmse_h": ev["nmse_h"].tolist() if ev else [],
        "eval_nmse_g_v": ev["nmse_g_v"].tolist() if ev else [],
    }
    pth = path.stack()
    if cfg.figures or run.writer is not None:
        if pth:
            w, hgt = camera_size(camera)
            run.figure("fig3_exploration", figures.fig3_exploration(pth["p"], pth["v"], pth["visible"], w, hgt),
                       k, png="fig3_exploration.png")
        with torch.no_grad():
            qdd_pred = {cfg.h.kind: h(held["x_h"])}
            v_pred = {cfg.g_v.kind: g_v(held["q"])}
        run.figure("fig5_predictions", figures.fig5_predictions(
            held["t"], held["y_h"], qdd_pred, v_true=held["v"], v_preds=v_pred,
            title=f"Fig. 5: learned models on a held-out trajectory (nMSE h {final['nmse_h']:.2e}, "
                  f"g_v {final['nmse_g_v']:.2e})"), k, png="fig5_predictions.png")
    traj = {"t": pth["t"], "q": pth["q"], "p_ee": pth["p"], "v": pth["v"], "visible": pth["visible"]} if pth else None
    return run.finish(metrics, traj)


def load_models(path: str | Path, cfg, arm, camera):
    """``(g_v, h)`` from a ``learn`` checkpoint (a run dir or its ``checkpoint.pt``).

    Kinds in the checkpoint must match ``cfg.g_v.kind`` / ``cfg.h.kind`` (an analytic model in
    ``cfg`` is built from the robot instead).
    """
    from .config import ConfigError
    p = Path(path).expanduser()
    if p.is_dir():
        p = p / "checkpoint.pt"
    ck = load_checkpoint(p)
    dtype = torch_dtype(cfg.dtype)
    out = []
    for which in ("g_v", "h"):
        pcfg = getattr(cfg, which)
        model = build_predictor(pcfg, which, arm, camera, dtype, cfg.device, cfg.seed)
        if pcfg.kind != "analytic":
            saved = ck.get("kinds", {}).get(which)
            if saved != pcfg.kind:
                raise ConfigError(f"{which}.kind: is {pcfg.kind!r} but the checkpoint {p} holds {saved!r}")
            try:
                model.load_state_dict(ck[which])
            except (RuntimeError, ValueError, KeyError) as e:
                raise ConfigError(f"{which}.options: the checkpoint {p} does not fit these options "
                                  f"({str(e).strip().splitlines()[0]})") from None
        out.append(model)
    return tuple(out)


def obtain_models(cfg, run: Run, arm, camera):
    """The models of perceive / reach / adapt: analytic, from ``cfg.pretrained``, or learned now
    (a ``learn`` sub-run in ``<run dir>/learn``, itself resumable)."""
    need_learning = cfg.g_v.kind != "analytic" or cfg.h.kind != "analytic"
    if not need_learning:
        return load_models_analytic(cfg, arm, camera), None
    src = cfg.pretrained
    learn_metrics = None
    if not src:
        lcfg = learn_config_from(cfg)
        learn_metrics = run_learn(lcfg, run_dir=run.dir / "learn")
        src = run.dir / "learn"
    return load_models(src, cfg, arm, camera), learn_metrics


def load_models_analytic(cfg, arm, camera):
    dtype = torch_dtype(cfg.dtype)
    return (build_predictor(cfg.g_v, "g_v", arm, camera, dtype, cfg.device),
            build_predictor(cfg.h, "h", arm, camera, dtype, cfg.device))


def set_learner_knobs(h, **knobs) -> None:
    """Override a learner's own training knobs (e.g. mlp ``new_fraction``) for learning while
    acting; ``None`` values and knobs the learner does not have are left alone."""
    for name, val in knobs.items():
        if val is not None and hasattr(h, name):
            cur = getattr(h, name)   # None: the mlp's steps_per_update under its replay-ratio rule
            setattr(h, name, val if cur is None else type(cur)(val))


def enable_readout(h, online) -> None:
    """Switch ``h`` to readout adaptation when ``online.readout_window > 0`` (seconds; mlp only,
    checked at config load by ``schemas.check_readout``)."""
    if online.readout_window > 0:
        h.enable_readout_adaptation(max(1, round(online.readout_window / online.sample_period)),
                                    online.readout_ridge)


ONLINE_QDD_TARGETS = ("smoothed", "finite_difference")


class OnlineH:
    """Keeps learning ``h`` from the agent's own stream while it acts (reach, adapt).

    Every ``sample_period`` one sample per arm, every ``update_period`` an ``h.update`` with the
    samples since the last one. ``qdd_target`` says how a sample is made from the sensed stream:
    ``"smoothed"`` (the experiments' choice with noisy velocities, :func:`resolve_qdd_target`): the local-regression estimate of
    :class:`~torch_aif.learners.smoothing.WindowedAcceleration` over ``qdd_window`` s (slope of a
    line fitted to the sensed velocity, torque averaged with the matching kernel, state at the
    window's centre: the target noise is ~74x smaller than the central difference's at 50 ms and
    1 kHz, for a delay of half the window); ``"finite_difference"``: sensed ``q, qd``, mean applied
    torque, central difference ``qdd`` (default; best with noiseless velocities). None at a joint stop. ``step(obs)`` is called once per simulator step *after* it;
    ``step`` returns the samples just handed to ``h`` (``X, Y``) or ``None``. Its state is a dict
    of tensors and lists (checkpointable).

    ``new_fraction``, ``steps_per_update``, ``lr``: the learner's own knobs overridden while it
    acts (:func:`set_learner_knobs`; ``None`` keeps them). ``lr`` is the mlp's Adam rate (its
    ``lr_min`` is lowered to it when above); its own decayed rate, ~7e-3 after ``learn``, let the
    newest noisy samples move the bias at a held goal faster than the goal's integral action
    follows (``results/noisy_online_lr/``). ``average_tau`` (s, 0 = off): the mlp serves a
    running average of its trained weights, factor ``exp(-update_period / average_tau)`` per
    update (``MLPPredictor.average``; measured in ``results/noisy_online_g_v/``: it did not help).
    ``g_v`` (a predictor, or ``None``): learned online too, from the sensed ``(q, v)`` pair of
    each sample whose marker is visible, with the same knobs (reach's ``online.learn_g_v``).
    ``qdd_glitch``: what the smoother does with a window that holds a glitching reading, ``"drop"``
    the sample or ``"replace"`` the reading by the window's median (``WindowedAcceleration``).

    Change detection (``change`` = a :class:`~torch_aif.learners.change.ChangeDetector`, or
    ``None``): before each update the new samples are scored by ``h`` (prequential squared error
    per joint, normalised by the running variance of ``qdd`` on this stream, averaged); a declared
    change makes ``h`` forget its stored samples (``h.forget_samples()``) and is recorded in
    ``changes`` (simulated time of the update, s).
    """

    def __init__(self, h, dt: float, sample_period: float, update_period: float, q_lower, q_upper,
                 new_fraction=None, steps_per_update=None, change=None, qdd_target: str = "finite_difference",
                 qdd_window: float = 0.05, lr=None, average_tau: float = 0.0, g_v=None,
                 qdd_glitch: str = "drop"):
        from torch_aif.learners.smoothing import WindowedAcceleration
        if qdd_target not in ONLINE_QDD_TARGETS:
            raise ValueError(f"OnlineH: qdd_target must be one of {ONLINE_QDD_TARGETS}, got {qdd_target!r}")
        self.h, self.dt = h, dt
        self.g_v = g_v
        for model in (h, g_v):
            if model is not None:
                set_learner_knobs(model, new_fraction=new_fraction, steps_per_update=steps_per_update, lr=lr,
                                  lr_min=None if lr is None or not hasattr(model, "lr_min") else min(model.lr_min, lr))
        set_learner_knobs(h, average=math.exp(-update_period / average_tau) if average_tau > 0 else None)
        self.qdd_target = qdd_target
        self.smoother = (WindowedAcceleration(dt, qdd_window, q_lower, q_upper, glitch=qdd_glitch)
                         if qdd_target == "smoothed" else None)
        self.every_sample = max(1, round(sample_period / dt))
        self.every_update = max(self.every_sample, round(update_period / dt))
        self.q_lower, self.q_upper = q_lower, q_upper
        self.st = StreamState()
        self.k = 0
        self.last_stats: dict = {}
        self.change = change
        self.changes: list = []
        self.y_stats = [0.0, None, None]   # count, sum, sum of squares of qdd (per joint)

    def _prequential_error(self, X, Y) -> float:
        """Mean over samples and joints of ``(h(X) - Y)^2 / var(qdd)`` (before ``h`` learns X)."""
        n, s, ss = self.y_stats
        Yd = Y.detach().double()
        s = Yd.sum(0) if s is None else s + Yd.sum(0)
        ss = (Yd ** 2).sum(0) if ss is None else ss + (Yd ** 2).sum(0)
        n = n + Yd.shape[0]
        self.y_stats = [n, s, ss]
        var = (ss / n - (s / n) ** 2).clamp_min(1e-12)
        with torch.no_grad():
            se = (self.h(X).double() - Yd) ** 2
        return float((se / var).mean())

    def step(self, obs, before_update=None):
        self.k += 1
        if self.smoother is not None:
            self.smoother.push(obs.q, obs.qd, obs.tau)
        if (self.k - 1) % self.every_sample == 0 and self.k >= 2:
            stream_sample(self.st, obs, self.dt, self.qdd_target, self.q_lower, self.q_upper,
                          smoother=self.smoother)
        self.st.prev2, self.st.prev = self.st.prev, StreamState.snap(obs)
        out = None
        if self.k % self.every_update == 0:
            xs, ys = self.st.pending["xh"], self.st.pending["yh"]
            xg, yg = self.st.pending["xg"], self.st.pending["yg"]
            self.st.pending["xh"], self.st.pending["yh"] = [], []
            self.st.pending["xg"], self.st.pending["yg"] = [], []
            stats = {}                        # this update's numbers only (nothing carried over)
            if self.g_v is not None and xg and sum(x.shape[0] for x in xg):
                sg = self.g_v.update(torch.cat(xg), torch.cat(yg))
                stats.update({f"learn/g_v/{k}": float(v) for k, v in sg.items() if isinstance(v, (int, float))})
            if xs and sum(x.shape[0] for x in xs):
                X, Y = torch.cat(xs), torch.cat(ys)
                if before_update is not None:
                    before_update(X, Y)       # e.g. prequential error, before h learns X
                changed = False
                if self.change is not None and self.change.update(self._prequential_error(X, Y)):
                    self.changes.append(self.k * self.dt)
                    self.h.forget_samples()
                    changed = True
                t0 = time.perf_counter()
                s = self.h.update(X, Y)
                stats.update({f"learn/h/{k}": float(v) for k, v in s.items() if isinstance(v, (int, float))})
                stats["learn/h/update_ms"] = 1e3 * (time.perf_counter() - t0)
                if self.change is not None:
                    stats["learn/h/change_detected"] = float(changed)
                out = (X, Y)
            if stats:
                self.last_stats = stats
        return out

    def state_dict(self) -> dict:
        return {"k": self.k, "stream": self.st.state_dict(), "changes": list(self.changes),
                "smoother": None if self.smoother is None else self.smoother.state_dict(),
                "y_stats": list(self.y_stats),
                "change": None if self.change is None else self.change.state_dict()}

    def load_state_dict(self, d) -> None:
        self.k = int(d["k"])
        self.st.load_state_dict(d["stream"])
        if self.smoother is not None and d.get("smoother") is not None:
            self.smoother.load_state_dict(d["smoother"])
        self.changes = list(d.get("changes", []))
        self.y_stats = list(d.get("y_stats", [0.0, None, None]))
        if self.change is not None and d.get("change") is not None:
            self.change.load_state_dict(d["change"])


def make_online_h(h, online, dt: float, arm, noise_qd: float, g_v=None) -> OnlineH:
    """The :class:`OnlineH` of the ``online`` config (reach, adapt), readout mode switched on if
    set; ``online.qdd_target=auto`` resolved from the velocity noise ``noise_qd``; ``g_v`` is
    learned online too when ``online.learn_g_v`` is on and it is not the analytic model (then
    ``out.g_v`` is it, else ``None``: what the caller checkpoints)."""
    learn_g = g_v is not None and online.learn_g_v and getattr(g_v, "kind", None) != "analytic"
    out = OnlineH(h, dt, online.sample_period, online.update_period, arm.q_lower, arm.q_upper,
                  online.new_fraction, online.steps_per_update, make_change_detector(online),
                  resolve_qdd_target(online.qdd_target, noise_qd), online.qdd_window, online.lr,
                  online.average_tau, g_v=g_v if learn_g else None, qdd_glitch=online.qdd_glitch)
    enable_readout(h, online)
    return out


def make_change_detector(online):
    """A :class:`ChangeDetector` from the ``online`` config (``None`` when ``change_factor`` is 0)."""
    if not online.change_factor:
        return None
    from torch_aif.learners.change import ChangeDetector
    per = online.update_period
    return ChangeDetector(online.change_factor, max(1, round(online.change_window / per)),
                          max(1, round(online.change_min_baseline / per)),
                          max(1, round(online.change_holdoff / per)), statistic=online.change_statistic)
