"""The `rcp` CLI: real frames written, bad input as one-line errors with exit code 2."""

import os
import subprocess
import sys

import pytest

RCP = [sys.executable, "-m", "rcp_maniskill.cli"]


def run(*args, **env):
    return subprocess.run([*RCP, *args], capture_output=True, text=True, env={**os.environ, **env}, timeout=300)


def test_render_writes_a_frame_with_masks(tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "x.png"
    r = run("render", "--task", "ur5", "--distractor", "self", "--loc", "back_left", "--out", str(out))
    assert r.returncode == 0, r.stderr
    img = iio.imread(out)
    assert img.shape == (128, 128, 3) and img.std() > 10
    assert not list(tmp_path.glob("*.tmp*"))


@pytest.mark.parametrize(
    "args, needle",
    [
        (["render", "--distractor", "cat"], "'cat' is not one of none, self, franka, plant"),
        (["render", "--loc", "up"], "'up' is not one of back_left, back_right, side, front"),
        (["render", "--task", "ur10"], "'ur10' is not one of ur5, panda"),
        (["render", "--shift", "2"], "outside the allowed range"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle):
    r = run(*args)
    assert r.returncode == 2
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_missing_vulkan_device_is_one_line_with_the_install_hint(tmp_path):
    r = run("render", "--out", str(tmp_path / "x.png"), VK_ICD_FILENAMES=str(tmp_path / "missing.json"))
    assert r.returncode == 2
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and "mesa-vulkan-drivers" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "x.png").exists()


def test_report_adds_the_runs_epoch_timings_and_names_an_empty_results_folder(tmp_path):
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
    for logged in (False, True):  # `make demo` (no wall-clock log), then `make reproduce`
        if logged:
            (tmp_path / "results" / "ur5" / "wallclock.jsonl").write_text(
                '{"stage": "train_ssm", "seconds": 3600, "exit": 0, "finished": "t", "host": "h", "cores": 2}\n')
        r = run("report", "--results", str(tmp_path / "results"), "--runs", str(tmp_path / "runs"))
        assert r.returncode == 0, r.stderr
        assert "| ssm/seed0 | 1 | 7.0 | 150.0 | 0.12 |" in bench.read_text()
        assert ("| train_ssm | 1 (0) | 1.00 | 100 % |" in bench.read_text()) == logged
    empty = tmp_path / "empty"
    empty.mkdir()
    r = run("report", "--results", str(empty))
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "no cell files" in lines[0], r.stderr
