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


def test_git_commit_is_dirty_for_code_changes_not_for_results(tmp_path):
    """Cells record the commit that made them; `rcp reproduce` appending to results/ must not mark it dirty."""
    from rcp_maniskill.provenance import git_commit

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "stages.jsonl").write_text("{}\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    sha = git_commit(tmp_path)
    assert len(sha) == 40
    (tmp_path / "results" / "stages.jsonl").write_text("{}\n{}\n")  # a stage logged
    (tmp_path / "results" / "cell.json").write_text("{}")  # a new, untracked cell
    assert git_commit(tmp_path) == sha
    (tmp_path / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == sha + "-dirty"
    assert git_commit(tmp_path / "no_such_dir") is None
