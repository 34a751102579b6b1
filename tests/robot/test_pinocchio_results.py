"""``results/pinocchio/errors.json`` (the README's Pinocchio figures) is what
``bench/bench_pinocchio.py`` measures now: the same cases, and errors within 10x of a fresh
measurement (the README once quoted forward-dynamics errors ~100x above the comparison's)."""
import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("pinocchio")  # test-only dependency (the [test] extra)

REPO = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_pinocchio", REPO / "bench" / "bench_pinocchio.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_kept_errors_match_a_fresh_measurement():
    kept = {r["robot"]: r for r in json.loads((REPO / "results/pinocchio/errors.json").read_text())["rows"]}
    fresh = {r["robot"]: r for r in _bench().measure()}
    assert sorted(kept) == sorted(fresh), "rerun `python bench/bench_pinocchio.py` (cases changed)"
    for robot, r in fresh.items():
        for k in ("M_rel", "ID_rel", "FD_rel"):
            a, b = kept[robot][k], r[k]
            assert max(a, b) <= 10 * max(min(a, b), 1e-17), (robot, k, a, b)
            assert b <= 1e-9, (robot, k, b)   # the bound the tests assert
