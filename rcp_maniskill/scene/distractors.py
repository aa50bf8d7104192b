"""Unseen distractors: what the locations mean and how the distractor robots move.

Three kinds (the paper's Sec. IV.B.1):

* ``self``   a second copy of the task's own robot, acting randomly;
* ``franka`` a Franka Panda acting randomly (in the Panda task: a Panda re-coloured dark red and
  mounted on a pedestal, so that it is a *different-looking* Franka from the self-distractor);
* ``plant``  a sizable static potted plant.

The paper's four locations, in its words relative to the robot (which faces +x, the workspace; its
left is +y, the side away from the camera, which stands at the robot's front right):

* ``back_left``  behind the robot's base towards its left, partly overlapping it in the image;
* ``back_right`` behind the workspace, on the right of the image (the robot's own back-right is
  behind the camera, where nothing placed would be seen);
* ``side``       alongside the robot's base, parallel to it;
* ``front``      directly in front of the robot, across the workspace, facing it;

and beyond the paper, ``occluding``: between the camera and the workspace, in the lower right of
the image, where the distractor hides targets and the own tool (a stress test, its own column).

Each task's file holds its `distractor_layout` (kind -> location -> `Placement`). The four paper
locations meet a rule checked from segmentation alone, before any policy ran on them
(`scene/placement_rule.py`, `tests/test_placement_rule.py`): the targets stay >= 90 % visible in
every frame of the expert's trajectories, the own tool >= 95 % visible in >= 95 % of the frames at
`side` and `front`, the distractor overlaps the robot partly at `back_left`, and no base stands
inside the workspace.

Distractor robots are plain articulations (not agents): the policy's action space stays the 6-D
twist. Their links have no collision shapes, so they can never collide with the main robot or
disturb the scene, and their qpos is written every control step from a smooth random motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sapien
import sapien.render
import torch
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs import Articulation

from rcp_maniskill.config.choices import DISTRACTOR_KINDS, DISTRACTOR_LOCATIONS
from rcp_maniskill.geometry import yaw_quat


@dataclass(frozen=True)
class Placement:
    """World-frame placement of a distractor's base: position (x, y) on the table and yaw (rad)."""

    x: float
    y: float
    yaw: float

    def pose(self, z: float = 0.0) -> sapien.Pose:
        return sapien.Pose(p=[self.x, self.y, z], q=yaw_quat(self.yaw))


#: How the env's user writes the two arguments (`gym.make(..., distractor=...)`), and the CLI's.
ENV_KWARGS = ("distractor=", "distractor_loc=")
CLI_FLAGS = ("--distractor ", "--loc ")


def check_distractor_args(distractor: str, distractor_loc: str, names: tuple[str, str] = ENV_KWARGS) -> None:
    """Raise `ValueError` naming the bad value as the caller's user wrote it (`names`: the env's
    keyword arguments or `CLI_FLAGS`) and the allowed values."""
    if distractor not in DISTRACTOR_KINDS:
        raise ValueError(f"{names[0]}{distractor!r} is not one of {', '.join(DISTRACTOR_KINDS)}")
    if distractor_loc not in DISTRACTOR_LOCATIONS:
        raise ValueError(f"{names[1]}{distractor_loc!r} is not one of {', '.join(DISTRACTOR_LOCATIONS)}")


def load_distractor_robot(
    scene: ManiSkillScene, urdf_path: str, name: str, pose: sapien.Pose
) -> Articulation:
    """Load a URDF as a fixed-base, collision-free, gravity-free articulation at `pose`."""
    loader = scene.create_urdf_loader()
    loader.name = name
    loader.fix_root_link = True
    builder = loader.parse(urdf_path)["articulation_builders"][0]
    for link_builder in builder.link_builders:
        link_builder.collision_records = []  # visual only: it can never touch the robot or the props
    builder.initial_pose = pose
    art = builder.build()
    for link in art.links:
        link.disable_gravity = True
    return art


