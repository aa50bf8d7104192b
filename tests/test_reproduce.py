"""Shipped weights, `rcp eval --shard`, and `rcp reproduce`: stages, budget, kill and resume, skip."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from conftest import one_line_error, rcp
from rcp_maniskill.evaluate import Policy, grid_cells, parse_shard, shard_cells
from rcp_maniskill.protocol import runner, stages
from rcp_maniskill.protocol.estimate import DEFAULT_MIN, estimate_min, projected_min, remaining_estimate
from rcp_maniskill.protocol.stage_log import append_stage_log, read_stage_log
from rcp_maniskill.protocol.stages import Protocol, Stage, plan
from rcp_maniskill.protocol.status import status_rows
from rcp_maniskill.checkpoints import CheckpointError, read_checkpoint
from rcp_maniskill.layout import checkpoint_path, run_dir
from rcp_maniskill.checkpoints import MAX_MB, export_weights
from rcp_maniskill.layout import encoder_path, find_shipped, shipped_path

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_weights_are_small_bf16_and_act_as_the_checkpoint(smoke_runs, tmp_path):
    for method in ("rcp", "ssm"):
        run = run_dir(smoke_runs, "ur5", method, 0)
        dest = shipped_path(tmp_path, "ur5", method, 0)
        header = export_weights(run, dest)
        assert dest.stat().st_size <= MAX_MB * 2**20
        raw = torch.load(dest, map_location="cpu", weights_only=True)  # plain tensors and values only
        assert all(v.dtype == torch.bfloat16 for v in raw["model"].values() if v.is_floating_point())
        assert not any(k.startswith(("momentum_", "queue.")) for k in raw["model"])
        source = read_checkpoint(checkpoint_path(run, "best"))
        assert header["source"]["digest"] == source["digest"] and header["data_fingerprint"]
        assert header["train_config"]["task"] == "ur5" and header["label"]
        shipped, trained = Policy(dest, "ur5"), Policy(checkpoint_path(run, "best"), "ur5")
        assert shipped.data_fingerprint == trained.data_fingerprint
        x, p = torch.rand(2, 3, 64, 64), torch.randn(2, 15) * 0.1
        with torch.no_grad():
            a, b = shipped.agent.act(x, p), trained.agent.act(x, p)
        assert torch.allclose(a, b, atol=0.1), (a - b).abs().max()  # bf16 weights, fp32 compute
    assert [(m, s) for m, s, _ in find_shipped(tmp_path, "ur5")] == [("rcp", 0), ("ssm", 0)]


def test_a_shipped_file_with_a_changed_byte_is_refused_in_one_line(smoke_runs, tmp_path, monkeypatch):
    dest = shipped_path(tmp_path / "results", "ur5", "ssm", 0)
    export_weights(run_dir(smoke_runs, "ur5", "ssm", 0), dest)
    data = bytearray(dest.read_bytes())
    data[len(data) // 2] ^= 0x01
    dest.write_bytes(bytes(data))
    with pytest.raises(CheckpointError):
        read_checkpoint(dest)
    monkeypatch.chdir(tmp_path)  # no runs/ here: `rcp eval` falls back to the shipped weights
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    r = rcp("eval", "--task", "ur5", "--distractor", "none", "--profile", "smoke")
    assert r.exit_code == 2 and str(dest.relative_to(tmp_path)) in one_line_error(r)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # no cell written


def test_eval_without_runs_evaluates_the_shipped_weights(smoke_runs, tmp_path, monkeypatch):
    results = tmp_path / "results"
    dest = shipped_path(results, "ur5", "ssm", 0)
    export_weights(run_dir(smoke_runs, "ur5", "ssm", 0), dest)
    monkeypatch.chdir(tmp_path)
    r = rcp("eval", "--task", "ur5", "--distractor", "none", "--profile", "smoke", "--episodes", "1")
    assert r.exit_code == 0, r.output
    assert "shipped weights" in r.stdout
    # by default on the reported scenes, which the cell's name and record say
    cell = json.loads((results / "ur5" / "cells" / "ssm__seed0__none__none__shift+0.00__scenes1.json").read_text())
    assert cell["checkpoint"].endswith("weights/ssm__seed0.pt") and len(cell["episodes"]) == 1
    assert cell["scenes"] == 1 and cell["scene_set"] == "reported" and cell["placement"] is None


def test_shards_are_disjoint_and_cover_the_grid():
    cells = grid_cells("ur5", [("rcp", 0), ("ssm", 0), ("r3m", 0)], "all", "all", [0.0])
    shards = [shard_cells(cells, k, 4) for k in range(4)]
    names = [c.name for s in shards for c in s]
    assert sorted(names) == sorted(c.name for c in cells) and len(set(names)) == len(cells) == 3 * (1 + 3 * 5)
    assert max(map(len, shards)) - min(map(len, shards)) <= 1
    assert parse_shard("3/4") == (3, 4)
    for bad in ("4/4", "-1/4", "1", "a/b", "1/0"):
        with pytest.raises(ValueError, match="--shard"):
            parse_shard(bad)


def test_the_plan_orders_the_gate_before_r3m_and_the_grid():
    names = [s.name for s in plan([0, 1])]
    assert names[:6] == ["collect", "train ssm seed0", "eval none ssm seed0", "train rcp seed0", "eval none rcp seed0",
                         "gate seed0"]
    assert names.index("grid seed0") > names.index("train r3m seed0") and names[-1] == "report"
    # the expert's row and the figures need no later seed: they come before the next seed's trainings
    assert names.index("shift seed0") + 1 == names.index("floor seed0") == names.index("reference") - 1
    assert names.index("reference") + 1 == names.index("explain")
    assert names.index("explain") + 1 == names.index("decompose seed0") < names.index("train ssm seed1")
    assert names.index("shift seed1") + 1 == names.index("floor seed1")
    assert len(names) == 1 + 2 * 10 + 4
    two = [s.name for s in plan([0], encoder_stage=True)]
    assert two[3:6] == ["train rcp encoder seed0", "train rcp policy seed0", "eval none rcp seed0"]
    restarted = plan([0], encoder_stage=True, restarts={"rcp": 2})
    assert [s.name for s in restarted][3:8] == ["train rcp encoder seed0", "train rcp policy seed0",
                                                "train rcp restart1 seed0", "train rcp restart2 seed0", "eval none rcp seed0"]
    assert restarted[5].key == restarted[6].key == "train rcp restart" and restarted[6].restart == 2


def test_each_cycle_of_a_restarted_recipe_is_a_file_of_its_own(monkeypatch, tmp_path):
    """With warm restarts, the run and each restart but the last export to `resume/cycles/` (the next
    restart starts from that file); the last restart's weights are the shipped ones."""
    monkeypatch.setattr(stages, "profile_restarts", lambda profile: {"ssm": 0, "rcp": 2, "r3m": 0})
    proto = Protocol("ur5", [0], "smoke", results=tmp_path)
    by_part = {s.part: proto.stage_weights(s) for s in proto.stages() if s.kind == "train" and s.method == "rcp"}
    w, cycles = tmp_path / "ur5" / "weights", tmp_path / "ur5" / "resume" / "cycles"
    assert by_part == {"encoder": w / "encoders" / "rcp__seed0.pt", "policy": cycles / "rcp__seed0__cycle1.pt",
                       "restart1": cycles / "rcp__seed0__cycle2.pt", "restart2": w / "rcp__seed0.pt"}
    assert proto.stage_weights(Stage("train", "ssm", 0)) == w / "ssm__seed0.pt"
    assert stages.recipe("smoke", "ur5", "rcp", 0, "restart1").epochs == 1  # the smoke profile's restart_epochs


