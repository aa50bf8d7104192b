"""Does a distractor layout meet the placement rule? From the segmentation alone, no policy.

    python experiments/placement_check.py --task ur5 [--kinds self franka plant] [--episodes 50]
        [--set current proposed search] [--every 1] [--out check.json] [--prune]

The placement rule, checked over the expert's trajectories on the validation scenes
(`evaluate.scene_seed(eval_seed, i)`, i < `--episodes`) with the distractor moving as it does in
evaluation (its motion is drawn from the same episode seed):

* at every location, every target can is >= 90 % visible in every frame (visible pixels with the
  distractor / without it, the same state rendered twice);
* at `side` and `front`, the own tool (robot pixels around the TCP, `ipa_target tool`) is >= 95 %
  visible in >= 95 % of the frames;
* at `back_left`, the distractor's silhouette overlaps the own robot's body partly;
* no distractor's base stands inside the workspace rectangle.

One expert rollout per scene serves every candidate placement of a kind: the distractor has no
collision shapes, so it is moved to each candidate in turn and the frame re-rendered
(`scene.visibility.frame_visibility`). `--set current` is today's layout (`scene/distractors.py`;
its `front`, a camera-side occluder, is the extra location `occluding` to be); `proposed` the
robot-centric layout below; `search` the other candidates tried. `--prune` only projects each
candidate's bounding box through the camera (no simulator).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rcp_maniskill.scene.distractors import Placement
from rcp_maniskill.scene.visibility import TARGET_VISIBLE, TOOL_FRAMES, TOOL_VISIBLE

PI = float(np.pi)
SEEN_SHARE = 0.005  # a frame shows the distractor when it fills at least this share of the image
IN_VIEW_FRAMES = 0.5  # ... and a placement shows it in at least this share of the frames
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

#: The chosen candidate per (task, robot|plant, location), from the search's numbers on the 50
#: validation scenes (every 2nd frame; the UR5 robots' `front` and `back_right` on 15): see
#: /tmp/placement_report.md of 2026-12-21 (to go into results/NOTES.md).
PROPOSED: dict[str, dict[str, dict[str, str]]] = {
    # UR5 `front`: no spot serves both robots (see the report): f5 keeps the self-distractor's targets
    # visible but shows it in only 36 % of the frames; the franka needs f8 (0.85 m), checked on 15 scenes
    "ur5": {"robot": {"front": "f5", "side": "s0", "back_left": "bl0", "back_right": "br2"},
            "plant": {"front": "f0", "side": "s0", "back_left": "bl0", "back_right": "br0"}},
    "panda": {"robot": {"front": "f7", "side": "s0", "back_left": "bl0", "back_right": "br1"},
              "plant": {"front": "f0", "side": "s0", "back_left": "bl0", "back_right": "br0"}},
}


def group(kind: str) -> str:
    return "robot" if kind in ROBOT_KINDS else "plant"


def current_layout(task_cls, kind: str) -> dict[str, Placement]:
    """Today's placements of `kind` (`scene/distractors.py`), keyed `current:<loc>`."""
    out = {}
    for loc, place in task_cls.distractor_locations.items():
        if kind == "plant":
            place = task_cls.plant_locations.get(loc, place)
        out[f"current:{loc}"] = place
    return out


def candidate_set(task: str, task_cls, kind: str, sets: list[str]) -> dict[str, tuple[str, Placement]]:
    """`{label: (location, Placement)}` of the placements to check for `kind`."""
    out = {}
    if "current" in sets:
        for label, place in current_layout(task_cls, kind).items():
            out[label] = (label.split(":")[1], place)
    cands = CANDIDATES[task][group(kind)]
    chosen = PROPOSED[task][group(kind)]
    for loc, named in cands.items():
        for name, place in named.items():
            is_chosen = chosen.get(loc) == name
            if ("proposed" in sets and is_chosen) or ("search" in sets and not is_chosen):
                out[f"{'proposed' if is_chosen else 'search'}:{loc}:{name}"] = (loc, place)
    return out


def only(placements: dict, words: list[str] | None) -> dict:
    """The placements whose label contains one of `words` (all of them for None)."""
    return placements if not words else {k: v for k, v in placements.items() if any(w in k for w in words)}


