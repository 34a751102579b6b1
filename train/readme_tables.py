#!/usr/bin/env python
"""Rewrite the README's result tables from the committed files under results/
(see torch_aif/experiments/readme_tables.py).

    python train/readme_tables.py [--check]
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from torch_aif.experiments.readme_tables import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
