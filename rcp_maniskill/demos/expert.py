"""The demonstrator: mplib plan to the chosen target, then closed-loop twist labels along it.

Multi-instance reaching as in LyRN (Zhuang et al. 2020): the expert picks the target instance
nearest to the start in an SE(3) distance, plans a collision-free joint path to its grasp pose
with mplib (screw motion first, RRTConnect as fallback), and at every state commands the
`pd_ee_twist` action that pursues the planned TCP path and converges on the grasp pose:

    twist = saturate(K * err(x_lookahead, x))

where `x_lookahead` is the planned TCP pose `lookahead` metres of path ahead of the point of the
path nearest to the TCP (the final pose once within reach), `err` is the translation difference
and the rotation vector of `R_look R_x^T`, and `saturate` scales the linear and the angular parts
to the controller's per-axis limits (keeping their direction). The label at a state depends on
that state only (closed loop), so it stays valid when the policy drifts off the demonstration.

*Convergence* (the paper's definition): the commanded twist changes by less than a threshold
between consecutive steps, counted only while the expert aims at the final pose and the twist is
not saturated (a saturated twist is constant however far the goal is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from scipy.spatial.transform import Rotation

from rcp_maniskill.geometry import yaw_error_half_turn

from rcp_maniskill.config.collect import CONVERGE_ANG, CONVERGE_LIN
from rcp_maniskill.robots.controllers import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED

#: mplib 0.1.1 (pinned by mani-skill) is imported lazily: it segfaults under numpy 2.


@dataclass
class ExpertConfig:
    """Gains, limits and thresholds of the demonstrator (SI units)."""

    gain_pos: float = 6.0  # 1/s
    gain_rot: float = 6.0  # 1/s
    lookahead: float = 0.08  # m of planned path ahead of the nearest path point
    max_linear: float = MAX_LINEAR_SPEED
    max_angular: float = MAX_ANGULAR_SPEED
    yaw_weight: float = 0.1  # m per rad: SE(3) distance d = |dp| + yaw_weight * |dyaw|
    converge_lin: float = CONVERGE_LIN
    converge_ang: float = CONVERGE_ANG
    max_steps: int = 60  # give up (failed demo) after this many steps
    plan_time_step: float = 0.05  # s between planned waypoints (one control period)


def se3_distance(p_a: np.ndarray, yaw_a: float, p_b: np.ndarray, yaw_b: float, yaw_weight: float) -> float:
    """|p_a - p_b| + yaw_weight * yaw error modulo 180 deg (the can's symmetry)."""
    return float(np.linalg.norm(p_a - p_b) + yaw_weight * yaw_error_half_turn(yaw_a, yaw_b))


def pose_yaw(pose: sapien.Pose) -> float:
    """Heading of the pose's x axis in the xy plane."""
    x_axis = Rotation.from_quat(_xyzw(pose.q)).as_matrix()[:, 0]
    return float(np.arctan2(x_axis[1], x_axis[0]))


def nearest_equivalent_goal(goal: sapien.Pose, current_yaw: float) -> sapien.Pose:
    """Of the two grasp poses of the 180-degree-symmetric can, the one whose yaw is closer."""
    dyaw = (pose_yaw(goal) - current_yaw + np.pi) % (2 * np.pi) - np.pi
    if abs(dyaw) <= np.pi / 2:
        return goal
    flip = sapien.Pose(q=[0.0, 0.0, 0.0, 1.0])  # half turn about world z
    return sapien.Pose(p=goal.p, q=(flip * sapien.Pose(q=goal.q)).q)


def nearest_target(tcp: sapien.Pose, grasp_poses: np.ndarray, mask: np.ndarray, yaw_weight: float) -> int:
    """Index of the active target (`mask`) nearest to the TCP in `se3_distance` (world frame):
    the expert's choice of which can to reach."""
    tcp_yaw = pose_yaw(tcp)
    best, best_d = -1, np.inf
    for k in np.flatnonzero(mask):
        g = sapien.Pose(p=grasp_poses[k, :3], q=grasp_poses[k, 3:])
        d = se3_distance(tcp.p, tcp_yaw, g.p, pose_yaw(g), yaw_weight)
        if d < best_d:
            best, best_d = int(k), d
    return best


class PlanningError(RuntimeError):
    """mplib found no path (screw and RRT) or IK failed."""


class ReachExpert:
    """Plans once per episode (`plan`), then labels states (`act`)."""

    def __init__(self, env, config: ExpertConfig | None = None):
        import mplib

        self.env = env.unwrapped
        self.cfg = config or ExpertConfig()
        agent = self.env.agent
        self.arm_dof = self.env.arm_dof
        self.planner = mplib.Planner(
            urdf=agent.urdf_path,
            srdf=agent.urdf_path.replace(".urdf", ".srdf"),
            move_group=agent.ee_link_name,
            user_link_names=[link.get_name() for link in agent.robot.get_links()],
            user_joint_names=[joint.get_name() for joint in agent.robot.get_active_joints()],
        )
        self.path: np.ndarray | None = None  # (N, 7) planned TCP poses in the base frame
        self.arclen: np.ndarray | None = None
        self.goal: sapien.Pose | None = None
        self.target_index: int = -1
        self._progress = 0
        self._last_action: np.ndarray | None = None

    # ---- planning ----------------------------------------------------------------------------- #
    def tcp_in_base(self) -> sapien.Pose:
        robot = self.env.agent.robot
        return robot.pose.sp.inv() * self.env.agent.tcp.pose.sp

    def choose_target(self, grasp_poses: np.ndarray, mask: np.ndarray) -> int:
        return nearest_target(self.env.agent.tcp.pose.sp, grasp_poses, mask, self.cfg.yaw_weight)

    def plan(self, info: dict) -> None:
        """Choose the target and plan to it; raises `PlanningError` when no plan exists."""
        poses = info["grasp_poses"][0].cpu().numpy()
        mask = info["target_mask"][0].cpu().numpy()
        self.target_index = self.choose_target(poses, mask)
        g = poses[self.target_index]
        base = self.env.agent.robot.pose.sp
        goal_base = base.inv() * sapien.Pose(p=g[:3], q=g[3:])  # mplib plans in the base frame
        goal_base = nearest_equivalent_goal(goal_base, pose_yaw(self.tcp_in_base()))
        qpos = self.env.agent.robot.get_qpos()[0].cpu().numpy()
        target = np.concatenate([goal_base.p, goal_base.q])
        result = self.planner.plan_screw(target, qpos, time_step=self.cfg.plan_time_step, wrt_world=False)
        if result["status"] != "Success":
            result = self.planner.plan_qpos_to_pose(
                target, qpos, time_step=self.cfg.plan_time_step, wrt_world=False, planning_time=1.0
            )
        if result["status"] != "Success":
            raise PlanningError(f"no plan to target {self.target_index}: {result['status']}")
        self.goal = goal_base
        self.path = self._tcp_path(result["position"], qpos)
        seg = np.linalg.norm(np.diff(self.path[:, :3], axis=0), axis=1)
        self.arclen = np.concatenate([[0.0], np.cumsum(seg)])
        self._progress = 0
        self._last_action = None
        self._delta = None
        self._aiming_at_goal = False

    def _tcp_path(self, joint_path: np.ndarray, qpos: np.ndarray) -> np.ndarray:
        """(N, 7) TCP poses (base frame) of the planned joint path, ending exactly on the goal."""
        pm, idx = self.env._pmodel, self.env._tcp_index
        q = np.array(qpos, dtype=np.float64)
        out = []
        for row in joint_path:
            q[: self.arm_dof] = row[: self.arm_dof]
            pm.compute_forward_kinematics(q)
            pose = pm.get_link_pose(idx)
            out.append(np.concatenate([pose.p, pose.q]))
        out.append(np.concatenate([self.goal.p, self.goal.q]))
        return np.asarray(out)

    # ---- labelling ---------------------------------------------------------------------------- #
    def act(self) -> np.ndarray:
        """(6,) twist label for the current state (base frame), saturated at the limits."""
        x = self.tcp_in_base()
        # progress along the path: nearest waypoint at or after the previous progress
        d = np.linalg.norm(self.path[self._progress :, :3] - x.p, axis=1)
        self._progress += int(np.argmin(d))
        s_look = self.arclen[self._progress] + self.cfg.lookahead
        j = int(np.searchsorted(self.arclen, s_look))
        self._aiming_at_goal = j >= len(self.path) - 1
        look = self.path[min(j, len(self.path) - 1)]
        v = self.cfg.gain_pos * (look[:3] - x.p)
        r_err = Rotation.from_quat(_xyzw(look[3:])) * Rotation.from_quat(_xyzw(x.q)).inv()
        w = self.cfg.gain_rot * r_err.as_rotvec()
        action = np.concatenate([_saturate(v, self.cfg.max_linear), _saturate(w, self.cfg.max_angular)])
        self._delta = None if self._last_action is None else action - self._last_action
        self._last_action = action
        return action.astype(np.float32)

    def converged(self) -> bool:
        """True once the last two labels differ by less than the thresholds.

        Only counted while the expert aims at the final pose and neither part of the twist is
        saturated: a saturated twist is constant while the error is still large.
        """
        if self._delta is None or not self._aiming_at_goal:
            return False
        a = self._last_action
        saturated = np.abs(a[:3]).max() >= self.cfg.max_linear - 1e-6 or np.abs(a[3:]).max() >= self.cfg.max_angular - 1e-6
        return bool(
            not saturated
            and np.linalg.norm(self._delta[:3]) < self.cfg.converge_lin
            and np.linalg.norm(self._delta[3:]) < self.cfg.converge_ang
        )


def _saturate(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale `v` so that its largest component is at most `limit` (direction kept)."""
    m = np.abs(v).max()
    return v * (limit / m) if m > limit else v


def _xyzw(q_wxyz) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=np.float64)
    return np.array([q[1], q[2], q[3], q[0]])
