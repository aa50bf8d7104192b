"""The committed distractor layout: the paper's robot-centric words, and the placement rule's check
(`scene/placement_rule.py`) committed beside it, before any policy ran there."""

import json
from pathlib import Path

import pytest

from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, EXTRA_LOCATIONS, PAPER_LOCATIONS, SPAWNED_KINDS
from rcp_maniskill.scene.distractors import Placement, check_layout
from rcp_maniskill.scene.placement_rule import judge
from rcp_maniskill.scene.visibility import base_in_workspace

ROOT = Path(__file__).resolve().parents[1]
TASK_NAMES = ("ur5", "panda")


def _cls(task):
    from rcp_maniskill.tasks import RcpReachPandaEnv, RcpReachUR5Env

    return {"ur5": RcpReachUR5Env, "panda": RcpReachPandaEnv}[task]


def _committed(task) -> dict:
    return json.loads((ROOT / "results" / task / "placement.json").read_text())


@pytest.mark.parametrize("task", TASK_NAMES)
def test_layout_places_every_kind_where_the_paper_says(task):
    """Robot faces +x, its left is +y (away from the camera): `back_left` behind the base to its
    left, `side` alongside the base, `front` across the workspace, `back_right` behind the workspace,
    `occluding` on the camera's side; no base inside the workspace."""
    cls = _cls(task)
    layout = check_layout(cls.distractor_layout, cls.__name__)
    bx, by = cls.robot_base[:2]
    cx, cy = cls.workspace_center
    hx, hy = cls.workspace_size[0] / 2, cls.workspace_size[1] / 2
    for kind in SPAWNED_KINDS:
        at = layout[kind]
        assert set(at) == set(DISTRACTOR_LOCATIONS)
        assert not any(base_in_workspace(cls, p) for p in at.values()), kind
        assert at["back_left"].x < bx and at["back_left"].y > by
        assert abs(at["side"].x - bx) < 0.05 and at["side"].y > by
        assert at["front"].x > cx + hx and abs(at["front"].y - by) <= 0.1
        assert at["back_right"].y > cy + hy and at["back_right"].x > bx
        assert at["occluding"].y < cy - hy
    with pytest.raises(ValueError, match="places no plant at occluding"):
        check_layout({k: dict(layout[k]) if k != "plant" else {loc: Placement(0, 0, 0) for loc in PAPER_LOCATIONS}
                      for k in SPAWNED_KINDS}, "X")


@pytest.mark.parametrize("task", TASK_NAMES)
def test_the_committed_check_is_of_this_layout_and_it_meets_the_rule(task):
    """results/<task>/placement.json measured today's layout, every frame of the 50 validation
    scenes; every paper location meets the rule (re-judged here from the per-scene sums) and the
    camera-side `occluding` hides targets, as a stress test should."""
    cls, rec = _cls(task), _committed(task)
    assert rec["episodes"] == 50 and rec["every"] == 1 and rec["eval_seed"] == 0
    for kind in SPAWNED_KINDS:
        for loc in DISTRACTOR_LOCATIONS:
            key = f"{kind}|layout:{loc}"
            place = cls.distractor_layout[kind][loc]
            row = judge(cls, loc, place, rec["scenes"][key])
            assert row["placement"] == dict(x=place.x, y=place.y, yaw=round(place.yaw, 4)), key
            assert row == {**rec["rows"][key], "checks": row["checks"]} and row["checks"] == rec["rows"][key]["checks"]
            assert row["scenes"] == 50
            if loc in EXTRA_LOCATIONS:
                assert row["meets_rule"] is None and row["targets_visible_frames"] < 0.9, key
            else:
                assert row["meets_rule"], (key, row["checks"])


@pytest.mark.slow
@pytest.mark.parametrize("task,kind", [("ur5", "franka"), ("panda", "self")])
def test_the_committed_check_reproduces(task, kind):
    """The first validation scene measured again, one kind at every location (the UR5's Franka has
    the rule's thinnest margins): the same per-scene sums as the committed check (the check is a
    function of the layout and the scene seed)."""
    from rcp_maniskill.scene.placement_rule import measure_layout, per_scene

    cls, rec = _cls(task), _committed(task)
    places = {f"layout:{loc}": p for loc, p in cls.distractor_layout[kind].items()}
    frames = measure_layout(task, kind, places, scenes=1, eval_seed=rec["eval_seed"], every=rec["every"],
                            max_steps=rec["max_steps"], image_size=rec["image_size"])
    for label, fs in frames.items():
        again, committed = per_scene(fs)[0], rec["scenes"][f"{kind}|{label}"][0]
        assert again.keys() == committed.keys()
        for k, v in committed.items():
            assert again[k] == pytest.approx(v, abs=1e-5), (kind, label, k)