def tint_articulation(art: Articulation, rgb, strength: float = 0.7) -> None:
    """Blend every visual material of an articulation towards `rgb` (textures are dropped)."""
    for link in art.links:
        for obj in link._objs:
            body = obj.entity.find_component_by_type(sapien.render.RenderBodyComponent)
            if body is None:
                continue
            for shape in body.render_shapes:
                parts = shape.parts if hasattr(shape, "parts") else [shape]
                for part in parts:
                    mat = part.material
                    base = np.asarray(mat.base_color[:3])
                    mat.set_base_color([*((1 - strength) * base + strength * np.asarray(rgb)), 1.0])
                    mat.set_base_color_texture(None)


@dataclass
class RandomJointMotion:
    """Smooth random joint trajectories within limits: a sum of sinusoids per joint.

    ``q_j(t) = c_j + sum_k a_jk sin(2 pi f_jk t + phi_jk)``, clipped to the joint limits, with the
    centre ``c`` a random offset from a nominal pose. Everything is drawn at `reset` from the
    episode RNG, so the motion is a pure function of (episode seed, step): replays reproduce it.
    """

    nominal: np.ndarray  # (J,) nominal joint configuration
    limits: np.ndarray  # (J, 2)
    amplitude: float = 0.35  # rad, per-joint bound on the summed sinusoid amplitudes
    centre_noise: float = 0.25  # rad
    freq_range: tuple[float, float] = (0.08, 0.4)  # Hz
    num_terms: int = 3
    _centre: np.ndarray = field(default=None, repr=False)
    _amps: np.ndarray = field(default=None, repr=False)
    _freqs: np.ndarray = field(default=None, repr=False)
    _phases: np.ndarray = field(default=None, repr=False)

    def reset(self, rng: np.random.RandomState) -> None:
        j = len(self.nominal)
        self._centre = self.nominal + rng.uniform(-self.centre_noise, self.centre_noise, j)
        w = rng.dirichlet(np.ones(self.num_terms), size=j)  # split the amplitude across the terms
        self._amps = self.amplitude * w * rng.uniform(0.5, 1.0, (j, 1))
        self._freqs = rng.uniform(*self.freq_range, (j, self.num_terms))
        self._phases = rng.uniform(0, 2 * np.pi, (j, self.num_terms))

    def qpos_at(self, t: float) -> np.ndarray:
        """(J,) joint positions at time `t` seconds since reset."""
        q = self._centre + (self._amps * np.sin(2 * np.pi * self._freqs * t + self._phases)).sum(-1)
        return np.clip(q, self.limits[:, 0], self.limits[:, 1])


class DistractorRobot:
    """A distractor articulation plus its random motion; `step(t)` writes the qpos for time t."""

    def __init__(self, art: Articulation, motion: RandomJointMotion, extra_qpos: np.ndarray | None = None):
        self.art = art
        self.motion = motion
        self.extra_qpos = np.zeros(0) if extra_qpos is None else np.asarray(extra_qpos, dtype=np.float32)

    def reset(self, rng: np.random.RandomState) -> None:
        self.motion.reset(rng)
        self.step(0.0)

    def step(self, t: float) -> None:
        q = np.concatenate([self.motion.qpos_at(t), self.extra_qpos]).astype(np.float32)
        q = torch.as_tensor(q)[None]
        self.art.set_qpos(q)
        self.art.set_qvel(torch.zeros_like(q))

    @property
    def seg_ids(self) -> torch.Tensor:
        return torch.cat([link.per_scene_id for link in self.art.links]).to(torch.int32)


#: A task's layout: distractor kind -> location -> where its base stands.
Layout = dict[str, dict[str, Placement]]


def check_layout(layout: Layout, owner: str) -> Layout:
    """`layout` if it places every spawned kind at every location, else a `ValueError` naming the gap."""
    from rcp_maniskill.config.choices import SPAWNED_KINDS

    for kind in SPAWNED_KINDS:
        missing = [loc for loc in DISTRACTOR_LOCATIONS if loc not in layout.get(kind, {})]
        if missing:
            raise ValueError(f"{owner}.distractor_layout places no {kind} at {', '.join(missing)}")
    return layout
