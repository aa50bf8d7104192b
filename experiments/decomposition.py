"""Which part of a distractor's harm is attention, which is occlusion, which is contaminated features?

    python experiments/decomposition.py --task ur5 [--kind self] [--locs back_left side ...]
        [--episodes 50] [--scene-seed 1] [--weights results/ur5/weights/rcp__seed0.pt]
        [--conditions real clean ...] [--k 1] [--plot-only]

Closed-loop episodes of an RcP policy in the real env (the distractor at each location) and its
distractor-free twin in lock-step, the policy shown each condition's frame
(`rcp_maniskill/decomposition.py` says what each one is). Each (condition, location) cell is written
to `results/<task>/decomposition/<condition>__<kind>__<loc>.json` (finished cells are skipped: a
killed run resumes), then the figure `results/<task>/decomposition.png`: success per location for
each condition, with 95 % Wilson intervals. `--plot-only` draws the figure from the cells on disk.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> Path:
    from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, SPAWNED_KINDS, TASKS
    from rcp_maniskill.config.eval import EvalConfig
    from rcp_maniskill.decomposition import (
        CONDITIONS,
        DEFAULT_K,
        load_decomposition,
        plot_decomposition,
        run_decomposition,
    )

    try:
        from rcp_maniskill.config.choices import REPORTED_SCENES
    except ImportError:  # (older trees)
        REPORTED_SCENES = 1

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="ur5", choices=sorted(TASKS))
    ap.add_argument("--kind", default="self", choices=SPAWNED_KINDS)
    ap.add_argument("--locs", nargs="+", default=list(DISTRACTOR_LOCATIONS), choices=DISTRACTOR_LOCATIONS)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--scene-seed", type=int, default=REPORTED_SCENES, help="paired scenes scene_seed(this, j)")
    ap.add_argument("--weights", type=Path, help="default: results/<task>/weights/rcp__seed0.pt")
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=CONDITIONS)
    ap.add_argument("--k", type=int, default=DEFAULT_K, help="receptive_field_clean: cells around the pooled one")
    ap.add_argument("--max-steps", type=int, help="default: the cpu profile's, as `rcp eval`")
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--plot-only", action="store_true", help="only draw the figure from the cells on disk")
    args = ap.parse_args(argv)

    weights = args.weights or args.results / args.task / "weights" / "rcp__seed0.pt"
    if args.plot_only:
        records = load_decomposition(args.results, args.task, args.kind, args.locs, args.conditions, args.k)
    else:
        from rcp_maniskill.system import limit_threads

        limit_threads(args.threads)
        cfg = EvalConfig.from_profile("cpu", max_steps=args.max_steps)  # (as `rcp eval`'s default profile)
        t0 = time.time()
        records = run_decomposition(args.task, weights, args.kind, args.locs, args.conditions, args.episodes,
                                    args.scene_seed, cfg, args.k, args.results)
        print(f"{len(records)} cells on disk ({time.time() - t0:.0f} s)")
    path = plot_decomposition(records, args.results / args.task / "decomposition.png")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
