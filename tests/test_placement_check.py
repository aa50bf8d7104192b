"""`scene.visibility` and `experiments/placement_check.py`: what a distractor hides, from segmentation
(the committed layout against the rule: `test_placement_rule.py`)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from rcp_maniskill.scene.distractors import Placement
from rcp_maniskill.scene.visibility import base_in_workspace, box_in_frame, measure, workspace_distance

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("placement_check", ROOT / "experiments" / "placement_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_measure_counts_the_pixels_the_distractor_covers():
    """A can (id 1) half covered by the distractor (id 9), the robot (id 2) a quarter covered, the
    tool (robot pixels near the TCP) untouched; the silhouette (robot hidden) overlaps more."""
    clean = torch.zeros(32, 32, dtype=torch.int32)
    clean[0:4, 0:8] = 1  # can: 32 px
    clean[16:32, 0:16] = 2  # robot: 256 px
    seg = clean.clone()
    seg[0:4, 4:8] = 9  # half the can
    seg[16:20, 0:16] = 9  # the robot's top quarter
    alone = torch.zeros_like(clean)
    alone[0:4, 4:8] = 9
    alone[16:24, 0:16] = 9  # in front of the top quarter, behind the next one
    fv = measure(seg, clean, alone, [torch.tensor([1])], torch.tensor([2]), torch.tensor([9]),
                 tcp_px=np.array([8.0, 30.0]))
    assert fv.target_visible == [0.5] and fv.target_pixels == [32]
    assert fv.robot_covered == pytest.approx(0.25) and fv.robot_overlap == pytest.approx(0.5)
    assert fv.tool_visible == 1.0 and fv.tool_pixels > 0
    assert fv.distractor_share == pytest.approx((16 + 64) / 1024)
    # nothing covered: everything fully visible (an empty mask counts as visible)
    fv = measure(clean, clean, None, [torch.tensor([1]), torch.tensor([5])], torch.tensor([2]), torch.tensor([9]),
                 tcp_px=np.array([8.0, 30.0]))
    assert fv.target_visible == [1.0, 1.0] and fv.robot_covered == 0.0 and fv.robot_overlap == 0.0


def test_workspace_geometry():
    from rcp_maniskill.tasks import RcpReachPandaEnv, RcpReachUR5Env

    for cls in (RcpReachUR5Env, RcpReachPandaEnv):
        assert base_in_workspace(cls, Placement(*cls.workspace_center, 0.0))
        assert workspace_distance(cls, Placement(cls.workspace_center[0], 2.0, 0.0)) == pytest.approx(
            2.0 - cls.workspace_size[1] / 2)
    # the projected box: the workspace centre is in the frame, a spot far behind the camera is not
    assert box_in_frame(RcpReachUR5Env, Placement(0.0, 0.0, 0.0), (0.1, 0.1), 0.2) > 0.01
    assert box_in_frame(RcpReachUR5Env, Placement(-0.85, -0.35, 0.0), (0.17, 0.17), 0.8) == 0.0


def test_the_script_measures_the_layout_and_the_candidates():
    from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, PAPER_LOCATIONS
    from rcp_maniskill.tasks import RcpReachUR5Env

    pc = _script()
    for task in ("ur5", "panda"):
        for grp in ("robot", "plant"):
            assert set(pc.CANDIDATES[task][grp]) == set(PAPER_LOCATIONS)
    labels = pc.placement_set("ur5", RcpReachUR5Env, "plant", ["layout"])
    assert {loc for loc, _ in labels.values()} == set(DISTRACTOR_LOCATIONS)
    assert labels["layout:front"][1] == RcpReachUR5Env.distractor_layout["plant"]["front"]
    assert len(pc.placement_set("ur5", RcpReachUR5Env, "plant", ["layout", "search"])) > len(labels)


@pytest.mark.slow
def test_visibility_on_a_real_frame():
    """One UR5 scene with the plant: moved far away it hides nothing; held before the lens it hides
    the cans and the tool; moved to a spot with `place_distractor` it renders as an env built there."""
    import gymnasium as gym
    import sapien
    from mani_skill.utils.structs import Pose

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import check_task
    from rcp_maniskill.evaluate import scene_seed
    from rcp_maniskill.scene.visibility import frame_visibility, place_distractor, segmentation

    env = gym.make(check_task("ur5"), distractor="plant", distractor_loc="side", image_size=64)
    env.reset(seed=scene_seed(0, 0))
    u = env.unwrapped
    far = frame_visibility(env, {"far": Placement(20.0, 20.0, 0.0)}, silhouette=True)["far"]
    assert far.target_visible == [1.0] * u.num_targets and min(far.target_pixels) > 0
    assert far.tool_visible == 1.0 and far.tool_pixels > 0
    assert far.robot_covered == 0.0 and far.robot_overlap == 0.0 and far.distractor_share == 0.0

    # the plant's crown (a 7 cm sphere 0.74 m above its base) 12 cm before the lens
    eye, target = np.array(u.camera_eye), np.array(u.camera_target)
    spot = eye + 0.12 * (target - eye) / np.linalg.norm(target - eye) - np.array([0.0, 0.0, 0.74])
    u._distractor_actor.set_pose(Pose.create(sapien.Pose(p=spot.tolist())))
    lens = frame_visibility(env)
    assert lens.distractor_share > 0.9
    assert lens.min_target_visible < 0.1 and lens.tool_visible < 0.1 and lens.robot_covered > 0.9

    # moved to back_left == built at back_left (same scene, first frame)
    place_distractor(env, u.distractor_layout["plant"]["back_left"])
    moved = segmentation(env)
    env2 = gym.make(check_task("ur5"), distractor="plant", distractor_loc="back_left", image_size=64)
    env2.reset(seed=scene_seed(0, 0))
    assert torch.equal(moved, segmentation(env2))
    env.close()
    env2.close()
