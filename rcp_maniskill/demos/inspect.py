"""`rcp inspect`: summary statistics and a contact sheet of a collected dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rcp_maniskill.demos.storage import check_dataset

ACTION_NAMES = ("vx", "vy", "vz", "wx", "wy", "wz")


def summarize(data_dir: Path) -> dict[str, Any]:
    """Episodes, steps, success, per-dimension action statistics and the planner failure rate."""
    meta = check_dataset(data_dir)
    with h5py.File(Path(data_dir) / "trajectory.h5", "r") as f:
        acts = [f[f"traj_{e['episode_id']}/actions"][()] for e in meta["episodes"]]
        mask_cover = [f[f"traj_{e['episode_id']}/obs/robot_mask"][0].mean() for e in meta["episodes"]]
    with h5py.File(Path(data_dir) / "backgrounds.h5", "r") as f:
        num_bg = len(f["rgb"])
    steps = np.array([len(a) for a in acts])
    allact = np.concatenate(acts)
    return dict(
        env_id=meta["env_info"]["env_id"],
        episodes=len(acts),
        steps_total=int(steps.sum()),
        steps_mean=float(steps.mean()),
        steps_min=int(steps.min()),
        steps_max=int(steps.max()),
        success_rate=float(np.mean([e["success"] for e in meta["episodes"]])),
        failure_rate=float(meta["rcp"]["failure_rate"]),
        failed_attempts=int(meta["rcp"]["failures"]),
        backgrounds=num_bg,
        robot_mask_fraction=float(np.mean(mask_cover)),
        action_mean=allact.mean(0).tolist(),
        action_std=allact.std(0).tolist(),
        action_min=allact.min(0).tolist(),
        action_max=allact.max(0).tolist(),
    )


def contact_sheet(data_dir: Path, out_png: Path, num: int = 12, seed: int = 0) -> Path:
    """PNG of `num` sampled frames with the stored robot mask overlaid in green."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meta = check_dataset(data_dir)
    rng = np.random.default_rng(seed)
    frames = []
    with h5py.File(Path(data_dir) / "trajectory.h5", "r") as f:
        ids = [e["episode_id"] for e in meta["episodes"]]
        for k in range(num):
            g = f[f"traj_{ids[k % len(ids)]}/obs"]
            t = int(rng.integers(len(g["rgb"])))
            rgb, mask = g["rgb"][t].astype(np.float32), g["robot_mask"][t]
            rgb[mask] = 0.55 * rgb[mask] + 0.45 * np.array([0, 255, 0])
            frames.append((ids[k % len(ids)], t, rgb.astype(np.uint8)))
    cols = min(6, num)
    rows = int(np.ceil(num / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2 * cols, 2 * rows + 0.3), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (ep, t, img) in zip(axes.flat, frames):
        ax.imshow(img)
        ax.set_title(f"traj_{ep} t={t}", fontsize=8)
    fig.suptitle(f"{meta['env_info']['env_id']}: sampled frames, robot mask in green", fontsize=9)
    fig.tight_layout()
    from rcp_maniskill.atomic import save_figure

    return save_figure(fig, out_png)
