"""Evaluation and reporting: cell files, resume, pairing, tables from synthetic cells, bad input."""

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import one_line_error, rcp
from rcp_maniskill.cell_files import CELL_KEYS, load_cells
from rcp_maniskill.evaluate import SHIFT_SWEEP, Cell, Policy, grid_cells, make_eval_env, rollout, run_grid, scene_seed
from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, REPORTED_SCENES, SPAWNED_KINDS as KINDS, VALIDATION_SCENES
from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.policies import EXPERT, EXPERT_LABEL
from rcp_maniskill.protocol.benchmark import write_all_reports
from rcp_maniskill.report import shift_md, table_md, write_reports
from rcp_maniskill.layout import find_runs

TINY = EvalConfig(episodes=2, max_steps=4)


def _ckpts(runs):
    return {(m, s): c for m, s, c in find_runs(runs, "ur5")}


def test_cell_json_round_trips_grid_resumes_and_cells_of_other_weights_or_unreadable_are_rerun(smoke_runs, tmp_path):
    """One grid of two cells, then two later calls: a lost cell alone is redone; a cell of other
    weights and one cut short on disk are set aside (kept) and rerun."""
    ckpts = _ckpts(smoke_runs)
    cells = grid_cells("ur5", sorted(ckpts), "self", "front", [0.0])
    assert len(cells) == 2
    records = run_grid(cells, ckpts, TINY, tmp_path).records
    for cell, rec in zip(cells, records):
        on_disk = json.loads(cell.path(tmp_path).read_text())
        assert on_disk == rec and set(CELL_KEYS) <= set(rec)
        assert (rec["task"], rec["method"], rec["distractor"], rec["loc"], rec["shift"]) == ("ur5", cell.method, "self", "front", 0.0)
        assert len(rec["episodes"]) == 2 and {"scene_seed", "success", "steps", "translation_error_m",
                                              "yaw_error_deg"} <= set(rec["episodes"][0])
        assert rec["checkpoint_sha256"] and "git_commit" in rec and rec["config"]["episodes"] == 2
        run_config = json.loads((smoke_runs / "ur5" / cell.method / "seed0" / "config.json").read_text())
        assert rec["data_fingerprint"] == run_config["data_fingerprint"]  # which demos the policy learned from
        assert all(1 <= e["num_targets"] <= 3 for e in rec["episodes"])
        assert rec["provenance"]["versions"]["mani-skill"]
    assert load_cells(tmp_path, "ur5") == sorted(records, key=lambda r: cells[[c.method for c in cells].index(r["method"])].name)
    # a killed grid: one cell finished, one lost -> only the lost one is redone
    kept, lost = cells[0].path(tmp_path), cells[1].path(tmp_path)
    mtime = kept.stat().st_mtime_ns
    lost.unlink()
    run_grid(cells, ckpts, TINY, tmp_path)
    assert kept.stat().st_mtime_ns == mtime and lost.exists()
    # as if the kept cell's run had been retrained since, and the other cell cut short on disk
    old_weights, corrupt = cells[0].path(tmp_path), cells[1].path(tmp_path)
    rec = json.loads(old_weights.read_text())
    current_sha, rec["checkpoint_sha256"] = rec["checkpoint_sha256"], "0123456789abcdef"
    old_weights.write_text(json.dumps(rec))
    corrupt.write_text('{"task": "ur5", "succ')
    run_grid(cells, ckpts, TINY, tmp_path)
    stale = tmp_path / "ur5" / "cells_stale"
    assert json.loads((stale / f"{cells[0].name}.0123456789abcdef.json").read_text()) == rec  # kept, not lost
    assert (stale / f"{cells[1].name}.unreadable.json").read_text() == '{"task": "ur5", "succ'
    assert json.loads(old_weights.read_text())["checkpoint_sha256"] == current_sha
    assert [c["checkpoint_sha256"] for c in load_cells(tmp_path, "ur5")] == [
        json.loads(c.path(tmp_path).read_text())["checkpoint_sha256"] for c in cells]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_grid_with_a_deadline_starts_no_cell_expected_to_end_after_it(smoke_runs, tmp_path, workers):
    """A deadline already past: only the first cell of each worker runs (nothing measured yet), the
    others are left for a later call, which runs just those. (One cell more than workers: the
    first call leaves one cell, whatever the number of workers.)"""
    import time

    ckpts = _ckpts(smoke_runs)
    cells = grid_cells("ur5", sorted(ckpts), "none", "none", [0.0, 0.05])[: workers + 1]
    assert len(cells) == workers + 1
    short = EvalConfig(episodes=1, max_steps=2)  # (what is measured here is which cells start, not their episodes)
    grid = run_grid(cells, ckpts, short, tmp_path, workers=workers, deadline=time.time())
    records, ran = grid.records, [c for c in cells if c.path(tmp_path).exists()]
    assert len(records) == len(ran) == grid.ran == workers
    assert [r["method"] for r in records] == [c.method for c in ran]
    mtimes = {c.name: c.path(tmp_path).stat().st_mtime_ns for c in ran}
    rest = run_grid(cells, ckpts, short, tmp_path, workers=workers)
    assert len(rest.records) == len(cells) and rest.ran == 1  # only the cell left ran
    assert {c.name: c.path(tmp_path).stat().st_mtime_ns for c in ran} == mtimes


