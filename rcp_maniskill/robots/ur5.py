"""UR5 with a small fixed two-finger tool, from the `example-robot-data` wheel.

The URDF is resolved into a cache folder when the robot is first built (see `ur5_assets`). Controllers:
`pd_ee_twist` (default of the rcp tasks), plus ManiSkill's joint-position modes for the planner and
for replaying trajectories.
"""

from __future__ import annotations

from copy import deepcopy

import numpy as np
import sapien
from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import PDEEPoseControllerConfig, PDJointPosControllerConfig
from mani_skill.agents.registration import register_agent
from mani_skill.utils import sapien_utils

from rcp_maniskill.robots.asset_cache import BuiltOnFirstUse
from rcp_maniskill.robots.controllers import PDEETwistControllerConfig
from rcp_maniskill.robots.ur5_assets import UR5_JOINT_LIMITS, ensure_ur5_assets

#: The UR5's URDF in the asset cache, written when first read (the agent and the self-distractor).
UR5_URDF = BuiltOnFirstUse(ensure_ur5_assets)


@register_agent()
class RcpUR5(BaseAgent):
    uid = "rcp_ur5"
    urdf_path = UR5_URDF
    fix_root_link = True

    arm_joint_names = list(UR5_JOINT_LIMITS)
    ee_link_name = "rcp_tcp"
    joint_limits = np.array([UR5_JOINT_LIMITS[j] for j in arm_joint_names], dtype=np.float32)

    # Effort limits from the URDF (150 N m shoulder/elbow, 28 N m wrists); gravity is compensated
    # by ManiSkill (robot links have gravity disabled), so these gains only fight inertia.
    arm_stiffness = [4e3, 4e3, 3e3, 1e3, 1e3, 1e3]
    arm_damping = [4e2, 4e2, 3e2, 1e2, 1e2, 1e2]
    arm_force_limit = [150, 150, 150, 28, 28, 28]

    keyframes = dict(
        # Elbow up, tool pointing straight down, above the workspace.
        rest=Keyframe(
            qpos=np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0]),
            pose=sapien.Pose(),
        )
    )

    @property
    def _controller_configs(self):
        common = dict(
            joint_names=self.arm_joint_names,
            stiffness=self.arm_stiffness,
            damping=self.arm_damping,
            force_limit=self.arm_force_limit,
        )
        pd_joint_pos = PDJointPosControllerConfig(lower=None, upper=None, normalize_action=False, **common)
        pd_joint_delta_pos = PDJointPosControllerConfig(lower=-0.1, upper=0.1, use_delta=True, **common)
        pd_ee_delta_pose = PDEEPoseControllerConfig(
            pos_lower=-0.1, pos_upper=0.1, rot_lower=-0.1, rot_upper=0.1,
            ee_link=self.ee_link_name, urdf_path=self.urdf_path, **common,
        )
        pd_ee_target_delta_pose = deepcopy(pd_ee_delta_pose)
        pd_ee_target_delta_pose.use_target = True
        pd_ee_twist = PDEETwistControllerConfig(ee_link=self.ee_link_name, urdf_path=self.urdf_path, **common)
        return dict(
            pd_ee_twist=pd_ee_twist,
            pd_joint_pos=pd_joint_pos,
            pd_joint_delta_pos=pd_joint_delta_pos,
            pd_ee_delta_pose=pd_ee_delta_pose,
            pd_ee_target_delta_pose=pd_ee_target_delta_pose,
        )

    def _after_init(self):
        self.tcp = sapien_utils.get_obj_by_name(self.robot.get_links(), self.ee_link_name)

    @property
    def tcp_pose(self):
        return self.tcp.pose
