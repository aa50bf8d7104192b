"""Scene props built from primitives: table, spam-can target, clutter objects, potted plant.

Nothing here loads an external asset: every prop is a composition of boxes, cylinders, spheres
and capsules, so the project runs with no download. Shapes follow SAPIEN's conventions: a
cylinder's and a capsule's axis is the local x axis; `half_size` / `half_length` are halves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import sapien.render
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs import Actor

from rcp_maniskill.geometry import euler_quat, yaw_quat

#: Spam can dimensions (m): long side along the can's local x, like the real tin (~10 x 6 x 8 cm).
CAN_SIZE = np.array([0.10, 0.055, 0.08])
#: Hover height of the target TCP above the can's top face (m). "Extend 3 cm down and close"
#: from there puts the finger tips 2 cm below the top, straddling the can's short side.
GRASP_HEIGHT_ABOVE_TOP = 0.01

_Z_UP_CYLINDER = sapien.Pose(q=[0.7071068, 0, 0.7071068, 0])  # rotates SAPIEN's x-axis cylinder to z


def _mat(rgb, roughness: float = 0.6, metallic: float = 0.0) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=[*rgb, 1.0], roughness=roughness, metallic=metallic)


def build_table(scene: ManiSkillScene, size=(1.9, 1.6), center=(0.0, 0.0)) -> Actor:
    """Static table whose top surface is z = 0, with a floor 0.75 m below."""
    b = scene.create_actor_builder()
    half = [size[0] / 2, size[1] / 2, 0.02]
    top = sapien.Pose(p=[center[0], center[1], -0.02])
    b.add_box_collision(top, half)
    b.add_box_visual(top, half, material=_mat([0.62, 0.52, 0.42], roughness=0.8))
    floor = sapien.Pose(p=[center[0], center[1], -0.76])
    b.add_box_collision(floor, [4, 4, 0.01])
    b.add_box_visual(floor, [4, 4, 0.01], material=_mat([0.35, 0.36, 0.38], roughness=0.9))
    b.initial_pose = sapien.Pose()
    return b.build_static(name="table")


def build_spam_can(scene: ManiSkillScene, name: str) -> Actor:
    """Kinematic spam can: blue tin, yellow label band, grey lid with a red stripe along its long axis.

    The stripe makes the can's yaw readable in a 128 px image; the can is symmetric under a 180 deg
    yaw, which the success check honours. Origin at the can's centre.
    """
    sx, sy, sz = CAN_SIZE / 2
    b = scene.create_actor_builder()
    b.add_box_collision(sapien.Pose(), [sx, sy, sz])
    b.add_box_visual(sapien.Pose(), [sx, sy, sz], material=_mat([0.10, 0.20, 0.62], roughness=0.4, metallic=0.3))
    b.add_box_visual(sapien.Pose(p=[0, 0, -0.008]), [sx + 0.002, sy + 0.002, 0.016], material=_mat([0.97, 0.78, 0.08]))
    b.add_box_visual(sapien.Pose(p=[0, 0, sz]), [sx - 0.004, sy - 0.004, 0.002], material=_mat([0.78, 0.78, 0.80], metallic=0.6))
    b.add_box_visual(sapien.Pose(p=[0, 0, sz + 0.002]), [sx - 0.008, 0.007, 0.001], material=_mat([0.75, 0.05, 0.05]))
    b.initial_pose = sapien.Pose(p=[0, 0, sz])
    return b.build_kinematic(name=name)


@dataclass(frozen=True)
class ClutterSpec:
    """One non-target object: `kind` in {box, cylinder, sphere, capsule, mug, banana}."""

    kind: str
    size: tuple[float, float, float]  # kind-specific extents (m), see `build_clutter`
    rgb: tuple[float, float, float]

    @property
    def half_height(self) -> float:
        k, s = self.kind, self.size
        return {"box": s[2], "cylinder": s[1], "sphere": s[0], "capsule": s[0],
                "mug": s[1], "banana": s[0]}[k]

    @property
    def footprint_radius(self) -> float:
        k, s = self.kind, self.size
        return {"box": float(np.hypot(s[0], s[1])), "cylinder": s[0], "sphere": s[0],
                "capsule": s[0] + s[1], "mug": s[0] + 0.02, "banana": s[1] + s[0]}[k]


#: The clutter pool: varied shapes; colours are re-drawn every episode (see `tint_actor`).
CLUTTER_POOL: tuple[ClutterSpec, ...] = (
    ClutterSpec("box", (0.03, 0.02, 0.025), (0.8, 0.2, 0.2)),
    ClutterSpec("box", (0.045, 0.015, 0.015), (0.2, 0.7, 0.3)),
    ClutterSpec("cylinder", (0.025, 0.05, 0.0), (0.9, 0.6, 0.1)),
    ClutterSpec("cylinder", (0.035, 0.02, 0.0), (0.5, 0.3, 0.7)),
    ClutterSpec("sphere", (0.03, 0.0, 0.0), (0.1, 0.6, 0.8)),
    ClutterSpec("capsule", (0.018, 0.035, 0.0), (0.9, 0.4, 0.6)),
    ClutterSpec("mug", (0.035, 0.045, 0.0), (0.9, 0.9, 0.9)),
    ClutterSpec("banana", (0.018, 0.06, 0.0), (0.95, 0.85, 0.2)),
)


def build_clutter(scene: ManiSkillScene, spec: ClutterSpec, name: str) -> Actor:
    """Kinematic clutter object with its origin at its centre (resting height = `spec.half_height`)."""
    b = scene.create_actor_builder()
    m = _mat(spec.rgb)
    s = spec.size
    if spec.kind == "box":
        b.add_box_collision(sapien.Pose(), list(s))
        b.add_box_visual(sapien.Pose(), list(s), material=m)
    elif spec.kind == "cylinder":
        b.add_cylinder_collision(_Z_UP_CYLINDER, s[0], s[1])
        b.add_cylinder_visual(_Z_UP_CYLINDER, s[0], s[1], material=m)
    elif spec.kind == "sphere":
        b.add_sphere_collision(sapien.Pose(), s[0])
        b.add_sphere_visual(sapien.Pose(), s[0], material=m)
    elif spec.kind == "capsule":
        b.add_capsule_collision(sapien.Pose(), s[0], s[1])
        b.add_capsule_visual(sapien.Pose(), s[0], s[1], material=m)
    elif spec.kind == "mug":
        b.add_cylinder_collision(_Z_UP_CYLINDER, s[0], s[1])
        b.add_cylinder_visual(_Z_UP_CYLINDER, s[0], s[1], material=m)
        handle = sapien.Pose(p=[s[0] + 0.012, 0, 0])
        b.add_box_visual(handle, [0.012, 0.005, s[1] * 0.6], material=m)
    elif spec.kind == "banana":
        # three capsule segments along a gentle arc
        for ang, dx in ((-0.5, -s[1] * 0.9), (0.0, 0.0), (0.5, s[1] * 0.9)):
            pose = sapien.Pose(p=[dx, -abs(dx) * 0.35, 0], q=yaw_quat(ang))
            b.add_capsule_collision(pose, s[0], s[1] * 0.5)
            b.add_capsule_visual(pose, s[0], s[1] * 0.5, material=m)
    else:
        raise ValueError(f"unknown clutter kind {spec.kind!r}")
    b.initial_pose = sapien.Pose(p=[0, 0, spec.half_height])
    return b.build_kinematic(name=name)


def build_potted_plant(scene: ManiSkillScene, name: str = "plant", pose: sapien.Pose | None = None) -> Actor:
    """Static-looking kinematic potted plant (~0.75 m tall), visual only (it never touches the robot)."""
    b = scene.create_actor_builder()
    pot, soil = _mat([0.72, 0.36, 0.22], roughness=0.9), _mat([0.22, 0.14, 0.08])
    stem, leaf, leaf2 = _mat([0.25, 0.45, 0.15]), _mat([0.12, 0.55, 0.18]), _mat([0.20, 0.68, 0.25])
    b.add_cylinder_visual(sapien.Pose(p=[0, 0, 0.11], q=_Z_UP_CYLINDER.q), 0.12, 0.11, material=pot)
    b.add_cylinder_visual(sapien.Pose(p=[0, 0, 0.225], q=_Z_UP_CYLINDER.q), 0.135, 0.015, material=pot)
    b.add_cylinder_visual(sapien.Pose(p=[0, 0, 0.235], q=_Z_UP_CYLINDER.q), 0.12, 0.008, material=soil)
    rng = np.random.RandomState(7)  # fixed shape: the plant is one object, not a random one
    b.add_cylinder_visual(sapien.Pose(p=[0, 0, 0.42], q=_Z_UP_CYLINDER.q), 0.012, 0.19, material=stem)
    for i in range(14):
        az = 2 * np.pi * i / 14 + rng.uniform(-0.2, 0.2)
        h = rng.uniform(0.33, 0.72)
        r = rng.uniform(0.06, 0.17) * (1.1 - (h - 0.33))
        tilt = rng.uniform(0.3, 0.9)
        p = [r * np.cos(az), r * np.sin(az), h]
        q = euler_quat(0.0, -tilt, az)
        b.add_capsule_visual(sapien.Pose(p=p, q=q), rng.uniform(0.03, 0.045), rng.uniform(0.05, 0.08),
                             material=leaf if i % 2 else leaf2)
    b.add_sphere_visual(sapien.Pose(p=[0, 0, 0.74]), 0.07, material=leaf2)
    b.initial_pose = pose or sapien.Pose()
    return b.build_kinematic(name=name)


def tint_actor(actor: Actor, rgb) -> None:
    """Set the base colour of every render shape of a (single-scene) actor."""
    for obj in actor._objs:
        body = obj.find_component_by_type(sapien.render.RenderBodyComponent)
        for shape in body.render_shapes:
            shape.material.set_base_color([*rgb, 1.0])
