"""The base camera as a demo file records it: what training needs to find the TCP in a stored frame.

`rcp collect` writes it into `trajectory.json` (`rcp.camera`), so a training reads the camera from
its demos, not from the task. Demos collected before it was recorded get it from their task's
class (`task_camera`: the same values, the cameras are class constants), so they need no
re-collection. It is not part of the demos' `data_fingerprint`, which hashes the labels only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from rcp_maniskill.geometry import look_at_camera, project_points


@dataclass(frozen=True)
class BaseCamera:
    """The square pinhole camera of the observations and where the robot stands in its world.

    `eye`, `target`: world points (m) the camera sits at / looks at (`sapien_utils.look_at`);
    `fov_y`: vertical field of view (rad); `robot_base`: the robot base's world position (the base
    is translated, not rotated); `proprio_tcp`: (start, stop) of the TCP's base-frame xyz in the
    proprioception vector.
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_y: float
    robot_base: tuple[float, float, float]
    proprio_tcp: tuple[int, int]

    @classmethod
    def of_task(cls, task: type) -> "BaseCamera":
        """The camera a task class (`tasks/reach_*.py`) renders with."""
        tcp = task.PROPRIO_TCP_XYZ
        return cls(tuple(float(v) for v in task.camera_eye), tuple(float(v) for v in task.camera_target),
                   float(task.camera_fov), tuple(float(v) for v in task.robot_base), (int(tcp.start), int(tcp.stop)))

    @classmethod
    def from_json(cls, record: dict[str, Any]) -> "BaseCamera":
        return cls(tuple(record["eye"]), tuple(record["target"]), float(record["fov_y"]), tuple(record["robot_base"]),
                   tuple(record["proprio_tcp"]))

    def to_json(self) -> dict[str, Any]:
        """Plain lists and floats (JSON keeps every float exactly: the projection is bit for bit the task's)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def matrices(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV intrinsics `K (3, 3)` and extrinsics `E (3, 4)` (world -> camera) at `size` pixels."""
        return look_at_camera(self.eye, self.target, self.fov_y, size)

    def base_to_pixels(self, points_in_base: np.ndarray, size: int) -> np.ndarray:
        """`(N, 3)` points in the robot base frame -> `(N, 2)` (column, row) in a `size`-pixel frame."""
        K, E = self.matrices(size)
        return project_points(np.asarray(points_in_base) + np.asarray(self.robot_base), K, E)

    def tcp_pixels(self, proprio: np.ndarray, size: int) -> np.ndarray:
        """`(N, P)` proprioception -> `(N, 2)` (column, row) of the TCP in a `size`-pixel frame."""
        start, stop = self.proprio_tcp
        return self.base_to_pixels(np.asarray(proprio, dtype=np.float64)[:, start:stop], size)


def task_camera(env_id: str) -> BaseCamera:
    """The base camera of the registered rcp task `env_id` (no simulator is started)."""
    # deferred: importing ManiSkill and the tasks takes seconds, and a training on demos that
    # record their camera never needs them
    from mani_skill.utils.registration import REGISTERED_ENVS

    import rcp_maniskill.tasks  # noqa: F401  (registers the rcp tasks)

    return BaseCamera.of_task(REGISTERED_ENVS[env_id].cls)


def demo_camera(meta: dict[str, Any]) -> BaseCamera:
    """The camera a collection's `trajectory.json` records (`rcp.camera`), else (demos collected
    before it was recorded) its task's."""
    record = meta.get("rcp", {}).get("camera")
    return BaseCamera.from_json(record) if record else task_camera(meta["env_info"]["env_id"])
