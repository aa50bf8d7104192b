"""Packaging: `tasks/` and `cli/` install as `rcp_maniskill.tasks` / `rcp_maniskill.cli`."""

import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_installs_tasks_and_cli_under_the_package(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
    )
    (wheel,) = tmp_path.glob("rcp_maniskill-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "rcp_maniskill/tasks/reach_ur5.py" in names
    assert "rcp_maniskill/cli/main.py" in names
    for module in ("demos/collect.py", "models/agents.py", "data/augment.py", "profiles/cpu.toml"):
        assert f"rcp_maniskill/{module}" in names, module
    assert not any(n.startswith(("tasks/", "cli/")) for n in names), "tasks/ or cli/ at top level"

    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True)
    # dependencies come from the project's environment (appended after the fresh site-packages,
    # without processing its .pth files, so the editable install of the checkout is not visible)
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    (Path(site) / "zz_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    probe = (
        "import importlib.util, pathlib, gymnasium as gym\n"
        "import rcp_maniskill.tasks, rcp_maniskill.cli.main\n"
        f"assert pathlib.Path(rcp_maniskill.tasks.__file__).is_relative_to({site!r}), rcp_maniskill.tasks.__file__\n"
        "assert importlib.util.find_spec('tasks') is None and importlib.util.find_spec('cli') is None\n"
        "assert 'RcpReachUR5-v1' in gym.registry and 'RcpReachPanda-v1' in gym.registry\n"
        "print('ok')\n"
    )
    out = subprocess.run([py, "-c", probe], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
    helped = subprocess.run([env_dir / "bin" / "rcp", "--help"], cwd=tmp_path, capture_output=True, text=True)
    assert helped.returncode == 0 and "render" in helped.stdout


def test_exactly_one_distribution_provides_cv2():
    from importlib import metadata

    owners = {d.metadata["Name"] for d in metadata.distributions()
              if any(str(f).replace("\\", "/") == "cv2/__init__.py" for f in (d.files or []))}
    assert owners == {"opencv-python-headless"}, owners


def test_timed_script_logs_each_stage_and_keeps_the_exit_status(tmp_path):
    """`make reproduce`'s wall-clock split: one JSON line per stage run, failures included."""
    import json

    log = tmp_path / "results" / "wallclock.jsonl"
    script = str(ROOT / "scripts" / "timed.sh")
    assert subprocess.run(["bash", script, str(log), "collect", "--", "sleep", "0.2"]).returncode == 0
    assert subprocess.run(["bash", script, str(log), "train_ssm", "--", "false"]).returncode == 1
    rows = [json.loads(l) for l in log.read_text().splitlines()]
    assert [(r["stage"], r["exit"]) for r in rows] == [("collect", 0), ("train_ssm", 1)]
    assert 0.2 <= rows[0]["seconds"] < 10 and rows[0]["cores"] >= 1
    assert not (tmp_path / "results" / "wallclock.jsonl.running").exists()


def test_timed_script_counts_a_stage_killed_hard(tmp_path):
    """SIGKILL of `make reproduce` mid-stage: the heartbeat survives and the next stage logs it."""
    import json
    import os
    import signal
    import time

    log = tmp_path / "wallclock.jsonl"
    script = str(ROOT / "scripts" / "timed.sh")
    env = {**os.environ, "HEARTBEAT_S": "0.2"}
    proc = subprocess.Popen(["bash", script, str(log), "train_rcp", "--", "sleep", "30"], env=env, start_new_session=True)
    time.sleep(1.5)
    os.kill(proc.pid, signal.SIGKILL)  # the script only: its heartbeat must notice and stop
    proc.wait()
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the orphaned `sleep`
    except ProcessLookupError:
        pass
    beat = tmp_path / "wallclock.jsonl.running"
    time.sleep(0.6)  # the heartbeat stops with its script
    stage, seconds = beat.read_text().split()
    time.sleep(0.6)
    assert beat.read_text().split() == [stage, seconds] and stage == "train_rcp" and 0.5 <= float(seconds) < 5
    os.utime(beat, (1_700_000_000, 1_700_000_000))  # last seen alive long before the rerun
    assert subprocess.run(["bash", script, str(log), "train_rcp", "--", "true"], env=env).returncode == 0
    rows = [json.loads(l) for l in log.read_text().splitlines()]
    assert [(r["stage"], r["exit"]) for r in rows] == [("train_rcp", "killed"), ("train_rcp", 0)]
    assert rows[0]["seconds"] == pytest.approx(float(seconds), abs=0.06) and not beat.exists()
    assert rows[0]["finished"] == "2023-11-14T22:13:20Z"  # when the killed stage was last alive


def test_timed_script_keeps_its_heartbeat_where_heartbeat_dir_says(tmp_path):
    """`make reproduce` keeps the heartbeat beside RUNS, which outlives a work tree laid anew."""
    import json
    import os

    log = tmp_path / "tree" / "results" / "ur5" / "wallclock.jsonl"
    beats = tmp_path / "runs" / ".wallclock"
    script = str(ROOT / "scripts" / "timed.sh")
    env = {**os.environ, "HEARTBEAT_DIR": str(beats)}
    r = subprocess.run(["bash", script, str(log), "eval_grid", "--", "bash", "-c", f"ls {beats}"], env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.split() == ["ur5.wallclock.jsonl.running"]  # there while it runs
    (beats / "ur5.wallclock.jsonl.running").write_text("train_rcp 12.5\n")  # as a killed stage leaves it
    (log.parent / "wallclock.jsonl.running").write_text("train_ssm 7.0\n")  # left by a run without HEARTBEAT_DIR
    assert subprocess.run(["bash", script, str(log), "train_rcp", "--", "true"], env=env).returncode == 0
    rows = [json.loads(l) for l in log.read_text().splitlines()]
    assert [(r["stage"], r["seconds"], r["exit"]) for r in rows[1:]] == [
        ("train_rcp", 12.5, "killed"), ("train_ssm", 7.0, "killed"), ("train_rcp", pytest.approx(0, abs=5), 0)]
    assert not list(beats.iterdir()) and not list(log.parent.glob("*.running"))


def test_git_commit_is_dirty_for_code_changes_not_for_results(tmp_path):
    """Cells record the commit that made them; `make reproduce` appending to results/ must not mark it dirty."""
    from rcp_maniskill.config import git_commit

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "wallclock.jsonl").write_text("{}\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    sha = git_commit(tmp_path)
    assert len(sha) == 40
    (tmp_path / "results" / "wallclock.jsonl").write_text("{}\n{}\n")  # a stage logged
    (tmp_path / "results" / "cell.json").write_text("{}")  # a new, untracked cell
    assert git_commit(tmp_path) == sha
    (tmp_path / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == sha + "-dirty"
    assert git_commit(tmp_path / "no_such_dir") is None
