import warnings

import gymnasium as gym
import pytest

warnings.filterwarnings("ignore", module="gymnasium")

from rcp_maniskill.config.choices import TASKS as TASK_IDS


@pytest.fixture(scope="session", autouse=True)
def _render_device():
    """Fail early without a render device, then hold one render system for the session: while one
    lives, each env this process builds reuses its device (about 1 s); with none alive, every env
    sets lavapipe up again (20-30 s each on a loaded 2-core host)."""
    from rcp_maniskill.system import check_render_device, hold_render_device

    check_render_device()
    hold_render_device()  # (the product's own: `make_eval_env` takes the same one)
    yield


def make_env(task: str, **kwargs):
    import rcp_maniskill.tasks  # noqa: F401

    return gym.make(TASK_IDS[task], **kwargs)


@pytest.fixture(scope="session")
def ur5_smoke_demos(tmp_path_factory):
    """3 smoke-profile UR5 demos (64 px), collected once per test session."""
    from rcp_maniskill.config.collect import CollectConfig
    from rcp_maniskill.demos.collect import collect

    out = tmp_path_factory.mktemp("smoke_demos") / "ur5"
    collect(CollectConfig.from_profile("smoke", task="ur5", seed=0), out)
    return out


@pytest.fixture(scope="session")
def panda_smoke_demos(tmp_path_factory):
    """3 smoke-profile Panda demos, collected once per test session by two worker processes."""
    from rcp_maniskill.config.collect import CollectConfig
    from rcp_maniskill.demos.collect import collect

    out = tmp_path_factory.mktemp("smoke_demos_panda") / "panda"
    collect(CollectConfig.from_profile("smoke", task="panda", seed=0), out, workers=2)
    return out


@pytest.fixture(scope="session")
def smoke_runs(ur5_smoke_demos, tmp_path_factory):
    """Briefly trained rcp and ssm UR5 agents (2 steps each) under a runs root."""
    from rcp_maniskill.layout import run_dir
    from rcp_maniskill.training.loop import train
    from rcp_maniskill.config.train import TrainConfig

    root = tmp_path_factory.mktemp("runs")
    for method in ("rcp", "ssm"):
        cfg = TrainConfig.from_profile("smoke", task="ur5", method=method, epochs=1, max_steps_per_epoch=2)
        train(cfg, ur5_smoke_demos, run_dir(root, "ur5", method, 0), log=lambda s: None)
    return root


def rcp(*args, env: dict | None = None):
    """Run the `rcp` CLI in-process (Typer's CliRunner): the result has exit_code, stdout, stderr."""
    from typer.testing import CliRunner

    from rcp_maniskill.cli.main import app

    return CliRunner(env=env).invoke(app, [str(a) for a in args])


def one_line_error(result) -> str:
    """The single stderr line of a refused command (exit code 2, no traceback), else an assertion."""
    lines = [l for l in result.stderr.splitlines() if l.strip()]
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit), (result.exit_code, result.output,
                                                                                 result.exception)
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    return lines[0]
