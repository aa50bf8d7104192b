"""The reaching tasks: real envs, real frames, CPU rendering."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import TASK_IDS, make_env

from rcp_maniskill.data.dataset import TOOL_RADIUS
from rcp_maniskill.config.choices import DISTRACTOR_KINDS, DISTRACTOR_LOCATIONS
from rcp_maniskill.scene.placement_rule import SEEN_SHARE
from rcp_maniskill.tasks.reach_base import SUCCESS_YAW_DEG, reach_success, roll_image

ROOT = Path(__file__).resolve().parents[1]

KINDS = [k for k in DISTRACTOR_KINDS if k != "none"]


def _cam(obs):
    return obs["sensor_data"]["base_camera"]


def _masks(env, obs):
    seg = _cam(obs)["segmentation"][0, ..., 0]
    u = env.unwrapped
    robot = torch.isin(seg, u.robot_seg_ids.to(seg.dtype))
    distractor = torch.isin(seg, u.distractor_seg_ids.to(seg.dtype))
    return robot, distractor


def _bbox(mask):
    ys, xs = torch.nonzero(mask, as_tuple=True)
    return ys.min().item(), ys.max().item(), xs.min().item(), xs.max().item()


@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASK_IDS))
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("loc", DISTRACTOR_LOCATIONS)
def test_every_distractor_location_resets_steps_and_is_visible(task, kind, loc):
    env = make_env(task, distractor=kind, distractor_loc=loc)
    try:
        obs, info = env.reset(seed=11)
        u = env.unwrapped
        assert not set(u.robot_seg_ids.tolist()) & set(u.distractor_seg_ids.tolist())
        q0 = u._distractor_robot.art.get_qpos().clone() if kind != "plant" else None
        for _ in range(3):
            obs, _, _, _, info = env.step(np.zeros(6, np.float32))
        robot, distractor = _masks(env, obs)
        assert robot.any(), "robot mask is empty"
        assert not (robot & distractor).any()
        # where the committed placement check saw the distractor in nearly every frame, it shows here
        # too (the UR5 copy across the workspace, `front`, is at the image's edge: in 36 % of frames)
        check = json.loads((ROOT / "results" / task / "placement.json").read_text())["rows"][f"{kind}|layout:{loc}"]
        if check["distractor_seen_frames"] >= 0.95:
            assert distractor.float().mean().item() >= SEEN_SHARE, f"{kind} at {loc} covers < 0.5 % of the image"
        assert u.distractor_placement == u.distractor_layout[kind][loc]
        if loc == "back_left":  # partly overlaps the robot in the image
            ry0, ry1, rx0, rx1 = _bbox(robot)
            dy0, dy1, dx0, dx1 = _bbox(distractor)
            assert dx0 <= rx1 and rx0 <= dx1 and dy0 <= ry1 and ry0 <= dy1
        if q0 is not None:  # the distractor robot moves, within its joint limits
            q1 = u._distractor_robot.art.get_qpos()
            assert (q1 - q0).abs().max().item() > 1e-4
            lim = u._distractor_robot.art.get_qlimits()[0]
            assert ((q1[0] >= lim[:, 0] - 1e-5) & (q1[0] <= lim[:, 1] + 1e-5)).all()
    finally:
        env.close()


@pytest.fixture(scope="module", params=list(TASK_IDS))
def env(request):
    e = make_env(request.param)
    yield e
    e.close()


def test_observation_layout(env):
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    cam = _cam(obs)
    assert cam["rgb"].shape == (1, 128, 128, 3) and cam["rgb"].dtype == torch.uint8
    assert cam["segmentation"].shape == (1, 128, 128, 1)
    assert set(obs["extra"]) == {"proprio"}  # the targets' poses are never observed
    assert obs["extra"]["proprio"].shape == (1, u.arm_dof + 9)
    assert "qpos" in obs["agent"]
    # proprio = joint angles + TCP translation + 6-D rotation (two orthonormal columns)
    p = obs["extra"]["proprio"][0]
    np.testing.assert_allclose(p[: u.arm_dof], u.agent.robot.get_qpos()[0, : u.arm_dof], atol=1e-5)
    c1, c2 = p[u.arm_dof + 3 : u.arm_dof + 6], p[u.arm_dof + 6 :]
    assert abs(c1.norm() - 1) < 1e-4 and abs(c2.norm() - 1) < 1e-4 and abs(c1 @ c2) < 1e-4
    assert "grasp_poses" in info and info["target_mask"].any()


def test_the_tcp_projects_where_the_rendered_camera_sees_it(env):
    """`base_frame_to_pixels` (training's projection, no simulator) is the base camera's own
    (`get_params`), and the TCP it finds is on or beside the rendered robot."""
    obs, _ = env.reset(seed=3)
    u = env.unwrapped
    size = _cam(obs)["rgb"].shape[1]
    tcp_in_base = obs["extra"]["proprio"][:, u.PROPRIO_TCP_XYZ].double().numpy()  # the slice DemoData reads
    got = type(u).base_frame_to_pixels(tcp_in_base, size)
    params = u.scene.sensors["base_camera"].get_params()
    K, E = params["intrinsic_cv"][0].double().numpy(), params["extrinsic_cv"][0].double().numpy()
    world = u.agent.tcp.pose.p[0].double().numpy()
    uvw = K @ (E[:, :3] @ world + E[:, 3])
    np.testing.assert_allclose(got[0], uvw[:2] / uvw[2], atol=0.05)
    seg = _cam(obs)["segmentation"][0, ..., 0]
    ys, xs = torch.nonzero(torch.isin(seg, u.robot_seg_ids.to(seg.dtype)), as_tuple=True)
    dist = ((xs + 0.5 - got[0, 0]) ** 2 + (ys + 0.5 - got[0, 1]) ** 2).sqrt()
    assert (dist <= TOOL_RADIUS * size).sum() >= 20  # the gripper around it: the tool mask's pixels


def test_same_seed_same_first_frame_and_different_seed_differs(env):
    a = _cam(env.reset(seed=21)[0])["rgb"].clone()
    env.reset(seed=22)
    b = _cam(env.reset(seed=21)[0])["rgb"]
    assert torch.equal(a, b)
    c = _cam(env.reset(seed=23)[0])["rgb"]
    assert not torch.equal(a, c)


def test_ur5_task_randomises_targets_clutter_and_start():
    e = make_env("ur5", obs_mode="state_dict")
    try:
        counts, clutter, starts = set(), set(), []
        for seed in range(12):
            _, info = e.reset(seed=seed)
            u = e.unwrapped
            counts.add(u.num_targets)
            clutter.add(sum(int(o.pose.p[0, 2] > -1) for o in u.clutter))
            starts.append(u.agent.tcp.pose.p[0].numpy().copy())
            goals, mask = u.grasp_poses()
            g = goals[0, mask[0], :2].numpy()
            assert np.all(np.abs(g[:, 0] - u.workspace_center[0]) <= u.workspace_size[0] / 2 + 1e-6)
            assert np.all(np.abs(g[:, 1] - u.workspace_center[1]) <= u.workspace_size[1] / 2 + 1e-6)
        assert counts <= {1, 2, 3} and len(counts) >= 2
        assert clutter <= set(range(6)) and len(clutter) >= 3
        starts = np.stack(starts)
        lo = np.asarray(u.start_center) - np.asarray(u.start_size) / 2 - 0.01
        hi = np.asarray(u.start_center) + np.asarray(u.start_size) / 2 + 0.01
        assert np.all((starts >= lo) & (starts <= hi)), "TCP start outside its cuboid (IK failure?)"
        assert starts.std(0).min() > 0.02
    finally:
        e.close()


def _yaw_quat(yaw_deg, down=True):
    y = np.deg2rad(yaw_deg)
    qz = np.array([np.cos(y / 2), 0, 0, np.sin(y / 2)])
    if not down:
        return qz
    # qz * Rx(pi)
    w, x, yy, z = qz
    return np.array([-x, w, z, -yy])


def _check(tcp_xyz, tcp_yaw, goals):
    gp = torch.tensor([[g[0] for g in goals]], dtype=torch.float32)
    gq = torch.tensor(np.array([[_yaw_quat(g[1]) for g in goals]]), dtype=torch.float32)
    tp = torch.tensor([tcp_xyz], dtype=torch.float32)
    tq = torch.tensor(np.array([_yaw_quat(tcp_yaw)]), dtype=torch.float32)
    return {k: v[0].item() for k, v in reach_success(tp, tq, gp, gq).items()}


def test_success_logic_on_constructed_poses():
    g = [((0.0, 0.0, 0.1), 30.0)]
    assert _check((0.0, 0.0, 0.1), 30.0, g)["success"]
    assert _check((0.014, -0.014, 0.114), 30.0, g)["success"]  # inside the 3 cm cube
    assert not _check((0.016, 0.0, 0.1), 30.0, g)["success"]  # just outside in x
    assert not _check((0.0, 0.0, 0.1 - 0.016), 30.0, g)["success"]  # just outside in z
    assert _check((0.0, 0.0, 0.1), 30.0 + 9.0, g)["success"]
    r = _check((0.0, 0.0, 0.1), 30.0 + 11.0, g)
    assert not r["success"] and r["position_success"]
    assert r["yaw_error_deg"] == pytest.approx(11.0, abs=1e-3)
    assert _check((0.0, 0.0, 0.1), 30.0 + 179.0, g)["success"]  # the can is 180-deg symmetric
    assert _check((0.0, 0.0, 0.1), 30.0 - 171.0, g)["yaw_error_deg"] == pytest.approx(9.0, abs=1e-3)
    # multi-instance: reaching any one target counts; errors refer to the nearest
    two = [((0.3, 0.0, 0.1), 0.0), ((0.0, 0.2, 0.1), 90.0)]
    r = _check((0.005, 0.2, 0.1), 95.0, two)
    assert r["success"] and r["nearest_target"] == 1
    assert r["translation_error"] == pytest.approx(0.005, abs=1e-6)
    assert SUCCESS_YAW_DEG == 10.0


def test_reaching_a_grasp_pose_in_the_env_succeeds(env):
    """Drive the TCP onto a target's grasp pose with a proportional twist law: success."""
    env.reset(seed=5)
    u = env.unwrapped
    from mani_skill.utils.geometry.rotation_conversions import (
        quaternion_invert, quaternion_multiply, quaternion_to_axis_angle, standardize_quaternion)
    from mani_skill.utils.structs import Pose

    for _ in range(70):
        goals, mask = u.grasp_poses()
        g = goals[0, 0]
        tcp = u.agent.tcp.pose
        base_inv = u.agent.robot.pose.inv()
        gb, tb = base_inv * Pose.create(g[None]), base_inv * tcp
        v = 3.0 * (gb.p - tb.p)[0]
        # the goal is 180-degree symmetric: turn to whichever of the two yaws is closer
        rel = standardize_quaternion(quaternion_multiply(gb.q, quaternion_invert(tb.q)))[0]
        aa = quaternion_to_axis_angle(rel[None])[0]
        if aa[2] > np.pi / 2:
            aa[2] -= np.pi
        elif aa[2] < -np.pi / 2:
            aa[2] += np.pi
        w = 3.0 * aa
        _, _, _, _, info = env.step(torch.cat([v, w]).numpy().astype(np.float32))
    assert info["success"].item(), (info["translation_error"], info["yaw_error_deg"])


@pytest.mark.parametrize("shift", [0.1, -0.25, 0.35])
def test_shift_rolls_rgb_and_segmentation_exactly(shift):
    base = make_env("ur5")
    shifted = make_env("ur5", shift=shift)
    try:
        a = _cam(base.reset(seed=3)[0])
        b = _cam(shifted.reset(seed=3)[0])
        px = int(round(shift * 128))
        assert torch.equal(torch.roll(a["rgb"], px, dims=2), b["rgb"])
        assert torch.equal(torch.roll(a["segmentation"], px, dims=2), b["segmentation"])
    finally:
        base.close()
        shifted.close()


def test_roll_image_wraps_pixels():
    x = torch.arange(10).view(1, 1, 10, 1)
    assert roll_image(x, 0.2)[0, 0, :, 0].tolist() == [8, 9, 0, 1, 2, 3, 4, 5, 6, 7]
    assert roll_image(x, -0.1)[0, 0, :, 0].tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9, 0]


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(distractor="cat"), "none, self, franka, plant"),
        (dict(distractor_loc="up"), "back_left, back_right, side, front"),
        (dict(shift=2), "-0.5 ... 0.5"),
    ],
)
def test_bad_kwargs_raise_value_error_naming_allowed_values(kwargs, needle):
    with pytest.raises(ValueError, match=needle.replace(".", r"\.")):
        make_env("ur5", **kwargs)