def run_kind(task: str, kind: str, placements: dict[str, tuple[str, Placement]], episodes: int,
             eval_seed: int, every: int, max_steps: int, image_size: int, log=print) -> dict[str, list[dict]]:
    """`{label: [frame records]}` over the expert's rollouts on scenes `scene_seed(eval_seed, i)`."""
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, check_task
    from rcp_maniskill.demos.expert import PlanningError, ReachExpert
    from rcp_maniskill.evaluate import scene_seed
    from rcp_maniskill.scene.visibility import frame_visibility

    env = gym.make(check_task(task), distractor=kind, distractor_loc=DISTRACTOR_LOCATIONS[0], image_size=image_size)
    expert = ReachExpert(env)
    places = {label: p for label, (_, p) in placements.items()}
    frames: dict[str, list[dict]] = {label: [] for label in placements}
    t0 = time.time()
    for i in range(episodes):
        seed = scene_seed(eval_seed, i)
        _, info = env.reset(seed=seed)
        try:
            expert.plan(info)
            planned = True
        except PlanningError:
            planned = False  # the robot stays still; its frames still count
        for step in range(max_steps + 1):
            if step % every == 0:
                for label, fv in frame_visibility(env, places).items():
                    frames[label].append(dict(scene=i, step=step, **fv.to_dict()))
            if step == max_steps:
                break
            action = expert.act() if planned else np.zeros(6, dtype=np.float32)
            env.step(action)
            if planned and expert.converged():
                if step % every:  # the converged frame always counts
                    for label, fv in frame_visibility(env, places).items():
                        frames[label].append(dict(scene=i, step=step + 1, **fv.to_dict()))
                break
        log(f"  {task}/{kind}: scene {i + 1}/{episodes} ({time.time() - t0:.0f} s)")
    env.close()
    return frames


def summarise(task_cls, loc: str, place: Placement, frames: list[dict]) -> dict:
    """The rule's numbers for one placement's frames, and whether it meets the rule."""
    from rcp_maniskill.scene.visibility import base_in_workspace, workspace_distance

    tv = np.array([min(f["target_visible"], default=1.0) for f in frames])
    tool = np.array([f["tool_visible"] for f in frames])
    cover = np.array([f["robot_covered"] for f in frames])
    overlap = np.array([f["robot_overlap"] for f in frames])
    share = np.array([f["distractor_share"] for f in frames])
    scenes = sorted({f["scene"] for f in frames})
    bad_scenes = sorted({f["scene"] for f, v in zip(frames, tv) if v < TARGET_VISIBLE})
    out = dict(
        loc=loc, placement=dict(x=place.x, y=place.y, yaw=round(place.yaw, 4)), scenes=len(scenes), frames=len(frames),
        targets_visible_frames=float((tv >= TARGET_VISIBLE).mean()), min_target_visible=float(tv.min()),
        scenes_with_hidden_target=len(bad_scenes),
        tool_visible_frames=float((tool >= TOOL_VISIBLE).mean()),
        robot_covered_mean=float(cover.mean()), robot_covered_median=float(np.median(cover)),
        robot_overlap_mean=float(overlap.mean()), robot_overlap_median=float(np.median(overlap)),
        overlap_frames=float((overlap > 0).mean()),
        distractor_share_mean=float(share.mean()), distractor_seen_frames=float((share >= SEEN_SHARE).mean()),
        base_in_workspace=base_in_workspace(task_cls, place),
        workspace_distance_m=round(workspace_distance(task_cls, place), 3),
    )
    # `in_view` is an addition to the rule: a distractor the camera never shows tests nothing
    checks = dict(targets=out["targets_visible_frames"] == 1.0, base_outside=not out["base_in_workspace"],
                  in_view=out["distractor_seen_frames"] >= IN_VIEW_FRAMES)
    if loc in ("side", "front"):
        checks["tool"] = out["tool_visible_frames"] >= TOOL_FRAMES
    if loc == "back_left":
        checks["partial_overlap"] = out["overlap_frames"] >= 0.5 and out["robot_overlap_mean"] < 0.5
    out["checks"] = checks
    out["meets_rule"] = all(checks.values())
    return out


