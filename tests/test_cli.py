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
