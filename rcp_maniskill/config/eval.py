"""`EvalConfig`: how `rcp eval` runs the episodes of a cell."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rcp_maniskill.config.collect import CONVERGE_ANG, CONVERGE_LIN
from rcp_maniskill.config.fields import check_fields, setting
from rcp_maniskill.config.profiles import profile_section


@dataclass
class EvalConfig:
    # a cell of no episodes would read as finished and be skipped forever: at least 1
    episodes: int = setting(20, minimum=1, help="episodes per cell (paired across methods and distractor settings)")
    max_steps: int = setting(60, minimum=1, cli=False, help="steps per episode")
    converge_lin: float = setting(CONVERGE_LIN, minimum=0.0, cli=False, help="as the demos' convergence test (m/s)")
    converge_ang: float = setting(CONVERGE_ANG, minimum=0.0, cli=False, help="as the demos' convergence test (rad/s)")
    converge_k: int = setting(2, minimum=1, cli=False, help="consecutive converged steps that end an episode")
    stop_lin: float = setting(0.02, minimum=0.0, cli=False, help="m/s: |v| below this counts as stopped")
    stop_ang: float = setting(0.1, minimum=0.0, cli=False, help="rad/s: |w| below this counts as stopped")
    eval_seed: int = setting(0, minimum=0, flag="--seed", help="scene seeds of the paired episodes derive from it")
    # fp32 whatever the weights trained in: the same numbers on every host (bf16 is emulated, ~4x
    # slower, where the CPU has no bf16 unit, and rounds differently where it has)
    precision: str = setting("fp32", choices=("fp32", "bf16"), cli=False,
                             help="the built-in agents' inference precision")

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def from_profile(cls, profile: str, **overrides: Any) -> "EvalConfig":
        """The profile's `[eval]`, then the overrides that are not None."""
        return cls(**profile_section(cls, profile, "eval", overrides))
