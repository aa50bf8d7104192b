"""`rcp report`: every table and plot from the cell JSONs alone (never reruns an env).

    results/<task>/table.md               the paper's Table I layout, ours beside the paper's
    results/<task>/shift.md, shift.png    success vs. rolled pixel shift, mean +- std over seeds
    results/<task>/translation_error.png  paired TCP deviation with vs. without the self-distractor
    results/<task>/validation.md          the validation scenes' figures (`report_validation.py`)

Only cells of the reported scenes reach the tables and plots (`report_cells.reported`); the
validation scenes, where every choice was made, reach `validation.md` alone. Each entry is
mean ± std over run seeds and a 95 % Wilson interval over the pooled episodes (`stats.py`).
Cells of other weights than a task's shipped weights (`results/<task>/weights/`) are not counted.
(`benchmark.md`, the stage times of `rcp reproduce`, is the protocol's: `protocol/benchmark.py`.)
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from rcp_maniskill.atomic import atomic_write_text, save_figure
from rcp_maniskill.cell_files import load_cells
from rcp_maniskill.config.choices import EXTRA_LOCATIONS, METHOD_NAMES, PAPER_LOCATIONS
from rcp_maniskill.report_cells import (KINDS, LOC_TITLES, OCCLUDING_NOTE, PROTOCOL_EPISODES, PROTOCOL_SEEDS,
                                        SCENES_LINE, budget_lines, completeness, entry, grid, is_reference,
                                        layout_line, methods_of, mixed_demos, protocol_cuts, provenance, reported,
                                        rows, rows_with_floor, short_name, validation, variants)
from rcp_maniskill.report_shift import shift_md, shift_png
from rcp_maniskill.report_sight import attention_row, hid_lines

#: The grid's columns: the paper's four locations, their average, then the locations beyond the paper.
COLUMNS = (*PAPER_LOCATIONS, "average", *EXTRA_LOCATIONS)
TITLES = {**LOC_TITLES, "average": "Average"}
ENTRY_NOTE = ("Each entry: mean ± std over run seeds [95 % Wilson interval over the seeds' pooled episodes]; "
              "Average: the paper's four locations × seeds; best mean per column in bold (the expert, a reference, "
              "never).")

#: The paper's Table I (UR5, CoppeliaSim, ImageNet/R3M init, 3 seeds x 50 episodes): mean, std.
PAPER_TABLE = {
    "self": {"rcp": [(62.7, 8.2), (86.7, 1.7), (81.3, 2.5), (74.0, 0.8), (76.2, 12.6)],
             "ssm": [(57.3, 6.5), (50.7, 7.6), (2.7, 1.9), (0.0, 0.0), (27.7, 28.4)],
             "r3m": [(7.3, 2.1), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (1.8, 3.8)]},
    "franka": {"rcp": [(56.0, 10.2), (78.0, 2.2), (80.0, 4.5), (67.3, 5.2), (70.3, 15.7)],
               "ssm": [(62.7, 7.4), (17.3, 10.9), (0.0, 0.0), (0.0, 0.0), (20.0, 28.8)],
               "r3m": [(12.0, 5.1), (8.0, 4.3), (0.0, 0.0), (0.0, 0.0), (5.0, 8.5)]},
    "plant": {"rcp": [(82.0, 2.9), (85.3, 2.1), (82.0, 2.9), (81.3, 0.9), (82.7, 5.0)],
              "ssm": [(78.0, 1.4), (84.7, 2.1), (29.3, 8.7), (0.0, 0.0), (48.0, 36.1)],
              "r3m": [(49.3, 4.0), (6.7, 1.2), (16.7, 6.2), (0.0, 0.0), (18.2, 20.4)]},
    "total": {"rcp": [(66.9, 9.5), (83.3, 2.7), (81.1, 3.5), (74.2, 4.2), (76.4, 13.0)],
              "ssm": [(66.0, 7.2), (50.9, 15.8), (10.7, 8.4), (0.0, 0.0), (31.9, 33.5)],
              "r3m": [(22.9, 10.2), (4.9, 3.1), (5.6, 5.3), (0.0, 0.0), (8.3, 14.7)]},
}
PAPER_NO_DISTRACTOR = {"rcp": 90.0, "ssm": 86.0, "r3m": 71.0}
#: The paper's real-world Franka Panda reaching (Sec. IV.C), the setting `RcpReachPanda-v1` puts in
#: simulation: success (%) without and with the self-distractor, one network per method (chosen out
#: of 3 seeds by its success in simulation), 50 target poses each.
PAPER_REAL_PANDA = {"rcp": (96.0, 92.0), "ssm": (90.0, 14.0), "r3m": (40.0, 2.0)}


def paper_self_gap(task: str) -> tuple[float, str]:
    """The paper's RcP − SSM with the self-distractor for this task's setting, and what it averages."""
    if task == "panda":
        return PAPER_REAL_PANDA["rcp"][1] - PAPER_REAL_PANDA["ssm"][1], "the paper's real Franka, one location"
    return PAPER_TABLE["self"]["rcp"][-1][0] - PAPER_TABLE["self"]["ssm"][-1][0], "the paper"


def self_distractor_lines(cells: list[dict], task: str = "ur5") -> list[str]:
    """The self-distractor's headline numbers under the table: RcP − SSM averaged over the four
    locations (over the seeds where both have all four, and per seed; the paper's beside it,
    `paper_self_gap`), and the paired TCP deviation with vs. without it (`paired_deviation`:
    median, share within 1 cm)."""
    lines = []
    own = {(c["method"], c["seed"], c["loc"]): 100.0 * c["success_rate"] for c in cells
           if c["distractor"] == "self" and abs(c["shift"]) < 1e-9}
    gaps = {}
    for s in sorted({c["seed"] for c in cells}):
        avg = {m: [own[(m, s, loc)] for loc in PAPER_LOCATIONS if (m, s, loc) in own] for m in ("rcp", "ssm")}
        if all(len(v) == len(PAPER_LOCATIONS) for v in avg.values()):
            gaps[s] = float(np.mean(avg["rcp"]) - np.mean(avg["ssm"]))
    if gaps:
        paper, source = paper_self_gap(task)
        per_seed = ", ".join(f"seed {s} {g:+.1f}" for s, g in gaps.items())
        lines += [f"**RcP − SSM with the self-distractor** (average over the locations): {np.mean(list(gaps.values())):+.1f} "
                  f"points ({per_seed}); {source}: {paper:+.1f}.", ""]
    dev = paired_deviation(cells)
    if dev:
        parts = [f"{short_name(cells, m)} median {100 * np.median(dev[m]):.1f} cm, {100 * np.mean(np.array(dev[m]) < 0.01):.0f} % "
                 f"within 1 cm ({len(dev[m])} episodes)" for m in rows(cells) if m in dev]
        lines += ["**Paired TCP deviation with vs. without the self-distractor** (the same scene and run; "
                  f"`translation_error.png`): {'; '.join(parts)}.", ""]
    return lines


def _grid_block(cells: list[dict], per: dict, kind: str) -> list[str]:
    """One kind's rows of the grid (the compared rows, the reference last), RcP's attention under it."""
    methods = methods_of(cells)
    best = {}
    for col in COLUMNS:
        means = [e.mean for m in methods if (e := entry(per, kind, col, m)).values]
        best[col] = max(means, default=None)
    lines = []
    for j, m in enumerate(rows(cells)):
        texts = []
        for col in COLUMNS:
            e = entry(per, kind, col, m)
            texts.append(e.text(bold=bool(e.values) and not is_reference(cells, m) and bool(np.isclose(e.mean, best[col]))))
        head = f"**{kind.capitalize()}**" if j == 0 else ""
        lines.append(f"| {head} | {short_name(cells, m)} | " + " | ".join(texts) + " |")
        if (att := attention_row(per, kind, m, short_name(cells, m))):  # (the rows that pool an IPA cell)
            lines.append(att)
    return lines


def table_md(task_cells: list[dict], task: str) -> str:
    """results/<task>/table.md from a task's cells (those of the reported scenes count; the rows
    and the cells the grid waits for come from all of them)."""
    cells = [c for c in reported(task_cells) if abs(c["shift"]) < 1e-9]
    per = grid(cells)
    lines = [
        f"# {task}: reaching success (%) with unseen distractors",
        "",
        provenance(cells) + " " + ENTRY_NOTE,
        "",
        SCENES_LINE,
        "",
        *layout_line(cells),
        *budget_lines(task_cells, task),
        *completeness(task_cells, cells),
        *variants(task_cells),
        *protocol_cuts(cells),
        *mixed_demos(cells),
        "**No distractor:** " + ", ".join(
            f"{short_name(task_cells, m)} {entry(per, 'none', 'none', m).text()}" for m in rows_with_floor(task_cells)),
        "",
        "| | | " + " | ".join(TITLES[col] for col in COLUMNS) + " |",
        "|---|---|" + "---|" * len(COLUMNS),
    ]
    for kind in (*KINDS, "total"):
        lines += _grid_block(task_cells, per, kind)
    lines += ["", OCCLUDING_NOTE, "", *self_distractor_lines(cells, task), *hid_lines(per, rows(task_cells), {m: short_name(task_cells, m) for m in rows(task_cells)})]
    return "\n".join(lines + (paper_real_panda_lines() if task == "panda" else paper_table_lines())) + "\n"


def paper_real_panda_lines() -> list[str]:
    """The paper's real-world Franka numbers, the comparison for the Panda task (it has no grid)."""
    lines = [
        "## The paper's real-world Franka Panda reaching (for comparison; not produced by this code)",
        "",
        "A real Franka Panda, one spam can in 0.3 × 0.3 m, a second-person camera; trained on 1000 simulated and "
        "200 real trajectories, then fine-tuned on the real ones; one network per method, chosen out of 3 seeds by "
        "its success in simulation; 50 target poses, each reached with the self-distractor hidden and revealed "
        "(the text does not say where it stands). The paper has no other distractor nor location "
        "for this setting.",
        "",
        "| | No distractor | Self-distractor |",
        "|---|---|---|",
    ]
    return lines + [f"| {METHOD_NAMES[m]} | {a:.1f} | {b:.1f} |" for m, (a, b) in PAPER_REAL_PANDA.items()]


