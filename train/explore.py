"""``explore`` experiment, the paper's Fig. 3 (see torch_aif/experiments/explore.py and
configs/explore.yaml).

    python train/explore.py [--config configs/explore.yaml] [key=value ...]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from torch_aif.experiments.config import ConfigError, load_config  # noqa: E402
from torch_aif.experiments.explore import run_explore  # noqa: E402
from torch_aif.experiments.schemas_explore import ExploreConfig  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "explore.yaml"
run = run_explore  # the old name


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="train/explore.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="YAML config (default: configs/explore.yaml)")
    p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. duration=10 sim.dt=0.002")
    args = p.parse_args(argv)
    try:
        cfg = load_config(ExploreConfig, args.config, args.overrides)
        metrics = run_explore(cfg)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    d = Path(metrics["run_dir"])
    print(f"explored {metrics['sim_time_s']:g} s simulated in {metrics['sim_wall_s']:.1f} s wall "
          f"({metrics['steps_per_s']:.0f} steps/s, {metrics['sim_cpu_s']:.1f} s CPU); joint-pair grids {100 * metrics['window_pair_grid_fraction']:.0f}% visited, "
          f"{100 * metrics['near_limit_fraction']:.1f}% of the time near a limit, "
          f"{100 * metrics['visible_fraction']:.0f}% visible")
    for what, path in (("run dir", d), ("config", d / "config.yaml"), ("figure", d / "fig3_exploration.png"),
                       ("metrics", d / "metrics.json"), ("trajectory", d / "trajectory.npz"),
                       ("tensorboard", d / "tb")):
        if path.exists():
            print(f"{what:12s} {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
