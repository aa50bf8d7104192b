import warnings

import gymnasium as gym
import pytest

warnings.filterwarnings("ignore", module="gymnasium")

TASK_IDS = {"ur5": "RcpReachUR5-v1", "panda": "RcpReachPanda-v1"}


@pytest.fixture(scope="session", autouse=True)
def _render_device():
    from rcp_maniskill.system import check_render_device

    check_render_device()


def make_env(task: str, **kwargs):
    import rcp_maniskill.tasks  # noqa: F401

    return gym.make(TASK_IDS[task], **kwargs)
