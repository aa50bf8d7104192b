"""Shared machinery of the rcp reaching tasks (not registered itself).

Subclasses (`reach_ur5.py`, `reach_panda.py`) set the robot, the workspace, the camera and the
distractor layout as class attributes; this base builds the scene, randomises episodes, computes
the proprioception vector, the success check and the pixel shift.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import sapien.render
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.structs import Pose

from rcp_maniskill.robots.panda import PANDA_URDF  # (registers rcp_panda; the franka distractor's file)
import rcp_maniskill.robots.ur5  # noqa: F401  (registers rcp_ur5)
from rcp_maniskill.config.choices import IMAGE_SIZE, check_image_size, check_shift
from rcp_maniskill.system import hold_render_device
from rcp_maniskill.geometry import look_at_camera, project_points, quat_multiply, yaw_error_half_turn, yaw_quat
from rcp_maniskill.scene.distractors import (
    DistractorRobot,
    Layout,
    Placement,
    RandomJointMotion,
    check_distractor_args,
    check_layout,
    load_distractor_robot,
    tint_articulation,
)
from rcp_maniskill.scene.props import (
    CAN_SIZE,
    CLUTTER_POOL,
    GRASP_HEIGHT_ABOVE_TOP,
    build_clutter,
    build_potted_plant,
    build_spam_can,
    build_table,
    tint_actor,
)

#: Success tolerances (the paper's Sec. IV.B): TCP inside a 3 cm cube centred on the grasp pose
#: and yaw error below 10 degrees.
SUCCESS_CUBE_SIDE = 0.03
SUCCESS_YAW_DEG = 10.0

_PARK_Z = -3.0  # inactive props are parked under the floor, out of every camera's view


def rotation_6d(rot: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns of R (Zhou et al., CVPR 2019)."""
    return torch.cat([rot[..., :, 0], rot[..., :, 1]], dim=-1)


def yaw_of_axis(rot: torch.Tensor, axis: int = 0) -> torch.Tensor:
    """(..., 3, 3) -> (...): heading (rad) of a body axis projected on the world xy plane."""
    v = rot[..., :, axis]
    return torch.atan2(v[..., 1], v[..., 0])