def paper_table_lines() -> list[str]:
    """The paper's Table I (its simulated UR5), the comparison for the UR5 task."""
    lines = [
        "## The paper's Table I (for comparison; not produced by this code)",
        "",
        "UR5 in CoppeliaSim, 224 px, ImageNet (RcP, SSM) / R3M (Ego4D) initialisation, 3000 demos, 150 epochs, "
        f"{PROTOCOL_SEEDS} seeds × {PROTOCOL_EPISODES} episodes. No distractor: " + ", ".join(f"{METHOD_NAMES[m]} {v:.1f}" for m, v in PAPER_NO_DISTRACTOR.items()) + ".",
        "",
        "| | | " + " | ".join(LOC_TITLES[loc] for loc in PAPER_LOCATIONS) + " | Average |",
        "|---|---|" + "---|" * (len(PAPER_LOCATIONS) + 1),
    ]
    for kind, block in PAPER_TABLE.items():
        for j, (m, row) in enumerate(block.items()):
            head = f"**{kind.capitalize()}**" if j == 0 else ""
            lines.append(f"| {head} | {METHOD_NAMES[m]} | " + " | ".join(f"{a:.1f} ± {b:.1f}" for a, b in row) + " |")
    return lines


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _empty(ax, what: str) -> None:
    """Say on a plot that no cell of the reported scenes is in yet (rather than keep an old plot)."""
    ax.text(0.5, 0.5, f"no {what} of the reported scenes yet", ha="center", va="center", transform=ax.transAxes)


