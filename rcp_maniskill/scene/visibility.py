"""What a distractor hides in a frame, from the segmentation alone (no policy).

The distractors have no collision shapes, so the same state can be rendered with and without one:
`frame_visibility` renders the env's current state three times (as it is; with the distractor
hidden, the *clean* frame; with the own robot hidden, the distractor's whole silhouette) and
compares the masks. Everything is measured against the clean frame of the same state:

* each target can's visible share: 1 - (its clean pixels the distractor covers) / (its clean pixels);
* the own tool's visible share: the same for the tool, the robot's pixels within
  `data.dataset.TOOL_RADIUS` of the image size of the projected TCP (what `ipa_target tool`
  supervises: `DemoData.tool_masks`);
* the share of the own robot's pixels the distractor *covers* (it stands in front of them), and the
  share its silhouette *overlaps* in the image, in front or behind (the paper's "partial visual
  overlap" at back-left);
* the distractor's share of the image (a distractor that never shows tests nothing).

`place_distractor` moves the env's distractor to any `Placement` without rebuilding the scene, so
one expert rollout measures many candidate placements; `base_in_workspace` is the geometric half
of the placement rule (see `experiments/placement_check.py`).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Iterator

import numpy as np
import torch

from rcp_maniskill.data.dataset import tool_discs
from rcp_maniskill.scene.distractors import Placement

#: The placement rule's thresholds (docs: results/NOTES.md, 2026-12-21).
TARGET_VISIBLE = 0.90  # every target at least this visible, in every frame, at every location
TOOL_VISIBLE = 0.95  # the own tool at least this visible ...
TOOL_FRAMES = 0.95  # ... in at least this share of the frames (at `side` and `front`)


# --------------------------------------------------------------------------------------------- #
# Hiding and moving the distractor (visual only: it has no collision shapes)
# --------------------------------------------------------------------------------------------- #
def distractor_entities(env) -> list:
    """The ManiSkill objects (links, actors) that make up the env's distractor (empty without one)."""
    u = env.unwrapped
    out = []
    if u._distractor_robot is not None:
        out += list(u._distractor_robot.art.links)
        if getattr(u, "_distractor_pedestal", None) is not None:
            out.append(u._distractor_pedestal)
    elif u._distractor_actor is not None:
        out.append(u._distractor_actor)
    return out


def _render_bodies(objs) -> list:
    import sapien.render

    bodies = []
    for obj in objs:
        for o in obj._objs:
            entity = getattr(o, "entity", o)  # links hold components, actors are entities
            body = entity.find_component_by_type(sapien.render.RenderBodyComponent)
            if body is not None:
                bodies.append(body)
    return bodies


@contextmanager
def hidden(objs) -> Iterator[None]:
    """Make ManiSkill links / actors `objs` invisible to every camera (colour and segmentation),
    as `demos.collect.robot_hidden` does for the robot and ManiSkill's `hide_visual` on the CPU."""
    bodies = [(b, b.visibility) for b in _render_bodies(objs)]
    for b, _ in bodies:
        b.visibility = 0.0
    try:
        yield
    finally:
        for b, vis in bodies:
            b.visibility = vis


def distractor_placement(env) -> Placement:
    """Where the env's task puts its distractor at its `distractor_loc` (as `_load_distractor`)."""
    return env.unwrapped.distractor_placement


def place_distractor(env, place: Placement) -> None:
    """Move the env's distractor base to `place` (the robot keeps its joint motion; a franka's
    pedestal moves with it). Nothing else in the scene changes: the distractor never collides."""
    from mani_skill.utils.structs import Pose

    u = env.unwrapped
    if u._distractor_robot is not None:
        art = u._distractor_robot.art
        z = u.franka_pedestal if u.distractor == "franka" else 0.0
        art.set_root_pose(Pose.create(place.pose(z=z)))
        q = art.get_qpos()
        art.set_qpos(q)  # refreshes the links' poses on the CPU backend
        if getattr(u, "_distractor_pedestal", None) is not None:
            u._distractor_pedestal.set_pose(Pose.create(place.pose()))
    elif u._distractor_actor is not None:
        u._distractor_actor.set_pose(Pose.create(place.pose()))