def reach_success(
    tcp_p: torch.Tensor,
    tcp_q: torch.Tensor,
    goal_p: torch.Tensor,
    goal_q: torch.Tensor,
    goal_mask: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """The success check against K targets; reaching any one counts.

    Shapes: tcp `(B, 3)`, `(B, 4)` wxyz; goals `(B, K, 3)`, `(B, K, 4)`, optional `(B, K)` bool
    mask of the goals that exist (padding is ignored). Returns `(B,)` tensors:
    `success` (inside the cube and yaw < 10 deg for some target), `position_success` (inside the
    cube for some target), and `translation_error` (m) / `yaw_error_deg` to the nearest target.
    """
    d = (tcp_p[:, None, :] - goal_p).abs()  # (B, K, 3)
    tcp_yaw = yaw_of_axis(quaternion_to_matrix(tcp_q))  # (B,)
    goal_yaw = yaw_of_axis(quaternion_to_matrix(goal_q))  # (B, K)
    yaw_err = torch.rad2deg(yaw_error_half_turn(tcp_yaw[:, None], goal_yaw))  # (B, K)
    if goal_mask is None:
        goal_mask = torch.ones(d.shape[:2], dtype=torch.bool, device=d.device)
    inside = (d <= SUCCESS_CUBE_SIDE / 2).all(-1) & goal_mask
    dist = torch.where(goal_mask, torch.linalg.norm(d, dim=-1), torch.full_like(d[..., 0], float("inf")))
    nearest = dist.argmin(-1)
    idx = torch.arange(dist.shape[0])
    return dict(
        success=(inside & (yaw_err < SUCCESS_YAW_DEG)).any(-1),
        position_success=inside.any(-1),
        translation_error=dist[idx, nearest],
        yaw_error_deg=yaw_err[idx, nearest],
        nearest_target=nearest,
    )


def roll_image(x: torch.Tensor, shift: float) -> torch.Tensor:
    """Roll (B, H, W, C) images horizontally by `round(shift * W)` pixels (wrapping around)."""
    pixels = int(round(shift * x.shape[2]))
    return torch.roll(x, shifts=pixels, dims=2) if pixels else x


class RcpReachEnv(BaseEnv):
    """Base of the rcp reaching tasks. See the subclasses for the task docstrings."""

    SUPPORTED_REWARD_MODES = ("dense", "normalized_dense", "sparse", "none")

    # ---- configuration (class attributes, overridden by each task) ---------------------------- #
    agent_uid: str = ""
    robot_base: tuple[float, float, float] = (-0.5, 0.0, 0.0)
    workspace_center: tuple[float, float] = (0.0, 0.0)
    workspace_size: tuple[float, float] = (0.3, 0.5)  # (x, y) extents of object placement (m)
    num_targets_range: tuple[int, int] = (1, 3)
    num_clutter_range: tuple[int, int] = (0, 5)
    min_object_gap: float = 0.02  # (m) between object footprints
    start_center: tuple[float, float, float] = (-0.1, 0.0, 0.33)  # TCP start cuboid centre (world)
    start_size: tuple[float, float, float] = (0.0, 0.0, 0.0)  # (x, y, z) extents; zeros = fixed home
    start_cone_deg: float = 0.0  # tool axis inside this cone around straight down
    start_yaw_deg: float = 0.0  # nominal TCP yaw (heading of the tool x axis)
    start_yaw_range_deg: float = 0.0  # uniform within +- this of the nominal yaw
    camera_eye: tuple[float, float, float] = (0.45, -0.95, 0.85)
    camera_target: tuple[float, float, float] = (-0.2, 0.05, 0.15)
    camera_fov: float = np.deg2rad(55)
    #: kind -> location -> `Placement` of the distractor's base (every spawned kind at every location)
    distractor_layout: Layout = {}
    self_distractor_urdf: str = ""
    self_distractor_nominal: tuple[float, ...] = ()
    self_distractor_extra_qpos: tuple[float, ...] = ()  # e.g. the Panda's two finger joints
    franka_nominal: tuple[float, ...] = (0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785)
    franka_tint: tuple[float, float, float] | None = None
    franka_pedestal: float = 0.0
    #: where `proprioception()` puts the TCP's position in the base frame: (joints, xyz, 6-D rotation)
    PROPRIO_TCP_XYZ = slice(-9, -6)

    def __init__(
        self,
        *args,
        robot_uids: str | None = None,
        distractor: str = "none",
        distractor_loc: str = "back_left",
        image_size: int = IMAGE_SIZE,
        shift: float = 0.0,
        **kwargs,
    ):
        check_distractor_args(distractor, distractor_loc)
        check_shift(shift, "shift=")
        check_image_size(int(image_size) if isinstance(image_size, np.integer) else image_size, "image_size=")
        if kwargs.get("num_envs", 1) != 1:
            raise ValueError(f"num_envs={kwargs['num_envs']!r}: rcp tasks run one env per process (use --workers)")
        self.distractor = distractor
        self.distractor_loc = distractor_loc
        self.image_size = int(image_size)
        self.shift = float(shift)
        kwargs.setdefault("obs_mode", "rgb+segmentation")
        kwargs.setdefault("sim_backend", "physx_cpu")
        kwargs.setdefault("render_backend", "gpu" if torch.cuda.is_available() else "cpu")
        kwargs.setdefault("control_mode", "pd_ee_twist")
        self._distractor_robot: DistractorRobot | None = None
        self._distractor_actor = None
        hold_render_device()  # (every env this process builds after the first reuses its render device)
        super().__init__(*args, robot_uids=robot_uids or self.agent_uid, **kwargs)

    def reset(self, seed: int | None = None, options: dict | None = None):
        """ManiSkill's reset, plus gymnasium's `np_random` seeding (ManiSkill 3.0 leaves it unseeded,
        which is what makes gymnasium's `check_env` fail on ManiSkill's own tasks)."""
        if seed is not None and not isinstance(seed, (list, tuple)):
            from gymnasium.utils import seeding

            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        return super().reset(seed=seed, options=options)

    # ---- sensors ------------------------------------------------------------------------------ #
    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(self.camera_eye, self.camera_target)
        s = self.image_size
        return [CameraConfig("base_camera", pose, s, s, self.camera_fov, 0.01, 10.0)]

    @classmethod
    def base_frame_to_pixels(cls, points_in_base: np.ndarray, size: int) -> np.ndarray:
        """`(N, 3)` points in the robot base frame (e.g. the TCP of `proprioception()`) -> `(N, 2)`
        (column, row) in the base camera's `size`-pixel image, without the simulator: what training
        knows of the tool's place in a stored frame. The base is translated, not rotated."""
        K, E = look_at_camera(cls.camera_eye, cls.camera_target, cls.camera_fov, size)
        return project_points(np.asarray(points_in_base) + np.asarray(cls.robot_base), K, E)

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(self.camera_eye, self.camera_target)
        return CameraConfig("render_camera", pose, 384, 384, self.camera_fov, 0.01, 10.0)

    # ---- scene -------------------------------------------------------------------------------- #
    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(self.robot_base)))

    def _load_scene(self, options: dict):
        build_table(self.scene)
        self.cans = [build_spam_can(self.scene, f"spam_can_{i}") for i in range(self.num_targets_range[1])]
        self.clutter = [
            build_clutter(self.scene, spec, f"clutter_{i}_{spec.kind}")
            for i, spec in enumerate(CLUTTER_POOL[: self._clutter_pool_size()])
        ]
        self._load_distractor()

    def _after_reconfigure(self, options: dict):
        super()._after_reconfigure(options)
        self._pmodel = self.agent.robot.create_pinocchio_model()
        names = [link.name for link in self.agent.robot.get_links()]
        self._tcp_index = names.index(self.agent.ee_link_name)
        self._seg_ids = self._compute_seg_ids()  # ids are fixed once the scene is built

    def _clutter_pool_size(self) -> int:
        return len(CLUTTER_POOL) if self.num_clutter_range[1] > 0 else 0

    def _load_distractor(self):
        if self.distractor == "none":
            return
        place = self.distractor_placement
        if self.distractor == "plant":
            self._distractor_actor = build_potted_plant(self.scene, "distractor_plant", place.pose())
            return
        if self.distractor == "self":
            urdf, nominal, extra = self.self_distractor_urdf, self.self_distractor_nominal, self.self_distractor_extra_qpos
        else:
            urdf, nominal, extra = PANDA_URDF(), self.franka_nominal, (0.04, 0.04)
        pedestal = self.franka_pedestal if self.distractor == "franka" else 0.0
        art = load_distractor_robot(self.scene, urdf, f"distractor_{self.distractor}", place.pose(z=pedestal))
        if self.distractor == "franka" and self.franka_tint is not None:
            tint_articulation(art, self.franka_tint)
        if pedestal > 0:
            b = self.scene.create_actor_builder()
            b.add_box_visual(sapien.Pose(p=[0, 0, pedestal / 2]), [0.12, 0.12, pedestal / 2],
                             material=sapien.render.RenderMaterial(base_color=[0.2, 0.2, 0.22, 1]))
            b.initial_pose = place.pose()
            self._distractor_pedestal = b.build_kinematic(name="distractor_pedestal")
        limits = art.get_qlimits()[0, : len(nominal)].cpu().numpy()
        motion = RandomJointMotion(nominal=np.asarray(nominal, dtype=np.float64), limits=limits)
        self._distractor_robot = DistractorRobot(art, motion, extra_qpos=extra)

    @property
    def distractor_placement(self) -> Placement:
        """Where this env's distractor base stands (its kind at its location, `distractor_layout`)."""
        return check_layout(self.distractor_layout, type(self).__name__)[self.distractor][self.distractor_loc]

    @property
    def robot_seg_ids(self) -> torch.Tensor:
        """(L,) per-scene segmentation ids of the main robot's links (from object identity)."""
        return self._seg_ids["robot"]

    @property
    def distractor_seg_ids(self) -> torch.Tensor:
        """(L,) per-scene segmentation ids of the distractor (empty without one)."""
        return self._seg_ids["distractor"]

    def _compute_seg_ids(self) -> dict[str, torch.Tensor]:
        robot = torch.cat([link.per_scene_id for link in self.agent.robot.links]).to(torch.int32)
        return dict(robot=robot, distractor=self._distractor_ids())

    def _distractor_ids(self) -> torch.Tensor:
        if self._distractor_robot is not None:
            ids = [self._distractor_robot.seg_ids]
            if getattr(self, "_distractor_pedestal", None) is not None:
                ids.append(self._distractor_pedestal.per_scene_id.to(torch.int32))
            return torch.cat(ids)
        if self._distractor_actor is not None:
            return self._distractor_actor.per_scene_id.to(torch.int32)
        return torch.zeros(0, dtype=torch.int32)

    # ---- episodes ----------------------------------------------------------------------------- #
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        rng = self._episode_rng
        n_targets = rng.randint(self.num_targets_range[0], self.num_targets_range[1] + 1)
        n_clutter = rng.randint(self.num_clutter_range[0], min(self.num_clutter_range[1], len(self.clutter)) + 1)
        clutter_idx = rng.permutation(len(self.clutter))[:n_clutter] if self.clutter else []
        radii = [float(np.hypot(*CAN_SIZE[:2]) / 2)] * n_targets + [self.clutter_specs[i].footprint_radius for i in clutter_idx]
        xy = self._sample_layout(rng, radii)
        yaws = rng.uniform(-np.pi, np.pi, len(radii))
        for i, can in enumerate(self.cans):
            if i < n_targets:
                pose = sapien.Pose(p=[xy[i][0], xy[i][1], CAN_SIZE[2] / 2], q=yaw_quat(yaws[i]))
            else:
                pose = sapien.Pose(p=[20.0 + i, 20.0, _PARK_Z])
            can.set_pose(Pose.create(pose))
        active = {int(c): k for k, c in enumerate(clutter_idx)}
        for i, obj in enumerate(self.clutter):
            if i in active:
                k = n_targets + active[i]
                spec = self.clutter_specs[i]
                pose = sapien.Pose(p=[xy[k][0], xy[k][1], spec.half_height], q=yaw_quat(yaws[k]))
                tint_actor(obj, rng.uniform(0.05, 0.95, 3))
            else:
                pose = sapien.Pose(p=[-20.0 - i, 20.0, _PARK_Z])
            obj.set_pose(Pose.create(pose))
        self.agent.robot.set_pose(Pose.create(sapien.Pose(p=list(self.robot_base))))
        qpos = self._sample_start_qpos(rng)
        self.agent.reset(torch.as_tensor(qpos, dtype=torch.float32)[None])
        if self._distractor_robot is not None:
            self._distractor_robot.reset(rng)

    @property
    def clutter_specs(self):
        return CLUTTER_POOL

    def _sample_layout(self, rng: np.random.RandomState, radii: list[float]) -> list[tuple[float, float]]:
        """Rejection-sample non-overlapping footprints inside the workspace rectangle."""
        cx, cy = self.workspace_center
        hx, hy = self.workspace_size[0] / 2, self.workspace_size[1] / 2
        for _ in range(200):
            placed: list[tuple[float, float]] = []
            for r in radii:
                for _ in range(100):
                    p = (cx + rng.uniform(-hx, hx), cy + rng.uniform(-hy, hy))
                    if all(np.hypot(p[0] - q[0], p[1] - q[1]) >= r + rq + self.min_object_gap
                           for q, rq in zip(placed, radii)):
                        placed.append(p)
                        break
                else:
                    break
            if len(placed) == len(radii):
                return placed
        raise RuntimeError(f"could not place {len(radii)} objects in the workspace")

    def _sample_start_qpos(self, rng: np.random.RandomState) -> np.ndarray:
        """Joint configuration of the episode start: IK (from the rest pose) to a sampled TCP pose.

        TCP position uniform in the start cuboid, tool axis inside a downward cone, yaw around the
        nominal; a fixed home pose when the cuboid, cone and yaw range are all zero.
        """
        rest = np.asarray(self.agent.keyframes["rest"].qpos, dtype=np.float64)
        lo, hi = self.agent.joint_limits[:, 0], self.agent.joint_limits[:, 1]
        mask = np.zeros(len(rest), dtype=np.int32)
        mask[: self.arm_dof] = 1
        for _ in range(50):
            p = np.asarray(self.start_center) + rng.uniform(-0.5, 0.5, 3) * np.asarray(self.start_size)
            q = start_orientation(rng, self.start_cone_deg, self.start_yaw_deg, self.start_yaw_range_deg)
            pose_in_base = sapien.Pose(p=p - np.asarray(self.robot_base), q=q)
            qpos, ok, _ = self._pmodel.compute_inverse_kinematics(
                self._tcp_index, pose_in_base, initial_qpos=rest, active_qmask=mask, max_iterations=300
            )
            arm = qpos[: self.arm_dof]
            if ok and np.all(arm >= lo) and np.all(arm <= hi):
                return np.asarray(qpos, dtype=np.float32)
        return rest.astype(np.float32)

    def _before_control_step(self):
        if self._distractor_robot is not None:
            t = float(self.elapsed_steps[0]) / self.control_freq
            self._distractor_robot.step(t)

    # ---- targets, proprioception, success ----------------------------------------------------- #
    @property
    def num_targets(self) -> int:
        """Targets in this episode: the cans on the table (the others are parked below the floor).

        Derived from the simulation state, so it is right after `set_state_dict` (replays) too.
        """
        return sum(int(can.pose.p[0, 2] > _PARK_Z / 2) for can in self.cans)

    @property
    def arm_dof(self) -> int:
        return len(self.agent.arm_joint_names)

    def grasp_poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World-frame grasp poses `(1, K_max, 7)` [x, y, z, qw, qx, qy, qz] and `(1, K_max)` mask.

        Rows past the episode's number of targets are padding (mask False, pose of a parked can).
        Position: above the can's centre, `GRASP_HEIGHT_ABOVE_TOP` over its top face. Orientation:
        tool z down, tool x along the can's long axis (the fingers close across its short side).
        """
        out = []
        for can in self.cans:
            p = can.pose.p[0].clone()
            p[2] = p[2] + CAN_SIZE[2] / 2 + GRASP_HEIGHT_ABOVE_TOP
            yaw = yaw_of_axis(quaternion_to_matrix(can.pose.q[0]))
            q = quat_multiply(yaw_quat(float(yaw)), [0.0, 1.0, 0.0, 0.0])  # yaw * Rx(pi)
            out.append(torch.cat([p, torch.as_tensor(q, dtype=p.dtype)]))
        mask = torch.arange(len(self.cans)) < self.num_targets
        return torch.stack(out)[None], mask[None]

    def proprioception(self) -> torch.Tensor:
        """(1, J + 9): arm joint angles, TCP translation and 6-D rotation in the robot base frame."""
        robot = self.agent.robot
        return self._proprioception_of(robot.get_qpos(), robot.pose, self.agent.tcp.pose)

    def _proprioception_of(self, qpos: torch.Tensor, base: Pose, tcp: Pose) -> torch.Tensor:
        """`(1, J + 9)` of a robot's joint angles and TCP pose: the layout of `proprioception()`."""
        tcp_in_base = base.inv() * tcp
        return torch.cat([qpos[:, : self.arm_dof], tcp_in_base.p, rotation_6d(quaternion_to_matrix(tcp_in_base.q))], dim=-1)

    def distractor_proprioception(self) -> torch.Tensor | None:
        """`(1, J + 9)` proprioception of the self-distractor in its own base frame, in the format
        of `proprioception()` (the p- of the paper's Fig. 1); None for other distractors."""
        if self.distractor != "self" or self._distractor_robot is None:
            return None
        art = self._distractor_robot.art
        return self._proprioception_of(art.get_qpos(), art.pose, art.links_map[self.agent.ee_link_name].pose)

    def evaluate(self) -> dict[str, Any]:
        goals, mask = self.grasp_poses()
        tcp = self.agent.tcp.pose
        out = reach_success(tcp.p, tcp.q, goals[..., :3], goals[..., 3:], mask)
        # for the expert only: never part of the observation
        out["grasp_poses"] = goals
        out["target_mask"] = mask
        return out

    def _get_obs_extra(self, info: dict):
        return dict(proprio=self.proprioception())

    def get_sensor_params(self) -> dict:
        """Camera parameters, copied: ManiSkill hands out the same intrinsics tensor every step,
        so a caller that keeps an observation would see it change under its feet."""
        return {name: {k: v.clone() for k, v in params.items()} for name, params in super().get_sensor_params().items()}

    def _get_obs_sensor_data(self, apply_texture_transforms: bool = True) -> dict:
        data = super()._get_obs_sensor_data(apply_texture_transforms)
        if self.shift:
            for cam in data.values():
                for key in ("rgb", "segmentation", "depth"):
                    if key in cam:
                        cam[key] = roll_image(cam[key], self.shift)
        return data

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return 1.0 - torch.tanh(5.0 * info["translation_error"]) + info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 2.0

    def compute_sparse_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["success"].float()


def start_orientation(rng: np.random.RandomState, cone_deg: float, yaw_deg: float, yaw_range_deg: float) -> list[float]:
    """wxyz quaternion: tool z inside a downward cone (uniform over its solid angle), yaw around `yaw_deg`."""
    yaw = np.deg2rad(yaw_deg + rng.uniform(-yaw_range_deg, yaw_range_deg))
    tilt = np.arccos(rng.uniform(np.cos(np.deg2rad(cone_deg)), 1.0))
    az = rng.uniform(0, 2 * np.pi)
    q_tilt = [np.cos(tilt / 2), np.sin(tilt / 2) * np.cos(az), np.sin(tilt / 2) * np.sin(az), 0.0]
    return quat_multiply(q_tilt, quat_multiply(yaw_quat(yaw), [0.0, 1.0, 0.0, 0.0]))
