#!/usr/bin/env python
"""``explore`` experiment, the paper's Fig. 3 (see torch_aif/experiments/explore.py and configs/explore.yaml).

    python train/explore.py [--config-name explore] [key=value ...] [-m key=a,b ...]
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from torch_aif.experiments.cli import run_script  # noqa: E402


def main(cfg):
    from torch_aif.experiments.explore import run_explore
    return run_explore(cfg)


if __name__ == "__main__":
    run_script("explore", main)
