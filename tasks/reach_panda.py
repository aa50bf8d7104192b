"""Franka Panda single-instance reaching (the paper's real-world setting, Sec. IV.C, in sim)."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from rcp_maniskill.config.choices import TASKS
from rcp_maniskill.robots.panda import PANDA_URDF
from rcp_maniskill.scene.distractors import Layout, Placement
from rcp_maniskill.tasks.reach_base import RcpReachEnv


@register_env(TASKS["panda"], max_episode_steps=80)
class RcpReachPandaEnv(RcpReachEnv):
    """
    **Task Description:**
    Single-instance reaching with a Franka Panda: from a fixed home pose, bring the TCP to the
    grasp pose of one spam can, seen by one fixed second-person side camera with the robot on the
    left of the image. Actions are end-effector twists (`pd_ee_twist`, 20 Hz); the fingers are held
    open.

    **Randomizations:**
    - one spam can, uniform position and yaw in a 0.3 x 0.3 m area in front of the robot;
    - no clutter;
    - optional unseen distractor (`distractor`, `distractor_loc`) with random joint motion. Here
      `self` is an identical Panda and `franka` a dark-red Panda on a 15 cm pedestal.

    **Success Conditions:**
    - the TCP lies inside a 3 cm cube centred on the can's grasp pose (1 cm above its top, over its
      centre), and the hand's yaw is within 10 deg of the can's long axis modulo 180 deg.
    """

    agent_uid = "rcp_panda"
    robot_base = (-0.615, 0.0, 0.0)
    workspace_center = (-0.05, 0.0)
    workspace_size = (0.3, 0.3)
    num_targets_range = (1, 1)
    num_clutter_range = (0, 0)
    start_center = (-0.2, 0.0, 0.32)  # fixed home: TCP above the workspace's near edge, tool down
    camera_eye = (0.2, -0.85, 1.2)
    camera_target = (-0.22, 0.05, 0.17)
    camera_fov = np.deg2rad(40)
    #: Robot base at (-0.615, 0) facing +x; camera at the robot's front right. The paper's locations
    #: meet the placement rule on the 50 validation scenes (results/panda/placement.md); the plant,
    #: with no arm reaching over the table, stands nearer the workspace than the robots.
    #: `occluding` is the camera-side spot (fails the rule).
    distractor_layout: Layout = {
        "self": {"back_left": Placement(-0.95, 0.30, 0.0), "back_right": Placement(0.30, 0.65, -2.2),
                 "side": Placement(-0.615, 0.50, 0.0), "front": Placement(0.75, 0.05, np.pi),
                 "occluding": Placement(0.30, -0.58, 2.3)},
        "franka": {"back_left": Placement(-0.95, 0.30, 0.0), "back_right": Placement(0.30, 0.65, -2.2),
                   "side": Placement(-0.615, 0.50, 0.0), "front": Placement(0.75, 0.05, np.pi),
                   "occluding": Placement(0.30, -0.58, 2.3)},
        "plant": {"back_left": Placement(-0.90, 0.30, 0.0), "back_right": Placement(0.05, 0.45, 0.0),
                  "side": Placement(-0.615, 0.40, 0.0), "front": Placement(0.30, 0.00, 0.0),
                  "occluding": Placement(0.27, -0.36, 0.0)},
    }
    self_distractor_urdf = PANDA_URDF
    self_distractor_nominal = (0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785)
    self_distractor_extra_qpos = (0.04, 0.04)
    franka_tint = (0.55, 0.08, 0.08)
    franka_pedestal = 0.15
