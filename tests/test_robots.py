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


def _render_parts(path: Path) -> list:
    import sapien.render

    return list(sapien.render.RenderShapeTriangleMesh(str(path)).parts)


def _colours(parts) -> np.ndarray:
    return np.array(sorted(tuple(float(c) for c in p.material.base_color) for p in parts))


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_visual_meshes_are_simplified_with_their_colours_and_the_collision_meshes_kept(robot, tmp_path, monkeypatch):
    """The robots render from decimated copies (a UR5 frame: ~25 -> ~7 ms on lavapipe); each
    keeps its parts' colours, and what physics and the planner use is the original geometry."""
    from rcp_maniskill.robots.panda_assets import ensure_panda_assets, panda_source_urdf

    monkeypatch.setenv("RCP_CACHE_DIR", str(tmp_path))
    urdf = ensure_ur5_assets() if robot == "ur5" else ensure_panda_assets()
    text = urdf.read_text()
    visuals = re.findall(r'<visual>.*?<mesh filename="([^"]+)"', text, flags=re.S)
    assert visuals and all(re.fullmatch(r"meshes/visual-[0-9a-f]{16}/\w+\.glb", v) for v in visuals)
    if robot == "ur5":
        originals = {v: example_robot_data_dir() / "meshes" / "ur5" / "visual" / Path(v).with_suffix(".dae").name
                     for v in visuals}
        source_text = (example_robot_data_dir() / "urdf" / "ur5_robot.urdf").read_text()
    else:
        folder = panda_source_urdf().parent / "franka_description" / "meshes" / "visual"
        originals = {v: folder / Path(v).name for v in visuals}
        source_text = panda_source_urdf().read_text()
    before = after = 0
    for v, original in originals.items():
        simple, full = _render_parts(urdf.parent / v), _render_parts(original)
        a, b = _colours(simple), _colours(full)
        gap = np.abs(a[:, None] - b[None]).max(-1)  # glTF stores 8-bit colour factors; parts of one colour may merge
        assert gap.min(0).max() <= 1 / 255 and gap.min(1).max() <= 1 / 255, v
        before += sum(len(p.triangles) for p in full)
        after += sum(len(p.triangles) for p in simple)
    assert after < 0.4 * before, (after, before)
    collision = re.findall(r'<collision>.*?<mesh filename="([^"]+)"', text, flags=re.S)
    assert collision and all((urdf.parent / c).resolve().exists() for c in collision)
    assert [Path(c).name for c in collision] == [Path(c).name for c in re.findall(
        r'<collision>.*?<mesh filename="([^"]+)"', source_text, flags=re.S)]


def test_demos_record_the_robots_look():
    from rcp_maniskill.config.collect import CollectConfig
    from rcp_maniskill.robots.simplify import VISUALS

    assert CollectConfig().to_dict()["robot_meshes"] == VISUALS
    with pytest.raises(ValueError, match="robot_meshes 'original': this version renders the robots as"):
        CollectConfig(robot_meshes="original")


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