def test_paired_episodes_see_identical_initial_scenes(smoke_runs):
    ckpts = _ckpts(smoke_runs)
    firsts = {}
    for method in ("rcp", "ssm"):
        for kind, loc in (("none", "none"), ("self", "front")):
            cell = Cell("ur5", method, 0, kind, loc, 0.0)
            policy = Policy(ckpts[(method, 0)], "ur5")
            env = make_eval_env("ur5", cell, policy.image_size)
            seen = []

            def recording(obs, seen=seen, policy=policy):
                seen.append((obs["sensor_data"]["base_camera"]["rgb"][0].numpy().copy(),
                             env.unwrapped.grasp_poses()[0].numpy().copy()))
                return policy(obs)

            rollout(env, recording, scene_seed(0, 3), EvalConfig(max_steps=1))
            env.close()
            firsts[(method, kind)] = seen[0]
    np.testing.assert_array_equal(firsts[("rcp", "none")][0], firsts[("ssm", "none")][0])  # same first frame
    np.testing.assert_array_equal(firsts[("rcp", "self")][0], firsts[("ssm", "self")][0])
    np.testing.assert_array_equal(firsts[("rcp", "none")][1], firsts[("rcp", "self")][1])  # same targets


def _synthetic_cell(method, seed, kind, loc, rate, shift=0.0, n=10, scenes=REPORTED_SCENES):
    k = int(round(rate * n))
    eps = [dict(scene_seed=j, success=j < k, steps=20, translation_error_m=0.01, yaw_error_deg=3.0,
                tcp_position=[0.0, 0.0, 0.1]) for j in range(n)]
    labels = {"rcp": "RcP", "ssm": "SSM", EXPERT: EXPERT_LABEL}
    more = dict(reference=True) if method == EXPERT else dict(train_config=dict(profile="cpu"))
    return dict(task="ur5", method=method, seed=seed, distractor=kind, loc=loc, shift=shift, scenes=scenes,
                success_rate=k / n, episodes=eps, label=labels[method], git_commit="abc123", **more)