def table(rows: dict[str, dict]) -> str:
    head = ("| kind | placement | x, y, yaw | scenes / frames | targets >= 90 % | min target | tool >= 95 % "
            "| robot covered mean / median | overlap mean (frames > 0) | distractor px mean (frames seen) | base in ws | rule |")
    lines = [head, "|" + "---|" * 12]
    for key, r in rows.items():
        kind, label = key.split("|")
        p = r["placement"]
        lines.append(
            f"| {kind} | {label} | {p['x']:.2f}, {p['y']:.2f}, {p['yaw']:.2f} | {r['scenes']} / {r['frames']} "
            f"| {100 * r['targets_visible_frames']:.1f} % | {100 * r['min_target_visible']:.0f} % "
            f"| {100 * r['tool_visible_frames']:.1f} % | {100 * r['robot_covered_mean']:.1f} / {100 * r['robot_covered_median']:.1f} % "
            f"| {100 * r['robot_overlap_mean']:.1f} % ({100 * r['overlap_frames']:.0f} %) | {100 * r['distractor_share_mean']:.1f} % ({100 * r['distractor_seen_frames']:.0f} %) "
            f"| {'yes' if r['base_in_workspace'] else 'no'} ({r['workspace_distance_m']:+.2f} m) "
            f"| {'meets' if r['meets_rule'] else 'fails: ' + ', '.join(k for k, v in r['checks'].items() if not v)} |")
    return "\n".join(lines)


def prune(task: str, task_cls, kinds: list[str], sets: list[str]) -> None:
    """Project each candidate's bounding box (a 0.5 x 0.5 x 1.0 m robot, a 0.35 x 0.35 x 0.8 m
    plant) and print the share of the frame it could reach: zero means never seen."""
    from rcp_maniskill.scene.visibility import box_in_frame, workspace_distance

    for kind in kinds:
        box = ((0.25, 0.25), 1.0) if kind in ROBOT_KINDS else ((0.17, 0.17), 0.8)
        for label, (loc, p) in candidate_set(task, task_cls, kind, sets).items():
            print(f"{task} {kind:7s} {label:28s} box covers {100 * box_in_frame(task_cls, p, *box):5.1f} % of the frame, "
                  f"workspace distance {workspace_distance(task_cls, p):+.2f} m")


def main() -> None:
    from mani_skill.utils.registration import REGISTERED_ENVS

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import IMAGE_SIZE, TASKS
    from rcp_maniskill.system import limit_threads

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="ur5", choices=sorted(TASKS))
    ap.add_argument("--kinds", nargs="+", default=["self", "franka", "plant"])
    ap.add_argument("--set", nargs="+", default=["current", "proposed"], choices=["current", "proposed", "search"])
    ap.add_argument("--episodes", type=int, default=50, help="validation scenes (scene_seed(eval_seed, i))")
    ap.add_argument("--eval-seed", type=int, default=0, help="the validation scenes' seed (never the reported one)")
    ap.add_argument("--every", type=int, default=1, help="measure every k-th frame")
    ap.add_argument("--max-steps", type=int, default=60, help="as evaluation's episodes")
    ap.add_argument("--image-size", type=int, default=IMAGE_SIZE)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--frames-out", type=Path, help="also write every frame's record here")
    ap.add_argument("--prune", action="store_true", help="only project the candidates' boxes")
    ap.add_argument("--only", nargs="+", help="only the placements whose label contains one of these words")
    args = ap.parse_args()

    task_cls = REGISTERED_ENVS[TASKS[args.task]].cls
    if args.prune:
        prune(args.task, task_cls, args.kinds, args.set)
        return
    limit_threads(args.threads)
    rows, all_frames = {}, {}
    for kind in args.kinds:
        placements = only(candidate_set(args.task, task_cls, kind, args.set), args.only)
        frames = run_kind(args.task, kind, placements, args.episodes, args.eval_seed, args.every,
                          args.max_steps, args.image_size)
        for label, (loc, place) in placements.items():
            rows[f"{kind}|{label}"] = summarise(task_cls, loc, place, frames[label])
            all_frames[f"{kind}|{label}"] = frames[label]
        if args.out:  # after each kind: a long run leaves what it has
            args.out.write_text(json.dumps(dict(task=args.task, eval_seed=args.eval_seed, episodes=args.episodes,
                                                every=args.every, rows=rows), indent=1))
    print(table(rows))
    if args.frames_out:
        args.frames_out.write_text(json.dumps(all_frames))


if __name__ == "__main__":
    main()
