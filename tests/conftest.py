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


@pytest.fixture(scope="session")
def ur5_smoke_demos(tmp_path_factory):
    """3 smoke-profile UR5 demos (64 px), collected once per test session."""
    from rcp_maniskill.config import CollectConfig
    from rcp_maniskill.demos.collect import collect

    out = tmp_path_factory.mktemp("smoke_demos") / "ur5"
    collect(CollectConfig.from_profile("smoke", task="ur5", seed=0), out)
    return out


@pytest.fixture(scope="session")
def panda_smoke_demos(tmp_path_factory):
    """3 smoke-profile Panda demos, collected once per test session by two worker processes."""
    from rcp_maniskill.config import CollectConfig
    from rcp_maniskill.demos.collect import collect

    out = tmp_path_factory.mktemp("smoke_demos_panda") / "panda"
    collect(CollectConfig.from_profile("smoke", task="panda", seed=0), out, workers=2)
    return out


@pytest.fixture(scope="session")
def smoke_runs(ur5_smoke_demos, tmp_path_factory):
    """Briefly trained rcp and ssm UR5 agents (2 steps each) under a runs root."""
    from rcp_maniskill.train import TrainConfig, run_dir, train

    root = tmp_path_factory.mktemp("runs")
    for method in ("rcp", "ssm"):
        cfg = TrainConfig.from_profile("smoke", task="ur5", method=method, epochs=1, max_steps_per_epoch=2)
        train(cfg, ur5_smoke_demos, run_dir(root, "ur5", method, 0), log=lambda s: None)
    return root