XEON = dict(model="Xeon", cores=2, flags=["avx512_bf16", "amx_bf16"], native_bf16=True)
EPYC = dict(model="EPYC", cores=2, flags=["avx512_bf16"], native_bf16=True)


def test_estimates_come_from_this_hosts_runs_then_any_hosts_then_the_default():
    """This host's finished runs of the stage plan it (their median); where it has none, every
    host's; where the log has none, the stated default. Runs are scaled to the stage's size now."""
    stage = plan([0])[1]  # train ssm
    log = [dict(key="train ssm", exit="ok", seconds=600.0, host=XEON),
           dict(stage="train ssm seed1", key="train ssm", exit="ok", seconds=1200.0, host=EPYC),
           dict(stage="train ssm seed2", key="train ssm", exit="ok", seconds=1800.0, host=EPYC),
           dict(key="train ssm", exit="killed", seconds=60.0, host=XEON)]  # (not finished: not a run)
    assert estimate_min(stage, log, XEON) == (10.0, "measured, 1 run on this host")
    assert estimate_min(stage, log, EPYC) == (25.0, "measured, 2 runs on this host")
    other = dict(model="Other", cores=4, flags=[], native_bf16=False)
    assert estimate_min(stage, log, other) == (20.0, "measured, 3 runs")  # no run here: every host's median
    assert estimate_min(stage, log) == (20.0, "measured, 3 runs")
    assert estimate_min(stage, [], XEON) == (DEFAULT_MIN["train ssm"], "default, not measured yet")
    one = [dict(log[0], epochs=6)]  # measured at 6 epochs: a recipe of 12 is planned at twice the time
    assert estimate_min(stage, one, XEON, epochs=12) == (20.0, "measured, 1 run on this host")
    one[0]["num_traj"] = 2400  # ... of 2400 demos: 6 epochs of 4800 are the same samples, the same time
    assert estimate_min(stage, one, XEON, epochs=6, num_traj=4800) == (20.0, "measured, 1 run on this host")
    collect = plan([0])[0]  # a collection's time scales with its demos
    assert estimate_min(collect, [dict(key="collect", exit="ok", seconds=600.0, demos=2400, host=XEON)],
                        XEON, num_traj=4800) == (20.0, "measured, 1 run on this host")
    # a stage redone after it had finished (new code: faster meshes) plans from the redo; other seeds' stages all count
    redo = [dict(stage="collect", key="collect", exit="ok", seconds=s, demos=2400, host=XEON) for s in (3600.0, 600.0)]
    assert estimate_min(collect, redo, XEON, num_traj=4800) == (20.0, "measured, 1 run on this host")
    seeds = [dict(stage=f"train ssm seed{k}", key="train ssm", exit="ok", seconds=s, host=XEON)
             for k, s in ((0, 9000.0), (0, 600.0), (1, 1200.0))]
    assert estimate_min(stage, seeds, XEON) == (15.0, "measured, 2 runs on this host")
    # a stage trained in pieces, its first epochs on a slower host: planned from its median epoch
    pieces = [dict(key="train ssm", exit="ok", seconds=1500.0, epochs=6, train_seconds=3 * 3000.0 + 3 * 600.0,
                   epoch_median_s=700.0, host=XEON)]
    assert estimate_min(stage, pieces, XEON) == (70.0, "measured, 1 run on this host")  # 6 x 700 s, not the 180 min summed