# --------------------------------------------------------------------------------------------- #
# Masks of one frame
# --------------------------------------------------------------------------------------------- #
def segmentation(env) -> torch.Tensor:
    """`(H, W)` per-object segmentation of the base camera, rendered for the current state now."""
    data = env.unwrapped._get_obs_sensor_data()
    return data["base_camera"]["segmentation"][0, ..., 0].cpu()


def target_ids(env) -> list[torch.Tensor]:
    """Segmentation ids of each of the episode's target cans (the parked ones left out)."""
    u = env.unwrapped
    return [u.cans[i].per_scene_id.to(torch.int32).cpu() for i in range(u.num_targets)]


def tcp_pixel(env, size: int) -> np.ndarray:
    """(column, row) of the TCP in a `size`-pixel base-camera image, projected from the
    proprioception as training projects it (`base_frame_to_pixels`)."""
    u = env.unwrapped
    tcp = u.proprioception()[0, u.PROPRIO_TCP_XYZ].cpu().numpy()
    return type(u).base_frame_to_pixels(tcp[None], size)[0]


def tool_mask(robot: torch.Tensor, tcp_px: np.ndarray) -> torch.Tensor:
    """The own tool in a frame: robot pixels within `TOOL_RADIUS` of the image size of the TCP
    (the target of the tool-supervised IPA, `DemoData.tool_masks`)."""
    centre = torch.as_tensor(np.asarray(tcp_px, dtype=np.float32)).reshape(1, 2)
    return robot & tool_discs(centre, robot.shape[-1])[0]


@dataclass
class FrameVisibility:
    """What the distractor does to one frame (shares in [0, 1], measured on the clean frame)."""

    target_visible: list[float]  # per target can
    target_pixels: list[int]  # its clean pixels
    tool_visible: float
    tool_pixels: int
    robot_covered: float  # own robot pixels the distractor stands in front of
    robot_overlap: float  # own robot pixels its silhouette overlaps (in front or behind)
    robot_pixels: int
    distractor_share: float  # of the image, as rendered

    @property
    def min_target_visible(self) -> float:
        return min(self.target_visible, default=1.0)

    def to_dict(self) -> dict:
        return asdict(self)


def _visible(clean: torch.Tensor, cover: torch.Tensor) -> float:
    n = int(clean.sum())
    return 1.0 if n == 0 else 1.0 - int((clean & cover).sum()) / n


def measure(seg: torch.Tensor, seg_clean: torch.Tensor, seg_alone: torch.Tensor | None,
            cans: list[torch.Tensor], robot_ids: torch.Tensor, distractor_ids: torch.Tensor,
            tcp_px: np.ndarray) -> FrameVisibility:
    """`FrameVisibility` of three segmentations of one state: `seg` as rendered, `seg_clean` with
    the distractor hidden, `seg_alone` with the own robot hidden (None: no silhouette overlap)."""
    robot_ids, distractor_ids = robot_ids.to(seg.dtype), distractor_ids.to(seg.dtype)
    cover = torch.isin(seg, distractor_ids)
    robot = torch.isin(seg_clean, robot_ids)
    tool = tool_mask(robot, tcp_px)
    targets = [torch.isin(seg_clean, c.to(seg.dtype)) for c in cans]
    silhouette = torch.isin(seg_alone, distractor_ids) if seg_alone is not None else cover
    n_robot = int(robot.sum())
    return FrameVisibility(
        target_visible=[_visible(t, cover) for t in targets],
        target_pixels=[int(t.sum()) for t in targets],
        tool_visible=_visible(tool, cover),
        tool_pixels=int(tool.sum()),
        robot_covered=1.0 - _visible(robot, cover),
        robot_overlap=0.0 if n_robot == 0 else int((robot & silhouette).sum()) / n_robot,
        robot_pixels=n_robot,
        distractor_share=float(cover.float().mean()),
    )