def paired_deviation(task_cells: list[dict]) -> dict[str, list[float]]:
    """`{method: [|TCP_self - TCP_none| (m)]}` over episodes with the same scene seed and run seed."""
    base = {}
    for c in task_cells:
        if c["distractor"] == "none" and abs(c["shift"]) < 1e-9:
            for e in c["episodes"]:
                base[(c["method"], c["seed"], e["scene_seed"])] = np.asarray(e.get("tcp_position", [np.nan] * 3))
    out: dict = defaultdict(list)
    for c in task_cells:
        if c["distractor"] == "self" and abs(c["shift"]) < 1e-9:
            for e in c["episodes"]:
                ref = base.get((c["method"], c["seed"], e["scene_seed"]))
                if ref is not None and "tcp_position" in e:
                    out[c["method"]].append(float(np.linalg.norm(np.asarray(e["tcp_position"]) - ref)))
    return out


def translation_png(task_cells: list[dict], task: str, path: Path) -> None:
    """translation_error.png: the reported scenes' paired TCP deviations, a histogram per row."""
    plt = _plt()
    dev = paired_deviation(reported(task_cells))
    fig, ax = plt.subplots(figsize=(5, 3.4))
    bins = np.linspace(0, 0.3, 31)
    if not dev:
        _empty(ax, "paired episodes")
    for m in [m for m in rows(task_cells) if m in dev]:
        d = np.clip(np.array(dev[m]), 0, 0.3)
        ax.hist(100 * d, bins=100 * bins, alpha=0.5, label=f"{short_name(task_cells, m)} (mean {100 * np.mean(dev[m]):.1f} cm)")
    ax.set(xlabel="TCP deviation with vs. without self-distractor (cm)", ylabel="episodes",
           title=f"{task}: paired translation deviation")
    if dev:
        ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)