def test_an_evaluation_stage_is_planned_from_its_runs_scaled_to_its_cells():
    grid = Stage("grid", seed=0)
    piece = [dict(key="grid", exit="ok", seconds=600.0, cells=9, host=XEON)]  # a piece: 9 of the cells
    assert estimate_min(grid, piece, XEON, cells=36) == (40.0, "measured, 1 run on this host")
    assert estimate_min(grid, [], XEON, cells=36) == (DEFAULT_MIN["grid"], "default, not measured yet")
    assert estimate_min(grid, [dict(piece[0], cells=0)], XEON, cells=36)[1].startswith("default")  # measured nothing


def test_a_stage_a_task_has_not_measured_is_planned_from_another_tasks_log(tmp_path):
    ur5, panda = (Protocol(t, [0], "cpu", results=tmp_path, runs=tmp_path / "runs") for t in ("ur5", "panda"))
    stage = Stage("train", "ssm", 0)
    line = dict(key="train ssm", task="ur5", profile="cpu", exit="ok", seconds=3000.0, host=dict(native_bf16=True))
    append_stage_log(ur5.stage_log, line)
    append_stage_log(ur5.stage_log, dict(line, profile="smoke", seconds=60.0))  # another recipe: not used
    others = panda.other_tasks_log()
    assert others == [line] and ur5.other_tasks_log() == []  # (a task's own log is not "another's")
    est = remaining_estimate(stage, panda, panda.stages(), [], XEON, (0, 1, ""), others)
    assert est == (50.0, "measured, 1 run on ur5")
    append_stage_log(panda.stage_log, dict(line, task="panda", seconds=1200.0))  # its own time comes first
    append_stage_log(panda.stage_log, dict(line, task="panda", profile="smoke", seconds=6.0))  # (not this recipe's)
    assert len(read_stage_log(panda.stage_log)) == 2 and len(panda.task_log()) == 1
    own = remaining_estimate(stage, panda, panda.stages(), panda.task_log(), XEON, (0, 1, ""), others)
    assert own == (20.0, "measured, 1 run")


def test_the_protocol_benchmark_projects_each_task_as_rcp_status_plans_it(tmp_path):
    """`benchmarks/protocol.py` prints, per task, the projection `rcp status` and `benchmark.md` use
    (`estimate.projected_min`): the task's own lines of this recipe first, then the other task's."""
    from rcp_maniskill.system import cpu_summary

    host = cpu_summary()
    ur5, panda = (Protocol(t, [0, 1, 2], "cpu", results=tmp_path) for t in ("ur5", "panda"))
    line = dict(key="train ssm", stage="train ssm seed0", profile="cpu", exit="ok", seconds=3000.0, host=host)
    append_stage_log(ur5.stage_log, dict(line, task="ur5"))
    append_stage_log(ur5.stage_log, dict(line, task="ur5", profile="smoke", seconds=60.0))  # another recipe
    append_stage_log(panda.stage_log, dict(line, key="collect", stage="collect", task="panda", seconds=600.0))
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "protocol.py"), "--results", str(tmp_path)],
                         check=True, capture_output=True, text=True, cwd=ROOT).stdout
    tasks = json.loads(out)["tasks"]
    for proto in (ur5, panda):
        total, per = projected_min(proto, host)
        assert tasks[proto.task]["projected_protocol_h"] == round(total / 60, 2)
        assert tasks[proto.task]["per_stage_estimate_min"]["train ssm"] == 50.0  # ur5's, the panda's from it
    assert tasks["panda"]["per_stage_estimate_min"]["collect"] == 10.0
    assert [s["stage"] for s in tasks["ur5"]["stages"]] == ["train ssm seed0"]  # (not the smoke line)


def _reproduce_cmd(root: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "rcp_maniskill.cli", "reproduce", "--task", "ur5", "--profile", "smoke", "--seeds", "0",
            "--demos", str(root / "demos"), "--runs", str(root / "runs"), "--results", str(root / "results"),
            "--workers", "1", *extra]