def test_table_md_means_stds_and_bold():
    cells = [_synthetic_cell("rcp", 0, "self", "front", 0.6), _synthetic_cell("rcp", 1, "self", "front", 0.8),
             _synthetic_cell("ssm", 0, "self", "front", 0.1), _synthetic_cell("ssm", 1, "self", "front", 0.3),
             _synthetic_cell("rcp", 0, "self", "side", 0.2), _synthetic_cell("rcp", 1, "self", "side", 0.2),
             _synthetic_cell("ssm", 0, "self", "side", 0.5), _synthetic_cell("ssm", 1, "self", "side", 0.7),
             _synthetic_cell("rcp", 0, "none", "none", 0.9), _synthetic_cell("rcp", 1, "none", "none", 1.0),
             _synthetic_cell("ssm", 0, "none", "none", 0.9), _synthetic_cell("ssm", 1, "none", "none", 0.7)]
    md = table_md(cells, "ur5")
    ours = md.split("## The paper's")[0]
    rows = {l.split("|")[2].strip(): l for l in ours.splitlines() if l.startswith("| **Self**") or l.startswith("|  | SSM")}
    rcp = [c.strip() for c in rows["RcP"].split("|")[3:9]]
    ssm = [c.strip() for c in rows["SSM"].split("|")[3:9]]
    # front: mean ± std over seeds [Wilson 95 % over the pooled 14 of 20 episodes], best mean bold
    assert rcp[3] == "**70.0 ± 10.0 [48–85]**" and ssm[3] == "20.0 ± 10.0 [8–42]"
    assert rcp[2] == "20.0 ± 0.0 [8–42]" and ssm[2] == "**60.0 ± 10.0 [39–78]**"  # side
    assert rcp[0] == "–" and rcp[5] == "–"  # back_left and occluding not evaluated
    assert rcp[4] == "**45.0 ± 26.0 [31–60]**" and ssm[4] == "40.0 ± 22.4 [26–55]"  # average over locations x seeds
    assert "| | | Back(L) | Back(R) | Side | Front | Average | Occluding* |" in md and "\\* beyond the paper" in md
    assert "**No distractor:** RcP 95.0 ± 5.0 [76–99], SSM 80.0 ± 10.0 [58–92]" in md
    assert "run seeds [0, 1]" in md and "episodes per cell 10" in md and "commit abc123" in md
    assert "reported scenes: scene seed 1, which no choice has seen" in md and "[placement.md](placement.md)" in md
    # the budgets come from the profile (cpu: RcP's restarts and encoder stage, SSM's own epochs)
    assert ("**the rows' training budgets differ: RcP 6 + 3 warm restarts × 3 = 15 policy epochs + 2 encoder epochs, SSM 8, "
            "of 4800 demos**") in md
    assert "**Partial: 12 of 96 cells of this grid are in**" in md  # 2 methods x 3 seeds x (1 + 3 x 5)
    assert "The paper's Table I" in md and "62.7 ± 8.2" in md
    assert "**Protocol cut:** RcP 2 of 3 training seeds; SSM 2 of 3 training seeds; 10 instead of 50 episodes" in md
    full = [dict(c, seed=s, episodes=c["episodes"] * 5) for c in cells for s in (0, 1, 2)]
    assert "Protocol cut" not in table_md(full, "ur5")  # the paper's 3 seeds x 50 episodes: nothing to name
    grid = [_synthetic_cell(m, s, k, loc, 0.5) for m in ("rcp", "ssm") for s in (0, 1, 2)
            for k, loc in [("none", "none")] + [(k, loc) for k in KINDS for loc in DISTRACTOR_LOCATIONS]]
    assert "Partial" not in table_md(grid, "ur5") and "of 96 cells" not in table_md(grid, "ur5")
    assert "`rcp reproduce` resumes" in md
    assert "RcP − SSM" not in md  # no seed has the self-distractor at all four locations
    four = [_synthetic_cell(m, 0, "self", loc, r) for loc in ("back_left", "back_right", "side", "front")
            for m, r in (("rcp", 0.8), ("ssm", 0.3))] + [c for c in cells if c["distractor"] == "none"]
    md4 = table_md(four, "ur5")
    assert "(average over the locations): +50.0 points (seed 0 +50.0); the paper: +48.5." in md4
    assert "RcP median 0.0 cm, 100 % within 1 cm (40 episodes)" in md4  # (each episode ends where its pair did)
    partial = cells + [_synthetic_cell("ssm", 2, "none", "none", 0.8, n=50)]  # a third seed with one cell so far
    assert "SSM 2 of 3 training seeds (3 in 1 of 3 entries)" in table_md(partial, "ur5")
    smoke = [dict(c, train_config=dict(profile="smoke")) for c in cells]
    assert "the smoke profile checks the pipeline" in table_md(smoke, "ur5")  # nothing continues there
    assert "different demos" not in md  # the synthetic cells name no demos
    two = cells + [dict(_synthetic_cell("rcp", 2, "none", "none", 0.8), git_commit="f" * 40)]
    assert "· 2 commits (abc123, ffffffffff; full hashes in the cell files) ·" in table_md(two, "ur5")
    shift = shift_md(two + [_synthetic_cell("rcp", 0, "none", "none", 0.5, shift=0.2)], "ur5")
    assert "Profile cpu · run seeds [0, 1, 2] (3) · episodes per cell 10 · 2 commits" in shift  # its own provenance
    panda = table_md([dict(c, task="panda") for c in four], "panda")  # compared with the paper's real Franka
    assert "Table I" not in panda and "| RcP | 96.0 | 92.0 |" in panda and "| SSM | 90.0 | 14.0 |" in panda
    assert "(seed 0 +50.0); the paper's real Franka, one location: +78.0." in panda
    same = [dict(c, data_fingerprint="aaaa") for c in cells]
    assert "different demos" not in table_md(same, "ur5")
    mixed = [dict(c, data_fingerprint="bbbb" if c["method"] == "ssm" and c["seed"] == 1 else "aaaa") for c in cells]
    assert "**Trained on different demos:** seed 1: RcP on demos aaaa; SSM on demos bbbb" in table_md(mixed, "ur5")
    assert "**Methods:**" not in md  # short names say it all
    # a long variant label: rows, cuts and the no-distractor line use its short name, the header spells it out once
    variant = "RcP + cross negatives + encoder trained first (ResNet18 x0.5 width)"
    long = table_md([dict(c, label=variant) if c["method"] == "rcp" else c for c in cells], "ur5")
    assert f"**Methods:** RcP = {variant}." in long and long.count(variant) == 1
    assert "| **Self** | RcP |" in long and "RcP 95.0 ± 5.0" in long and "RcP 2 of 3 training seeds" in long


