"""Anyone's policy on the benchmark: `rcp eval --policy`, `evaluate_policy`, `rcp eval --weights`, `--rerun`."""

import json
from pathlib import Path

import pytest

from conftest import one_line_error, rcp

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = "examples.proprio_reach_policy:make_policy"
ONE_CELL = ["--distractor", "none", "--profile", "smoke", "--episodes", "1"]


@pytest.fixture()
def short_episodes(monkeypatch):
    """Every profile's episodes cut to 8 steps (what these tests check is where the cells go and
    which scenes they saw, not how far the example policy gets)."""
    import dataclasses

    from rcp_maniskill.config.eval import EvalConfig

    profile = EvalConfig.from_profile
    monkeypatch.setattr(EvalConfig, "from_profile",
                        classmethod(lambda cls, name, **kw: dataclasses.replace(profile(name, **kw), max_steps=8)))


def _files(*roots: Path) -> dict:
    """Every file under `roots` with its size and modification time."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for root in roots for p in Path(root).rglob("*")}


def test_the_example_policy_runs_one_cell_and_rcp_report_shows_its_row(tmp_path, short_episodes, monkeypatch):
    """The docs' example end to end: one cell written like a built-in one under its --name, marked
    external with the module's digest; a second call reads it and says how to run it again; the
    report has its row."""
    from rcp_maniskill.checkpoints import file_sha
    from rcp_maniskill.cell_files import CELL_KEYS

    monkeypatch.chdir(ROOT)  # (MODULE is imported from the current folder, as `python -m` would)
    out = tmp_path / "out"
    r = rcp("eval", "--policy", EXAMPLE, "--name", "p-reach", *ONE_CELL, "--out", out)
    assert r.exit_code == 0, r.output
    assert "0 cells read, 1 episodes run" in r.stdout
    cell = json.loads((out / "ur5" / "cells" / "p-reach__seed0__none__none__shift+0.00__scenes1.json").read_text())
    assert set(CELL_KEYS) <= set(cell) and cell["method"] == "p-reach" and len(cell["episodes"]) == 1
    assert cell["config"]["max_steps"] == 8 and 1 <= cell["episodes"][0]["steps"] <= 8
    digest = file_sha(ROOT / "examples" / "proprio_reach_policy.py")
    assert cell["external"] == dict(module="examples.proprio_reach_policy", factory="make_policy",
                                    path=str(ROOT / "examples" / "proprio_reach_policy.py"), file_sha=digest)
    again = rcp("eval", "--policy", EXAMPLE, "--name", "p-reach", *ONE_CELL, "--out", out)
    assert again.exit_code == 0 and "1 cells read, 0 episodes run" in again.stdout, again.output
    assert "--rerun" in again.stdout and "another --out" in again.stdout
    report = rcp("report", "--results", out)
    assert report.exit_code == 0, report.output
    table = (out / "ur5" / "table.md").read_text()
    assert "| **Self** | p-reach (external) |" in table and "**No distractor:** p-reach (external) 0.0 ± 0.0" in table


@pytest.mark.slow
def test_the_python_api_meets_the_clis_paired_scenes_and_rerun_runs_a_current_cell_again(tmp_path, short_episodes, monkeypatch):
    """`evaluate_policy` writes the cell `rcp eval --policy` would (the same paired episodes); a cell
    without the module's digest is not current for the CLI (set aside and rerun); `--rerun` runs a
    current one again."""
    from rcp_maniskill.evaluate import evaluate_policy
    from rcp_maniskill.external import load_external

    monkeypatch.chdir(ROOT)
    out = tmp_path / "out"
    api = evaluate_policy(load_external(EXAMPLE).policy, "ur5", episodes=1, profile="smoke", name="p-reach", out=out)
    path = out / "ur5" / "cells" / "p-reach__seed0__none__none__shift+0.00__scenes1.json"
    assert json.loads(path.read_text()) == api and "external" not in api
    r = rcp("eval", "--policy", EXAMPLE, "--name", "p-reach", *ONE_CELL, "--out", out)
    assert r.exit_code == 0 and "0 cells read, 1 episodes run" in r.stdout, r.output
    cli = json.loads(path.read_text())
    assert [e["scene_seed"] for e in api["episodes"]] == [e["scene_seed"] for e in cli["episodes"]]
    assert api["episodes"][0]["tcp_position"] == pytest.approx(cli["episodes"][0]["tcp_position"], abs=1e-5)
    assert len(list((out / "ur5" / "cells_stale").glob("p-reach__*.json"))) == 1
    mtime = path.stat().st_mtime_ns
    rerun = rcp("eval", "--policy", EXAMPLE, "--name", "p-reach", *ONE_CELL, "--out", out, "--rerun")
    assert rerun.exit_code == 0 and "0 cells read, 1 episodes run" in rerun.stdout, rerun.output
    assert path.stat().st_mtime_ns != mtime


@pytest.fixture()
def bad_policies(tmp_path):
    """A folder of policy modules that fail in each way a user's might."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "raises.py").write_text("def make():\n    raise RuntimeError('no GPU here')\n")
    (folder / "shape.py").write_text("import numpy as np\n\ndef make():\n    return lambda obs: np.zeros(5)\n")
    (folder / "broken.py").write_text("import no_such_package_xyz\n")
    return folder