@pytest.fixture(scope="module")
def killed_and_resumed(ur5_smoke_demos, tmp_path_factory):
    """A smoke reproduction up to RcP's no-distractor cell, SIGKILLed while RcP trains, then rerun."""
    root = tmp_path_factory.mktemp("reproduce")
    shutil.copytree(ur5_smoke_demos, root / "demos" / "ur5")
    until = ("--until", "eval none rcp seed0")
    env = dict(os.environ)
    proc = subprocess.Popen(_reproduce_cmd(root, *until), cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    rcp_run = run_dir(root / "runs", "ur5", "rcp", 0)
    deadline = time.time() + 300
    while not (rcp_run / "config.json").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert proc.poll() is None, "the reproduction ended before RcP's training started"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not shipped_path(root / "results", "ur5", "rcp", 0).exists()
    second = subprocess.run(_reproduce_cmd(root, *until), cwd=ROOT, env=env, capture_output=True, text=True)
    return root, second


@pytest.mark.slow
def test_a_killed_reproduction_continues_where_it_stopped(killed_and_resumed, tmp_path):
    root, second = killed_and_resumed
    assert second.returncode == 0, second.stderr[-2000:]
    assert "done before: train ssm seed0" in second.stdout and "done before: eval none ssm seed0" in second.stdout
    assert "ran: train rcp policy seed0" in second.stdout and "ran: eval none rcp seed0" in second.stdout
    log = [json.loads(l) for l in (root / "results" / "ur5" / "stages.jsonl").read_text().splitlines()]
    by = [(r["stage"], r["exit"]) for r in log]
    assert by.count(("train ssm seed0", "ok")) == 1  # not redone
    assert ("train rcp policy seed0", "killed") in by and ("train rcp policy seed0", "ok") in by
    assert by.count(("train rcp encoder seed0", "ok")) == 1  # the smoke profile trains RcP in two stages
    encoder = read_checkpoint(encoder_path(root / "results", "ur5", 0))
    assert encoder["train_config"]["rcp_stage"] == "encoder"
    policy = read_checkpoint(shipped_path(root / "results", "ur5", "rcp", 0))
    assert policy["train_config"]["rcp_stage"] == "policy" and policy["encoder"]["digest"] == encoder["digest"]
    # the smoke profile's warm restart: a stage of its own, from the policy stage's file (cycle 1), which is
    # resume state: deleted once the restart's weights are shipped, the stages before it still done
    assert by.count(("train rcp restart1 seed0", "ok")) == 1
    assert not list((root / "results" / "ur5" / "resume" / "cycles").glob("*.pt"))
    export_weights(run_dir(root / "runs", "ur5", "rcp", 0), tmp_path / "cycle1.pt")  # (the same file, exported again)
    cycle1 = read_checkpoint(tmp_path / "cycle1.pt")
    assert policy["init_source"]["digest"] == cycle1["digest"]
    assert cycle1["train_config"]["epochs"] == 2 and policy["train_config"]["epochs"] == 1
    proto = Protocol("ur5", [0], "smoke", root / "demos", root / "runs", root / "results")
    rows = {r.split("  ")[1].split(" seed0")[0]: r for r in status_rows(proto)[0] if " seed0" in r}
    assert all(rows[f"train rcp {part}"].startswith("done") for part in ("encoder", "policy", "restart1")), rows
    ok = next(r for r in log if r["stage"] == "train rcp policy seed0" and r["exit"] == "ok")
    assert ok["amp"] in ("none", "bf16") and "native_bf16" in ok["host"] and ok["seconds"] > 0
    assert ok["epoch_median_s"] > 0 and ok["samples_per_s_median"] > 0  # the speed outlives the run folder
    for method in ("ssm", "rcp"):
        assert read_checkpoint(shipped_path(root / "results", "ur5", method, 0))["train_config"]["profile"] == "smoke"
    assert (root / "results" / "ur5" / "table.md").exists()  # the report is written on every stop


@pytest.mark.slow
def test_stages_whose_products_are_committed_are_skipped_on_a_fresh_machine(killed_and_resumed, tmp_path):
    root, _ = killed_and_resumed
    shutil.copytree(root / "results", tmp_path / "results")  # what git holds: no demos, no runs
    log_before = (tmp_path / "results" / "ur5" / "stages.jsonl").read_text()
    r = rcp(*_reproduce_cmd(tmp_path, "--until", "eval none rcp seed0")[3:])
    assert r.exit_code == 0, r.output
    assert "done before: collect" in r.stdout and "ran:" not in r.stdout
    assert not (tmp_path / "demos").exists() and not (tmp_path / "runs").exists()
    assert (tmp_path / "results" / "ur5" / "stages.jsonl").read_text() == log_before
    # the report rewritten here, where no run folder is, keeps every training's speed (from the log)
    bench = (tmp_path / "results" / "ur5" / "benchmark.md").read_text()
    for stage in ("train ssm seed0", "train rcp encoder seed0", "train rcp policy seed0"):
        assert re.search(rf"^\| {stage} \| [^|]+ \| [^|]+ \| \d+ \| \d+\.\d \| \d+\.\d \| \d+\.\d\d \|$", bench, re.M), stage
    proto = Protocol("ur5", [0], "smoke", tmp_path / "demos", tmp_path / "runs", tmp_path / "results")
    rows, left = status_rows(proto)
    assert rows[0].startswith("next  collect")  # R3M's training still needs the demos
    assert [r.split()[0] for r in rows[1:7]] == ["done"] * 6 and rows[6].split()[1:4] == ["eval", "none", "rcp"]
    assert any(r.startswith("left  gate seed0") and "not met" in r for r in rows) and left > 0
    s = rcp("status", "--profile", "smoke", "--seeds", "0", "--demos", tmp_path / "demos", "--runs", tmp_path / "runs",
            "--results", tmp_path / "results")
    assert s.exit_code == 0 and s.stdout.splitlines()[:len(rows)] == rows


@pytest.mark.slow
def test_a_met_gate_is_reported_as_passed_not_as_done_before(killed_and_resumed, ur5_smoke_demos, tmp_path):
    """A gate has no product: the job checks it each time and says so (`passed:`), in the job's
    order, between the cells it read and the training it lets through."""
    root, _ = killed_and_resumed
    shutil.copytree(root / "results", tmp_path / "results")
    shutil.copytree(ur5_smoke_demos, tmp_path / "demos" / "ur5")
    for cell in (tmp_path / "results" / "ur5" / "cells").glob("*.json"):
        rec = json.loads(cell.read_text())
        if rec["distractor"] == "none":  # (the smoke policies miss the bar: lift them over it)
            cell.write_text(json.dumps(dict(rec, success_rate=1.0)))
    r = rcp(*_reproduce_cmd(tmp_path, "--until", "train r3m seed0")[3:])
    assert r.exit_code == 0, r.output
    summary = [line for line in r.stdout.splitlines() if line.startswith(("done before:", "passed:", "ran:"))]
    assert "done before: gate seed0" not in summary, summary
    assert summary[-3:] == ["done before: eval none rcp seed0", "passed: gate seed0", "ran: train r3m seed0"], summary


@pytest.mark.slow
def test_only_runs_the_named_stage(killed_and_resumed, tmp_path):
    """`--only NAME`: one stage of the plan, e.g. one job of a cluster array; here the SSM cell,
    re-evaluated from the shipped weights on a machine with neither demos nor runs."""
    root, _ = killed_and_resumed
    shutil.copytree(root / "results", tmp_path / "results")
    cells = sorted((tmp_path / "results" / "ur5" / "cells").glob("*.json"))
    ssm_cell = next(c for c in cells if json.loads(c.read_text())["method"] == "ssm")
    ssm_cell.unlink()
    r = rcp(*_reproduce_cmd(tmp_path, "--only", "eval none ssm seed0")[3:])
    assert r.exit_code == 0, r.output
    assert "ran: eval none ssm seed0" in r.stdout and r.stdout.count("ran:") == 1
    assert "the selected stages of ur5 are done" in r.stdout and "every stage" not in r.stdout
    assert ssm_cell.exists() and not (tmp_path / "demos").exists()
    # no training ran: the runs folder holds only the (finished, removed) stage heartbeat's folder
    assert [p for p in (tmp_path / "runs").rglob("*") if p.is_file()] == []
    log = [json.loads(l) for l in (tmp_path / "results" / "ur5" / "stages.jsonl").read_text().splitlines()]
    assert log[-1]["stage"] == "eval none ssm seed0" and log[-1]["exit"] == "ok"


def test_reproduce_refuses_bad_arguments_in_one_line(tmp_path):
    for args, message in ((["--until", "train everything"], "--until 'train everything' is not a stage"),
                          (["--only", "collect", "--only", "train all"], "--only 'train all' is not a stage"),
                          (["--budget-min", "0"], "--budget-min 0.0 must be a positive number"),
                          (["--workers", "0"], "--workers 0 must be at least 1")):
        r = rcp("reproduce", "--profile", "smoke", "--seeds", "0", "--results", tmp_path / "r", *args)
        assert r.exit_code == 2 and message in one_line_error(r), r.output
    assert not (tmp_path / "r").exists()


def test_a_negative_seed_is_refused_in_one_line_and_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # (the default demos/, runs/ and results/ would land here)
    for args in (["reproduce", "--seeds", "-1"], ["reproduce", "--seeds", "0", "--seeds", "-3"], ["status", "--seeds", "-1"]):
        r = rcp(*args, "--profile", "smoke")
        assert r.exit_code == 2 and "--seeds -" in one_line_error(r) and "integer >= 0" in one_line_error(r), r.output
    assert list(tmp_path.iterdir()) == []


def test_status_tells_a_default_from_a_measured_estimate_and_a_gate_not_run(tmp_path):
    """Nothing run yet: every estimate is the stated default and the gate has not run (not "not
    met"); a stage this host logged is planned from its run, and says so."""
    from rcp_maniskill.system import cpu_summary

    args = ("status", "--profile", "smoke", "--seeds", "0", "--demos", tmp_path / "demos", "--runs", tmp_path / "runs",
            "--results", tmp_path / "results")
    r = rcp(*args)
    assert r.exit_code == 0, r.output
    rows = {" ".join(line.split()[1:4]): line for line in r.stdout.splitlines()}
    assert "(default, not measured yet)" in rows["train ssm seed0"]
    gate = next(line for line in r.stdout.splitlines() if " gate seed0 " in line)
    assert "not run" in gate and "not met" not in gate, gate
    append_stage_log(tmp_path / "results" / "ur5" / "stages.jsonl",
                     dict(stage="train ssm seed0", key="train ssm", task="ur5", profile="smoke", exit="ok",
                          seconds=120.0, host=cpu_summary()))
    r = rcp(*args)
    row = next(line for line in r.stdout.splitlines() if " train ssm seed0 " in line)
    assert "~2 min (measured, 1 run on this host)" in row, row
    assert r.stdout.splitlines()[-1].startswith("left: ~") and "on this host" in r.stdout.splitlines()[-1]
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["stages.jsonl"]  # status writes nothing


@pytest.mark.slow
def test_weights_of_another_recipe_are_not_current(smoke_runs, killed_and_resumed, tmp_path):
    """Shipped weights count as the stage's product only when trained with the profile's recipe as it
    is now: a run of 1 epoch x 2 steps is not the smoke profile's 2 epochs."""
    from rcp_maniskill.protocol.currency import weights_current

    root, _ = killed_and_resumed
    proto = Protocol("ur5", [0], "smoke", root / "demos", root / "runs", root / "results")
    assert weights_current(shipped_path(root / "results", "ur5", "ssm", 0), proto)
    other = shipped_path(tmp_path, "ur5", "ssm", 0)
    export_weights(run_dir(smoke_runs, "ur5", "ssm", 0), other)
    assert not weights_current(other, proto)
    assert not weights_current(tmp_path / "missing.pt", proto)
    rcp_file = shipped_path(root / "results", "ur5", "rcp", 0)
    assert weights_current(rcp_file, proto)
    enc = encoder_path(root / "results", "ur5", 0)
    shutil.copy(enc, tmp_path / "enc.pt")
    export_weights(run_dir(smoke_runs, "ur5", "rcp", 0) / "encoder", enc)  # another encoder is shipped now
    try:
        assert not weights_current(rcp_file, proto)  # the policy was trained on the one before
    finally:
        shutil.copy(tmp_path / "enc.pt", enc)
    # a policy trained on the checkpoint the shipped encoder was exported from (`--encoder-from` that
    # run's checkpoint_best.pt) is trained on the same encoder
    policy_run = tmp_path / "policy_run"
    shutil.copytree(run_dir(root / "runs", "ur5", "rcp", 0), policy_run, ignore=shutil.ignore_patterns("encoder", "restart*"))
    meta = json.loads((policy_run / "config.json").read_text())
    source = read_checkpoint(enc)["source"]["digest"]
    assert meta["encoder"]["digest"] != source
    meta["encoder"] = dict(file="runs/ur5/rcp/seed0/encoder/checkpoint_best.pt", digest=source)
    (policy_run / "config.json").write_text(json.dumps(meta))
    cycle = tmp_path / "cycle1.pt"
    export_weights(policy_run, cycle)
    assert weights_current(cycle, proto, "policy")


def test_a_run_of_another_collection_is_not_shipped_as_the_profiles(ur5_smoke_demos, tmp_path):
    """A finished run in runs/ that was trained on other demos is refused, not exported as this recipe."""
    shutil.copytree(ur5_smoke_demos, tmp_path / "demos" / "ur5")
    run = run_dir(tmp_path / "runs", "ur5", "ssm", 0)
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(dict(collect_configs=[dict(task="ur5", num_traj=1200)])))
    r = rcp(*_reproduce_cmd(tmp_path, "--until", "train ssm seed0")[3:])
    assert r.exit_code == 2 and "holds a run trained on another collection" in one_line_error(r), r.output
    assert not (tmp_path / "results" / "ur5" / "weights").exists()


