"""`rcp demo`: the shipped weights on a small grid in minutes, beside the committed figures and the paper's.

What a newcomer runs first (`make demo`): RcP and SSM of run seed 0, from the shipped weights, on the
no-distractor cell and the self-distractor at every location, a few paired episodes each on the
reported scenes, then one table: this machine's numbers (with their 95 % Wilson interval: few
episodes, wide intervals), the committed cells' figures for the same weights and scenes (50
episodes; also their first episodes alone, the very scenes the demo ran, which reproduce the
demo's exactly on the same host), and the paper's. The demo's cells go to their own results root
(`--out`, default `results/demo`), never into the committed `results/`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, METHOD_NAMES, PAPER_LOCATIONS, REPORTED_SCENES

DEMO_METHODS = ("rcp", "ssm")
DEMO_SEED = 0
DEMO_KIND = "self"
DEMO_EPISODES = 10
SETTINGS = (("none", "none"),) + tuple((DEMO_KIND, loc) for loc in DISTRACTOR_LOCATIONS)
TITLES = {"none": "No distractor", "back_left": "Back(L)", "back_right": "Back(R)", "side": "Side", "front": "Front",
          "occluding": "Occluding*"}


def demo_cells(task: str, scenes: int = REPORTED_SCENES) -> list:
    """The demo's cells: each demo method of `DEMO_SEED` on every setting of `SETTINGS`."""
    from rcp_maniskill.evaluate import Cell

    return [Cell(task, m, DEMO_SEED, k, loc, 0.0, scenes) for m in DEMO_METHODS for k, loc in SETTINGS]


def run_demo(task: str, out: Path, results: Path = Path("results"), episodes: int = DEMO_EPISODES,
             workers: int = 2, on_progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Evaluate the demo's cells from `results`' shipped weights into `out`; their records."""
    import dataclasses

    from rcp_maniskill.config.eval import EvalConfig
    from rcp_maniskill.evaluate import check_grid, run_grid
    from rcp_maniskill.layout import shipped_path

    cells = demo_cells(task)
    ckpts = {(m, DEMO_SEED): shipped_path(results, task, m, DEMO_SEED) for m in DEMO_METHODS}
    for path in ckpts.values():
        if not path.exists():
            raise ValueError(f"{path} does not exist: the demo runs the shipped weights (a clone of the repository has them)")
    cfg = dataclasses.replace(EvalConfig.from_profile("cpu"), episodes=episodes, eval_seed=REPORTED_SCENES)
    shas = check_grid(cells, ckpts, out, workers)
    return run_grid(cells, ckpts, cfg, out, workers=workers, shas=shas, on_progress=on_progress).records


def _rate(successes: int, n: int) -> str:
    from rcp_maniskill.stats import wilson

    lo, hi = wilson(successes, n)
    return f"{100 * successes / n:.0f} [{100 * lo:.0f}–{100 * hi:.0f}] ({n})"


def _committed(results: Path, cell, sha: str | None) -> dict | None:
    """The committed cell of the same weights, setting and scenes (None if there is none)."""
    path = cell.path(results)
    if not path.exists():
        return None
    rec = json.loads(path.read_text())
    return rec if sha is None or rec.get("checkpoint_sha256") == sha else None


def demo_table(task: str, records: list[dict], results: Path = Path("results")) -> str:
    """Markdown: per method, the demo's success, the committed cells' (all episodes, and their first
    episodes: the demo's own scenes) and the paper's, per setting."""
    from rcp_maniskill.report import PAPER_NO_DISTRACTOR, PAPER_TABLE

    by_key = {(r["method"], r["distractor"], r["loc"]): r for r in records}
    head = "| | | " + " | ".join(TITLES[loc if k != "none" else "none"] for k, loc in SETTINGS) + " |"
    lines = [head, "|---|---|" + "---|" * len(SETTINGS)]
    n_demo = max((len(r["episodes"]) for r in records), default=0)
    for m in DEMO_METHODS:
        demo, full, first, paper = [], [], [], []
        for cell in (c for c in demo_cells(task) if c.method == m):
            rec = by_key.get((m, cell.distractor, cell.loc))
            wins = [e["success"] for e in rec["episodes"]] if rec else []
            demo.append(_rate(sum(wins), len(wins)) if wins else "–")
            ref = _committed(results, cell, rec.get("checkpoint_sha256") if rec else None)
            ref_wins = [e["success"] for e in ref["episodes"]] if ref else []
            full.append(_rate(sum(ref_wins), len(ref_wins)) if ref_wins else "–")
            head_wins = ref_wins[: len(wins)]
            first.append(_rate(sum(head_wins), len(head_wins)) if head_wins and wins else "–")
            if task != "ur5":
                paper.append("–")
            elif cell.distractor == "none":
                paper.append(f"{PAPER_NO_DISTRACTOR[m]:.0f}")
            elif cell.loc in PAPER_LOCATIONS:
                paper.append(f"{PAPER_TABLE[DEMO_KIND][m][PAPER_LOCATIONS.index(cell.loc)][0]:.0f}")
            else:
                paper.append("–")
        name = METHOD_NAMES[m]
        lines += [f"| **{name}** | this demo ({n_demo} episodes) | " + " | ".join(demo) + " |",
                  f"| | committed, the same {n_demo} scenes | " + " | ".join(first) + " |",
                  "| | committed (50 episodes) | " + " | ".join(full) + " |",
                  "| | the paper | " + " | ".join(paper) + " |"]
    return "\n".join(lines)


def demo_report(task: str, records: list[dict], out: Path, results: Path = Path("results")) -> Path:
    """Write `out/<task>/demo.md`: the table and how to read it."""
    from rcp_maniskill.atomic import atomic_write_text

    text = (f"# {task}: the shipped weights of run seed {DEMO_SEED}, a few episodes each\n\n"
            f"Success (%) [95 % Wilson interval] (episodes), the {METHOD_NAMES['rcp']} and {METHOD_NAMES['ssm']} "
            f"rows of run seed {DEMO_SEED} with the self-distractor, on the reported scenes (scene seed "
            f"{REPORTED_SCENES}). `committed`: the cells under `{results}/{task}/cells/` of the same weights and "
            f"scenes. The paper's numbers are its Table I (UR5 in CoppeliaSim, 224 px, ImageNet init, "
            f"mean of 3 seeds). * beyond the paper: between the camera and the workspace. The full tables: "
            f"`{results}/{task}/table.md`.\n\n" + demo_table(task, records, results) + "\n")
    path = Path(out) / task / "demo.md"
    atomic_write_text(path, text)
    return path
