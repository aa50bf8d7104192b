"""The README's results tables, written by `rcp report` from the cells (never copied by hand).

A README block between `<!-- rcp report: <task> results -->` and `<!-- /rcp report -->` is a
condensed view of `results/<task>/table.md`: one row per method, the no-distractor success, the
self-distractor at each location, its average and the average over all distractor kinds; for the
task the paper has a Table I of (the UR5), each entry is "ours / the paper's". Text outside the
markers is left as it is; a task without cells keeps its block.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.evaluate import load_cells
from rcp_maniskill.report import (LOC_TITLES, LOCS, METHOD_ORDER, PAPER_NO_DISTRACTOR, PAPER_TABLE, counted_cells,
                                  grid_values, short_name)

#: The task whose grid the paper reports (Table I); the others' tables show ours alone.
PAPER_TABLE_TASK = "ur5"
CLOSE = "<!-- /rcp report -->"
#: A marked block: its task and the text between the markers.
BLOCK = re.compile(r"<!-- rcp report: (\w+) results -->\n(.*?)" + re.escape(CLOSE), re.S)


def opening(task: str) -> str:
    """The marker a task's block starts with."""
    return f"<!-- rcp report: {task} results -->"


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def readme_table(task_cells: list[dict], task: str) -> str:
    """The condensed Markdown table of `task`'s shift-0 cells (success in %, means over run seeds).

    Columns: no distractor, self-distractor per location (ours as integers), self average and all
    kinds' average (one decimal, the best method's in bold); for `PAPER_TABLE_TASK` the paper's
    value follows a slash (its Table I's decimal; its no-distractor rates are integers)."""
    cells = [c for c in task_cells if abs(c["shift"]) < 1e-9]
    vals = grid_values(cells)
    methods = [m for m in METHOD_ORDER if any(c["method"] == m for c in cells)]
    paper = task == PAPER_TABLE_TASK

    def pooled(kind: str, m: str) -> list[float]:
        return [v for loc in LOCS for v in vals.get((kind, loc, m), [])]

    averages = {m: (_mean(pooled("self", m)), _mean(pooled("total", m))) for m in methods}
    best = [max((a[i] for a in averages.values() if a[i] is not None), default=None) for i in (0, 1)]

    def entry(value: float | None, digits: int, theirs: float | None = None, their_digits: int = 1,
              bold: bool = False) -> str:
        ours = "–" if value is None else f"{value:.{digits}f}"
        ours = f"**{ours}**" if bold else ours
        if not paper:
            return ours
        return f"{ours} / {'–' if theirs is None else f'{theirs:.{their_digits}f}'}"  # (a method the paper lacks)

    lines = ["| | no distractor | " + " | ".join(
        (f"self: {LOC_TITLES[loc]}" if i == 0 else LOC_TITLES[loc]) for i, loc in enumerate(LOCS))
        + " | self: average | all kinds: average |",
        "|---|" + "---|" * (len(LOCS) + 3)]
    for m in methods:
        paper_rows = {kind: PAPER_TABLE[kind].get(m) for kind in ("self", "total")}
        row = [entry(_mean(vals.get(("none", "none", m), [])), 0, PAPER_NO_DISTRACTOR.get(m), 0)]
        row += [entry(_mean(vals.get(("self", loc, m), [])), 0, paper_rows["self"] and paper_rows["self"][i][0])
                for i, loc in enumerate(LOCS)]
        for i, kind in enumerate(("self", "total")):
            value = averages[m][i]
            their = paper_rows[kind] and paper_rows[kind][len(LOCS)][0]
            row.append(entry(value, 1, their, bold=value is not None and bool(np.isclose(value, best[i]))))
        lines.append(f"| {short_name(cells, m)} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def with_tables(text: str, results: Path) -> str:
    """`text` (a README) with each marked block rewritten from `results/<task>/cells/`."""
    def block(match: re.Match) -> str:
        task = match.group(1)
        cells = counted_cells(load_cells(results, task), results, task)
        body = f"\n{readme_table(cells, task)}\n" if cells else match.group(2)  # blank lines: the table its own block
        return f"{opening(task)}\n{body}{CLOSE}"

    return BLOCK.sub(block, text)


def write_readme_tables(results: Path, readme: Path | None = None) -> list[Path]:
    """Rewrite the marked blocks of `readme` (default: the README.md in the folder that holds
    `results`, as a clone's README for its `results/`) from the cells under `results`.

    Returns `[readme]` if its text changed, else `[]` (no such file, no markers, or already current)."""
    readme = Path(readme) if readme is not None else Path(results).resolve().parent / "README.md"
    if not readme.is_file():
        return []
    text = readme.read_text()
    new = with_tables(text, results)
    if new == text:
        return []
    atomic_write_text(readme, new)
    return [readme]
