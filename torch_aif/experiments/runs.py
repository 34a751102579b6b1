"""Run directories, tensorboard logging, atomic checkpoints and the output files of every run.

A run lives in ``<out_dir>/<experiment>/<name>/`` (formats: ``docs/formats.md``)::

    config.yaml       the resolved config (also logged to tensorboard as text)
    metrics.json      final numbers (documented keys per experiment)
    trajectory.npz    time series (t, q, qd, qdd, mu, mu1, mu2, a, v, v_hat, visible, F, goal)
    *.png             figures (matplotlib, Agg backend)
    checkpoint.pt     the last checkpoint (torch.save of tensors / dicts / numbers only)
    tb/               tensorboard event files

Checkpoints are written atomically: a temp file in the same directory, flushed and fsynced,
then ``os.replace`` onto the final name (and the directory fsynced), so a run killed at any
instant leaves either the previous or the new checkpoint, never a torn one. They are loaded with
``torch.load(..., weights_only=True)``: only tensors, dicts, lists, numbers and strings.
"""
from __future__ import annotations

import io
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from .config import ConfigError, to_yaml

CHECKPOINT = "checkpoint.pt"


# ---------------------------------------------------------------------------- atomic files
def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same dir + fsync + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def save_checkpoint(path: str | Path, state: Mapping[str, Any]) -> None:
    """``torch.save(state)`` atomically. ``state`` must hold only what ``weights_only`` loads."""
    buf = io.BytesIO()
    torch.save(dict(state), buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """Load a checkpoint with ``torch.load(..., weights_only=True)``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return torch.load(path, map_location=map_location, weights_only=True)


def write_json(path: str | Path, data: Mapping[str, Any]) -> None:
    """JSON with non-finite floats written as null (strict JSON)."""
    def clean(v):
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (np.floating, np.integer)):
            v = v.item()
        if torch.is_tensor(v):
            return clean(v.tolist())
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v
    atomic_write_bytes(path, (json.dumps(clean(dict(data)), indent=2, sort_keys=True) + "\n").encode())


def save_npz(path: str | Path, **arrays) -> None:
    """``np.savez_compressed`` atomically; tensors are converted to numpy."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: (v.detach().cpu().numpy() if torch.is_tensor(v) else np.asarray(v))
                                for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())


# ---------------------------------------------------------------------------- recorder
class Recorder:
    """Append-only time series, checkpointable (its state is a dict of tensors).

    ``rec.append(t=..., q=...)`` stores one row per key (tensors are detached, moved to CPU);
    ``rec.stack()`` gives ``{key: (T, ...)}``.
    """

    def __init__(self):
        self.rows: dict[str, list[torch.Tensor]] = {}

    def append(self, **values) -> None:
        for k, v in values.items():
            v = torch.as_tensor(v).detach().cpu()
            self.rows.setdefault(k, []).append(v.clone())

    def stack(self) -> dict[str, torch.Tensor]:
        return {k: torch.stack(v) for k, v in self.rows.items() if v}

    def state_dict(self) -> dict:
        return self.stack()

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        self.rows = {k: list(v.unbind(0)) for k, v in state.items()}

    def __len__(self) -> int:
        return max((len(v) for v in self.rows.values()), default=0)