def counted_cells(cells: list[dict], results: Path, task: str) -> list[dict]:
    """The cells that describe the shipped weights: a cell of a (method, seed) that has a shipped
    file counts only if it was run with that file; the others count as they are."""
    from rcp_maniskill.cell_files import current_cells
    from rcp_maniskill.layout import find_shipped

    shipped = {(m, s): p for m, s, p in find_shipped(results, task)}
    if not shipped:
        return cells
    own = [c for c in cells if (c["method"], c["seed"]) in shipped]
    current, _ = current_cells(own, shipped)
    return [c for c in cells if (c["method"], c["seed"]) not in shipped] + current


def write_reports(results: Path) -> list[Path]:
    """Regenerate the tables and plots of every task folder under `results` (the grid's files
    whenever a task has a shift-0 cell, of any scenes: a grid the reported scenes have not reached
    says so rather than keep an older table)."""
    from rcp_maniskill.report_validation import validation_md

    written = []
    for task_dir in sorted(p for p in Path(results).iterdir() if (p / "cells").is_dir()):
        task = task_dir.name
        cells = counted_cells(load_cells(results, task), results, task)
        if not cells:
            continue
        if any(abs(c["shift"]) < 1e-9 for c in cells):
            atomic_write_text(task_dir / "table.md", table_md(cells, task))
            translation_png(cells, task, task_dir / "translation_error.png")
            written += [task_dir / "table.md", task_dir / "translation_error.png"]
        if any(abs(c["shift"]) > 1e-9 for c in cells):
            atomic_write_text(task_dir / "shift.md", shift_md(cells, task))
            shift_png(cells, task, task_dir / "shift.png")
            written += [task_dir / "shift.md", task_dir / "shift.png"]
        if validation(cells):
            atomic_write_text(task_dir / "validation.md", validation_md(cells, task))
            written.append(task_dir / "validation.md")
    if not written:
        raise FileNotFoundError(f"no cell files under {results}/<task>/cells/: run `rcp eval` first")
    return written
