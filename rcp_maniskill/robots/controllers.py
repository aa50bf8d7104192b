"""End-effector twist control (`pd_ee_twist`) and a zero-dimensional joint hold.

ManiSkill 3.0 has no velocity-level end-effector controller: `pd_ee_delta_pose` sets a target
relative to the *current* pose, so the PD lag eats most of each command (10 steps of +0.1 m move
the UR5's TCP only ~0.2 m). The paper's actions are end-effector 6-DoF velocities, so we integrate
the commanded twist into a persistent target pose (the `use_target` mechanism of ManiSkill's
`PDEEPoseController`) and let IK + joint PD track that target:

    p_target <- p_target + v * dt
    R_target <- exp([w]_x * dt) @ R_target           (both in the robot base frame)

The target is kept on a leash (`max_lead_pos`, `max_lead_rot`) around the measured TCP pose so that
a command the arm cannot follow (joint limit, IK failure, contact) does not wind up a target far
away from the robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from mani_skill.agents.controllers.pd_ee_pose import PDEEPoseController, PDEEPoseControllerConfig
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosController, PDJointPosControllerConfig
from mani_skill.utils.geometry.rotation_conversions import (
    axis_angle_to_quaternion,
    quaternion_invert,
    quaternion_multiply,
    quaternion_to_axis_angle,
    standardize_quaternion,
)
from mani_skill.utils.structs import Pose

#: Default twist bounds of `pd_ee_twist` (per axis): linear m/s, angular rad/s.
MAX_LINEAR_SPEED = 0.3
MAX_ANGULAR_SPEED = 1.5


class PDEETwistController(PDEEPoseController):
    """Action = EE twist `(vx, vy, vz, wx, wy, wz)` in the robot base frame; `(B, 6) -> joint targets`.

    The action is clipped per axis to `[-max_linear, max_linear]` / `[-max_angular, max_angular]`
    (no normalisation: actions are physical units, which is what the policy regresses).
    """

    config: "PDEETwistControllerConfig"

    def _initialize_action_space(self):
        lin = np.full(3, self.config.max_linear, dtype=np.float32)
        ang = np.full(3, self.config.max_angular, dtype=np.float32)
        high = np.concatenate([lin, ang])
        self.single_action_space = spaces.Box(-high, high, dtype=np.float32)

    def _preprocess_action(self, action):
        action = super()._preprocess_action(action)
        low = torch.as_tensor(self.single_action_space.low, device=action.device, dtype=action.dtype)
        high = torch.as_tensor(self.single_action_space.high, device=action.device, dtype=action.dtype)
        return torch.clamp(action, low, high)

    def reset(self):
        # ManiSkill's reset overwrites the previous target tensor in place, which silently changes
        # observations handed out earlier (they alias it); start from a fresh tensor instead. The
        # rcp tasks run one env per process, so there is no partial-reset mask to honour.
        self._target_pose = None
        super().reset()
        self._set_velocity_feedforward(torch.zeros_like(self._target_qpos))

    def get_state(self) -> dict:
        return {"target_pose": self._target_pose.raw_pose.clone()}

    def set_action(self, action):
        """IK to the integrated target, plus a joint-velocity feedforward of the target's rate.

        Without the feedforward the joint PD's damping term opposes every commanded motion and the
        TCP lags the target by several millimetres at cruise speed.
        """
        prev_target_qpos = self._target_qpos.clone()
        super().set_action(action)
        self._set_velocity_feedforward((self._target_qpos - prev_target_qpos) * self._control_freq)

    def _set_velocity_feedforward(self, qvel):
        self.articulation.set_joint_drive_velocity_targets(qvel, self.joints, self.active_joint_indices)

    @property
    def dt(self) -> float:
        return 1.0 / self._control_freq

    def compute_target_pose(self, prev_ee_pose_at_base: Pose, action: torch.Tensor) -> Pose:
        """Integrate the twist over one control period, then leash the target to the TCP."""
        v, w = action[:, :3], action[:, 3:6]
        p = prev_ee_pose_at_base.p + v * self.dt
        dq = axis_angle_to_quaternion(w * self.dt)
        q = quaternion_multiply(dq, prev_ee_pose_at_base.q)
        return self._leash(Pose.create_from_pq(p, q))

    def _leash(self, target: Pose) -> Pose:
        """Clamp the target within `max_lead_pos` metres / `max_lead_rot` radians of the TCP."""
        current = self.ee_pose_at_base
        dp = target.p - current.p
        dist = torch.linalg.norm(dp, dim=-1, keepdim=True)
        scale = torch.clamp(self.config.max_lead_pos / torch.clamp(dist, min=1e-9), max=1.0)
        p = current.p + dp * scale
        rel = standardize_quaternion(quaternion_multiply(target.q, quaternion_invert(current.q)))
        aa = quaternion_to_axis_angle(rel)
        ang = torch.linalg.norm(aa, dim=-1, keepdim=True)
        aa = aa * torch.clamp(self.config.max_lead_rot / torch.clamp(ang, min=1e-9), max=1.0)
        q = quaternion_multiply(axis_angle_to_quaternion(aa), current.q)
        return Pose.create_from_pq(p, q)


@dataclass
class PDEETwistControllerConfig(PDEEPoseControllerConfig):
    """Config of `pd_ee_twist`. Inherits IK/PD settings from ManiSkill's EE pose controller."""

    pos_lower: float = -MAX_LINEAR_SPEED  # unused: the action space is built from max_linear/max_angular
    pos_upper: float = MAX_LINEAR_SPEED

    max_linear: float = MAX_LINEAR_SPEED
    """Per-axis bound on the commanded linear velocity (m/s)."""
    max_angular: float = MAX_ANGULAR_SPEED
    """Per-axis bound on the commanded angular velocity (rad/s)."""
    max_lead_pos: float = 0.05
    """How far (m) the integrated target may run ahead of the measured TCP."""
    max_lead_rot: float = 0.5
    """How far (rad) the integrated target orientation may run ahead of the measured TCP."""
    use_delta: bool = True
    use_target: bool = True
    normalize_action: bool = False
    frame: str = "root_translation:root_aligned_body_rotation"
    controller_cls = PDEETwistController


class PDJointHoldController(PDJointPosController):
    """Holds joints at their position at reset; contributes no action dimension.

    Used for the Panda's fingers so that the policy's action space stays the 6-D twist.
    """

    config: "PDJointHoldControllerConfig"

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(np.empty(0), np.empty(0), dtype=np.float32)

    def reset(self):
        super().reset()
        self.set_drive_targets(self._target_qpos)

    def set_action(self, action):
        self.set_drive_targets(self._target_qpos)


@dataclass
class PDJointHoldControllerConfig(PDJointPosControllerConfig):
    normalize_action: bool = False
    controller_cls = PDJointHoldController
