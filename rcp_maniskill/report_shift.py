"""results/<task>/shift.md and shift.png: success vs. rolled horizontal pixel shift (no distractor).

The sweep of the reported scenes; `validation.md` shows the validation scenes' with `shift_lines`.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from rcp_maniskill.atomic import save_figure
from rcp_maniskill.evaluate import SHIFT_SWEEP
from rcp_maniskill.report_cells import (SCENES_LINE, protocol_cuts, provenance, reported, rows_with_floor, short_name,
                                        variants)
from rcp_maniskill.stats import summarise


def shift_values(task_cells: list[dict]) -> dict:
    """`{method: {shift: [cells]}}` over the no-distractor cells given (no scene filter)."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for c in task_cells:
        if c["distractor"] == "none":
            out[c["method"]][round(c["shift"], 2)].append(c)
    return out


def shift_lines(task_cells: list[dict], cells: list[dict], methods: list[str] | None = None) -> list[str]:
    """The sweep's table of `cells` (one scene set): one row per shift, one column per row of the
    task (names from `task_cells`; `methods`: those columns, default: the rows `cells` have)."""
    vals = shift_values(cells)
    methods = [m for m in rows_with_floor(task_cells) if m in vals] if methods is None else methods
    lines = ["| shift | " + " | ".join(short_name(task_cells, m) for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for s in SHIFT_SWEEP:
        lines.append(f"| {100 * s:+.0f} % | " + " | ".join(summarise(vals[m].get(round(s, 2), [])).text() for m in methods) + " |")
    return lines


def shift_md(task_cells: list[dict], task: str) -> str:
    """results/<task>/shift.md: the sweep on the reported scenes."""
    none = [c for c in reported(task_cells) if c["distractor"] == "none"]
    lines = [f"# {task}: success (%) vs. rolled horizontal pixel shift (no distractor)", "",
             provenance(none) + " Mean ± std over run seeds [95 % Wilson interval over the seeds' pooled "
             "episodes]; training used random shifts up to 7 %.", "", SCENES_LINE, "",
             *variants(task_cells), *protocol_cuts(none)]
    if not any(abs(c["shift"]) > 1e-9 for c in none):
        lines += ["**No shifted cell of the reported scenes is in yet** (the validation scenes' sweep: "
                  "[validation.md](validation.md)).", ""]
    columns = [m for m in rows_with_floor(task_cells) if any(c["method"] == m and c["distractor"] == "none" for c in task_cells)]
    return "\n".join(lines + shift_lines(task_cells, none, columns)) + "\n"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def shift_png(task_cells: list[dict], task: str, path: Path) -> None:
    """shift.png: the reported scenes' sweep, mean ± std over run seeds per row."""
    plt = _plt()
    vals = shift_values([c for c in reported(task_cells) if c["distractor"] == "none"])
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for m in [m for m in rows_with_floor(task_cells) if m in vals]:
        xs = [s for s in SHIFT_SWEEP if vals[m].get(round(s, 2))]
        runs = [summarise(vals[m][round(s, 2)]).values for s in xs]
        mean, std = np.array([np.mean(v) for v in runs]), np.array([np.std(v) for v in runs])
        ax.plot(100 * np.array(xs), mean, marker="o", label=short_name(task_cells, m))
        ax.fill_between(100 * np.array(xs), mean - std, mean + std, alpha=0.2)
    if not vals:
        ax.text(0.5, 0.5, "no cells of the reported scenes yet", ha="center", va="center", transform=ax.transAxes)
    ax.axvline(7, color="grey", ls=":", lw=1)
    ax.set(xlabel="rolled pixel shift (% of width)", ylabel="success (%)", ylim=(-2, 102), title=f"{task}: pixel shift")
    if vals:
        ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)