@pytest.mark.slow
def test_a_stage_that_does_not_fit_the_budget_trains_in_pieces_carried_to_the_next_job(killed_and_resumed,
                                                                                       ur5_smoke_demos, tmp_path,
                                                                                       monkeypatch):
    """`--budget-min` too short for SSM's training (planned at its default, 25 min): the stage trains to
    the budget's end and its run is carried in results/<task>/resume/carry/; on a fresh machine (what git
    holds, and the demos re-collected) the next job continues it and ships the very weights an
    uninterrupted training shipped. A carried file with a changed byte is refused in one line."""
    from rcp_maniskill.protocol.benchmark import stage_split

    job1, job2 = tmp_path / "job1", tmp_path / "job2"
    shutil.copytree(ur5_smoke_demos, job1 / "demos" / "ur5")
    run_stage = runner.run_stage
    deadlines = []

    def past_deadline(stage, proto, deadline=None):  # (the smoke training can end inside a 1 s budget)
        deadlines.append(deadline)
        return run_stage(stage, proto, None if deadline is None else 0.0)

    monkeypatch.setattr(runner, "run_stage", past_deadline)
    r = rcp(*_reproduce_cmd(job1, "--until", "train ssm seed0", "--budget-min", "0.02")[3:])
    monkeypatch.setattr(runner, "run_stage", run_stage)
    assert r.exit_code == 0, r.output
    assert len(deadlines) == 1 and deadlines[0] is not None  # the budget made the stage a piece
    assert "stopped: train ssm seed0 paused after" in r.stdout and "carry/" in r.stdout, r.stdout
    carry = job1 / "results" / "ur5" / "resume" / "carry" / "train_ssm_seed0"
    manifest = json.loads((carry / "carry.json").read_text())
    assert "config.json" in manifest["files"] and 0 < manifest["epochs_done"] < manifest["epochs"]
    assert {"checkpoint_partial.pt", "checkpoint_last.pt"} & set(manifest["files"])
    assert not shipped_path(job1 / "results", "ur5", "ssm", 0).exists()
    proto = Protocol("ur5", [0], "smoke", job1 / "demos", job2 / "runs", job1 / "results")
    row = next(r for r in status_rows(proto)[0] if " train ssm seed0 " in r)
    assert row.startswith("next") and "epochs carried" in row and "trained" in row, row

    shutil.copytree(job1 / "results", job2 / "results")
    shutil.copytree(ur5_smoke_demos, job2 / "demos" / "ur5")
    config = job2 / "results" / "ur5" / "resume" / "carry" / "train_ssm_seed0" / "config.json"
    text = config.read_bytes()
    config.write_bytes(text.replace(b"{", b"[", 1))
    r = rcp(*_reproduce_cmd(job2, "--until", "train ssm seed0")[3:])
    assert "config.json is not the file that was carried" in one_line_error(r)
    config.write_bytes(text)
    r = rcp(*_reproduce_cmd(job2, "--until", "train ssm seed0")[3:])
    assert r.exit_code == 0, r.output
    assert "continuing from" in r.stdout and "ran: train ssm seed0" in r.stdout
    assert not config.parent.exists()  # a finished stage leaves no carry behind
    ours = read_checkpoint(shipped_path(job2 / "results", "ur5", "ssm", 0))["model"]
    uninterrupted = read_checkpoint(shipped_path(killed_and_resumed[0] / "results", "ur5", "ssm", 0))["model"]
    assert all(torch.equal(ours[k], uninterrupted[k]) for k in uninterrupted)
    log = [json.loads(l) for l in (job2 / "results" / "ur5" / "stages.jsonl").read_text().splitlines()]
    assert [r["exit"] for r in log if r["stage"] == "train ssm seed0"] == ["paused", "ok"]
    (row,) = [s for s in stage_split(job2 / "results" / "ur5" / "stages.jsonl") if s[0] == "train ssm seed0"]
    assert row[5] == 2  # the piece and the rest: one attempt


