"""ManiSkill's bundled Franka Panda, plus the `pd_ee_twist` controller mode.

Same URDF (with simplified visual meshes, `panda_assets`), keyframes and gains as
`mani_skill.agents.robots.panda.Panda`; the fingers are held open by a zero-dimensional
controller so the action space is the 6-D twist alone.
"""

from __future__ import annotations

import numpy as np
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda.panda import Panda

from rcp_maniskill.robots.asset_cache import BuiltOnFirstUse
from rcp_maniskill.robots.controllers import PDEETwistControllerConfig, PDJointHoldControllerConfig
from rcp_maniskill.robots.panda_assets import ensure_panda_assets

#: The Panda's URDF in the asset cache, written when first read (the agent, the self- and the
#: franka distractor).
PANDA_URDF = BuiltOnFirstUse(ensure_panda_assets)


@register_agent()
class RcpPanda(Panda):
    uid = "rcp_panda"
    urdf_path = PANDA_URDF

    @property
    def joint_limits(self) -> np.ndarray:
        """(7, 2) arm joint limits from the loaded articulation."""
        lim = self.robot.get_qlimits()[0, : len(self.arm_joint_names)]
        return lim.cpu().numpy()

    @property
    def _controller_configs(self):
        configs = super()._controller_configs
        twist = PDEETwistControllerConfig(
            joint_names=self.arm_joint_names,
            stiffness=self.arm_stiffness,
            damping=self.arm_damping,
            force_limit=self.arm_force_limit,
            ee_link=self.ee_link_name,
            urdf_path=self.urdf_path,
        )
        hold = PDJointHoldControllerConfig(
            joint_names=self.gripper_joint_names,
            lower=None,
            upper=None,
            stiffness=self.gripper_stiffness,
            damping=self.gripper_damping,
            force_limit=self.gripper_force_limit,
        )
        configs["pd_ee_twist"] = dict(arm=twist, gripper=hold)
        return configs

    @property
    def tcp_pose(self):
        return self.tcp.pose