def test_only_the_reported_scenes_reach_the_tables_and_the_validation_scenes_reach_validation_md(tmp_path):
    reported = [_synthetic_cell(m, 0, "none", "none", 0.5) for m in ("rcp", "ssm")]
    held_out = [_synthetic_cell(m, s, "none", "none", r, scenes=VALIDATION_SCENES) for m, r in (("rcp", 0.9), ("ssm", 0.7))
                for s in (0, 1)] + [_synthetic_cell("rcp", 0, "self", "front", 0.9, scenes=VALIDATION_SCENES),
                                    _synthetic_cell("rcp", 0, "none", "none", 0.3, shift=0.2, scenes=VALIDATION_SCENES)]
    old = {k: v for k, v in held_out[0].items() if k != "scenes"} | dict(seed=2)  # (from before cells recorded scenes)
    d = tmp_path / "ur5" / "cells"
    d.mkdir(parents=True)
    for i, c in enumerate(reported + held_out + [old]):
        (d / f"c{i}.json").write_text(json.dumps(c))
    assert {p.name for p in write_reports(tmp_path)} >= {"table.md", "validation.md", "shift.md"}
    table = (tmp_path / "ur5" / "table.md").read_text()
    assert "**No distractor:** RcP 50.0 ± 0.0 [24–76], SSM 50.0 ± 0.0 [24–76]" in table  # the validation 90 % never
    assert "| **Self** | RcP | – | – | – | – | – | – |" in table and "from 2 cell files" in table
    assert "+20 % | – |" in (tmp_path / "ur5" / "shift.md").read_text()  # the validation sweep stays there
    val = (tmp_path / "ur5" / "validation.md").read_text()
    assert "Validation figures (scene seed 0): every choice — the gate, checkpoints, recipes — was made on these; no table reports them" in val
    assert "| RcP | 0 | 90.0 [60–98] | 10 | passes |" in val and "| SSM | 1 | 70.0 [40–89] | 10 | **fails** |" in val
    assert "| RcP | 2 | 90.0 [60–98] | 10 | passes |" in val  # a cell without `scenes`: its config's, else 0
    assert "## Shift sweep on the validation scenes" in val and "| +20 % | 30.0 ± 0.0 [11–60] |" in val


def test_the_expert_is_a_reference_row_never_bold_nor_compared():
    from rcp_maniskill import report_cells

    assert report_cells.EXPERT == EXPERT  # (the report names it without importing the policies)
    cells = [_synthetic_cell(m, 0, k, loc, r) for m, r in (("rcp", 0.6), ("ssm", 0.4), (EXPERT, 1.0))
             for k, loc in (("none", "none"), ("self", "front"), ("self", "occluding"))]
    for c in cells:  # what the cells saw: RcP's attention, the visibility along every row's episodes
        att = dict(self=0.75, distractor=0.05, elsewhere=0.2) if c["method"] == "rcp" else None
        c["saw"] = dict(steps=200, attention=att)
        if c["distractor"] != "none":
            hid = 0.4 if c["loc"] == "occluding" else 1.0
            c["saw"].update(tool_visible_mean=hid, tool_visible_steps=hid, targets_visible_mean=hid,
                            targets_visible_steps=hid / 2, unhidden_steps=hid / 2)
    md = table_md(cells, "ur5")
    ours = md.split("## The paper's")[0]
    assert "|  | Expert (reference) | – | – | – | 100.0 ± 0.0 [72–100] | 100.0 ± 0.0 [72–100] | 100.0 ± 0.0 [72–100] |" in ours
    assert "**100.0" not in ours and "**60.0 ± 0.0 [31–83]**" in ours  # RcP's the column's best, not the expert's
    assert "Expert (reference) 100.0 ± 0.0 [72–100]" in ours and "Protocol cut:** RcP 1 of 3" in ours
    assert "expert" not in ours.split("Protocol cut")[1].split("\n")[0]  # (no training seeds to count)
    assert "budgets differ: RcP 6 + 3 warm restarts × 3 = 15 policy epochs + 2 encoder epochs, SSM 8, of" in ours  # no expert budget
    assert "| | *RcP attention on self* | – | – | – | *75 %* | *75 %* | *75 %* |" in ours
    assert "## What the distractor hid" in ours
    assert "| Self | Front | 100 % | 50 % | 75 / 5 / 20 % | 3 |" in ours
    assert "| Self | Occluding* | 40 % | 20 % | 75 / 5 / 20 % | 3 |" in ours
    assert "**Partial: 9 of 112 cells of this grid are in**" in ours  # (2 methods x 3 seeds + the expert's 1) x 16


