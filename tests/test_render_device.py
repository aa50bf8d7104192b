"""One render device per process (`system.hold_render_device`): every env after the first reuses
it, and the frames are those of a process that sets the renderer up afresh."""

import subprocess
import sys

import numpy as np
import pytest

from rcp_maniskill.evaluate import Cell, make_eval_env
from rcp_maniskill.system import hold_render_device

CELL = Cell("ur5", "rcp", 0, "self", "side", 0.0)
FIRST_FRAME = """
import sys, numpy as np
from rcp_maniskill.evaluate import Cell, make_eval_env
env = make_eval_env("ur5", Cell("ur5", "rcp", 0, "self", "side", 0.0), 64)
obs, _ = env.reset(seed=3)
np.save(sys.argv[1], obs["sensor_data"]["base_camera"]["rgb"][0].numpy())
"""


def _first_frame() -> np.ndarray:
    env = make_eval_env("ur5", CELL, 64)
    try:
        obs, _ = env.reset(seed=3)
        return obs["sensor_data"]["base_camera"]["rgb"][0].numpy()
    finally:
        env.close()


def test_an_rcp_env_holds_one_render_device_for_the_process():
    """The task's own constructor takes it (`RcpReachBase.__init__`): `gym.make` alone, an eval
    env, a collection or a contact sheet all reuse it."""
    _first_frame()
    held = hold_render_device()
    assert hold_render_device.cache_info().currsize == 1
    _first_frame()
    assert hold_render_device() is held  # the same device for every env after


@pytest.mark.slow
def test_the_frames_with_a_held_device_are_those_of_a_fresh_process(tmp_path):
    here = _first_frame()
    path = tmp_path / "fresh.npy"
    subprocess.run([sys.executable, "-c", FIRST_FRAME, str(path)], check=True, capture_output=True)
    fresh = np.load(path)
    assert here.shape == fresh.shape == (64, 64, 3)
    assert np.abs(here.astype(int) - fresh.astype(int)).max() <= 1
