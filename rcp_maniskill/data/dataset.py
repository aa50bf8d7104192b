"""The demonstration dataset in memory: frames, robot masks, proprioception, twist labels.

Only observation frames with a label are used (the final observation of an episode has none).
Actions are normalised by the controller limits, so each of the six dimensions lies in [-1, 1]
and the L1 loss weighs linear and angular velocity alike.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

from rcp_maniskill.data.augment import to_float_images
from rcp_maniskill.data.camera import BaseCamera, demo_camera
from rcp_maniskill.demos.storage import DatasetError, check_dataset
from rcp_maniskill.robots.controllers import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED

ACTION_SCALE = torch.tensor([MAX_LINEAR_SPEED] * 3 + [MAX_ANGULAR_SPEED] * 3)
# The robot's tool in a frame: its pixels within this fraction of the image size of the TCP's
# projection (at 128 px, 13 px: the UR5's gripper and the end of its wrist).
TOOL_RADIUS = 0.1
# The TCP's own pixels: a square of this fraction of the image size (at 128 px, 5 px) around its
# projection, large enough to survive the pasted robot's rescaling (nearest) by 0.8-1.2.
TCP_SQUARE = 0.04


@dataclass
class DemoData:
    """`rgb (N, H, W, 3) uint8`, `mask (N, H, W) bool`, `proprio (N, P)`, `action (N, 6)` (normalised),
    `traj (N,)` episode id of each frame, `backgrounds (M, H, W, 3) uint8`, and the `camera` the
    frames were rendered with (as the demo file records it)."""

    rgb: torch.Tensor
    mask: torch.Tensor
    proprio: torch.Tensor
    action: torch.Tensor
    traj: torch.Tensor
    backgrounds: torch.Tensor
    env_id: str
    camera: BaseCamera
    _float_backgrounds: dict = field(default_factory=dict, repr=False, compare=False)
    _static: dict = field(default_factory=dict, repr=False, compare=False)
    _tcp: dict = field(default_factory=dict, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.rgb)

    def backgrounds_float(self, size: int) -> torch.Tensor:
        """`(M, 3, size, size)` float backgrounds, converted once per size (not once per batch)."""
        if size not in self._float_backgrounds:
            import torch.nn.functional as F

            x = to_float_images(self.backgrounds)
            if x.shape[-1] != size:
                x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)
            self._float_backgrounds[size] = x
        return self._float_backgrounds[size]

    def static_robot_pixels(self, size: int, share: float = 0.9) -> torch.Tensor:
        """`(size, size)` bool: pixels on the robot in >= `share` of the frames (its base and
        shoulder, in the same place whatever the pose), computed once per size."""
        if size not in self._static:
            import torch.nn.functional as F

            hits = torch.zeros(self.mask.shape[1:])
            for chunk in self.mask.split(2048):
                hits += chunk.float().sum(0)
            frac = hits / max(len(self), 1)
            if frac.shape[-1] != size:
                frac = F.interpolate(frac[None, None], size=(size, size), mode="nearest")[0, 0]
            self._static[size] = frac >= share
        return self._static[size]

    def tcp_pixels(self, size: int) -> torch.Tensor:
        """`(N, 2)` (column, row) of each frame's TCP in a `size`-pixel image, projected from the
        proprioception through the demos' fixed camera; computed once per size."""
        if size not in self._tcp:
            self._tcp[size] = torch.from_numpy(self.camera.tcp_pixels(self.proprio.numpy(), size)).float()
        return self._tcp[size]

    def tool_masks(self, idx: torch.Tensor, size: int, robot_masks: torch.Tensor) -> torch.Tensor:
        """`(B, size, size)` bool: the robot's pixels (`robot_masks` of frames `idx`, at `size`)
        within `TOOL_RADIUS` of the frame's TCP: the target of the tool-supervised IPA."""
        return robot_masks & tool_discs(self.tcp_pixels(size)[idx], size)

    def tcp_masks(self, idx: torch.Tensor, size: int) -> torch.Tensor:
        """`(B, size, size)` bool: a square of `TCP_SQUARE` of the image size around each frame's
        projected TCP (whether or not the robot covers it: the point between the fingers). It follows
        the frame through shifts and pastes as the tool's pixels do; its cell is the target of the
        TCP-cell-supervised IPA (`metrics.single_target_cell`)."""
        centre = self.tcp_pixels(size)[idx]  # (B, 2)
        half = max(1.0, TCP_SQUARE * size / 2)
        grid = torch.arange(size, dtype=torch.float32) + 0.5
        near_c = (grid[None, :] - centre[:, 0, None]).abs() <= half  # (B, size)
        near_r = (grid[None, :] - centre[:, 1, None]).abs() <= half
        return near_r[:, :, None] & near_c[:, None, :]

    def subset(self, idx: torch.Tensor) -> "DemoData":
        return DemoData(self.rgb[idx], self.mask[idx], self.proprio[idx], self.action[idx], self.traj[idx],
                        self.backgrounds, self.env_id, self.camera)


