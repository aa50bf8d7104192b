"""`rcp demo` (`make demo`): the shipped weights on a small grid, beside the committed figures and the paper's."""

import json
import shutil
from pathlib import Path

import pytest
from conftest import one_line_error, rcp

from rcp_maniskill.demo import DEMO_METHODS, SETTINGS, demo_cells, demo_table

ROOT = Path(__file__).resolve().parents[1]


def _record(cell, wins, sha="abc"):
    return dict(task=cell.task, method=cell.method, seed=cell.seed, distractor=cell.distractor, loc=cell.loc,
                shift=0.0, checkpoint_sha256=sha, episodes=[dict(success=w) for w in wins])


def test_the_table_puts_the_demo_beside_the_committed_cells_and_the_paper(tmp_path):
    """The committed cell's first episodes are the demo's scenes; another checkpoint's cell is not
    compared; the paper's RcP with the self-distractor at Back(L) is 62.7 %, without one 90 %."""
    cells = demo_cells("ur5")
    assert len(cells) == len(DEMO_METHODS) * len(SETTINGS) and {c.scenes for c in cells} == {1}
    demo = [_record(c, [True, False]) for c in cells]
    rcp_none = next(c for c in cells if c.method == "rcp" and c.distractor == "none")
    rcp_front = next(c for c in cells if c.method == "rcp" and c.loc == "front")
    rcp_none.path(tmp_path).parent.mkdir(parents=True)
    rcp_none.path(tmp_path).write_text(json.dumps(_record(rcp_none, [True, True] + [False] * 48)))
    rcp_front.path(tmp_path).write_text(json.dumps(_record(rcp_front, [True] * 50, sha="other")))
    lines = demo_table("ur5", demo, tmp_path).splitlines()
    def row(label: str) -> list[str]:  # RcP's (the first) row of that label
        return [v.strip() for v in next(line for line in lines if label in line).split("|")[3:-1]]

    assert lines[2].startswith("| **RcP** | this demo (2 episodes)") and row("this demo")[0].startswith("50 [")
    assert row("committed, the same 2 scenes")[0].startswith("100 [")
    full = row("committed (50 episodes)")
    assert full[0].startswith("4 [") and full[4] == "–"  # front: other weights, not compared
    assert row("the paper") == ["90", "63", "87", "81", "74", "–"]


def test_bad_values_are_one_line_and_write_nothing(tmp_path):
    for args, word in ((("--episodes", "0"), "--episodes 0"), (("--task", "xarm"), "xarm"),
                       (("--out", "results", "--results", "results"), "--out results")):
        r = rcp("demo", *args, "--workers", "1") if "--out" in args else rcp("demo", *args, "--out", tmp_path / "d")
        assert word in one_line_error(r)
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_the_demo_runs_the_shipped_weights(tmp_path, monkeypatch):
    """One episode per cell from the shipped UR5 weights: the contact sheet, every cell, and the table."""
    import dataclasses

    import rcp_maniskill.demo as demo
    from rcp_maniskill.config.eval import EvalConfig

    # two of its settings (the table's every column is tested above): 4 cells of one episode, of a
    # few closed-loop steps (the profile's other settings kept: how long an episode runs is not the demo's)
    monkeypatch.setattr(demo, "SETTINGS", (("none", "none"), ("self", "front")))
    profile = EvalConfig.from_profile
    monkeypatch.setattr(EvalConfig, "from_profile",
                        classmethod(lambda cls, name, **kw: dataclasses.replace(profile(name, **kw), max_steps=4)))
    results = tmp_path / "results"
    shutil.copytree(ROOT / "results" / "ur5" / "weights", results / "ur5" / "weights")
    if (ROOT / "results" / "ur5" / "cells").is_dir():
        shutil.copytree(ROOT / "results" / "ur5" / "cells", results / "ur5" / "cells")
    out = tmp_path / "demo"
    # (in this process: its envs share the session's render device; `run_grid`'s worker pool is
    # test_eval's `test_a_grid_with_a_deadline_...[2]`)
    r = rcp("demo", "--episodes", "1", "--workers", "1", "--out", out, "--results", results)
    assert r.exit_code == 0, r.output
    assert (out / "ur5" / "distractor_grid.png").stat().st_size > 10_000
    for cell in demo.demo_cells("ur5"):
        rec = json.loads(cell.path(out).read_text())
        assert len(rec["episodes"]) == 1 and rec["config"]["max_steps"] == 4 and rec["config"]["episodes"] == 1
    table = (out / "ur5" / "demo.md").read_text()
    assert "this demo (1 episodes)" in table and "the paper" in table


@pytest.mark.slow
def test_the_contact_sheets_frames_are_those_of_an_env_built_at_each_location():
    """`frames_at_every_location` moves one env's distractor instead of building one env per
    location: the frames are the same (within one intensity level of the renderer)."""
    import numpy as np

    from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, TASKS
    from rcp_maniskill.preview import frames_at_every_location, render_frame

    frames = frames_at_every_location(TASKS["panda"], "self")
    assert set(frames) == set(DISTRACTOR_LOCATIONS)
    built = render_frame(TASKS["panda"], "self", "side")
    assert np.abs(built.astype(int) - frames["side"].astype(int)).max() <= 1
    assert not np.array_equal(frames["side"], frames["back_left"])
