"""The README's results tables, written by `rcp report` from the cells (never copied by hand).

A README block between `<!-- rcp report: <task> results -->` and `<!-- /rcp report -->` is a
condensed view of `results/<task>/table.md`, of the reported scenes only: one row per method and
the expert's reference row; the no-distractor success, and the self-distractor's and all kinds'
average over the paper's four locations; each entry the mean over run seeds and the 95 % Wilson
interval over their pooled episodes (the std, each location and the occluding one beyond the paper
are in table.md: the README stays short). For the task the paper has a Table I of (the UR5), each
entry is "ours / the paper's". Text outside the markers is left as it is; a task without cells
keeps its block.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.cell_files import load_cells
from rcp_maniskill.report import PAPER_NO_DISTRACTOR, PAPER_TABLE, counted_cells
from rcp_maniskill.report_cells import entry, grid, grid_count, is_reference, methods_of, reported, rows, short_name

#: The task whose grid the paper reports (Table I); the others' tables show ours alone.
PAPER_TABLE_TASK = "ur5"
CLOSE = "<!-- /rcp report -->"
#: A marked block: its task and the text between the markers.
BLOCK = re.compile(r"<!-- rcp report: (\w+) results -->\n(.*?)" + re.escape(CLOSE), re.S)
#: The README's columns: (kind, location) of `report_cells.entry`, and the paper's Table I value's place.
#: (Occluding, beyond the paper, is in table.md only: the README stays short.)
COLUMNS = (("none", "none"), ("self", "average"), ("total", "average"))


def opening(task: str) -> str:
    """The marker a task's block starts with."""
    return f"<!-- rcp report: {task} results -->"


def _paper(kind: str, loc: str, method: str) -> float | None:
    """The paper's value of a README column (None: a method or location it lacks)."""
    if kind == "none":
        return PAPER_NO_DISTRACTOR.get(method)
    row = PAPER_TABLE[kind].get(method)
    return row[-1][0] if row and loc == "average" else None


def readme_table(task_cells: list[dict], task: str) -> str:
    """The condensed Markdown table of `task`'s shift-0 cells of the reported scenes.

    Columns: no distractor, then the self-distractor's and all kinds' average over the paper's four
    locations (headed 'self', 'all kinds': the README stays under its size).
    Each entry: success (%) mean over run seeds [95 % Wilson interval over their pooled episodes],
    the best compared row's bold in each distractor column; for `PAPER_TABLE_TASK` the paper's value follows a
    slash (its Table I's decimal; its no-distractor rates are integers; '–' where it has none)."""
    cells = [c for c in reported(task_cells) if abs(c["shift"]) < 1e-9]
    per = grid(cells)
    paper = task == PAPER_TABLE_TASK
    methods = methods_of(task_cells)
    best = {col: max((e.mean for m in methods if (e := entry(per, *col, m)).values), default=None) for col in COLUMNS}
    have, want = grid_count(task_cells, cells)
    count = f", {have} of {want} cells in" if have < want else ""
    lines = [f"| mean [95 %]{count} | no distractor | self | all kinds |",  # (averages: the README prose says so)
             "|---|" + "---|" * len(COLUMNS)]
    for m in rows(task_cells):
        row = []
        for kind, loc in COLUMNS:
            e = entry(per, kind, loc, m)
            bold = (kind != "none" and bool(e.values) and not is_reference(task_cells, m)
                    and bool(np.isclose(e.mean, best[(kind, loc)])))
            text = e.text(bold=bold, std=False, digits=0)
            if paper and not is_reference(task_cells, m):
                theirs, digits = _paper(kind, loc, m), 0 if kind == "none" else 1
                text += " / –" if theirs is None else f" / {theirs:.{digits}f}"
            row.append(text)
        lines.append(f"| {short_name(task_cells, m)} | " + " | ".join(row) + " |")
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