# ---------------------------------------------------------------------------- the run
def _flat(d: Mapping[str, Any], prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


#: config keys (top level) that may differ between a run and its resumption
IGNORED_ON_RESUME = ("resume", "progress", "threads", "tensorboard", "figures")


def config_difference(run_dir: str | Path, config: Mapping[str, Any]):
    """The first key (sorted) where ``config`` (a dataclass or its container) differs from the
    ``config.yaml`` saved in ``run_dir``, as ``(key, there, now)``; ``None`` when they agree.
    The keys of :data:`IGNORED_ON_RESUME` are not compared; a missing ``config.yaml`` is a
    difference on the key ``config.yaml``."""
    import dataclasses

    import yaml
    from omegaconf import OmegaConf
    old = Path(run_dir) / "config.yaml"
    if not old.is_file():
        return ("config.yaml", "<absent>", "<present>")
    if dataclasses.is_dataclass(config):
        config = OmegaConf.to_container(OmegaConf.structured(config))
    prev = _flat(yaml.safe_load(old.read_text()) or {})
    now = _flat(config)
    for k in sorted(set(prev) | set(now)):
        if k.split(".")[0] in IGNORED_ON_RESUME:
            continue
        if prev.get(k, "<absent>") != now.get(k, "<absent>"):
            return (k, prev.get(k, "<absent>"), now.get(k, "<absent>"))
    return None


class Run:
    """One run: its directory, resolved config, tensorboard writer and output files.

    ``Run(cfg, "reach")`` creates ``<cfg.out_dir>/reach/<cfg.name>/`` (or ``run_dir``, used for
    sub-runs such as the ``learn`` phase of a ``reach`` run) and writes ``config.yaml``.
    With ``cfg.resume`` and a ``checkpoint.pt`` there, the saved config must equal this one
    (except for ``resume``, ``progress`` and ``threads``), else a :class:`ConfigError` says
    which key differs; without ``cfg.resume`` an existing checkpoint is discarded.
    """

    _IGNORED_ON_RESUME = IGNORED_ON_RESUME

    def __init__(self, cfg, experiment: str, run_dir: str | Path | None = None):
        from omegaconf import OmegaConf
        self.cfg = cfg
        self.experiment = experiment
        self.dir = Path(run_dir) if run_dir is not None else Path(cfg.out_dir).expanduser() / experiment / cfg.name
        self.dir.mkdir(parents=True, exist_ok=True)
        self.checkpoint_path = self.dir / CHECKPOINT
        self.config_yaml = to_yaml(cfg)
        self.config_dict = OmegaConf.to_container(OmegaConf.structured(cfg))
        old = self.dir / "config.yaml"
        if self.checkpoint_path.exists():
            if cfg.resume and old.exists():
                diff = config_difference(self.dir, self.config_dict)
                if diff is not None:
                    k, there, now = diff
                    raise ConfigError(
                        f"{k}: differs from the checkpointed run in {self.dir} ({there!r} "
                        f"there, {now!r} now); use another name=... or resume=false")
            elif not cfg.resume:
                self.checkpoint_path.unlink()
        atomic_write_bytes(old, self.config_yaml.encode())
        self.writer = None
        self._t0 = time.perf_counter()

    # -------------------------------------------------------------- checkpoints
    def load(self):
        """The checkpoint dict if this run resumes, else ``None``."""
        if self.cfg.resume and self.checkpoint_path.exists():
            return load_checkpoint(self.checkpoint_path)
        return None

    def save(self, state: Mapping[str, Any]) -> None:
        save_checkpoint(self.checkpoint_path, state)
        if self.writer is not None:
            self.writer.flush()

    def save_body(self, arm, camera, **extra) -> dict:
        """Write ``body.json``: the robot as loaded (URDF, joints, locked joints, limits) and the
        camera (``camera_summary``: intrinsics, pose, how it was placed), plus ``extra`` entries
        (e.g. the scaled defaults). Returns what was written."""
        from torch_aif.robot import camera_summary

        def lst(t):
            return [float(x) for x in t.detach().cpu().double()]

        body = {"urdf": arm.source, "robot_name": arm.robot_name, "n_dof": arm.n_dof,
                "joint_names": list(arm.joint_names), "ee_link": arm.ee_link,
                "locked_joints": {k: float(v) for k, v in getattr(arm, "locked_joints", {}).items()},
                "q_lower": lst(arm.q_lower), "q_upper": lst(arm.q_upper),
                "effort_limit": lst(arm.effort_limit), "damping": lst(arm.damping),
                "camera": camera_summary(camera) if camera is not None else None, **extra}
        write_json(self.dir / "body.json", body)
        return body

    # -------------------------------------------------------------- tensorboard
    def open_writer(self, start_step: int = 0, keep_start: bool = True) -> None:
        """Open the tensorboard writer. Resuming from the checkpoint of step ``start_step``: the
        events of steps after it (written by the killed run past its last checkpoint) are purged.
        ``keep_start=True``: those of ``start_step`` itself are kept, for an experiment that logs
        a step's scalars before it checkpoints that step (purging from ``start_step`` lost them: a
        resumed run had one held-out point and one loss point fewer than an uninterrupted one).
        ``keep_start=False``: they are purged too, for one that logs step ``k`` after the
        checkpoint of step ``k`` (``perceive``: it logs the belief of step ``k`` before the world
        moves on), which would otherwise write them twice."""
        if not self.cfg.tensorboard:
            return
        from torch.utils.tensorboard import SummaryWriter
        purge = (start_step + 1 if keep_start else start_step) if start_step > 0 else None
        self.writer = SummaryWriter(log_dir=str(self.dir / "tb"), purge_step=purge)
        if start_step == 0:
            self.writer.add_text("config", "```\n" + self.config_yaml + "\n```", 0)

    def scalars(self, step: int, values: Mapping[str, Any]) -> None:
        """``add_scalar(tag, value, step)`` for each finite entry; tags like ``F/total``."""
        if self.writer is None:
            return
        for k, v in values.items():
            v = float(v)
            if math.isfinite(v):
                self.writer.add_scalar(k, v, step)

    def figure(self, tag: str, fig, step: int = 0, png: str | None = None) -> None:
        """Save ``fig`` as ``<run dir>/<png>`` and log it to tensorboard as an image."""
        if png is not None and self.cfg.figures:
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=110)
            atomic_write_bytes(self.dir / png, buf.getvalue())
        if self.writer is not None:
            self.writer.add_figure(tag, fig, step, close=False)
        import matplotlib.pyplot as plt
        plt.close(fig)

    def finish(self, metrics: Mapping[str, Any], trajectory: Mapping[str, Any] | None = None) -> dict:
        """Write ``metrics.json`` (+ ``trajectory.npz``), log hparams with the final metrics; return
        the metrics plus ``run_dir`` (the run directory, not written into ``metrics.json``)."""
        metrics = dict(metrics)
        metrics.setdefault("wall_time_s", time.perf_counter() - self._t0)
        write_json(self.dir / "metrics.json", metrics)
        if trajectory is not None:
            save_npz(self.dir / "trajectory.npz", **trajectory)
        if self.writer is not None:
            hp = {}
            for k, v in _flat(self.config_dict).items():
                if isinstance(v, bool) or isinstance(v, (int, float, str)):
                    hp[k] = v
                elif v is None:
                    hp[k] = "null"
                else:
                    hp[k] = str(v)
            mets = {f"final/{k}": float(v) for k, v in metrics.items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))}
            if mets:
                self.writer.add_hparams(hp, mets, run_name="hparams")
            self.writer.close()
            self.writer = None
        return {**metrics, "run_dir": str(self.dir)}   # the caller learns where the run lives


def progress(total: int, enabled: bool, desc: str, initial: int = 0):
    """A tqdm bar over simulation steps (disabled: a no-op object with the same methods)."""
    from tqdm.auto import tqdm
    return tqdm(total=total, initial=initial, desc=desc, disable=not enabled, unit="step",
                dynamic_ncols=True, mininterval=0.5, leave=False)
