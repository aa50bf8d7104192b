"""Preview frames of the tasks: one frame, and the distractor x location contact sheet."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rcp_maniskill.config.choices import DISTRACTOR_KINDS, DISTRACTOR_LOCATIONS, IMAGE_SIZE


def render_frame(
    task_id: str,
    distractor: str = "none",
    loc: str = "back_left",
    seed: int = 0,
    image_size: int = IMAGE_SIZE,
    shift: float = 0.0,
    steps: int = 5,
    overlay_masks: bool = False,
) -> np.ndarray:
    """(H, W, 3) uint8 observation after `steps` zero-twist steps (so distractors have moved).

    With `overlay_masks`, the robot's own mask is tinted green and the distractor's red.
    """
    import gymnasium as gym
    import torch

    import rcp_maniskill.tasks  # noqa: F401
    env = gym.make(task_id, distractor=distractor, distractor_loc=loc, image_size=image_size, shift=shift)
    try:
        obs, _ = env.reset(seed=seed)
        zero = np.zeros(env.action_space.shape, dtype=np.float32)
        for _ in range(steps):
            obs, *_ = env.step(zero)
        cam = obs["sensor_data"]["base_camera"]
        rgb = cam["rgb"][0].cpu().numpy().copy()
        if overlay_masks:
            seg = cam["segmentation"][0, ..., 0]
            u = env.unwrapped
            for ids, color in ((u.robot_seg_ids, (0, 255, 0)), (u.distractor_seg_ids, (255, 0, 0))):
                m = torch.isin(seg, ids.to(seg.dtype)).cpu().numpy()
                rgb[m] = (0.5 * rgb[m] + 0.5 * np.asarray(color)).astype(np.uint8)
        return rgb
    finally:
        env.close()


def frames_at_every_location(task_id: str, kind: str, seed: int = 0, image_size: int = IMAGE_SIZE,
                             steps: int = 5) -> dict[str, np.ndarray]:
    """`{location: (H, W, 3) uint8}`: `render_frame` of `kind` at every location, from one env. The
    distractor has no collision shapes, so moving it (`scene.visibility.place_distractor`) after
    the still steps renders what an env built there shows, at a fifth of the cost."""
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.scene.visibility import place_distractor

    env = gym.make(task_id, distractor=kind, distractor_loc=DISTRACTOR_LOCATIONS[0], image_size=image_size)
    try:
        env.reset(seed=seed)
        zero = np.zeros(env.action_space.shape, dtype=np.float32)
        for _ in range(steps):
            env.step(zero)
        u, out = env.unwrapped, {}
        for loc in DISTRACTOR_LOCATIONS:
            place_distractor(env, u.distractor_layout[kind][loc])
            out[loc] = u._get_obs_sensor_data()["base_camera"]["rgb"][0].cpu().numpy().copy()
        return out
    finally:
        env.close()


def render_grid(
    task_id: str, out_png: Path, seed: int = 0, image_size: int = IMAGE_SIZE, title: str | None = None
) -> Path:
    """Write the (distractor kinds) x (locations) contact sheet, plus a no-distractor frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in DISTRACTOR_KINDS if k != "none"]
    frames = {kind: frames_at_every_location(task_id, kind, seed, image_size) for kind in kinds}
    fig, axes = plt.subplots(len(kinds) + 1, len(DISTRACTOR_LOCATIONS),
                             figsize=(2.2 * len(DISTRACTOR_LOCATIONS), 2.2 * (len(kinds) + 1) + 0.4))
    for j, loc in enumerate(DISTRACTOR_LOCATIONS):
        ax = axes[0, j]
        if j == 0:
            ax.imshow(render_frame(task_id, "none", loc, seed, image_size))
            ax.set_title("no distractor", fontsize=9)
        ax.axis("off")
    for i, kind in enumerate(kinds, start=1):
        for j, loc in enumerate(DISTRACTOR_LOCATIONS):
            ax = axes[i, j]
            ax.imshow(frames[kind][loc])
            ax.set_title(f"{kind} @ {loc}", fontsize=9)
            ax.axis("off")
    fig.suptitle(title or f"{task_id}: distractor x location ({image_size}px observations, seed {seed})", fontsize=10)
    fig.tight_layout()
    from rcp_maniskill.atomic import save_figure

    return save_figure(fig, out_png)
