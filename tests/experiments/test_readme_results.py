"""The README's generated result tables equal what ``python train/readme_tables.py`` builds from
the committed ``results/`` (issue 12), and the check can fail: a changed README number, a changed
or missing results file, each makes it report the block."""
import json
import re
import shutil
from pathlib import Path

import pytest

from torch_aif.experiments import readme_tables as rt

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
RESULTS = REPO / "results"


def test_readme_tables_agree_with_results():
    problems = rt.check(README.read_text(), RESULTS)
    assert problems == [], "README and results/ disagree (run `python train/readme_tables.py`):\n" + \
        "\n".join(problems)


def test_every_block_is_in_the_readme_once():
    names = re.findall(r"<!-- results:([\w-]+) -->", README.read_text())
    assert sorted(names) == sorted(rt.BLOCKS)


def _block(text, name):
    return re.search(rf"<!-- results:{name} -->\n(.*?)<!-- /results:{name} -->", text, re.DOTALL).group(1)


@pytest.fixture
def results_copy(tmp_path):
    dst = tmp_path / "results"
    shutil.copytree(RESULTS, dst, ignore=shutil.ignore_patterns("runs", "*.sh"))
    return dst


def test_check_fails_on_a_changed_readme_number(tmp_path, capsys):
    text = README.read_text()
    block = _block(text, "paper_head")
    count = re.search(r"\b(\d+)/21\b", block)        # a joint-goal count of the table
    assert count, block
    wrong = f"{(int(count.group(1)) + 1) % 22}/21"
    readme = tmp_path / "README.md"
    readme.write_text(text.replace(block, block.replace(count.group(0), wrong, 1)))
    assert rt.main(["--check", "--readme", str(readme), "--results", str(RESULTS)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("README.md: paper_head: 1 line(s) differ") and wrong in err[0]
    # and the rewrite puts the committed number back
    assert rt.main(["--readme", str(readme), "--results", str(RESULTS)]) == 0
    assert readme.read_text() == text


def test_check_fails_on_a_changed_results_file(results_copy):
    f = results_copy / "robust" / "default" / "robust_default_glitch.json"
    m = json.loads(f.read_text())
    m["n_success"] = 10
    f.write_text(json.dumps(m))
    problems = rt.check(README.read_text(), results_copy)
    assert len(problems) == 1 and problems[0].startswith("robust:") and "10/11" in problems[0]


def test_missing_results_file_is_one_line_naming_it(results_copy):
    (results_copy / "pinocchio" / "errors.json").unlink()
    problems = rt.check(README.read_text(), results_copy)
    assert len(problems) == 1 and problems[0].startswith("pinocchio: missing results file: ")
    assert problems[0].endswith("pinocchio/errors.json")


def test_new_any_robot_table_appears_without_code_changes(results_copy):
    src = (results_copy / "any_robot" / "table_gp.csv").read_text()
    (results_copy / "any_robot" / "table_mlp.csv").write_text(src.replace(",gp", ",mlp"))
    body = rt.render("any_robot", results_copy)
    assert "`predictor=mlp` (`table_mlp.csv`)" in body and "table_mlp.csv" in body.splitlines()[-1]
    problems = rt.check(README.read_text(), results_copy)
    assert len(problems) == 1 and problems[0].startswith("any_robot:")


def test_unknown_and_missing_blocks_are_reported():
    text = README.read_text().replace("<!-- results:robust -->", "<!-- results:robustt -->") \
        .replace("<!-- /results:robust -->", "<!-- /results:robustt -->")
    problems = rt.check(text, RESULTS)
    assert any(p.startswith("robust: no '<!-- results:robust -->' block") for p in problems)
    assert any(p.startswith("robustt: unknown block") for p in problems)


@pytest.mark.parametrize("v,s", [(1.3e-4, "1.3e-4"), (0.3048, "0.30"), (1.43, "1.4"), (13.69, "14"),
                                 (131.3, "131"), (0.0999, "0.10"), (4.67e-4, "4.7e-4"), (0.0, "0"),
                                 (float("inf"), "non-finite"), (None, "-"), (2.5e5, "2.5e5")])
def test_sig(v, s):
    assert rt.sig(v) == s


def test_launcher_comparison_names_a_number_that_differs(results_copy):
    """The Ray sweep's table (paper_seeds_ray): one result changed in one job's stage file shows
    as a second differing number of that job, under its key; the other jobs are unchanged."""
    f = results_copy / "sweep" / "paper_seeds_ray" / "predictor=gp,seed=3" / "perceive_metrics.json"
    m = json.loads(f.read_text())
    m["rmse_q"] = m["rmse_q"] * (1 + 1e-12)
    f.write_text(json.dumps(m))
    table = rt.block_paper_seeds_ray(rt.Results(results_copy))
    row = [r for r in table.splitlines() if r.startswith("| gp | 3 |")][0]
    assert "| 2 |" in row and "`perceive.rmse_q`" in row and "`metrics.reach_joint_n`" in row
    assert sum("| 1 | `metrics.reach_joint_n` |" in r for r in table.splitlines()) == 9