def test_report_writes_tables_and_plots_from_cells_only(tmp_path):
    cells = [_synthetic_cell(m, s, "none", "none", 0.5 + 0.1 * s, shift=sh) for m in ("rcp", "ssm") for s in (0, 1)
             for sh in SHIFT_SWEEP]
    cells += [_synthetic_cell(m, s, "self", "front", 0.3) for m in ("rcp", "ssm") for s in (0, 1)]
    d = tmp_path / "ur5" / "cells"
    d.mkdir(parents=True)
    for i, c in enumerate(cells):
        (d / f"c{i}.json").write_text(json.dumps(c))
    written = {p.name for p in write_reports(tmp_path)}
    assert written == {"table.md", "shift.md", "shift.png", "translation_error.png"}  # (no validation cell)
    shift = (tmp_path / "ur5" / "shift.md").read_text()
    assert shift.count("\n| ") == 11 and "| +35 % | 55.0 ± 5.0 [34–74] | 55.0 ± 5.0 [34–74] |" in shift
    # with a stage log: a benchmark summary summing resumed stages, killed runs counted, per host kind
    amx, plain = dict(native_bf16=True), dict(native_bf16=False)
    # (a collection redone after it had finished counts from the redo: the latest attempt)
    # (a killed run's line names no precision or demos: its attempt's finished line does)
    rows = [("collect", "collect", 3600.0, "ok", plain, dict(demos=2400)), ("collect", "collect", 900.0, "ok", plain, dict(demos=4800)),
            ("train ssm seed0", "train ssm", 1200.0, "killed", plain, {}),
            ("train ssm seed0", "train ssm", 600.0, "ok", plain, dict(amp="none", num_traj=4800)),
            ("train ssm seed0", "train ssm", 300.0, "ok", amx, dict(amp="bf16", num_traj=4800)),
            # (a stage trained in two jobs: the piece's line and the finished line, whose epochs' own
            # time covers both pieces: the longer of the two, not their sum)
            ("train rcp policy seed0", "train rcp policy", 3000.0, "paused", plain, dict(amp="none", num_traj=4800)),
            ("train rcp policy seed0", "train rcp policy", 2000.0, "ok", plain, dict(amp="none", num_traj=4800,
                                                                                    train_seconds=4800.0)),
            # (the speed a training stage's line keeps; a paused piece shows its epochs so far)
            ("train r3m seed0", "train r3m", 900.0, "ok", plain, dict(amp="none", num_traj=4800, epochs=8,
                                                                      train_seconds=3600.0, epoch_median_s=420.0,
                                                                      samples_per_s_median=150.0)),
            ("train rcp encoder seed1", "train rcp encoder", 900.0, "paused", plain, dict(
                amp="none", num_traj=4800, epochs_done=1.25, epochs_planned=2, epoch_median_s=1500.0,
                samples_per_s_median=30.0))]
    (tmp_path / "ur5" / "stages.jsonl").write_text("".join(json.dumps(dict(stage=st, key=k, seconds=sec, exit=ex, host=h, profile="cpu", **more))
                                                           + "\n" for st, k, sec, ex, h, more in rows))
    assert "benchmark.md" in {p.name for p in write_all_reports(tmp_path)}
    bench = (tmp_path / "ur5" / "benchmark.md").read_text()
    assert "| train ssm seed0 | no AMX | none | 4800 | 2 (1) | 30.0 | 25 |" in bench
    assert "| train rcp policy seed0 | no AMX | none | 4800 | 2 (0) | 83.3 | 40 |" in bench
    assert "| train ssm seed0 | AMX/AVX512-BF16 | bf16 | 4800 | 1 (0) | 5.0 | 25 |" in bench
    assert "| collect | no AMX | - | 4800 | 1 (0) | 15.0 | 20 |" in bench
    assert bench.count("Projected protocol of ur5 (seeds 0 1 2, profile cpu, from nothing)") == 1
    assert "| stage | minutes |" in bench and "| train ssm | 8 |" in bench  # planned: the median of both hosts' 5 and 10 min
    assert "[benchmarks/latest.md]" in bench and "RcP step / SSM step" not in bench  # linked, not copied
    assert "| train r3m seed0 | no AMX | none | 8 | 7.0 | 150.0 | 1.00 |" in bench  # no runs folder needed
    assert "| train rcp encoder seed1 | no AMX | none | 1.25 of 2 (paused) | 25.0 | 30.0 | - |" in bench
    assert "| train rcp policy seed0 | no AMX | none | " not in bench.split("Training speed")[1]  # (no epochs on its line)
    assert "| run | epochs |" not in bench  # no runs folder given: no run-folder table
    # a run folder trained outside `rcp reproduce`: its metrics; the median epoch ignores a paused one, the sum keeps it
    run = tmp_path / "runs" / "ur5" / "rcp" / "seed0"
    run.mkdir(parents=True)
    epochs = [dict(epoch=i + 1, seconds=sec, samples_per_s=sps) for i, (sec, sps) in
              enumerate([(600.0, 50.0), (1440.0, 20.0), (660.0, 45.0)])]
    (run / "metrics.jsonl").write_text("".join(json.dumps(e) + "\n" for e in epochs))
    write_all_reports(tmp_path, runs=tmp_path / "runs")
    bench = (tmp_path / "ur5" / "benchmark.md").read_text()
    assert "| rcp/seed0 | 3 | 11.0 | 45.0 | 0.75 |" in bench


