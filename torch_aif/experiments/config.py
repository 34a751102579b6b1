"""Typed configs: dataclass schemas filled from YAML plus ``key=value`` overrides (OmegaConf).

``load_config(schema_cls, path=None, overrides=())`` returns a validated dataclass instance.
Any problem (unknown key, wrong type, out-of-range value, missing file) raises
:class:`ConfigError` with a one-line message that names the key's full path.
Range checks live in each schema's ``validate()`` method (called recursively after loading).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException


class ConfigError(ValueError):
    """A config problem; the message is one line and names the key's full path."""


def _one_line(e: Exception) -> str:
    msg = str(e).strip().splitlines()
    full_key = next((m.split(":", 1)[1].strip() for m in msg if m.strip().startswith("full_key:")), None)
    head = msg[0] if msg else type(e).__name__
    return f"{full_key}: {head}" if full_key else head


def _yaml_error(path, e: Exception) -> ConfigError:
    """A YAML syntax error as one line: ``<file>:<line>:<column>: <problem>``."""
    mark = getattr(e, "problem_mark", None)
    where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
    what = getattr(e, "problem", None) or str(e).strip().splitlines()[0]
    return ConfigError(f"{where}: YAML syntax error: {what}")


def _read_yaml(path) -> Any:
    try:
        with open(path) as fh:
            return yaml.safe_load(fh) or {}
    except yaml.YAMLError as e:
        raise _yaml_error(path, e) from None


def check_config_dir_yaml(cdir: Path) -> None:
    """Parse every YAML file of a config directory once, so that a syntax error is one line
    naming the file (Hydra would raise it deep inside composition)."""
    for p in sorted(Path(cdir).rglob("*.yaml")):
        _read_yaml(p)


def validate(cfg: Any, prefix: str = "") -> None:
    """Recursively call ``validate(prefix)`` on every dataclass node that defines one."""
    if not dataclasses.is_dataclass(cfg):
        return
    for f in dataclasses.fields(cfg):
        validate(getattr(cfg, f.name), f"{prefix}{f.name}.")
    if hasattr(cfg, "check"):
        try:
            cfg.check(prefix)
        except ConfigError:
            raise
        except (ValueError, TypeError) as e:  # e.g. AgentConfig.check raises ValueError(prefix + ...)
            raise ConfigError(str(e).strip().splitlines()[0]) from None


def load_config(schema_cls, path: str | Path | None = None, overrides: Sequence[str] = ()):
    """Load ``path`` (YAML) over the defaults of ``schema_cls``, apply ``overrides`` (``a.b=1``)."""
    try:
        base = OmegaConf.structured(schema_cls)
        layers = [base]
        if path is not None:
            path = Path(path)
            if not path.is_file():
                raise ConfigError(f"config file not found: {path}")
            data = _read_yaml(path)
            if not isinstance(data, dict):
                raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
            layers.append(OmegaConf.create(data))
        if overrides:
            for o in overrides:
                if "=" not in o:
                    raise ConfigError(f"override {o!r} is not of the form key=value")
            layers.append(OmegaConf.from_dotlist(list(overrides)))
        merged = OmegaConf.merge(*layers)
        cfg = OmegaConf.to_object(merged)
    except ConfigError:
        raise
    except OmegaConfBaseException as e:
        raise ConfigError(_one_line(e)) from None
    validate(cfg)
    return cfg


def to_yaml(cfg) -> str:
    """The resolved config as YAML (saved with every run)."""
    return OmegaConf.to_yaml(OmegaConf.structured(cfg))


# ============================================================================ Hydra composition
# The experiments compose their configs with Hydra's compose API: config groups (robot, sim,
# g_v, h, agent), ``key=value`` overrides, group choices (``h=gp``) and sweep syntax
# (``seed=0,1,2``, expanded by :func:`expand_sweep`). The structured schemas are registered in
# Hydra's ConfigStore as ``<experiment>_schema`` and named first in each YAML's defaults list, so
# every file and override is type-checked against them.

def default_config_dir() -> Path:
    """``$TORCH_AIF_CONFIG_DIR``, else ``./configs`` when it exists, else the repo's ``configs/``."""
    import os
    env = os.environ.get("TORCH_AIF_CONFIG_DIR")
    if env:
        return Path(env).expanduser().resolve()
    cwd = Path.cwd() / "configs"
    if cwd.is_dir():
        return cwd.resolve()
    return (Path(__file__).resolve().parents[2] / "configs")


