"""Config schema of ``train/explore.py`` (the paper's Fig. 3: Matsuoka exploration).

Composed like every experiment (``compose("explore", overrides)``, ``configs/explore.yaml``); the robot, sim and
oscillator sections are the shared schemas of :mod:`torch_aif.experiments.schemas`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .config import ConfigError
from .schemas import DTYPES, check_device, OscillatorConfig, RobotConfig, SimConfig, ge, gt0, one_of


@dataclass
class ExploreConfig:
    """Drive one arm with the Matsuoka oscillator for ``duration`` s; plot and log its path."""
    name: str = ""                           # run directory <out_dir>/explore/<name>; "" = UTC timestamp
    out_dir: str = "runs"
    seed: int = 0                            # oscillator seed (+ oscillator.seed_offset); sim noise seed
    dtype: str = "float64"
    device: str = "cpu"
    threads: int = 0                         # torch.set_num_threads; 0 = torch default
    duration: float = 60.0                   # s simulated
    log_period: float = 0.01                 # s simulated between tensorboard scalar points
    coverage_bins: int = 10                  # joint-space grid per joint for the coverage metric
    limit_margin: float = 0.05               # rad: "near a joint limit" for the metric
    tensorboard: bool = True
    figures: bool = True
    progress: bool = False                   # tqdm progress bar
    robot: RobotConfig = field(default_factory=RobotConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    oscillator: OscillatorConfig = field(default_factory=OscillatorConfig)

    def check(self, prefix: str) -> None:
        if "/" in self.name or self.name in (".", ".."):
            raise ConfigError(f"{prefix}name: must be a directory name (or empty), got {self.name!r}")
        one_of(prefix, "dtype", self.dtype, DTYPES)
        check_device(prefix, self.device)
        ge(prefix, "threads", self.threads, 0)
        gt0(prefix, "duration", self.duration)
        gt0(prefix, "log_period", self.log_period)
        ge(prefix, "coverage_bins", self.coverage_bins, 1)
        gt0(prefix, "limit_margin", self.limit_margin)
        if self.duration < self.sim.dt:
            raise ConfigError(f"{prefix}duration: must be >= sim.dt ({self.sim.dt}), got {self.duration}")
