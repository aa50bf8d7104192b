"""Did the policy reach the can the expert would have chosen? A look at an eval cell's misses.

    python experiments/which_target.py results/ur5/cells/ssm__seed0__none__none__shift+0.00.json [--out which.json]

For every episode it rebuilds the scene from the episode's seed (no rendering), takes the expert's
choice (`expert.nearest_target`, the rule the demos used: the nearest target in position + weighted
yaw from the start pose) and the can nearest to where the policy stopped, and reports, over the multi-can
episodes, how often they agree and the success rate when they do and when they do not. If misses
happen on the expert's own can, the policy chose right and missed the yaw (a percept problem);
if they happen on other cans, it is the choice.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def expert_choice_and_reached(env, episode: dict) -> tuple[int, int, int]:
    """(number of targets, expert's target index, index of the target nearest the final TCP)."""
    from rcp_maniskill.demos.expert import ExpertConfig, nearest_target

    _, info = env.reset(seed=episode["scene_seed"])
    poses = info["grasp_poses"][0].cpu().numpy()
    mask = info["target_mask"][0].cpu().numpy()
    active = np.flatnonzero(mask)
    chosen = nearest_target(env.unwrapped.agent.tcp.pose.sp, poses, mask, ExpertConfig().yaw_weight)
    final = np.asarray(episode["tcp_position"])
    reached = active[int(np.argmin([np.linalg.norm(poses[k, :3] - final) for k in active]))]
    return len(active), chosen, int(reached)


def summarise(cell: dict) -> dict:
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401
    from rcp_maniskill.config.choices import check_task

    env = gym.make(check_task(cell["task"]), image_size=32, obs_mode="state")
    rows = []
    for e in cell["episodes"]:
        n, chosen, reached = expert_choice_and_reached(env, e)
        rows.append(dict(num_targets=n, success=bool(e["success"]), reached_expert_choice=chosen == reached))
    env.close()
    multi = [r for r in rows if r["num_targets"] > 1]
    agree = [r["success"] for r in multi if r["reached_expert_choice"]]
    other = [r["success"] for r in multi if not r["reached_expert_choice"]]
    rate = lambda xs: float(np.mean(xs)) if xs else None  # noqa: E731
    return dict(multi_can_episodes=len(multi), reached_expert_choice=rate([r["reached_expert_choice"] for r in multi]),
                success_on_expert_choice=rate(agree), success_on_another_can=rate(other), episodes=rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    report = summarise(json.loads(args.cell.read_text()))
    text = json.dumps(report, indent=1)
    if args.out:
        from rcp_maniskill.atomic import atomic_write_text

        atomic_write_text(args.out, text)
    print(json.dumps({k: v for k, v in report.items() if k != "episodes"}))


if __name__ == "__main__":
    main()
