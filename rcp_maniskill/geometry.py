"""Angles and quaternions shared by the tasks, the scene, the expert and the experiments.

One home for the facts every part must agree on: the spam can is symmetric under a half turn about
the vertical, so yaw errors are taken modulo 180 degrees; quaternions are wxyz (SAPIEN's order).
The functions work on Python floats, NumPy arrays and torch tensors alike (`%` is a floor modulo
for all three), so the success check (torch, batched) and the expert (NumPy) use the same code.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

Angle = TypeVar("Angle")


def wrap_half_turn(angle: Angle) -> Angle:
    """Angle (rad) wrapped to [-pi/2, pi/2): the signed yaw difference of a half-turn-symmetric target."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def yaw_error_half_turn(yaw_a: Angle, yaw_b: Angle) -> Angle:
    """|yaw_a - yaw_b| modulo 180 degrees, in [0, pi/2] (rad)."""
    return abs(wrap_half_turn(yaw_a - yaw_b))


def yaw_quat(yaw: float) -> list[float]:
    """wxyz quaternion of a rotation by `yaw` (rad) about the world z axis."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def euler_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """wxyz quaternion of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return [
        float(cr * cp * cy + sr * sp * sy),
        float(sr * cp * cy - cr * sp * sy),
        float(cr * sp * cy + sr * cp * sy),
        float(cr * cp * sy - sr * sp * cy),
    ]


def quat_multiply(a, b) -> list[float]:
    """Hamilton product a * b of wxyz quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]


def look_at_camera(eye, target, fov_y: float, size: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV intrinsics `K (3, 3)` and extrinsics `E (3, 4)` (world -> camera) of a square pinhole
    camera at `eye` looking at `target` with vertical field of view `fov_y` (radians), as
    `sapien_utils.look_at` and a SAPIEN camera of `size` pixels place it (z up; checked against
    the rendered camera's own `get_params()` in the tests)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    forward = (target - eye) / np.linalg.norm(target - eye)
    left = np.cross([0.0, 0.0, 1.0], forward)
    left /= np.linalg.norm(left)
    up = np.cross(forward, left)
    rot = np.stack([-left, -up, forward])  # rows: the OpenCV axes (right, down, forward) in world
    f = size / 2 / math.tan(fov_y / 2)
    K = np.array([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])
    return K, np.concatenate([rot, -rot @ eye[:, None]], axis=1)


def project_points(points: np.ndarray, K: np.ndarray, E: np.ndarray) -> np.ndarray:
    """World points `(N, 3)` -> pixel coordinates `(N, 2)` as (column, row), origin at the top-left
    corner of the image."""
    cam = E[:, :3] @ np.asarray(points, dtype=np.float64).T + E[:, 3:4]
    uvw = K @ cam
    return (uvw[:2] / uvw[2:3]).T