def tool_discs(centre: torch.Tensor, size: int) -> torch.Tensor:
    """`(B, 2)` (column, row) TCP pixels -> `(B, size, size)` bool: the pixel centres within
    `TOOL_RADIUS` of the image size of each, where the own tool is (`DemoData.tool_masks`)."""
    grid = torch.arange(size, dtype=torch.float32) + 0.5  # pixel centres
    dc = grid[None, None, :] - centre[:, 0, None, None]
    dr = grid[None, :, None] - centre[:, 1, None, None]
    return dc.square() + dr.square() <= (TOOL_RADIUS * size) ** 2


def data_fingerprint(data: DemoData) -> str:
    """16 hex digits of a sha256 over the labelled frames' episode ids, proprioception and actions:
    which demos a run was trained on (two collections that differ in any label differ here)."""
    return fingerprint_of(data.traj, data.proprio, data.action)


def fingerprint_of(traj: torch.Tensor, proprio: torch.Tensor, action: torch.Tensor) -> str:
    """`data_fingerprint` of labels `traj (N,)`, `proprio (N, P)`, `action (N, 6)` (normalised)."""
    h = hashlib.sha256()
    for t in (traj.long(), proprio.float(), action.float()):
        h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def load_demos(data_dir: Path | list[Path], episodes: set[int] | None = None) -> DemoData:
    """Read `trajectory.h5` + `backgrounds.h5`; `DatasetError` (one line) if missing or corrupt.

    A list of folders (collections of one task with different `--seed`s) loads as one dataset;
    episode ids are offset so that every episode keeps a distinct id. `episodes` (ids as they are
    after that offset) reads only those episodes, e.g. a validation split beside a running training
    that holds the whole collection in memory.
    """
    return _load_collections(_check_collections(data_dir), episodes)


def load_validation_split(data_dir: Path | list[Path], val_fraction: float, seed: int) -> DemoData:
    """`split_by_trajectory(load_demos(data_dir), val_fraction, seed)[1]`, reading only the
    validation episodes from disk (a tenth of the memory: diagnostics beside a running training)."""
    collections = _check_collections(data_dir)
    return _load_collections(collections, set(_split_ids(collections, val_fraction, seed)[1].tolist()))


def load_split(data_dir: Path | list[Path], val_fraction: float, seed: int) -> tuple[DemoData, DemoData, str]:
    """`split_by_trajectory(load_demos(data_dir), val_fraction, seed)` and the whole dataset's
    `data_fingerprint`, each part read from disk on its own: the frames are in memory once, not
    the whole dataset beside its two parts (4800 demos at 128 px: 8.4 GB instead of 17)."""
    collections = _check_collections(data_dir)
    train_ids, val_ids = (set(ids.tolist()) for ids in _split_ids(collections, val_fraction, seed))
    train_part = _load_collections(collections, train_ids)
    val_part = _load_collections(collections, val_ids)
    return train_part, val_part, _fingerprint_of_parts(collections, [train_part, val_part])