def test_shift_sweep_is_the_papers_ten_values():
    assert list(SHIFT_SWEEP) == [-0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35]


@pytest.mark.parametrize("distractor", ["self", "plant"])
def test_explain_has_the_six_panels_of_fig1(smoke_runs, distractor):
    from rcp_maniskill.explain import explain_panels

    rcp = smoke_runs / "ur5" / "rcp" / "seed0" / "checkpoint_best.pt"
    ssm = smoke_runs / "ur5" / "ssm" / "seed0" / "checkpoint_best.pt"
    rgb, panels = explain_panels("ur5", rcp, ssm, distractor, "back_left", steps=1)
    assert len(panels) == 6 and panels[0][1] is None
    for title, heat in panels[1:]:
        assert heat.shape == rgb.shape[:2] and np.isfinite(heat).all(), title
    assert ("phantom" in panels[3][0]) == (distractor != "self")


def test_explain_cli_writes_a_png(smoke_runs, tmp_path):
    out = tmp_path / "fig.png"
    r = rcp("explain", "--run", smoke_runs / "ur5" / "rcp" / "seed0", "--out", out)
    assert r.exit_code == 0, r.output
    import imageio.v3 as iio

    img = iio.imread(out)
    assert img.shape[1] > img.shape[0] > 300 and img.std() > 10
    assert "explain needs an RcP run" in one_line_error(rcp("explain", "--run", smoke_runs / "ur5" / "ssm" / "seed0",
                                                            "--out", out))


