"""The placement rule: where a distractor may stand, checked from segmentation alone (no policy).

Over the expert's trajectories on the validation scenes (`evaluate.scene_seed(VALIDATION_SCENES, i)`),
with the distractor moving as it does in evaluation (its motion comes from the same episode seed),
a placement at one of the paper's locations meets the rule when

* every target can is >= 90 % visible in every frame (`TARGET_VISIBLE`; visible pixels with the
  distractor / without it, the same state rendered twice);
* at `side` and `front`, the own tool is >= 95 % visible in >= 95 % of the frames;
* at `back_left`, the distractor's silhouette overlaps the own robot partly: in at least half of
  the frames, and less than half of the robot on average;
* its base stands outside the workspace rectangle.

The extra locations (`occluding`) are measured and reported, not judged: they are the stress test.
How often the camera shows the distractor at all (`distractor_seen_frames`) is reported beside the
rule: a spot the camera barely sees tests little, and the table says so.

`measure_layout` rolls the expert out once per scene and measures every placement of a kind on each
frame (the distractor has no collision shapes, so it is moved to each placement in turn and the
frame re-rendered: `visibility.frame_visibility`); `per_scene` sums a placement's frames per scene and
`judge` turns those into the rule's numbers and verdict. `experiments/placement_check.py` runs it over the committed layout
(results/<task>/placement.md) or over candidates; `tests/test_placement_rule.py` checks the layout.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from rcp_maniskill.config.choices import EXTRA_LOCATIONS, VALIDATION_SCENES
from rcp_maniskill.scene.distractors import Placement
from rcp_maniskill.scene.visibility import (
    TARGET_VISIBLE,
    TOOL_FRAMES,
    TOOL_VISIBLE,
    base_in_workspace,
    frame_visibility,
    workspace_distance,
)

#: A frame shows the distractor when it fills at least this share of the image (reported only).
SEEN_SHARE = 0.005
#: `back_left`'s "partial visual overlap": overlap in at least this share of the frames ...
OVERLAP_FRAMES = 0.5
#: ... and on average less than this share of the own robot's pixels.
OVERLAP_MAX_MEAN = 0.5


def measure_layout(task: str, kind: str, placements: dict[str, Placement], scenes: int,
                   eval_seed: int = VALIDATION_SCENES, every: int = 1, max_steps: int = 60,
                   image_size: int = 128, log: Callable[[str], None] | None = None) -> dict[str, list[dict]]:
    """`{label: [frame records]}`: every `every`-th frame (and the converged one) of the expert's
    rollout on scenes `scene_seed(eval_seed, i)`, i < `scenes`, with `kind` moved to each placement."""
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import PAPER_LOCATIONS, check_task
    from rcp_maniskill.demos.expert import PlanningError, ReachExpert
    from rcp_maniskill.evaluate import scene_seed

    env = gym.make(check_task(task), distractor=kind, distractor_loc=PAPER_LOCATIONS[0], image_size=image_size)
    expert = ReachExpert(env)
    frames: dict[str, list[dict]] = {label: [] for label in placements}

    def record(i: int, step: int) -> None:
        for label, fv in frame_visibility(env, placements).items():
            frames[label].append(dict(scene=i, step=step, **fv.to_dict()))

    t0 = time.time()
    try:
        for i in range(scenes):
            _, info = env.reset(seed=scene_seed(eval_seed, i))
            try:
                expert.plan(info)
                planned = True
            except PlanningError:
                planned = False  # the robot stays still; its frames still count
            for step in range(max_steps + 1):
                if step % every == 0:
                    record(i, step)
                if step == max_steps:
                    break
                env.step(expert.act() if planned else np.zeros(6, dtype=np.float32))
                if planned and expert.converged():
                    record(i, step + 1)  # the converged frame always counts
                    break
            if log:
                log(f"  {task}/{kind}: scene {i + 1}/{scenes} ({time.time() - t0:.0f} s)")
    finally:
        env.close()
    return frames


def per_scene(frames: list[dict]) -> list[dict]:
    """One placement's frame records -> one summary per scene (counts and sums, what `judge` needs):
    small enough to commit beside the table, and the unit a test recomputes."""
    out = []
    for scene in sorted({f["scene"] for f in frames}):
        fs = [f for f in frames if f["scene"] == scene]
        tv = [min(f["target_visible"], default=1.0) for f in fs]
        out.append(dict(
            scene=scene, frames=len(fs), targets_ok=sum(v >= TARGET_VISIBLE for v in tv), min_target=round(min(tv), 6),
            tool_ok=sum(f["tool_visible"] >= TOOL_VISIBLE for f in fs),
            covered_sum=round(sum(f["robot_covered"] for f in fs), 6),
            overlap_sum=round(sum(f["robot_overlap"] for f in fs), 6),
            overlap_frames=sum(f["robot_overlap"] > 0 for f in fs),
            share_sum=round(sum(f["distractor_share"] for f in fs), 6),
            seen_frames=sum(f["distractor_share"] >= SEEN_SHARE for f in fs)))
    return out


def judge(task_cls, loc: str, place: Placement, scenes: list[dict]) -> dict:
    """The rule's numbers for one placement (its `per_scene` summaries), the checks that apply at
    `loc`, and the verdict (`meets_rule`; None at an extra location: measured, not judged)."""
    n = sum(s["frames"] for s in scenes)

    def share(key: str) -> float:
        return float(sum(s[key] for s in scenes) / n)

    out = dict(
        loc=loc, placement=dict(x=place.x, y=place.y, yaw=round(place.yaw, 4)), scenes=len(scenes), frames=n,
        targets_visible_frames=share("targets_ok"), min_target_visible=float(min(s["min_target"] for s in scenes)),
        scenes_with_hidden_target=sum(s["targets_ok"] < s["frames"] for s in scenes),
        tool_visible_frames=share("tool_ok"), robot_covered_mean=share("covered_sum"),
        robot_overlap_mean=share("overlap_sum"), overlap_frames=share("overlap_frames"),
        distractor_share_mean=share("share_sum"), distractor_seen_frames=share("seen_frames"),
        base_in_workspace=base_in_workspace(task_cls, place),
        workspace_distance_m=round(workspace_distance(task_cls, place), 3),
    )
    checks = dict(targets=out["targets_visible_frames"] == 1.0, base_outside=not out["base_in_workspace"])
    if loc in ("side", "front"):
        checks["tool"] = out["tool_visible_frames"] >= TOOL_FRAMES
    if loc == "back_left":
        checks["partial_overlap"] = out["overlap_frames"] >= OVERLAP_FRAMES and out["robot_overlap_mean"] < OVERLAP_MAX_MEAN
    out["checks"] = checks
    out["meets_rule"] = None if loc in EXTRA_LOCATIONS else all(checks.values())
    return out


def verdict(row: dict) -> str:
    if row["meets_rule"] is None:
        return "not judged (extra location)"
    return "meets" if row["meets_rule"] else "fails: " + ", ".join(k for k, v in row["checks"].items() if not v)


def rule_table(rows: dict[str, dict]) -> str:
    """Markdown table of `{"<kind>|<label>": judge(...)}`."""
    head = ("| kind | placement | x, y, yaw | scenes / frames | targets >= 90 % | min target | tool >= 95 % "
            "| robot covered | overlap mean (frames > 0) | distractor px mean (frames seen) | base outside ws | rule |")
    lines = [head, "|" + "---|" * 12]
    for key, r in rows.items():
        kind, label = key.split("|")
        p = r["placement"]
        lines.append(
            f"| {kind} | {label} | {p['x']:.3g}, {p['y']:.3g}, {p['yaw']:.2f} | {r['scenes']} / {r['frames']} "
            f"| {100 * r['targets_visible_frames']:.1f} % | {100 * r['min_target_visible']:.0f} % "
            f"| {100 * r['tool_visible_frames']:.1f} % | {100 * r['robot_covered_mean']:.1f} % "
            f"| {100 * r['robot_overlap_mean']:.1f} % ({100 * r['overlap_frames']:.0f} %) "
            f"| {100 * r['distractor_share_mean']:.1f} % ({100 * r['distractor_seen_frames']:.0f} %) "
            f"| {'no' if r['base_in_workspace'] else 'yes'} ({r['workspace_distance_m']:+.2f} m) | {verdict(r)} |")
    return "\n".join(lines)