def _split_ids(collections: list[tuple[Path, dict, int]], val_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(training, validation) episode ids (after the collections' offsets), as `split_by_trajectory`."""
    ids = torch.unique(torch.tensor([offset + ep["episode_id"] for _, meta, offset in collections
                                     for ep in meta["episodes"]]))
    val = validation_ids(ids, val_fraction, seed)
    return ids[~torch.isin(ids, val)], val


def _check_collections(data_dir: Path | list[Path]) -> list[tuple[Path, dict, int]]:
    """`(folder, checked json, offset of its episode ids)` per collection, each folder checked once."""
    dirs = list(data_dir) if isinstance(data_dir, (list, tuple)) else [data_dir]
    if not dirs:
        raise DatasetError("no demos folder given")
    collections, offset = [], 0
    for d in dirs:
        meta = check_dataset(d)
        collections.append((Path(d), meta, offset))
        offset += _episode_span(meta)
    return collections


def _episode_span(meta: dict) -> int:
    """How many episode ids a collection takes in a multi-collection dataset (its largest id + 1)."""
    return max(ep["episode_id"] for ep in meta["episodes"]) + 1


def _load_collections(collections: list[tuple[Path, dict, int]], episodes: set[int] | None) -> DemoData:
    """The checked collections as one dataset; `episodes` holds offset ids (None: all)."""
    parts, spans = [], [_episode_span(meta) for _, meta, _ in collections]
    for (d, meta, offset), span in zip(collections, spans):
        local = None if episodes is None else {i - offset for i in episodes if offset <= i < offset + span}
        parts.append(_read_collection(d, meta, local))
    if len(parts) == 1:
        return parts[0]
    return concat_demos(parts, [str(d) for d, _, _ in collections], spans)


def _read_collection(data_dir: Path, meta: dict, episodes: set[int] | None) -> DemoData:
    """One checked folder's labelled frames (`episodes`: its own ids, None: all) and backgrounds."""
    arrays = _read_arrays(data_dir, meta, episodes)
    try:
        with h5py.File(data_dir / "backgrounds.h5", "r") as f:
            bgs = f["rgb"][()]
    except (OSError, KeyError) as e:
        raise DatasetError(f"{data_dir}: cannot read the demos ({e}); collect them again") from e
    if len(bgs) == 0:
        raise DatasetError(f"{data_dir}/backgrounds.h5 holds no frames: collect again")
    return DemoData(
        rgb=torch.from_numpy(arrays["rgb"]),
        mask=torch.from_numpy(arrays["mask"]),
        proprio=torch.from_numpy(arrays["proprio"]).float(),
        action=torch.from_numpy(arrays["action"]).float() / ACTION_SCALE,
        traj=torch.from_numpy(arrays["traj"]),
        backgrounds=torch.from_numpy(bgs),
        env_id=meta["env_info"]["env_id"],
        camera=demo_camera(meta),
    )


_H5_NAMES = {"rgb": "obs/rgb", "mask": "obs/robot_mask", "proprio": "obs/proprio", "action": "actions"}


def _read_arrays(data_dir: Path, meta: dict, episodes: set[int] | None,
                 keys: tuple[str, ...] = tuple(_H5_NAMES)) -> dict[str, np.ndarray]:
    """The labelled frames of the chosen episodes (`episodes`: the folder's own ids, None: all) as
    one array per field of `keys` (and `traj`), each allocated once and filled episode by episode
    (no second copy)."""
    chosen = [ep for ep in meta["episodes"] if episodes is None or ep["episode_id"] in episodes]
    try:
        with h5py.File(data_dir / "trajectory.h5", "r") as f:
            groups = [f[f"traj_{ep['episode_id']}"] for ep in chosen]
            lengths = [len(g["actions"]) for g in groups]
            first = groups[0] if groups else f[f"traj_{meta['episodes'][0]['episode_id']}"]  # shapes of an empty part
            out = {k: np.empty((sum(lengths),) + first[_H5_NAMES[k]].shape[1:], first[_H5_NAMES[k]].dtype) for k in keys}
            out["traj"] = np.empty(sum(lengths), dtype=np.int64)
            pos = 0
            for ep, g, t in zip(chosen, groups, lengths):
                for k in keys:
                    out[k][pos:pos + t] = g[_H5_NAMES[k]][:t]
                out["traj"][pos:pos + t] = ep["episode_id"]
                pos += t
    except (OSError, KeyError, IndexError, ValueError) as e:
        raise DatasetError(f"{data_dir}: cannot read the demos ({e}); collect them again") from e
    return out


def read_state_actions(data_dir: Path | list[Path], val_fraction: float, seed: int
                       ) -> tuple[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor], str]:
    """The training and the validation split's `(proprio (N, P), action (N, 6) normalised)`, split
    as `load_split` splits, and the dataset's `data_fingerprint`, reading no frame and no mask (what
    a proprioception-only policy learns from: `floor.py`)."""
    collections = _check_collections(data_dir)
    train_ids, val_ids = _split_ids(collections, val_fraction, seed)
    trajs, props, acts = [], [], []
    for d, meta, offset in collections:
        arrays = _read_arrays(d, meta, None, keys=("proprio", "action"))
        trajs.append(torch.from_numpy(arrays["traj"]) + offset)
        props.append(torch.from_numpy(arrays["proprio"]).float())
        acts.append(torch.from_numpy(arrays["action"]).float() / ACTION_SCALE)
    traj, proprio, action = torch.cat(trajs), torch.cat(props), torch.cat(acts)
    train, val = torch.isin(traj, train_ids), torch.isin(traj, val_ids)
    return (proprio[train], action[train]), (proprio[val], action[val]), fingerprint_of(traj, proprio, action)


def _fingerprint_of_parts(collections: list[tuple[Path, dict, int]], parts: list[DemoData]) -> str:
    """`data_fingerprint(load_demos(...))` of the collections, from parts that together hold all
    their frames: the parts' labels put back in the dataset's episode order (no second read)."""
    ids = torch.tensor([offset + ep["episode_id"] for _, meta, offset in collections for ep in meta["episodes"]])
    rank = torch.full((int(ids.max()) + 1,), -1, dtype=torch.long)
    rank[ids] = torch.arange(len(ids))
    traj = torch.cat([p.traj for p in parts])
    order = torch.argsort(rank[traj.long()], stable=True)  # (frames keep their order within an episode)
    return fingerprint_of(traj[order], torch.cat([p.proprio for p in parts])[order],
                          torch.cat([p.action for p in parts])[order])


def concat_demos(parts: list[DemoData], names: list[str], spans: list[int] | None = None) -> DemoData:
    """One dataset of several collections of the same task and image size; part i's episode ids are
    offset by the sum of the earlier `spans` (default: each part's largest id + 1)."""
    first = parts[0]
    for d, name in zip(parts[1:], names[1:]):
        if d.env_id != first.env_id:
            raise DatasetError(f"{name} holds demos of {d.env_id}, {names[0]} of {first.env_id}: use one task")
        if d.rgb.shape[1:] != first.rgb.shape[1:]:
            raise DatasetError(f"{name} has {tuple(d.rgb.shape[1:3])} px frames, {names[0]} "
                               f"{tuple(first.rgb.shape[1:3])}: collect with one --image-size")
        if d.camera != first.camera:
            raise DatasetError(f"{name} was rendered by another camera ({d.camera}) than {names[0]} ({first.camera})")
    trajs, offset = [], 0
    for i, d in enumerate(parts):
        trajs.append(d.traj + offset)
        offset += spans[i] if spans is not None else int(d.traj.max()) + 1
    cat = lambda name: torch.cat([getattr(d, name) for d in parts])  # noqa: E731
    return DemoData(cat("rgb"), cat("mask"), cat("proprio"), cat("action"), torch.cat(trajs), cat("backgrounds"),
                    first.env_id, first.camera)


def validation_ids(ids: torch.Tensor, val_fraction: float, seed: int) -> torch.Tensor:
    """The episode ids held out for validation (at least one, and at least one left to train on)."""
    if len(ids) < 2:
        raise DatasetError(f"need at least 2 episodes for a train/validation split, found {len(ids)}")
    g = torch.Generator().manual_seed(seed)
    perm = ids[torch.randperm(len(ids), generator=g)]
    n_val = min(len(ids) - 1, max(1, int(round(val_fraction * len(ids)))))
    return perm[:n_val]


def split_by_trajectory(data: DemoData, val_fraction: float, seed: int) -> tuple[DemoData, DemoData]:
    """Held-out validation split by whole episodes (at least one in each part)."""
    is_val = torch.isin(data.traj, validation_ids(torch.unique(data.traj), val_fraction, seed))
    return data.subset(torch.nonzero(~is_val).flatten()), data.subset(torch.nonzero(is_val).flatten())