def frame_visibility(env, placements: dict[str, Placement] | None = None,
                     silhouette: bool = True) -> dict[str, FrameVisibility] | FrameVisibility:
    """Measure the env's current state: the distractor where it stands (`placements` None: one
    `FrameVisibility`), or moved to each of `placements` in turn (a dict of them, keyed as
    `placements`; the distractor is put back where it was). The clean frame is rendered once."""
    u = env.unwrapped
    objs = distractor_entities(env)
    if not objs:
        raise ValueError("frame_visibility: the env has no distractor (make it with distractor=...)")
    with hidden(objs):
        seg_clean = segmentation(env)
    cans, robot_ids, dis_ids = target_ids(env), u.robot_seg_ids.cpu(), u.distractor_seg_ids.cpu()
    tcp_px = tcp_pixel(env, seg_clean.shape[-1])

    def one() -> FrameVisibility:
        seg = segmentation(env)
        alone = None
        if silhouette:
            with hidden(u.agent.robot.links):
                alone = segmentation(env)
        return measure(seg, seg_clean, alone, cans, robot_ids, dis_ids, tcp_px)

    if placements is None:
        return one()
    home = distractor_placement(env)
    out = {}
    try:
        for name, place in placements.items():
            place_distractor(env, place)
            out[name] = one()
    finally:
        place_distractor(env, home)
    return out


# --------------------------------------------------------------------------------------------- #
# Geometry of a placement
# --------------------------------------------------------------------------------------------- #
def workspace_distance(task_cls, place: Placement) -> float:
    """Signed distance (m) from the distractor's base to the task's workspace rectangle (where the
    objects are placed): negative inside it."""
    cx, cy = task_cls.workspace_center
    hx, hy = task_cls.workspace_size[0] / 2, task_cls.workspace_size[1] / 2
    dx, dy = abs(place.x - cx) - hx, abs(place.y - cy) - hy
    outside = float(np.hypot(max(dx, 0.0), max(dy, 0.0)))
    return outside if outside > 0 else float(max(dx, dy))


def base_in_workspace(task_cls, place: Placement) -> bool:
    """Whether the distractor's base stands inside the task's workspace rectangle."""
    return workspace_distance(task_cls, place) < 0


def project_box(task_cls, place: Placement, half_extent: tuple[float, float], height: float,
                size: int) -> np.ndarray:
    """`(8, 2)` (column, row) of a `2 hx x 2 hy x height` box on the table around the base at
    `place` in the base camera's `size`-pixel image, without the simulator: the cheap first look
    at a candidate placement (how much of the frame a distractor there could reach)."""
    from rcp_maniskill.geometry import look_at_camera, project_points

    hx, hy = half_extent
    c, s = np.cos(place.yaw), np.sin(place.yaw)
    corners = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for z in (0.0, height):
                lx, ly = sx * hx, sy * hy
                corners.append([place.x + c * lx - s * ly, place.y + s * lx + c * ly, z])
    K, E = look_at_camera(task_cls.camera_eye, task_cls.camera_target, task_cls.camera_fov, size)
    return project_points(np.asarray(corners), K, E)


def box_in_frame(task_cls, place: Placement, half_extent: tuple[float, float], height: float,
                 size: int = 128) -> float:
    """Share of the image the projected box's bounding rectangle covers (clipped to the frame)."""
    uv = project_box(task_cls, place, half_extent, height, size)
    lo, hi = np.clip(uv.min(0), 0, size), np.clip(uv.max(0), 0, size)
    return float(np.prod(np.maximum(hi - lo, 0)) / size ** 2)
