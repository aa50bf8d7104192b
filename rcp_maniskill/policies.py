"""The expert as a policy on the grid: the reference row (the motion planner, privileged state).

The expert plans from the simulator's state (`demos/expert.py`: the targets' grasp poses, the
robot's joints), never from the image, so a distractor, which has no collision shapes, can change
nothing it does: its row shows that the grid's distractors never interfere physically, and what a
policy loses under one is what it saw. It goes through `evaluate_policy` like any external policy
(`bind` hands it the env whose state it reads); its cells are current while `demos/expert.py` is
unchanged (the file's digest stands where a method's weights' would).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rcp_maniskill.checkpoints import file_sha

#: The reference row's method name (cells `expert__seed0__...`).
EXPERT = "expert"
EXPERT_LABEL = "expert (motion planner, privileged state)"


def expert_file() -> Path:
    from rcp_maniskill.demos import expert

    return Path(expert.__file__).resolve()


def expert_sha() -> str:
    """The digest the expert's cells record: of the planner's source file."""
    return file_sha(expert_file())


class ExpertPolicy:
    """`obs -> (6,)` twist of the demos' expert: plans at the episode's first step from the env's state."""

    def __init__(self) -> None:
        self.env = None
        self.expert = None
        self._planned: bool | None = None

    def bind(self, env) -> None:
        """The env whose state the expert reads (called by `evaluate_policy` before the episodes)."""
        from rcp_maniskill.demos.expert import ReachExpert

        self.env, self.expert = env, ReachExpert(env)

    def reset(self) -> None:
        self._planned = None

    def __call__(self, obs: dict) -> np.ndarray:
        from rcp_maniskill.demos.expert import PlanningError

        if self.expert is None:
            raise RuntimeError("ExpertPolicy needs the env: evaluate it through `evaluate_policy`")
        if self._planned is None:
            try:
                self.expert.plan(self.env.unwrapped.get_info())
                self._planned = True
            except PlanningError:
                self._planned = False  # no plan: it stays still, and the episode counts as a failure
        return self.expert.act() if self._planned else np.zeros(6, dtype=np.float32)


def expert_record() -> dict:
    """What the expert's cells record about it (where a method's cells name their weights): its
    source file, relative to the package's folder (`rcp_maniskill/demos/expert.py`), and digest."""
    import rcp_maniskill

    source = expert_file().relative_to(Path(rcp_maniskill.__file__).resolve().parents[1])
    return dict(label=EXPERT_LABEL, checkpoint=source.as_posix(), checkpoint_sha256=expert_sha(), reference=True)
