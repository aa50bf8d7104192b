"""Docs generated from the tool: the README's results tables are what `rcp report` writes from the
committed cells (no env: cell files only)."""

import json
from pathlib import Path

import pytest

from conftest import rcp
from rcp_maniskill.config.choices import REPORTED_SCENES, VALIDATION_SCENES
from rcp_maniskill.readme import BLOCK, CLOSE, opening, readme_table, with_tables

ROOT = Path(__file__).resolve().parents[1]


def _cell(method, seed, kind, loc, rate, n=10, scenes=REPORTED_SCENES):
    eps = [dict(scene_seed=j, success=j < round(rate * n), steps=20, translation_error_m=0.01, yaw_error_deg=3.0,
                tcp_position=[0.0, 0.0, 0.1]) for j in range(n)]
    return dict(task="ur5", method=method, seed=seed, distractor=kind, loc=loc, shift=0.0, success_rate=rate,
                episodes=eps, label={"rcp": "RcP", "ssm": "SSM"}[method], git_commit="abc123",
                train_config=dict(profile="cpu"), scenes=scenes)


def test_the_readmes_results_tables_are_what_rcp_report_writes_from_the_committed_cells():
    readme = (ROOT / "README.md").read_text()
    tasks = [m.group(1) for m in BLOCK.finditer(readme)]
    assert tasks == ["ur5", "panda"], tasks
    assert with_tables(readme, ROOT / "results") == readme, (
        "the README's results tables differ from the cells: run `rcp report` and commit README.md")


def test_a_marked_block_is_rewritten_from_the_cells_and_the_text_around_it_is_kept(tmp_path):
    cells = [_cell(m, s, kind, loc, r) for s in (0, 1) for m, r in (("rcp", 0.8), ("ssm", 0.4))
             for kind, loc in (("none", "none"), ("self", "front"), ("self", "side"), ("plant", "front"))]
    cells += [_cell("rcp", 0, "self", "back_left", 1.0, scenes=VALIDATION_SCENES)]  # (never in a table)
    folder = tmp_path / "results" / "ur5" / "cells"
    folder.mkdir(parents=True)
    for i, c in enumerate(cells):
        (folder / f"c{i}.json").write_text(json.dumps(c))
    table = readme_table(cells, "ur5")
    # the mean over run seeds [Wilson 95 % over the pooled episodes] / the paper's; partial: how many cells are in
    assert "| mean [95 %], 16 of 96 cells in | no distractor | self | all kinds |" in table
    assert "| RcP | 80 [58–92] / 90 | **80 [65–90]** / 76.2 | **80 [68–88]** / 76.4 |" in table
    assert "| SSM | 40 [22–61] / 86 | 40 [26–55] / 27.7 | 40 [29–53] / 31.9 |" in table
    panda = readme_table([dict(c, task="panda") for c in cells], "panda")  # the paper has no grid for it
    assert "| RcP | 80 [58–92] | **80 [65–90]** | **80 [68–88]** |" in panda
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{opening('ur5')}\nold table\n{CLOSE}\n{opening('panda')}\nkept\n{CLOSE}\nend\n")
    result = rcp("report", "--results", tmp_path / "results")
    assert result.exit_code == 0, result.output
    assert f"wrote {readme}" in result.output
    assert readme.read_text() == f"intro\n{opening('ur5')}\n\n{table}\n{CLOSE}\n{opening('panda')}\nkept\n{CLOSE}\nend\n"


@pytest.mark.parametrize("task", ["ur5", "panda"])
def test_every_committed_cell_names_a_shipped_weight_file_it_matches(task):
    """Each cell under results/<task>/cells/ ran the weights file it names, as that file is now: the
    file's digest is the one the cell records, and the file's own contents digest still holds."""
    from rcp_maniskill.checkpoints import file_sha, read_checkpoint
    from rcp_maniskill.layout import cells_dir

    cells = sorted(cells_dir(ROOT / "results", task).glob("*.json"))
    assert len(cells) >= 90  # at least the validation scenes' no-distractor and shift cells of 3 methods x 3 seeds
    checked = {}
    for path in cells:
        cell = json.loads(path.read_text())
        if cell.get("reference"):  # the expert's row: it names the planner's source and its digest
            assert cell["checkpoint"] == "rcp_maniskill/demos/expert.py" and cell["method"] == "expert", path.name
            assert cell["checkpoint_sha256"] == file_sha(ROOT / cell["checkpoint"]), path.name
            continue
        weights = ROOT / cell["checkpoint"]
        if weights not in checked:
            read_checkpoint(weights)  # raises if the file's contents no longer match its digest
            checked[weights] = file_sha(weights)
        assert cell["checkpoint_sha256"] == checked[weights], path.name
        method, seed = weights.stem.split("__seed")
        assert (cell["task"], cell["method"], cell["seed"]) == (task, method, int(seed)), path.name