_REGISTERED = False


def register_schemas() -> None:
    """Store every experiment schema in Hydra's ConfigStore (idempotent)."""
    global _REGISTERED
    if _REGISTERED:
        return
    from hydra.core.config_store import ConfigStore
    from .schemas import SCHEMAS
    from .schemas_explore import ExploreConfig
    cs = ConfigStore.instance()
    for name, cls in {**SCHEMAS, "explore": ExploreConfig}.items():
        cs.store(name=f"{name}_schema", node=cls)
    _REGISTERED = True


def _hydra_one_line(e: BaseException) -> str:
    """Turn a Hydra / OmegaConf composition error into one line naming the key."""
    from hydra.errors import MissingConfigException
    # the deepest OmegaConf error carries full_key
    cause = e
    while cause is not None:
        if isinstance(cause, OmegaConfBaseException) and getattr(cause, "full_key", None):
            head = str(cause).strip().splitlines()[0]
            if "is not in struct" in head:  # a new entry of an options mapping
                head = (f"unknown key (new entries of an options mapping need a leading '+': "
                        f"+{cause.full_key}=...)")
            return f"{cause.full_key}: {head}"
        cause = cause.__cause__ or cause.__context__
    text = str(e).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if isinstance(e, MissingConfigException):
        # "In 'learn': Could not find 'h/foo'" + "Available options in 'h':" + options
        import re
        m = re.search(r"Could not find '([^'/]+)/([^']+)'", text)
        if m:
            group, choice = m.groups()
            opts = getattr(e, "options", None) or []
            avail = f" (choose from {', '.join(sorted(opts))})" if opts else ""
            return f"{group}: unknown choice {choice!r}{avail}"
        m = re.search(r"Cannot find primary config '([^']+)'", text)
        if m:
            return f"--config-name: no config {m.group(1)!r} in the config directory"
    if lines:
        import re
        m = re.match(r"Could not override '([^']+)'", lines[0])
        if m:
            return f"{m.group(1)}: unknown key"
        m = re.search(r"An item is already at '([^']+)'", text)
        if m:
            return f"{m.group(1)}: already set; override it without the leading '+'"
    return " ".join(lines[:1]) if lines else type(e).__name__


def compose(config_name: str, overrides: Sequence[str] = (), config_dir: str | Path | None = None):
    """Compose ``<config_dir>/<config_name>.yaml`` with ``overrides``; return the validated dataclass.

    Raises :class:`ConfigError` (one line, naming the key) for any problem.
    """
    from hydra import compose as hydra_compose, initialize_config_dir
    from hydra.errors import HydraException
    register_schemas()
    cdir = Path(config_dir).expanduser().resolve() if config_dir else default_config_dir()
    if not cdir.is_dir():
        raise ConfigError(f"--config-dir: not a directory: {cdir}")
    for o in overrides:
        if "=" not in o:
            raise ConfigError(f"override {o!r} is not of the form key=value")
    check_config_dir_yaml(cdir)
    try:
        with initialize_config_dir(config_dir=str(cdir), version_base="1.3"):
            dcfg = hydra_compose(config_name=config_name, overrides=list(overrides))
        cfg = OmegaConf.to_object(dcfg)
    except ConfigError:
        raise
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(_hydra_one_line(e)) from None
    except (ValueError, TypeError) as e:  # a schema's __post_init__
        raise ConfigError(str(e).strip().splitlines()[0]) from None
    validate(cfg)
    return cfg


def expand_sweep(overrides: Sequence[str]) -> list[list[str]]:
    """Hydra sweep syntax -> the cartesian product of plain override lists.

    ``["seed=0,1", "h=mlp,gp", "learn.duration=5"]`` -> 4 lists (seed-major order). Also
    accepts ``range(0,3)`` and the other Hydra sweep forms.
    """
    import itertools
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as e:
        raise ConfigError(_hydra_one_line(e)) from None
    axes = []
    for ov, raw in zip(parsed, overrides):
        if ov.is_sweep_override():
            key = raw.split("=", 1)[0]
            axes.append([f"{key}={v}" for v in ov.sweep_string_iterator()])
        else:
            axes.append([raw])
    return [list(c) for c in itertools.product(*axes)]
