"""ManiSkill task plugin: importing `rcp_maniskill.tasks` registers the rcp envs.

- `RcpReachUR5-v1`   (`reach_ur5.py`)   UR5 multi-instance reaching with clutter
- `RcpReachPanda-v1` (`reach_panda.py`) Panda single-instance reaching
"""

from rcp_maniskill.config.choices import TASKS as TASK_IDS  # short task name -> env id, defined once
from rcp_maniskill.tasks.reach_panda import RcpReachPandaEnv
from rcp_maniskill.tasks.reach_ur5 import RcpReachUR5Env

__all__ = ["RcpReachPandaEnv", "RcpReachUR5Env", "TASK_IDS"]
