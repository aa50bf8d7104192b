"""How much of the targets and of the robot does each distractor hide, and do the misses follow it?

    python experiments/distractor_occlusion.py --task ur5 --cells results/ur5/cells [--out occlusion.json]

A distractor can hurt a policy in two ways: it confuses the policy about which body is its own (what
the paper measures), or it stands between the camera and the cans, so that no policy could see where
to reach. This study tells them apart. For each distractor kind and location it rebuilds the first
frame of every paired episode of the cells (the same scene seeds, `evaluate.scene_seed`) with and
without the distractor and counts, in the segmentation, the pixels of the episode's cans and of the
robot that the distractor covers. Then, per method, it splits the cell's episodes into those whose
cans stay mostly visible (>= 50 % of their pixels) and the rest, with the success rate of each part.

Only the first frame is measured: the distractor robots move afterwards, so a can hidden at the
start may show later and the other way round.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

VISIBLE = 0.5  # a scene's cans count as visible when at least this share of their pixels shows


def first_frame_pixels(env, seed: int) -> tuple[int, int]:
    """(pixels of the episode's cans, pixels of the robot) in the first frame of scene `seed`."""
    import torch

    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    seg = next(iter(obs["sensor_data"].values()))["segmentation"][0, ..., 0]
    cans = torch.cat([u.cans[i].per_scene_id for i in range(u.num_targets)]).to(seg.device)
    return int(torch.isin(seg, cans).sum()), int(torch.isin(seg, u.robot_seg_ids.to(seg.device)).sum())


def occlusion(task: str, kind: str, loc: str, seeds: list[int], image_size: int, base: dict[int, tuple[int, int]]) -> dict:
    """`{seed: (cans visible share, robot visible share)}` of the first frames with the distractor."""
    import gymnasium as gym

    from rcp_maniskill.config.choices import check_task

    env = gym.make(check_task(task), image_size=image_size, distractor=kind, distractor_loc=loc)
    out = {}
    for s in seeds:
        cans, robot = first_frame_pixels(env, s)
        out[s] = (cans / max(base[s][0], 1), robot / max(base[s][1], 1))
    env.close()
    return out


def main() -> None:
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import check_task

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="ur5")
    ap.add_argument("--cells", type=Path, default=Path("results/ur5/cells"))
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    cells = [json.loads(p.read_text()) for p in sorted(args.cells.glob("*__shift+0.00.json"))]
    grid = sorted({(c["distractor"], c["loc"]) for c in cells if c["distractor"] != "none"})
    seeds = sorted({e["scene_seed"] for c in cells for e in c["episodes"]})
    env = gym.make(check_task(args.task), image_size=args.image_size)
    base = {s: first_frame_pixels(env, s) for s in seeds}
    env.close()

    report = {}
    print(f"{'distractor':18s} cans visible (median, scenes < {VISIBLE:.0%})  robot visible (median)   "
          "success: cans visible | hidden, per method")
    for kind, loc in grid:
        vis = occlusion(args.task, kind, loc, seeds, args.image_size, base)
        hidden = {s for s, (c, _) in vis.items() if c < VISIBLE}
        split = {}
        for c in cells:
            if (c["distractor"], c["loc"]) == (kind, loc):
                shown = [e["success"] for e in c["episodes"] if e["scene_seed"] not in hidden]
                hid = [e["success"] for e in c["episodes"] if e["scene_seed"] in hidden]
                split[f"{c['method']}/seed{c['seed']}"] = dict(visible=[int(sum(shown)), len(shown)], hidden=[int(sum(hid)), len(hid)])
        cans = np.median([v[0] for v in vis.values()])
        robot = np.median([v[1] for v in vis.values()])
        print(f"{kind + ' @ ' + loc:18s} {100 * cans:5.0f} % ({len(hidden):2d} of {len(vis)})               {100 * robot:5.0f} %"
              "              " + "  ".join(f"{k} {v['visible'][0]}/{v['visible'][1]} | {v['hidden'][0]}/{v['hidden'][1]}"
                                           for k, v in sorted(split.items())))
        report[f"{kind}@{loc}"] = dict(cans_visible_median=float(cans), robot_visible_median=float(robot),
                                       scenes_cans_hidden=len(hidden), scenes=len(vis), success=split)
    if args.out:
        args.out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
