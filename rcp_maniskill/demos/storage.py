"""Demonstrations on disk, in ManiSkill's own trajectory format.

`trajectory.h5` holds one group per episode, as `mani_skill.utils.wrappers.RecordEpisode` writes
them, so that ManiSkill's `replay_trajectory` tool replays the file:

    traj_<i>/actions      (T, 6) float32     the expert's twist labels
    traj_<i>/terminated   (T,)   bool        True at the convergence step
    traj_<i>/truncated    (T,)   bool
    traj_<i>/success      (T,)   bool        env.evaluate()["success"] after each step
    traj_<i>/rewards      (T,)   float32
    traj_<i>/env_states/  (T+1, .) float32   actors/*, articulations/*, controller/* (get_state_dict)
    traj_<i>/obs/rgb          (T+1, H, W, 3) uint8, gzip
    traj_<i>/obs/robot_mask   (T+1, H, W)    bool,  gzip   the robot's own segmentation mask
    traj_<i>/obs/proprio      (T+1, J + 9)   float32       joint angles, TCP xyz, 6-D rotation
    traj_<i>/obs/target_pose  (T+1, 7)       float32       the expert's goal, robot base frame

`trajectory.json` has RecordEpisode's keys (`env_info`, `commit_info`, `episodes` with
`episode_id`, `episode_seed`, `reset_kwargs`, `control_mode`, `elapsed_steps`, `success`) plus
`rcp` (the collect config, provenance, failure counts, and `camera`: the base camera's pose and
field of view, where the robot base stands and where the TCP sits in `proprio`, so that training
projects the TCP into a frame without the task's class; `data.camera`).

`backgrounds.h5` holds `rgb (N, H, W, 3)` frames of freshly randomised scenes with the robot
hidden, for crop-and-paste augmentation.

While collecting, every finished episode is written to `parts/traj_<i>.h5` atomically (temp file
+ rename), so a killed run loses at most the episode in flight; `merge` assembles the final files
(again atomically) once every part exists.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rcp_maniskill.atomic import atomic_write_text

IMAGE_KEYS = ("rgb", "robot_mask")


class DatasetError(ValueError):
    """A dataset file is missing, truncated, corrupt or belongs to another configuration."""


@dataclass
class Episode:
    """One demonstration in memory (lists are per step; obs and states have one more entry)."""

    index: int
    seed: int
    attempt: int
    obs: dict[str, list[np.ndarray]] = field(default_factory=dict)
    env_states: list[dict] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    converged: bool = False
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return len(self.actions)


def _write_nested(group: h5py.Group, key: str, data: Any) -> None:
    if isinstance(data, dict):
        sub = group.create_group(key, track_order=True)
        for k, v in data.items():
            _write_nested(sub, k, v)
        return
    arr = np.asarray(data)
    if key in IMAGE_KEYS:
        chunks = (1, *arr.shape[1:])
        group.create_dataset(key, data=arr, compression="gzip", compression_opts=5, chunks=chunks)
    else:
        group.create_dataset(key, data=arr)


def _stack_states(states: list[dict]) -> dict:
    first = states[0]
    if isinstance(first, dict):
        return {k: _stack_states([s[k] for s in states]) for k in first}
    return np.stack([np.asarray(s, dtype=np.float32).reshape(-1) for s in states])


def atomic_h5(path: Path):
    """Context manager: an h5py.File written at a temp path, renamed to `path` on success."""
    return _AtomicH5(Path(path))


class _AtomicH5:
    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> h5py.File:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        os.close(fd)
        self.tmp = Path(tmp)
        self.file = h5py.File(self.tmp, "w", track_order=True)
        return self.file

    def __exit__(self, exc_type, exc, tb) -> None:
        self.file.close()
        if exc_type is None:
            os.chmod(self.tmp, 0o644)
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


def write_episode_group(f: h5py.File, name: str, ep: Episode) -> None:
    g = f.create_group(name, track_order=True)
    obs = {k: np.stack(v) for k, v in ep.obs.items()}
    _write_nested(g, "obs", obs)
    g.create_dataset("actions", data=np.stack(ep.actions).astype(np.float32))
    terminated = np.zeros(ep.num_steps, dtype=bool)
    terminated[-1] = ep.converged
    g.create_dataset("terminated", data=terminated)
    truncated = np.zeros(ep.num_steps, dtype=bool)
    truncated[-1] = not ep.converged
    g.create_dataset("truncated", data=truncated)
    g.create_dataset("success", data=np.asarray(ep.success, dtype=bool))
    g.create_dataset("rewards", data=np.asarray(ep.rewards, dtype=np.float32))
    _write_nested(g, "env_states", _stack_states(ep.env_states))


def episode_json(ep: Episode, episode_id: int, control_mode: str) -> dict[str, Any]:
    return dict(
        episode_id=episode_id,
        episode_seed=int(ep.seed),
        reset_kwargs=dict(seed=int(ep.seed)),
        control_mode=control_mode,
        elapsed_steps=ep.num_steps,
        success=bool(ep.success[-1]),
        info=dict(ep.info, demo_index=ep.index, attempt=ep.attempt, converged=ep.converged),
    )


# ---- parts: one finished episode per file ------------------------------------------------------ #
def part_path(parts_dir: Path, index: int) -> Path:
    return Path(parts_dir) / f"traj_{index:06d}.h5"


def write_part(parts_dir: Path, ep: Episode, control_mode: str, background: np.ndarray | None,
               failures: int) -> Path:
    """Write one finished demo (+ its background frame, + failed attempts before it) atomically."""
    path = part_path(parts_dir, ep.index)
    with atomic_h5(path) as f:
        write_episode_group(f, "traj", ep)
        if background is not None:
            f.create_dataset("background", data=background, compression="gzip", compression_opts=5)
        f.attrs["episode_json"] = json.dumps(episode_json(ep, ep.index, control_mode))
        f.attrs["failures"] = int(failures)
        f.attrs["complete"] = True
    return path


def part_is_valid(path: Path) -> bool:
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False)) and "traj" in f and "actions" in f["traj"]
    except (OSError, KeyError):
        return False


def merge_parts(parts_dir: Path, num_traj: int, out_dir: Path, json_header: dict[str, Any]) -> dict[str, Any]:
    """Assemble `trajectory.h5`, `trajectory.json`, `backgrounds.h5` from parts 0..num_traj-1."""
    out_dir = Path(out_dir)
    episodes, backgrounds, failures = [], [], 0
    with atomic_h5(out_dir / "trajectory.h5") as out:
        for i in range(num_traj):
            with h5py.File(part_path(parts_dir, i), "r") as p:
                # H5Ocopy moves the compressed chunks as they are: no gunzip and re-gzip of every frame
                p.copy(p["traj"], out, name=f"traj_{i}")
                episodes.append(json.loads(p.attrs["episode_json"]))
                failures += int(p.attrs["failures"])
                if "background" in p:
                    backgrounds.append(p["background"][()])
    with atomic_h5(out_dir / "backgrounds.h5") as bg:
        frames = np.stack(backgrounds) if backgrounds else np.zeros((0, 1, 1, 3), np.uint8)
        bg.create_dataset("rgb", data=frames, compression="gzip", compression_opts=5,
                          chunks=(1, *frames.shape[1:]) if len(frames) else None)
    meta = dict(json_header)
    meta["episodes"] = episodes
    meta.setdefault("rcp", {})["failures"] = failures
    meta["rcp"]["attempts"] = failures + num_traj
    meta["rcp"]["failure_rate"] = failures / (failures + num_traj)
    atomic_write_text(out_dir / "trajectory.json", json.dumps(meta, indent=2))
    return meta


# ---- reading ----------------------------------------------------------------------------------- #
def check_dataset(data_dir: Path) -> dict[str, Any]:
    """Validate a collected dataset folder and return its json; `DatasetError` (one line) if bad."""
    data_dir = Path(data_dir)
    h5_path, json_path = data_dir / "trajectory.h5", data_dir / "trajectory.json"
    for p in (h5_path, json_path):
        if not p.exists():
            raise DatasetError(f"{p} does not exist: run `rcp collect --out {data_dir}` first")
    try:
        meta = json.loads(json_path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{json_path} is not valid JSON ({e}): delete the folder and collect again") from e
    try:
        with h5py.File(h5_path, "r") as f:
            missing = [ep["episode_id"] for ep in meta["episodes"] if f"traj_{ep['episode_id']}" not in f]
            if missing:
                raise DatasetError(f"{h5_path} lacks episodes {missing[:5]} listed in {json_path.name}")
            for ep in meta["episodes"][:: max(1, len(meta["episodes"]) // 8)]:
                f[f"traj_{ep['episode_id']}/actions"][()]  # touch data: truncation shows here
    except OSError as e:
        raise DatasetError(f"{h5_path} is truncated or corrupt ({e}); it was left untouched: "
                           f"delete it to re-merge from parts or collect again") from e
    return meta
