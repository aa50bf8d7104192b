"""The `rcp` CLI: real frames written; bad input is one line, exit code 2, and writes nothing.

Everything runs in-process through Typer's CliRunner (a cold `python -m` start costs seconds); only
the missing-Vulkan case needs a fresh process, since the render device is created once per process.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import one_line_error, rcp


def _snapshot(*roots: Path) -> dict:
    """Every file under `roots` with its size and modification time."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for root in roots for p in Path(root).rglob("*")}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, ur5_smoke_demos, smoke_runs):
    """A user's folder: a README file, a demos folder, copies of trained runs, one of them tampered,
    one UR5 run filed as a Panda run, and an empty results folder."""
    root = tmp_path_factory.mktemp("workspace")
    (root / "README.md").write_text("a file, not a folder\n")
    runs = root / "runs"
    shutil.copytree(smoke_runs, runs)
    tampered = root / "tampered"
    shutil.copytree(smoke_runs / "ur5" / "ssm", tampered / "ur5" / "ssm")
    ckpt = tampered / "ur5" / "ssm" / "seed0" / "checkpoint_best.pt"
    data = bytearray(ckpt.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte in the middle: inside the weights
    ckpt.write_bytes(bytes(data))
    shutil.copytree(smoke_runs / "ur5" / "ssm", root / "misfiled" / "panda" / "ssm")
    (root / "results").mkdir()
    return dict(root=root, runs=runs, demos=ur5_smoke_demos, tampered=tampered)


def _cases(w: dict) -> list[tuple[list, str]]:
    root, runs, demos = w["root"], w["runs"], w["demos"]
    readme = root / "README.md"
    ev = ["eval", "--profile", "smoke", "--runs", runs, "--out", root / "results"]
    tr = ["train", "--profile", "smoke", "--data", demos, "--out", root / "new_runs"]
    return [
        (["render", "--distractor", "cat"], "'cat' is not one of none, self, franka, plant"),
        (["render", "--loc", "up"], "'up' is not one of back_left, back_right, side, front"),
        (["render", "--task", "ur10"], "'ur10' is not one of ur5, panda"),
        (["render", "--shift", "2"], "--shift 2.0 is outside the allowed range"),
        (["render", "--image-size", "8"], "--image-size 8 must be an integer in 16 ... 1024"),
        (["render", "--out", root / "frame.jpg"], "must be a .png file"),
        (["render", "--out", readme / "x.png"], "is a file"),
        (["collect", "--out", readme], f"--out {readme} is a file"),
        (["collect", "--num-traj", "0", "--out", root / "d"], "--num-traj 0 must be at least 1"),
        (["collect", "--workers", "0", "--out", root / "d"], "--workers 0 must be at least 1"),
        (["collect", "--profile", "huge", "--out", root / "d"], "--profile 'huge' is not one of smoke, cpu, paper"),
        (["collect", "--image-size", "4096", "--out", root / "d"], "--image-size 4096 must be an integer"),
        ([*tr, "--method", "cnn"], "--method 'cnn' is not one of rcp, ssm, r3m"),
        ([*tr[:3], "--data", root / "none", "--out", root / "new_runs"], "rcp collect"),
        ([*tr, "--task", "panda"], "not of --task panda"),
        ([*tr, "--output-stride", "32"], "--output-stride 32 is not one of 8, 16 (stop_at layer3)"),
        ([*tr, "--epochs", "0"], "--epochs 0 must be at least 1"),
        ([*tr, "--lr", "-1"], "--lr -1.0 must be a non-negative number"),
        ([*tr, "--width", "48"], "--width 48 is not one of 16, 32, 64"),
        ([*tr, "--method", "rcp", "--ipa-mask-weight", "-1"], "--ipa-mask-weight -1.0 must be a non-negative number"),
        ([*tr, "--method", "rcp", "--ipa-target", "elbow"], "--ipa-target 'elbow' is not one of arm, tool"),
        ([*tr, "--method", "rcp", "--rcp-stage", "policy"], "--rcp-stage policy needs --encoder-from"),
        ([*tr, "--method", "rcp", "--rcp-stage", "policy", "--encoder-from", root / "enc.pt"], f"--encoder-from {root / 'enc.pt'} does not exist"),
        ([*tr, "--method", "rcp", "--rcp-stage", "decoder"], "--rcp-stage 'decoder' is not one of all, joint, encoder, policy"),
        ([*tr, "--method", "ssm", "--rcp-stage", "encoder"], "--rcp-stage encoder is a stage of RcP's training, not of --method ssm"),
        ([*tr, "--method", "rcp", "--encoder-epochs", "-1"], "--encoder-epochs -1 must be >= 0"),
        ([*tr, "--method", "rcp", "--policy-init", "theta"], "--policy-init 'theta' is not one of scratch, encoder"),
        ([*tr, "--restarts", "-1"], "--restarts -1 must be >= 0"),
        ([*tr, "--restarts", "1", "--restart-epochs", "0"], "--restart-epochs 0 must be at least 1 where --restarts is 1"),
        ([*tr, "--init", "imagenet", "--imagenet-weights", readme, "--width", "32"], "pre-trained ResNet18 weights fit only --width 64"),
        ([*ev, "--shard", "4/4"], "--shard '4/4' must be K/N with 0 <= K < N"),
        (["reproduce", "--profile", "smoke", "--results", root / "results", "--until", "everything"],
         "--until 'everything' is not a stage"),
        ([*tr, "--amp", "fp16"], "--amp 'fp16' is not one of none, bf16"),
        ([*tr, "--init-from", root / "nothing"], "--init-from"),
        ([*tr, "--init", "imagenet", "--imagenet-weights", root / "r18.pth", "--width", "64"], "does not exist"),
        ([*tr[:5], "--out", readme], f"--out {readme} is a file"),
        ([*ev, "--episodes", "0"], "--episodes 0 must be at least 1"),
        ([*ev, "--workers", "0"], "--workers 0 must be at least 1"),
        ([*ev, "--distractor", "cat"], "'cat' is not one of none, self, franka, plant, all"),
        ([*ev, "--loc", "up"], "'up' is not one of back_left, back_right, side, front, occluding, all"),
        ([*ev, "--distractor", "self", "--loc", "none"], "'none' is not one of back_left, back_right, side, front, occluding, all"),
        ([*ev, "--method", "cnn"], "--method 'cnn' is not one of rcp, rcp_mask, ssm, r3m"),
        ([*ev, "--shift", "0.9"], "--shift 0.9 is outside the allowed range"),
        ([*ev[:3], "--runs", root / "empty", "--out", root / "results"], "no checkpoint under"),
        ([*ev[:3], "--runs", runs, "--out", readme], f"--out {readme} is a file"),
        ([*ev[:3], "--task", "panda", "--runs", root / "misfiled", "--out", root / "results"],
         "checkpoint for task 'ur5', not 'panda'"),
        ([*ev[:3], "--runs", w["tampered"], "--out", root / "results"], "checkpoint_best.pt"),
        ([*ev, "--seeds", "7"], "no checkpoint under"),
        (["report", "--results", root / "results"], "no cell files"),
        (["gate", "--threshold", "80", "--results", root / "results"], "--threshold 80.0 must be a success rate in 0 ... 1"),
        (["gate", "--task", "ur10"], "'ur10' is not one of ur5, panda"),
        (["status", "--profile", "huge", "--runs", runs], "--profile 'huge' is not one of smoke, cpu, paper"),
        (["explain", "--run", runs / "ur5" / "rcp" / "seed0", "--distractor", "none"], "explain needs a distractor"),
        (["explain", "--run", root / "nothing"], "does not exist"),
        (["explain", "--run", runs / "ur5" / "rcp" / "seed0", "--out", root / "fig.gif"], "must be a .png file"),
        (["inspect", root / "nothing"], "nothing"),
    ]


def test_bad_input_is_one_line_exit_2_and_writes_nothing(workspace, monkeypatch):
    """A sweep of the CLI's bad inputs: each is refused in one line naming the bad value, with exit
    code 2, and leaves every file of the user's folder (and the runs it read) as it was."""
    monkeypatch.chdir(workspace["root"])
    cases = _cases(workspace)
    assert len(cases) >= 20
    for args, needle in cases:
        before = _snapshot(workspace["root"])
        line = one_line_error(rcp(*args))
        assert needle in line, (args, line)
        assert _snapshot(workspace["root"]) == before, (args, "wrote files")


def test_a_tampered_checkpoint_is_refused_before_any_cell(workspace, monkeypatch):
    """One changed byte in the middle of the weights: refused in one line, no cell is written."""
    monkeypatch.chdir(workspace["root"])
    line = one_line_error(rcp("eval", "--profile", "smoke", "--distractor", "none", "--runs", workspace["tampered"],
                              "--out", workspace["root"] / "results"))
    assert "do not match the digest recorded when it was saved" in line or "not a readable rcp checkpoint" in line
    assert not list((workspace["root"] / "results").rglob("*.json"))


def test_render_writes_a_frame_with_masks(tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "x.png"
    r = rcp("render", "--task", "ur5", "--distractor", "self", "--loc", "back_left", "--masks", "--out", out)
    assert r.exit_code == 0, r.output
    img = iio.imread(out)
    assert img.shape == (128, 128, 3) and img.std() > 10
    assert not list(tmp_path.glob("*.tmp*"))


def test_missing_vulkan_device_is_one_line_with_the_install_hint(tmp_path):
    """A fresh process: the render device is created once per process."""
    env = {**os.environ, "VK_ICD_FILENAMES": str(tmp_path / "missing.json")}
    r = subprocess.run([sys.executable, "-m", "rcp_maniskill.cli", "render", "--out", str(tmp_path / "x.png")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and "mesa-vulkan-drivers" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "x.png").exists()


def test_report_adds_the_runs_epoch_timings_and_links_the_benchmarks(tmp_path):
    import json

    cells = tmp_path / "results" / "ur5" / "cells"
    cells.mkdir(parents=True)
    cell = dict(task="ur5", method="ssm", seed=0, distractor="none", loc="none", shift=0.0, success_rate=0.8,
                position_success_rate=1.0, converged_rate=1.0, label="SSM", git_commit="x",
                episodes=[dict(scene_seed=i, success=i % 5 > 0, translation_error_m=0.003, num_targets=1)
                          for i in range(10)], train_config=dict(profile="cpu"), config=dict(episodes=10))
    (cells / "ssm__seed0__none__none__shift+0.00.json").write_text(json.dumps(cell))
    run_dir = tmp_path / "runs" / "ur5" / "ssm" / "seed0"
    run_dir.mkdir(parents=True)
    (run_dir / "metrics.jsonl").write_text(json.dumps(dict(epoch=1, seconds=420.0, samples_per_s=150.0)) + "\n")
    bench = tmp_path / "results" / "ur5" / "benchmark.md"
    for logged in (False, True):  # `make demo` (no stage log), then `rcp reproduce`
        if logged:
            (tmp_path / "results" / "ur5" / "stages.jsonl").write_text(json.dumps(dict(
                stage="train ssm seed0", key="train ssm", profile="cpu", seconds=60.0, train_seconds=1800.0, exit="ok", amp="none",
                host=dict(native_bf16=False))) + "\n")
        r = rcp("report", "--results", tmp_path / "results", "--runs", tmp_path / "runs")
        assert r.exit_code == 0, r.output
        text = bench.read_text()
        assert "| ssm/seed0 | 1 | 7.0 | 150.0 | 0.12 |" in text
        assert ("| train ssm seed0 | no AMX | none | - | 1 (0) | 30.0 | 25 |" in text) == logged
        assert ("Projected protocol of ur5 (seeds 0 1 2, profile cpu, from nothing)" in text) == logged
        assert "benchmarks/latest.md" in text  # linked: the ratios have one home


def test_the_benchmark_table_judges_the_goals_in_the_precision_the_host_trains_in():
    """Without AMX / AVX512-BF16 bf16 is emulated and `--amp auto` trains in fp32: the table then
    judges the RcP/SSM ratio and the peak fraction in fp32, and names the CPU and its flags."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from run_all import table

    def row(method, amp, sps):
        return dict(method=method, amp=amp, samples_per_s=sps, samples_per_s_with_aug=sps * 0.9,
                    fraction_of_peak=0.2 if amp == "fp32" else 0.05)

    train = dict(results=[row(m, "fp32", s) for m, s in (("rcp", 40.0), ("rcp_encoder", 60.0), ("rcp_policy", 100.0),
                                                         ("ssm", 150.0), ("r3m", 140.0))],
                 rcp_over_ssm_step=dict(fp32=3.75), matmul_gflops=dict(fp32=150.0), threads=2, batch_size=32,
                 image_size=128, stop_at="layer3", width=32)
    collect = dict(ratio=1.2, stored_step_ms=60.0, raw_step_ms=50.0)
    evaluate = dict(ratio=0.9, closed_loop_step_ms=80.0, raw_step_ms=90.0)
    prov = dict(git="abc", platform="Linux", versions=dict(torch="2"),
                cpu=dict(model="AMD EPYC", flags=["avx2"], native_bf16=False))
    md = table(collect, train, evaluate, prov)
    assert "AMD EPYC (avx2; trains in fp32)" in md
    assert "| train: RcP step / SSM step, fp32 | 3.75× | ≤ 2.5× | no |" in md
    assert "| train: best fraction of the fp32 matmul peak (150 GFLOP/s) | 20 % | ≥ 15 % | yes |" in md
    assert "| | RcP (joint) | RcP encoder | RcP policy | SSM | R3M-arch |" in md and "bf16" not in md
    assert "| fp32 | 40.0 | 60.0 | 100.0 | 150.0 | 140.0 |" in md and "32 channels wide" in md


def test_seeds_take_several_values_after_one_flag(tmp_path, capsys):
    """`rcp status --seeds 0 2` (as `rcp reproduce --seeds 0 1 2` is written in the docs) plans
    seeds 0 and 2, not a usage error; integers after another option are left alone."""
    from rcp_maniskill.cli.argv import spread_lists
    from rcp_maniskill.cli.main import app, main

    assert spread_lists(["eval", "--seeds", "1", "--shift", "-0.1"], app) == ["eval", "--seeds", "1", "--shift", "-0.1"]
    with pytest.raises(SystemExit) as exit_:
        main(["status", "--profile", "smoke", "--seeds", "0", "2", "--demos", str(tmp_path / "d"),
              "--runs", str(tmp_path / "r"), "--results", str(tmp_path / "res")])
    out = capsys.readouterr().out
    assert exit_.value.code == 0, out
    assert "train ssm seed0" in out and "train ssm seed2" in out and "seed1" not in out
    assert not tmp_path.joinpath("res").exists()


def test_eval_takes_several_methods_after_one_flag(tmp_path, capsys):
    """`rcp eval --method rcp ssm` reads as `--seeds 0 1` does; an option of one value
    (`rcp train --method`) is not spread, and a command's positional argument is never taken."""
    from rcp_maniskill.cli.argv import spread_lists
    from rcp_maniskill.cli.main import app, main

    assert spread_lists(["eval", "--method", "rcp", "ssm", "--seeds", "0", "1", "--shift", "-0.1"], app) == \
        ["eval", "--method", "rcp", "--method", "ssm", "--seeds", "0", "--seeds", "1", "--shift", "-0.1"]
    assert spread_lists(["train", "--method", "rcp", "ssm"], app) == ["train", "--method", "rcp", "ssm"]
    assert spread_lists(["inspect", "demos/ur5"], app) == ["inspect", "demos/ur5"]
    with pytest.raises(SystemExit) as exit_:  # no run there: the refusal names both methods it was asked for
        main(["eval", "--method", "rcp", "ssm", "--seeds", "0", "1", "--runs", str(tmp_path / "none"),
              "--out", str(tmp_path / "res")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and len(err) == 1 and "--method rcp ssm --seeds 0 1" in err[0], err
    assert not list(tmp_path.iterdir())


def _my_cases(w: dict) -> list[tuple[list, str]]:
    """Bad input of `rcp eval`, `report`, `render`, `explain`: (arguments, what the line must say)."""
    root, runs = w["root"], w["runs"]
    readme, rcp_run = root / "README.md", runs / "ur5" / "rcp" / "seed0"
    return [
        (["eval", "--out", readme], f"--out {readme} is a file"),
        # --out says only where the cells go: the weights come from runs/, --runs, --weights or results/<task>/weights/
        (["eval", "--out", root / "new"], "no run under runs/ur5/ and no shipped weights in results/ur5/weights/"),
        (["eval", "--out", root / "new"], "pass --weights DIR"),
        (["eval", "--weights", root / "results", "--out", root / "new"], f"--weights {root / 'results'} holds no shipped weights"),
        (["eval", "--weights", root / "nothing"], f"--weights {root / 'nothing'} does not exist"),
        (["eval", "--weights", readme], f"--weights {readme} is a file"),
        (["eval", "--runs", runs, "--weights", root / "results"], "pass one"),
        (["eval", "--name", "mine"], "--name 'mine' names an external policy: pass --policy"),
        (["eval", "--runs", runs, "--out", root / "results", "--workers", "0"], "--workers 0 must be at least 1"),
        (["eval", "--runs", runs, "--out", root / "results", "--seed", "-1"], "--seed -1 must be >= 0"),
        (["eval", "--distractor", "none", "--runs", w["tampered"], "--out", root / "results"], "checkpoint_best.pt"),
        (["report", "--results", root / "missing"], f"--results {root / 'missing'} does not exist"),
        (["report", "--results", readme], f"--results {readme} is a file"),
        (["render", "--distractor", "cat"], "--distractor 'cat' is not one of none, self, franka, plant"),
        (["render", "--loc", "up"], "--loc 'up' is not one of back_left, back_right, side, front"),
        (["render", "--seed", "-1"], "--seed -1 must be an integer in 0 ... 2147483647"),
        (["explain", "--run", rcp_run, "--distractor", "cat"], "--distractor 'cat' is not one of"),
        (["explain", "--run", rcp_run, "--loc", "up"], "--loc 'up' is not one of"),
        (["explain", "--run", rcp_run, "--seed", "-3"], "--seed -3 must be an integer in 0 ... 2147483647"),
        (["explain", "--run", rcp_run, "--baseline", root / "nothing"], f"--baseline {root / 'nothing'}"),
    ]


def test_eval_report_render_explain_refuse_in_one_line_before_any_output(workspace, monkeypatch):
    """Each bad input is the only line the command prints (no progress bar, no "evaluating ..."),
    names the flag as the user typed it (never an env keyword such as `distractor_loc=`), exits 2
    and leaves every file as it was."""
    elsewhere = workspace["root"] / "elsewhere"  # no runs/ here: without --runs, eval looks for shipped weights
    elsewhere.mkdir(exist_ok=True)
    monkeypatch.chdir(elsewhere)
    for args, needle in _my_cases(workspace):
        before = _snapshot(workspace["root"])
        result = rcp(*args)
        line = one_line_error(result)
        assert needle in line and "distractor=" not in line and "distractor_loc=" not in line, (args, line)
        assert result.output.strip() == line.strip(), (args, result.output)
        assert _snapshot(workspace["root"]) == before, (args, "wrote files")
        assert not (workspace["root"] / "new").exists() and not (workspace["root"] / "missing").exists()


def test_importing_the_robots_writes_nothing_into_the_asset_cache(tmp_path):
    """The robots' meshes are simplified into the cache when a robot is first built, not when its
    module is imported (as every `rcp` command and bad-input check does)."""
    code = ("import rcp_maniskill.robots.ur5, rcp_maniskill.robots.panda, rcp_maniskill.scene.distractors, "
            "rcp_maniskill.tasks, rcp_maniskill.preview\n"
            "from rcp_maniskill.cli.main import main\n"
            "try:\n    main(['render', '--distractor', 'cat'])\nexcept SystemExit as e:\n    print('exit', e.code)\n")
    env = {k: v for k, v in os.environ.items() if k != "RCP_CACHE_DIR"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**env, "XDG_CACHE_HOME": str(tmp_path)}, cwd=tmp_path)
    assert r.returncode == 0 and "exit 2" in r.stdout, r.stderr[-2000:]
    assert not (tmp_path / "rcp_maniskill").exists(), sorted(map(str, (tmp_path / "rcp_maniskill").rglob("*")))


def test_a_robot_urdf_is_built_once_on_first_read():
    from rcp_maniskill.robots.asset_cache import BuiltOnFirstUse

    built = []

    class Robot:
        urdf_path = BuiltOnFirstUse(lambda: built.append(1) or Path("/cache/robot.urdf"))

    assert built == []
    assert Robot.urdf_path == "/cache/robot.urdf" and Robot().urdf_path == "/cache/robot.urdf"
    assert built == [1]
