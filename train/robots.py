#!/usr/bin/env python
"""The any-robot protocol (see torch_aif/experiments/robots.py): one table row per robot.

    python train/robots.py [--robots default,arm3dof,ur5,panda] [--predictor analytic|mlp|gp] [key=value ...]
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from torch_aif.experiments.robots import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