def test_video_option_saves_an_mp4(smoke_runs, tmp_path):
    ckpts = _ckpts(smoke_runs)
    cell = Cell("ur5", "ssm", 0, "plant", "side", 0.0)
    run_grid([cell], ckpts, EvalConfig(episodes=1, max_steps=3), tmp_path, video=True)
    videos = list((tmp_path / "ur5" / "videos" / cell.name).glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def _gate_cell(method, seed, rate, scenes=VALIDATION_SCENES):
    """A no-distractor cell on the validation scenes: what the gate reads."""
    return _synthetic_cell(method, seed, "none", "none", rate, scenes=scenes)


def test_quality_gate_needs_rcp_and_ssm_at_80_percent(tmp_path):
    from rcp_maniskill.gate import quality_gate

    good = [_gate_cell(m, 0, 0.9) for m in ("rcp", "ssm")]
    assert quality_gate(good, "ur5", None)[0]
    # the reported scenes are never a choice's: their cells do not count for the gate
    assert not quality_gate([_gate_cell(m, 0, 0.9, REPORTED_SCENES) for m in ("rcp", "ssm")], "ur5", None)[0]
    low = [_gate_cell("rcp", 0, 0.9), _gate_cell("ssm", 0, 0.7)]
    passed, lines = quality_gate(low, "ur5", None)
    assert not passed and any("ssm seed0: no-distractor success 70 %" in l and "< 80 %" in l for l in lines)
    assert not quality_gate(good[:1], "ur5", None)[0]  # SSM not evaluated: not shown to reach
    assert not quality_gate([], "ur5", None)[0]
    # the CLI: exit 3 with the reason, exit 0 when met
    d = tmp_path / "ur5" / "cells"
    d.mkdir(parents=True)
    for i, c in enumerate(low):
        (d / f"c{i}.json").write_text(json.dumps(c))
    r = rcp("gate", "--results", tmp_path)
    assert r.exit_code == 3 and "quality gate not met" in r.stderr and "70 %" in r.stdout
    (d / "c1.json").write_text(json.dumps(good[1]))
    r = rcp("gate", "--results", tmp_path)
    assert r.exit_code == 0 and "quality gate met" in r.stdout


def test_the_gate_counts_only_cells_of_the_runs_current_weights(smoke_runs, tmp_path):
    from rcp_maniskill.checkpoints import file_sha as checkpoint_sha

    d = tmp_path / "ur5" / "cells"
    d.mkdir(parents=True)
    for m, ckpt in ((m, c) for (m, s), c in _ckpts(smoke_runs).items()):
        cell = dict(_gate_cell(m, 0, 0.9), checkpoint_sha256=checkpoint_sha(ckpt))
        (d / f"{m}.json").write_text(json.dumps(cell))
    gate = ["gate", "--results", tmp_path, "--runs", smoke_runs]
    r = rcp(*gate)
    assert r.exit_code == 0 and "quality gate met" in r.stdout, r.stdout + r.stderr
    rec = json.loads((d / "ssm.json").read_text())
    (d / "ssm.json").write_text(json.dumps(dict(rec, checkpoint_sha256="0123456789abcdef")))  # SSM retrained since
    r = rcp(*gate)
    assert r.exit_code == 3 and "ssm seed0 none @ none: its cell was run with other weights" in r.stdout
    assert "ur5 ssm seed0: no no-distractor cell" in r.stdout


def test_a_cell_is_current_only_for_the_weights_it_records(tmp_path):
    """No hash on either side is never a match: a cell without a recorded hash, or of a run that
    has no checkpoint now, does not describe any run (and the file of such a cell is set aside)."""
    from rcp_maniskill.cell_files import cell_is_current, current_cells, ran_with
    from rcp_maniskill.checkpoints import file_sha as checkpoint_sha

    ckpt = tmp_path / "checkpoint_best.pt"
    ckpt.write_bytes(b"weights")
    sha = checkpoint_sha(ckpt)
    assert ran_with(sha, sha) and not ran_with(None, None) and not ran_with(sha, None) and not ran_with("0" * 16, sha)
    cells = [dict(method="ssm", seed=0, checkpoint_sha256=sha), dict(method="ssm", seed=0),  # no recorded hash
             dict(method="rcp", seed=0, checkpoint_sha256=None)]  # and no rcp run
    current, other = current_cells(cells, {("ssm", 0): ckpt})
    assert current == cells[:1] and other == cells[1:]
    path = tmp_path / "ur5" / "cells" / "ssm__seed0.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"method": "ssm"}))  # parses, records no hash
    assert not cell_is_current(path, sha) and not path.exists()
    assert (tmp_path / "ur5" / "cells_stale" / "ssm__seed0.unreadable.json").exists()


@pytest.mark.slow
def test_the_panda_pipeline_trains_evaluates_with_each_distractor_and_explains(panda_smoke_demos, tmp_path):
    """The Panda task end to end at a tiny scale: its 7-joint proprioception through training, the
    closed loop beside each distractor kind, a pixel shift, the gate and the Fig. 1 panels."""
    from rcp_maniskill.explain import explain_panels
    from rcp_maniskill.layout import run_dir
    from rcp_maniskill.training.loop import train
    from rcp_maniskill.config.train import TrainConfig

    runs = tmp_path / "runs"
    for method in ("rcp", "ssm"):
        cfg = TrainConfig.from_profile("smoke", task="panda", method=method, epochs=1, max_steps_per_epoch=2)
        train(cfg, panda_smoke_demos, run_dir(runs, "panda", method, 0), log=lambda s: None)
    ckpts = {(m, s): c for m, s, c in find_runs(runs, "panda")}
    settings = {"rcp": [("none", "none", 0.0), ("self", "side", 0.0), ("franka", "front", 0.0)],  # each kind once
                "ssm": [("plant", "back_left", 0.0), ("none", "none", 0.1)]}  # (and each method)
    cells = [Cell("panda", m, 0, k, l, sh) for m, rows in settings.items() for k, l, sh in rows]
    records = run_grid(cells, ckpts, EvalConfig(episodes=1, max_steps=3), tmp_path / "results").records
    for cell, rec in zip(cells, records):
        assert (rec["task"], rec["distractor"], rec["loc"], rec["shift"]) == ("panda", cell.distractor, cell.loc, cell.shift)
        assert len(rec["episodes"]) == 1 and 1 <= rec["episodes"][0]["steps"] <= 3
    assert load_cells(tmp_path / "results", "panda") and {p.name for p in write_reports(tmp_path / "results")} >= {
        "table.md", "shift.md"}
    r = rcp("gate", "--task", "panda", "--results", tmp_path / "results", "--runs", runs)
    assert r.exit_code == 3 and "panda rcp seed0: no-distractor success" in r.stdout  # 3 steps do not reach
    rgb, panels = explain_panels("panda", ckpts[("rcp", 0)], ckpts[("ssm", 0)], "franka", "back_left", steps=1)
    assert len(panels) == 6 and all(np.isfinite(h).all() and h.shape == rgb.shape[:2] for _, h in panels[1:])


@pytest.mark.slow
def test_which_target_tells_the_experts_can_from_another(tmp_path):
    """`experiments/which_target.py`: a policy that stops on target k 'reached' k; exactly one active can
    is the expert's choice; the summary splits success by whether the expert's can was reached."""
    import importlib.util

    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401  (registers the tasks)

    script = Path(__file__).resolve().parents[1] / "experiments" / "which_target.py"
    spec = importlib.util.spec_from_file_location("which_target", script)
    wt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wt)
    env = gym.make("RcpReachUR5-v1", image_size=32, obs_mode="state")
    episodes = []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        poses, mask = info["grasp_poses"][0].numpy(), info["target_mask"][0].numpy()
        hits = []
        for k in np.flatnonzero(mask):
            e = dict(scene_seed=seed, tcp_position=poses[k, :3].tolist())
            n, chosen, reached = wt.expert_choice_and_reached(env, e)
            assert reached == k and n == mask.sum()
            hits.append(chosen == k)
            episodes.append(dict(e, success=chosen == k))
        assert sum(hits) == 1
    env.close()
    report = wt.summarise(dict(task="ur5", episodes=episodes))
    assert report["multi_can_episodes"] > 0 and report["success_on_expert_choice"] == 1.0
    assert report["success_on_another_can"] == 0.0


@pytest.mark.slow
def test_distractor_occlusion_counts_the_cans_a_distractor_hides():
    """`experiments/distractor_occlusion.py`: without a distractor the first frame shows cans and robot;
    the plant between the camera and the workspace (`occluding`) hides the cans of the first paired
    scene, the self-distractor behind the robot does not."""
    import importlib.util

    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401  (registers the tasks)
    from rcp_maniskill.evaluate import scene_seed

    script = Path(__file__).resolve().parents[1] / "experiments" / "distractor_occlusion.py"
    spec = importlib.util.spec_from_file_location("distractor_occlusion", script)
    occ = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(occ)
    seed = scene_seed(0, 0)
    env = gym.make("RcpReachUR5-v1", image_size=128)
    base = {seed: occ.first_frame_pixels(env, seed)}
    env.close()
    assert base[seed][0] > 50 and base[seed][1] > 500  # cans and robot in view
    cans, robot = occ.occlusion("ur5", "plant", "occluding", [seed], 128, base)[seed]
    assert cans < occ.VISIBLE and robot > 0.95
    cans, robot = occ.occlusion("ur5", "self", "back_left", [seed], 128, base)[seed]
    assert cans == 1.0 and robot > 0.95
