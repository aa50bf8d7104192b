"""Robots: the resolved UR5 URDF and the pd_ee_twist controller on both robots."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import make_env
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

from rcp_maniskill.robots.controllers import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED
from rcp_maniskill.robots.ur5_assets import ensure_ur5_assets, example_robot_data_dir


def test_ur5_urdf_is_resolved_into_the_cache_with_relative_meshes(tmp_path, monkeypatch):
    monkeypatch.setenv("RCP_CACHE_DIR", str(tmp_path))
    urdf = ensure_ur5_assets()
    assert urdf.parent == tmp_path / "ur5"
    assert "site-packages" not in str(urdf)
    text = urdf.read_text()
    assert "package://" not in text
    meshes = re.findall(r'<mesh filename="([^"]+)"', text)
    assert meshes and all(not Path(m).is_absolute() for m in meshes)
    assert all((urdf.parent / m).exists() for m in meshes)
    assert '<link name="rcp_tcp">' in text and 'name="world"' not in text
    srdf = (urdf.parent / "rcp_ur5.srdf").read_text()
    assert srdf.count("<disable_collisions") == srdf.count('reason="')
    # nothing was written into the wheel's folder
    assert not list(example_robot_data_dir().rglob("rcp_ur5*"))
    # idempotent: a second call does not rewrite
    mtime = urdf.stat().st_mtime_ns
    assert ensure_ur5_assets() == urdf and urdf.stat().st_mtime_ns == mtime


@pytest.fixture(scope="module", params=["ur5", "panda"])
def state_env(request):
    env = make_env(request.param, obs_mode="state_dict")
    yield request.param, env
    env.close()


def _tcp(env):
    return env.unwrapped.agent.tcp.pose


def test_twist_action_space_is_bounded_6d(state_env):
    _, env = state_env
    space = env.action_space
    assert space.shape == (6,)
    np.testing.assert_allclose(space.high, [MAX_LINEAR_SPEED] * 3 + [MAX_ANGULAR_SPEED] * 3)
    np.testing.assert_allclose(space.low, -space.high)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_twist_moves_tcp_5cm_per_second(state_env, axis):
    _, env = state_env
    env.reset(seed=3)
    u = env.unwrapped
    act = np.zeros(6, np.float32)
    act[axis] = 0.05
    base_R = quaternion_to_matrix(u.agent.robot.pose.q)[0]
    p0 = _tcp(env).p[0].clone()
    for _ in range(u.control_freq):  # 1 s
        env.step(act)
    moved = base_R.T @ (_tcp(env).p[0] - p0)  # displacement in the robot base frame
    assert moved[axis].item() == pytest.approx(0.05, rel=0.15)
    off_axis = torch.cat([moved[:axis], moved[axis + 1 :]]).abs().max().item()
    assert off_axis < 0.005


def test_zero_twist_holds_pose(state_env):
    _, env = state_env
    env.reset(seed=4)
    zero = np.zeros(6, np.float32)
    for _ in range(5):
        env.step(zero)
    p0 = _tcp(env).p[0].clone()
    for _ in range(2 * env.unwrapped.control_freq):  # 2 s
        env.step(zero)
    assert torch.linalg.norm(_tcp(env).p[0] - p0).item() < 0.002


def test_positive_wz_turns_tool_counterclockwise_about_base_z(state_env):
    _, env = state_env
    env.reset(seed=5)
    R0 = quaternion_to_matrix(_tcp(env).q)[0]
    act = np.array([0, 0, 0, 0, 0, 0.5], np.float32)
    for _ in range(env.unwrapped.control_freq):
        env.step(act)
    R1 = quaternion_to_matrix(_tcp(env).q)[0]
    dR = R1 @ R0.T
    yaw = np.degrees(np.arctan2(dR[1, 0].item(), dR[0, 0].item()))
    assert yaw == pytest.approx(np.degrees(0.5), rel=0.15)


def test_twist_is_clipped_to_its_bounds(state_env):
    _, env = state_env
    env.reset(seed=6)
    p0 = _tcp(env).p[0].clone()
    for _ in range(10):  # 0.5 s at 10x the bound
        env.step(np.array([10 * MAX_LINEAR_SPEED, 0, 0, 0, 0, 0], np.float32))
    assert torch.linalg.norm(_tcp(env).p[0] - p0).item() < MAX_LINEAR_SPEED * 0.5 * 1.2
