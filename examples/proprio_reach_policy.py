"""An external policy for `rcp eval --policy`: a proportional controller on the proprioception.

It never looks at the image, so it cannot know where the cans are: it drives the tool centre point
to one fixed point above the middle of the UR5's workspace and stops there. It is a template (what
a factory returns, what `obs` holds, what the action is), not a method: expect a success rate near
zero. Run it on one cell:

    rcp eval --policy examples.proprio_reach_policy:make_policy --name p-reach \\
        --distractor none --episodes 2 --out /tmp/mine

See docs/evaluate-your-own-policy.md.
"""

from __future__ import annotations

import numpy as np

#: Where the TCP's xyz sits in `obs["extra"]["proprio"]` (joint angles, then xyz, then 6-D rotation).
TCP_XYZ = slice(-9, -6)


class ProprioReach:
    """`obs -> (6,)` twist: linear velocity `gain * (goal - tcp)` (m/s, robot base frame), no rotation."""

    image_size = 128  # the frames' size `rcp eval` renders for this policy (it does not read them)

    def __init__(self, goal: tuple[float, float, float] = (0.5, 0.0, 0.15), gain: float = 2.0):
        self.goal = np.asarray(goal, dtype=np.float32)
        self.gain = gain

    def reset(self) -> None:
        """Called before each episode: nothing to forget (a recurrent policy clears its state here)."""

    def __call__(self, obs: dict) -> np.ndarray:
        proprio = obs["extra"]["proprio"][0].cpu().numpy()  # (J + 9,) float32, a batch of one
        linear = self.gain * (self.goal - proprio[TCP_XYZ])
        return np.concatenate([linear, np.zeros(3)]).astype(np.float32)


def make_policy() -> ProprioReach:
    """The factory `--policy examples.proprio_reach_policy:make_policy` calls (no arguments)."""
    return ProprioReach()
