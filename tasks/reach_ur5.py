"""UR5 multi-instance reaching (the paper's simulated experiment, Sec. IV.B)."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from rcp_maniskill.config.choices import TASKS
from rcp_maniskill.robots.ur5 import UR5_URDF
from rcp_maniskill.scene.distractors import Layout, Placement
from rcp_maniskill.tasks.reach_base import RcpReachEnv


@register_env(TASKS["ur5"], max_episode_steps=80)
class RcpReachUR5Env(RcpReachEnv):
    """
    **Task Description:**
    Multi-instance reaching with a UR5 carrying a small two-finger tool: bring the tool-centre
    point (TCP) to the grasp pose of *any one* of the spam cans on the table, seen by one fixed
    second-person side camera with the robot on the left of the image. Actions are end-effector
    twists (`pd_ee_twist`, 20 Hz).

    **Randomizations:**
    - 1-3 spam-can targets and 0-5 non-target clutter objects (boxes, cylinders, a sphere, a
      capsule, a mug, a banana; colours re-drawn every episode) placed without overlap and with
      uniform yaw in a 0.3 x 0.5 m workspace in front of the robot;
    - the TCP starts at a uniform position in a 0.4 (y) x 0.2 (x) x 0.2 (z) m cuboid above the
      workspace, its tool axis inside a 20 deg cone around straight down and its yaw uniform
      within +-60 deg of the rest yaw (solved by IK from the rest pose);
    - optional unseen distractor (`distractor`, `distractor_loc`) with random joint motion.

    **Success Conditions:**
    - the TCP lies inside a 3 cm cube centred on a target's grasp pose (1 cm above the can's top,
      over its centre), and the tool's yaw is within 10 deg of the can's long axis, modulo 180 deg
      (the can is symmetric under a half turn).
    """

    agent_uid = "rcp_ur5"
    robot_base = (-0.5, 0.0, 0.0)
    workspace_center = (0.0, 0.0)
    workspace_size = (0.3, 0.5)
    num_targets_range = (1, 3)
    num_clutter_range = (0, 5)
    start_center = (-0.1, 0.0, 0.33)
    start_size = (0.2, 0.4, 0.2)
    start_cone_deg = 20.0
    start_yaw_deg = -90.0
    start_yaw_range_deg = 60.0
    camera_eye = (0.15, -0.75, 1.05)
    camera_target = (-0.12, 0.05, 0.12)
    camera_fov = np.deg2rad(42)
    #: Robot base at (-0.50, 0) facing +x; camera at the robot's front right. The paper's locations
    #: meet the placement rule on the 50 validation scenes (results/ur5/placement.md). At `front`
    #: the Franka reaches farther than the UR5 copy: nearer than 0.85 m it hides targets (0.70 m:
    #: targets >= 90 % visible in 80 % of frames), so each robot stands at the nearest spot on the
    #: robot's axis that meets the rule. `occluding` is the camera-side spot (fails the rule).
    distractor_layout: Layout = {
        "self": {"back_left": Placement(-0.80, 0.30, 0.0), "back_right": Placement(0.05, 0.80, -np.pi / 2),
                 "side": Placement(-0.50, 0.50, 0.0), "front": Placement(0.70, 0.00, np.pi),
                 "occluding": Placement(0.25, -0.50, 2.0)},
        "franka": {"back_left": Placement(-0.80, 0.30, 0.0), "back_right": Placement(0.05, 0.80, -np.pi / 2),
                   "side": Placement(-0.50, 0.50, 0.0), "front": Placement(0.85, 0.10, np.pi),
                   "occluding": Placement(0.25, -0.50, 2.0)},
        "plant": {"back_left": Placement(-0.75, 0.30, 0.0), "back_right": Placement(0.05, 0.55, 0.0),
                  "side": Placement(-0.50, 0.42, 0.0), "front": Placement(0.33, 0.00, 0.0),
                  "occluding": Placement(0.24, -0.30, 0.0)},
    }
    self_distractor_urdf = UR5_URDF
    self_distractor_nominal = (0.0, -1.9, 1.9, -1.571, -1.571, 0.0)
