"""Configuration: typed dataclasses, filled from a profile TOML (`profiles/*.toml`) + CLI flags."""

from __future__ import annotations

import dataclasses
import json
import platform
import subprocess
import sys
from dataclasses import dataclass
from importlib import metadata, resources
from pathlib import Path
from typing import Any

from rcp_maniskill.robots.simplify import VISUALS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PROFILES = ("smoke", "cpu", "paper")
TASKS = {"ur5": "RcpReachUR5-v1", "panda": "RcpReachPanda-v1"}
#: Observation sizes (pixels) the tasks render: smaller frames lose the cans, larger ones the CPU.
IMAGE_SIZE_RANGE = (16, 1024)
#: Rolled horizontal pixel shift, as a fraction of the width (half a turn either way).
SHIFT_RANGE = (-0.5, 0.5)


def check_shift(shift: float, flag: str = "--shift") -> float:
    """`ValueError` naming the allowed range unless `shift` lies inside it."""
    lo, hi = SHIFT_RANGE
    if not lo <= float(shift) <= hi:
        sep = "" if flag.endswith("=") else " "
        raise ValueError(f"{flag}{sep}{shift!r} is outside the allowed range {lo} ... {hi} (fraction of the width)")
    return float(shift)


def check_image_size(size: int, flag: str = "--image-size") -> int:
    """`ValueError` naming the allowed range unless `size` is an integer inside it."""
    lo, hi = IMAGE_SIZE_RANGE
    if isinstance(size, bool) or not isinstance(size, int) or not lo <= size <= hi:
        sep = "" if flag.endswith("=") else " "
        raise ValueError(f"{flag}{sep}{size!r} must be an integer in {lo} ... {hi}")
    return size


def load_profile(name: str) -> dict[str, Any]:
    """The profile's TOML as a dict; `ValueError` naming the allowed profiles if unknown."""
    if name not in PROFILES:
        raise ValueError(f"--profile {name!r} is not one of {', '.join(PROFILES)}")
    text = resources.files("rcp_maniskill").joinpath("profiles", f"{name}.toml").read_text()
    return tomllib.loads(text)


def profile_section(cls: type, profile: str, section: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for dataclass `cls`: the profile's `[section]`, then the non-None overrides
    (CLI flags); `profile` itself is recorded when `cls` has such a field."""
    values = dict(load_profile(profile).get(section, {}))
    values.update({k: v for k, v in overrides.items() if v is not None})
    values["profile"] = profile
    known = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in known}


def check_task(task: str) -> str:
    """Env id of a short task name; `ValueError` naming the allowed names if unknown."""
    if task not in TASKS:
        raise ValueError(f"--task {task!r} is not one of {', '.join(TASKS)}")
    return TASKS[task]


@dataclass
class CollectConfig:
    """What `rcp collect` generates. Everything that changes the demos is in here."""

    task: str = "ur5"
    num_traj: int = 300
    seed: int = 0
    image_size: int = 128
    backgrounds_every: int = 5  # one robot-free background frame per this many demos
    max_attempts: int = 20  # per demo: planner/IK/convergence failures are retried with new seeds
    profile: str = "cpu"
    # the robots' look (simplified visual meshes, `robots/simplify.py`): recorded with the demos, so
    # that demos, runs and shipped weights of another look are told apart
    robot_meshes: str = VISUALS

    @property
    def env_id(self) -> str:
        return check_task(self.task)

    @classmethod
    def from_profile(cls, profile: str, **overrides: Any) -> "CollectConfig":
        return cls(**profile_section(cls, profile, "collect", overrides))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> "CollectConfig":
        check_task(self.task)
        if self.num_traj < 1:
            raise ValueError(f"--num-traj {self.num_traj} must be at least 1")
        check_image_size(self.image_size)
        if self.robot_meshes != VISUALS:
            raise ValueError(f"robot_meshes {self.robot_meshes!r}: this version renders the robots as {VISUALS!r} only")
        return self


def provenance() -> dict[str, Any]:
    """Library versions, Python, platform and git commit: stored next to every result."""
    versions = {}
    for dist in ("rcp-maniskill", "mani-skill", "sapien", "mplib", "torch", "torchvision", "numpy", "h5py"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    from rcp_maniskill.system import cpu_summary

    return dict(versions=versions, python=platform.python_version(), platform=platform.platform(), git=git_commit(),
                cpu=cpu_summary())


def git_commit(root: Path | None = None) -> str | None:
    """`<sha>[-dirty]` of the checkout this package runs from, or None outside a git checkout.

    Dirty means a tracked file outside `results/` differs from HEAD: the committed results (cell
    JSONs, the stage log `rcp reproduce` appends to) are outputs, not the code that made them.
    """
    root = Path(__file__).resolve().parents[1] if root is None else Path(root)
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no",
                                "--", ".", ":(exclude)results"], capture_output=True, text=True, check=True).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def to_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=str)
