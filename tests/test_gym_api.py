"""gymnasium API conformance of the rcp tasks."""

import pytest
from conftest import make_env
from gymnasium.utils.env_checker import check_env
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper


@pytest.mark.parametrize("task", ["ur5", "panda"])
def test_gymnasium_check_env_passes(task):
    """Every check of `check_env` but the close check passes.

    The close check re-creates the env from `env.spec`, which gymnasium refuses for ManiSkill's
    `TimeLimitWrapper` (added by `@register_env`; it does not inherit `RecordConstructorArgs`).
    That is a property of ManiSkill's registration, not of our envs: we check closing directly.
    The render check is skipped because the env has no `render_mode` by default.
    """
    env = CPUGymWrapper(make_env(task))
    check_env(env, skip_render_check=True, skip_close_check=True)
    env.close()
    env.close()  # closing twice is allowed