@pytest.mark.slow
def test_a_sigterm_carries_the_training_to_the_next_job(killed_and_resumed, ur5_smoke_demos, tmp_path):
    """A scheduler's notice (Slurm's wall time, a spot reclaim) is a SIGTERM before the SIGKILL: the
    training stops at its next step and its run is carried, as at a budget's end, so a fresh
    machine continues it and ships the weights an uninterrupted training shipped."""
    job1, job2 = tmp_path / "job1", tmp_path / "job2"
    shutil.copytree(ur5_smoke_demos, job1 / "demos" / "ur5")
    proc = subprocess.Popen(_reproduce_cmd(job1, "--until", "train ssm seed0"), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    run = run_dir(job1 / "runs", "ur5", "ssm", 0)
    deadline = time.time() + 300
    while not (run / "config.json").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the reproduction ended before SSM's training started"
    proc.send_signal(signal.SIGTERM)  # (the main process only, as `#SBATCH --signal=B:TERM` with `exec`)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    assert "stopped: SIGTERM: train ssm seed0 paused after" in out, out
    (line,) = [json.loads(l) for l in (job1 / "results" / "ur5" / "stages.jsonl").read_text().splitlines()]
    assert line["exit"] == "paused" and line["signal"] == "SIGTERM"
    assert not shipped_path(job1 / "results", "ur5", "ssm", 0).exists()

    shutil.copytree(job1 / "results", job2 / "results")  # what git holds
    shutil.copytree(ur5_smoke_demos, job2 / "demos" / "ur5")
    handler = signal.getsignal(signal.SIGTERM)
    r = rcp(*_reproduce_cmd(job2, "--until", "train ssm seed0")[3:])
    assert signal.getsignal(signal.SIGTERM) == handler  # (ours lives only while a stage runs)
    assert r.exit_code == 0 and "continuing from" in r.stdout and "ran: train ssm seed0" in r.stdout, r.output
    ours = read_checkpoint(shipped_path(job2 / "results", "ur5", "ssm", 0))["model"]
    uninterrupted = read_checkpoint(shipped_path(killed_and_resumed[0] / "results", "ur5", "ssm", 0))["model"]
    assert all(torch.equal(ours[k], uninterrupted[k]) for k in uninterrupted)


def test_a_sigterm_during_a_stage_that_cannot_stop_early_ends_the_job_after_it(tmp_path, monkeypatch):
    """A stage with no deadline (the collection, a no-distractor cell, the figures) that gets the
    scheduler's notice runs to its end and is logged as done; the job then starts no further stage,
    and the handler before it is back."""
    seen = []

    def run_stage(stage, proto, deadline=None):
        seen.append(stage.name)
        os.kill(os.getpid(), signal.SIGTERM)  # (the notice, mid-stage)
        time.sleep(0.2)
        return dict(demos=0)

    monkeypatch.setattr(runner, "run_stage", run_stage)
    unheard = []  # (the test's own handler, in place of the default that would end pytest)

    def ours(signum, frame):
        unheard.append(signum)

    previous = signal.signal(signal.SIGTERM, ours)
    try:
        r = rcp(*_reproduce_cmd(tmp_path, "--until", "train ssm seed0")[3:])
        restored = signal.getsignal(signal.SIGTERM)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert restored is ours and not unheard  # (the job's handler took the signal, and only while it ran)
    assert r.exit_code == 0, r.output
    assert seen == ["collect"] and "stopped: SIGTERM as collect ended" in r.stdout, r.output
    (line,) = [json.loads(l) for l in (tmp_path / "results" / "ur5" / "stages.jsonl").read_text().splitlines()]
    assert line["stage"] == "collect" and line["exit"] == "ok"


def test_a_stage_planned_inside_the_budget_still_stops_at_its_end(tmp_path, monkeypatch):
    """The plan is a median of other hosts (2-core hosts differ several-fold): a training planned to
    fit is given the budget's end as its deadline all the same, so the job does not overrun it."""
    from rcp_maniskill.deadline import Deadline

    seen = []
    monkeypatch.setattr(runner, "remaining_estimate", lambda *a, **k: (0.5, "planned"))
    monkeypatch.setattr(runner, "run_stage", lambda stage, proto, deadline=None: seen.append((stage.name, deadline)) or {})
    t0 = time.time()
    r = rcp(*_reproduce_cmd(tmp_path, "--only", "train ssm seed0", "--budget-min", "30")[3:])
    assert r.exit_code == 0, r.output
    assert "stage train ssm seed0 (~0 min, planned)" in r.stdout  # planned to fit: not run as a piece
    ((name, deadline),) = seen
    assert name == "train ssm seed0" and isinstance(deadline, Deadline)
    assert t0 + 30 * 60 <= deadline.at <= time.time() + 30 * 60


@pytest.mark.slow
def test_a_shift_sweep_that_does_not_fit_the_budget_runs_cells_to_its_end(killed_and_resumed, tmp_path, monkeypatch):
    """A shift sweep planned past the budget runs as a piece: its first cell, then no cell expected
    to end after the budget's end; the stage log gets a "paused" line with the cells run, and
    `rcp status` plans only the cells left."""
    root, _ = killed_and_resumed
    shutil.copytree(root / "results", tmp_path / "results")
    two = lambda self, seed: {(m, seed): self.weights(m, seed) for m in ("rcp", "ssm")}  # (no R3M trained here)
    monkeypatch.setattr(runner.Protocol, "methods_of", two)
    monkeypatch.setattr(runner, "EVAL_PIECE_MIN", 0.0)
    run_stage, deadlines = runner.run_stage, []

    def past_deadline(stage, proto, deadline=None):  # (the budget's end reached as the first cell ends)
        deadlines.append(deadline)
        return run_stage(stage, proto, None if deadline is None else time.time())

    monkeypatch.setattr(runner, "run_stage", past_deadline)
    r = rcp(*_reproduce_cmd(tmp_path, "--only", "shift seed0", "--budget-min", "0.05")[3:])
    monkeypatch.setattr(runner, "run_stage", run_stage)
    assert r.exit_code == 0, r.output
    assert deadlines[0] is not None  # the budget made the stage a piece
    assert "stopped: shift seed0 stopped at the budget's end with 17 of its 18 cells left" in r.stdout, r.stdout
    log = [json.loads(l) for l in (tmp_path / "results" / "ur5" / "stages.jsonl").read_text().splitlines()]
    assert log[-1]["stage"] == "shift seed0" and log[-1]["exit"] == "paused" and log[-1]["cells"] == 1
    proto = Protocol("ur5", [0], "smoke", tmp_path / "demos", tmp_path / "runs", tmp_path / "results")
    row = next(r for r in status_rows(proto)[0] if " shift seed0 " in r)
    assert row.startswith("left") and "1/18 cells" in row and "17 of 18 left" in row, row
