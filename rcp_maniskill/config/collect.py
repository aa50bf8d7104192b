"""`CollectConfig`: what `rcp collect` generates; everything that changes the demos is in here."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from rcp_maniskill.config.choices import IMAGE_SIZE, PROFILES, TASKS, check_image_size, check_task
from rcp_maniskill.config.fields import check_fields, setting
from rcp_maniskill.config.profiles import profile_section
from rcp_maniskill.robots.simplify import VISUALS

#: The expert's convergence test (|a_t - a_{t-1}|, linear m/s and angular rad/s): a demo ends when
#: its twist settles; `rcp eval` stops an episode by the same test.
CONVERGE_LIN = 0.004
CONVERGE_ANG = 0.02


@dataclass
class CollectConfig:
    task: str = setting("ur5", choices=tuple(TASKS), help="task")
    num_traj: int = setting(300, minimum=1, help="number of demos")
    seed: int = setting(0, minimum=0, help="base seed: demo i uses episode seeds derived from (seed, i, attempt)")
    image_size: int = setting(IMAGE_SIZE, help="observation size in pixels")
    backgrounds_every: int = setting(5, minimum=1, cli=False, help="one robot-free background frame per this many demos")
    max_attempts: int = setting(20, minimum=1, cli=False,
                                help="per demo: planner/IK/convergence failures are retried with new seeds")
    profile: str = setting("cpu", choices=PROFILES, help="settings profile: what the options left unset default to")
    # recorded with the demos, so that demos, runs and shipped weights of another look are told apart
    robot_meshes: str = setting(VISUALS, cli=False, help="the robots' look (simplified visual meshes, `robots/simplify.py`)")

    def __post_init__(self) -> None:
        check_fields(self)
        check_image_size(self.image_size)
        if self.robot_meshes != VISUALS:
            raise ValueError(f"robot_meshes {self.robot_meshes!r}: this version renders the robots as {VISUALS!r} only")

    @property
    def env_id(self) -> str:
        return check_task(self.task)

    @classmethod
    def from_profile(cls, profile: str | None = None, **overrides: Any) -> "CollectConfig":
        """The profile's `[collect]`, then the overrides that are not None."""
        return cls(**profile_section(cls, profile or cls.profile, "collect", overrides))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