def test_bad_policy_values_are_one_line_exit_2_and_write_nothing(bad_policies, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "out"
    cases = [
        (["--policy", "examples.proprio_reach_policy", "--name", "x"], "must be MODULE:FACTORY"),
        (["--policy", "no_such_module_xyz:make", "--name", "x"], "no module named 'no_such_module_xyz'"),
        (["--policy", f"{bad_policies / 'missing.py'}:make", "--name", "x"], "is not a file"),
        (["--policy", "examples.proprio_reach_policy:nope", "--name", "x"], "has no callable 'nope'"),
        (["--policy", f"{bad_policies / 'raises.py'}:make", "--name", "x"], "make() raised RuntimeError: no GPU here"),
        (["--policy", f"{bad_policies / 'broken.py'}:make", "--name", "x"], "raised ModuleNotFoundError: No module named 'no_such_package_xyz'"),
        (["--policy", f"{bad_policies / 'shape.py'}:make", "--name", "x"], "an action of shape (5,), not a (6,) twist"),
        (["--policy", EXAMPLE], "--policy needs --name NAME"),
        (["--policy", EXAMPLE, "--name", "rcp"], "--name 'rcp' is a built-in row's name"),
        (["--policy", EXAMPLE, "--name", "a__b"], "--name 'a__b' must be"),
        (["--policy", EXAMPLE, "--name", "x", "--method", "ssm"], "and --method"),
        (["--policy", EXAMPLE, "--name", "x", "--workers", "2"], "--workers 2: an external policy runs in this process"),
    ]
    for args, needle in cases:
        before = _files(tmp_path, ROOT / "examples")
        result = rcp("eval", *args, *ONE_CELL, "--out", out)
        line = one_line_error(result)
        assert needle in line, (args, line)
        assert result.output.strip() == line.strip(), (args, result.output)
        assert _files(tmp_path, ROOT / "examples") == before and not out.exists(), (args, "wrote files")


def test_eval_weights_into_an_empty_out_runs_episodes_then_reads_them(smoke_runs, tmp_path, monkeypatch):
    """`--weights DIR` evaluates shipped files from anywhere into a new --out (which holds no
    weights); called again it reads the current cell and runs nothing."""
    from rcp_maniskill.checkpoints import export_weights
    from rcp_maniskill.layout import run_dir

    shipped = tmp_path / "shipped"
    export_weights(run_dir(smoke_runs, "ur5", "ssm", 0), shipped / "ssm__seed0.pt")
    monkeypatch.chdir(tmp_path)  # no runs/ and no results/ here
    out = tmp_path / "new"
    r = rcp("eval", "--weights", shipped, *ONE_CELL, "--out", out)
    assert r.exit_code == 0, r.output
    assert f"the shipped weights in {shipped}" in r.stdout and "0 cells read, 1 episodes run" in r.stdout
    path = out / "ur5" / "cells" / "ssm__seed0__none__none__shift+0.00__scenes1.json"
    assert json.loads(path.read_text())["checkpoint"] == str(shipped / "ssm__seed0.pt")
    again = rcp("eval", "--weights", shipped, *ONE_CELL, "--out", out)
    assert again.exit_code == 0 and "1 cells read, 0 episodes run" in again.stdout and "--rerun" in again.stdout
