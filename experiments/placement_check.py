"""Does a distractor layout meet the placement rule? From the segmentation alone, no policy.

    python experiments/placement_check.py --task ur5 [--kinds self franka plant] [--episodes 50]
        [--set layout search] [--every 1] [--write-results] [--prune]

The rule and the measuring are `rcp_maniskill/scene/placement_rule.py`. `--set layout` measures the
task's committed `distractor_layout` (the four paper locations are judged, `occluding` is
reported); `--write-results` then writes `results/<task>/placement.md` and `placement.json`.
`--set search` measures the candidates below, the spots tried before the layout was chosen (their
numbers: results/NOTES.md, 2026-12-21). `--prune` only projects each placement's bounding box
through the camera (no simulator).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rcp_maniskill.scene.distractors import Placement

PI = float(np.pi)
ROBOT_KINDS = ("self", "franka")

#: Robot-centric candidates per task: location -> {label: Placement}, one dict for the distractor
#: robots and one for the plant. The robot faces +x (the workspace); its left is +y, which is also
#: the side away from the camera (the camera stands at the robot's front right, -y).
#: `front`: across the workspace, facing the robot; `side`: alongside the robot's base (the side the
#: camera sees); `back_left`: behind the base towards its left, where the camera sees it behind the
#: robot's upper arm; `back_right`: behind the workspace, on the right of the image (the robot's own
#: back-right is behind the camera: `rc_back_right` shows that nothing of a distractor there is seen).
CANDIDATES: dict[str, dict[str, dict[str, dict[str, Placement]]]] = {
    "ur5": {
        "robot": {
            "front": {"f0": Placement(0.50, 0.00, PI), "f1": Placement(0.45, 0.05, PI), "f2": Placement(0.55, 0.10, PI),
                      "f3": Placement(0.40, 0.10, PI), "f4": Placement(0.40, 0.20, PI),
                      "f5": Placement(0.70, 0.00, PI), "f6": Placement(0.65, 0.15, PI), "f7": Placement(0.75, 0.10, PI),
                      "f8": Placement(0.85, 0.10, PI), "f9": Placement(0.95, 0.10, PI)},
            "side": {"s0": Placement(-0.50, 0.50, 0.0), "s1": Placement(-0.40, 0.55, 0.0), "s2": Placement(-0.55, 0.60, 0.0)},
            "back_left": {"bl0": Placement(-0.80, 0.30, 0.0), "bl1": Placement(-0.75, 0.45, -0.3), "bl2": Placement(-0.90, 0.20, 0.0),
                          "bl3": Placement(-0.65, 0.50, -0.3)},
            "back_right": {"br0": Placement(0.05, 0.65, -PI / 2), "br1": Placement(0.25, 0.60, -2.2),
                           "br2": Placement(0.05, 0.80, -PI / 2), "br3": Placement(0.25, 0.75, -2.2),
                           "rc_back_right": Placement(-0.85, -0.35, 0.0)},
        },
        "plant": {
            "front": {"f0": Placement(0.33, 0.00, 0.0), "f1": Placement(0.38, 0.05, 0.0), "f2": Placement(0.30, 0.10, 0.0)},
            "side": {"s0": Placement(-0.50, 0.42, 0.0), "s1": Placement(-0.40, 0.45, 0.0), "s2": Placement(-0.55, 0.55, 0.0)},
            "back_left": {"bl0": Placement(-0.75, 0.30, 0.0), "bl1": Placement(-0.70, 0.45, 0.0), "bl2": Placement(-0.85, 0.25, 0.0),
                          "bl3": Placement(-0.65, 0.45, 0.0)},
            "back_right": {"br0": Placement(0.05, 0.55, 0.0), "br1": Placement(0.20, 0.50, 0.0),
                           "rc_back_right": Placement(-0.85, -0.35, 0.0)},
        },
    },
    "panda": {
        "robot": {
            "front": {"f0": Placement(0.50, 0.00, PI), "f1": Placement(0.45, 0.05, PI), "f2": Placement(0.55, 0.05, PI),
                      "f3": Placement(0.60, 0.05, PI), "f4": Placement(0.55, 0.15, PI),
                      "f5": Placement(0.70, 0.00, PI), "f6": Placement(0.65, 0.10, PI), "f7": Placement(0.75, 0.05, PI)},
            "side": {"s0": Placement(-0.615, 0.50, 0.0), "s1": Placement(-0.50, 0.50, 0.0), "s2": Placement(-0.65, 0.60, 0.0)},
            "back_left": {"bl0": Placement(-0.95, 0.30, 0.0), "bl1": Placement(-0.90, 0.45, -0.3), "bl2": Placement(-1.00, 0.20, 0.0)},
            "back_right": {"br0": Placement(0.05, 0.60, -PI / 2), "br1": Placement(0.30, 0.65, -2.2),
                           "rc_back_right": Placement(-0.95, -0.35, 0.0)},
        },
        "plant": {
            "front": {"f0": Placement(0.30, 0.00, 0.0), "f1": Placement(0.35, 0.05, 0.0), "f2": Placement(0.28, 0.08, 0.0)},
            "side": {"s0": Placement(-0.615, 0.40, 0.0), "s1": Placement(-0.50, 0.42, 0.0), "s2": Placement(-0.65, 0.50, 0.0)},
            "back_left": {"bl0": Placement(-0.90, 0.30, 0.0), "bl1": Placement(-0.85, 0.45, 0.0), "bl2": Placement(-1.00, 0.25, 0.0)},
            "back_right": {"br0": Placement(0.05, 0.45, 0.0), "br1": Placement(0.15, 0.45, 0.0),
                           "rc_back_right": Placement(-0.95, -0.35, 0.0)},
        },
    },
}


def group(kind: str) -> str:
    return "robot" if kind in ROBOT_KINDS else "plant"


def placement_set(task: str, task_cls, kind: str, sets: list[str]) -> dict[str, tuple[str, Placement]]:
    """`{label: (location, Placement)}` of the placements to check for `kind`."""
    out = {}
    if "layout" in sets:
        for loc, place in task_cls.distractor_layout[kind].items():
            out[f"layout:{loc}"] = (loc, place)
    if "search" in sets:
        for loc, named in CANDIDATES[task][group(kind)].items():
            for name, place in named.items():
                out[f"search:{loc}:{name}"] = (loc, place)
    return out


def only(placements: dict, words: list[str] | None) -> dict:
    """The placements whose label contains one of `words` (all of them for None)."""
    return placements if not words else {k: v for k, v in placements.items() if any(w in k for w in words)}


def prune(task: str, task_cls, kinds: list[str], sets: list[str]) -> None:
    """Project each placement's bounding box (a 0.5 x 0.5 x 1.0 m robot, a 0.35 x 0.35 x 0.8 m
    plant) and print the share of the frame it could reach: zero means never seen."""
    from rcp_maniskill.scene.visibility import box_in_frame, workspace_distance

    for kind in kinds:
        box = ((0.25, 0.25), 1.0) if kind in ROBOT_KINDS else ((0.17, 0.17), 0.8)
        for label, (loc, p) in placement_set(task, task_cls, kind, sets).items():
            print(f"{task} {kind:7s} {label:28s} box covers {100 * box_in_frame(task_cls, p, *box):5.1f} % of the frame, "
                  f"workspace distance {workspace_distance(task_cls, p):+.2f} m")


def write_results(task: str, rows: dict, scenes: dict, args, seconds: float) -> None:
    """`results/<task>/placement.md` (the table and how it was measured) and `placement.json`."""
    from rcp_maniskill.atomic import atomic_write_json, atomic_write_text
    from rcp_maniskill.provenance import provenance
    from rcp_maniskill.scene.placement_rule import rule_table

    out = Path("results") / task
    judged = [r for r in rows.values() if r["meets_rule"] is not None]
    ok = sum(bool(r["meets_rule"]) for r in judged)
    text = (f"# {task}: the distractor layout against the placement rule\n\n"
            f"Measured from segmentation alone, no policy (`experiments/placement_check.py --task {task} "
            f"--set layout --every {args.every} --episodes {args.episodes} --write-results`, {seconds / 60:.0f} min): "
            f"the expert's trajectories on the {args.episodes} validation scenes (scene seed {args.eval_seed}), "
            f"{'every frame' if args.every == 1 else f'every {args.every}th frame'} and the converged one, the distractor "
            f"moving as in evaluation. The rule: `rcp_maniskill/scene/placement_rule.py`. "
            f"{ok} of {len(judged)} judged placements meet it; `occluding` is measured, not judged.\n\n"
            f"Columns: share of frames with every target >= 90 % visible, the worst target's visible share, share of "
            f"frames with the own tool >= 95 % visible, mean share of the own robot covered, mean silhouette overlap "
            f"with the robot (frames with any), the distractor's mean share of the image (frames with >= 0.5 %), the "
            f"base's distance to the workspace rectangle.\n\n" + rule_table(rows) + "\n")
    atomic_write_text(out / "placement.md", text)
    atomic_write_json(out / "placement.json", dict(task=task, eval_seed=args.eval_seed, episodes=args.episodes,
                                                   every=args.every, max_steps=args.max_steps, image_size=args.image_size,
                                                   rows=rows, scenes=scenes, provenance=provenance()))


def main() -> None:
    from mani_skill.utils.registration import REGISTERED_ENVS

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import IMAGE_SIZE, TASKS, VALIDATION_SCENES
    from rcp_maniskill.scene.placement_rule import judge, measure_layout, per_scene, rule_table
    from rcp_maniskill.system import limit_threads

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="ur5", choices=sorted(TASKS))
    ap.add_argument("--kinds", nargs="+", default=["self", "franka", "plant"])
    ap.add_argument("--set", nargs="+", default=["layout"], choices=["layout", "search"])
    ap.add_argument("--episodes", type=int, default=50, help="validation scenes (scene_seed(eval_seed, i))")
    ap.add_argument("--eval-seed", type=int, default=VALIDATION_SCENES, help="the validation scenes' seed (never the reported one)")
    ap.add_argument("--every", type=int, default=1, help="measure every k-th frame")
    ap.add_argument("--max-steps", type=int, default=60, help="as evaluation's episodes")
    ap.add_argument("--image-size", type=int, default=IMAGE_SIZE)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, help="write the rows here (JSON)")
    ap.add_argument("--write-results", action="store_true", help="write results/<task>/placement.md and .json")
    ap.add_argument("--prune", action="store_true", help="only project the placements' boxes")
    ap.add_argument("--only", nargs="+", help="only the placements whose label contains one of these words")
    args = ap.parse_args()

    task_cls = REGISTERED_ENVS[TASKS[args.task]].cls
    if args.prune:
        prune(args.task, task_cls, args.kinds, args.set)
        return
    limit_threads(args.threads)
    rows, scenes, t0 = {}, {}, time.time()
    for kind in args.kinds:
        placements = only(placement_set(args.task, task_cls, kind, args.set), args.only)
        frames = measure_layout(args.task, kind, {label: p for label, (_, p) in placements.items()}, args.episodes,
                                args.eval_seed, args.every, args.max_steps, args.image_size, log=print)
        for label, (loc, place) in placements.items():
            scenes[f"{kind}|{label}"] = per_scene(frames[label])
            rows[f"{kind}|{label}"] = judge(task_cls, loc, place, scenes[f"{kind}|{label}"])
        if args.out:  # after each kind: a long run leaves what it has
            args.out.write_text(json.dumps(dict(task=args.task, eval_seed=args.eval_seed, episodes=args.episodes,
                                                every=args.every, rows=rows, scenes=scenes), indent=1))
    print(rule_table(rows))
    if args.write_results:
        write_results(args.task, rows, scenes, args, time.time() - t0)


if __name__ == "__main__":
    main()
