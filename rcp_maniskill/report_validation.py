"""results/<task>/validation.md: the figures of the validation scenes, on which every choice was made.

The quality gate (`gate.py`), the checkpoints and the recipes were chosen on these scenes, so their
numbers are optimistic by construction: they are shown to make the choices checkable, and no table
reports them (`report_cells.reported`).
"""

from __future__ import annotations

from rcp_maniskill.config.choices import VALIDATION_SCENES
from rcp_maniskill.config.profiles import profile_gated
from rcp_maniskill.config.choices import PROFILES
from rcp_maniskill.gate import GATE_THRESHOLD, GATED_METHODS
from rcp_maniskill.report_cells import profiles_of, provenance, rows, short_name, validation, variants
from rcp_maniskill.stats import summarise

HEADING = (f"Validation figures (scene seed {VALIDATION_SCENES}): every choice — the gate, checkpoints, recipes — "
           "was made on these; no table reports them.")


def gate_lines(task_cells: list[dict]) -> list[str]:
    """Per row × run seed: the no-distractor success on the validation scenes (the gate's input)."""
    none = [c for c in validation(task_cells) if c["distractor"] == "none" and abs(c["shift"]) < 1e-9]
    profiles = [p for p in profiles_of(none) if p in PROFILES]
    gated = tuple(dict.fromkeys(g for p in profiles for g in profile_gated(p))) if profiles else GATED_METHODS
    lines = ["## No distractor: the quality gate's input (`rcp_maniskill/gate.py`)", "",
             f"Success (%) [95 % Wilson interval over the cell's episodes]; the gate asks "
             f"{', '.join(short_name(task_cells, m) for m in gated)} for >= {100 * GATE_THRESHOLD:.0f} % "
             "in every run seed.", "",
             "| | run seed | success (%) | episodes | gate |", "|---|---|---|---|---|"]
    for m in rows(task_cells):
        for seed in sorted({c["seed"] for c in none if c["method"] == m}):
            cells = [c for c in none if c["method"] == m and c["seed"] == seed]
            s = summarise(cells)
            gate = ("–" if m not in gated
                    else "passes" if all(c["success_rate"] >= GATE_THRESHOLD for c in cells) else "**fails**")
            lines.append(f"| {short_name(task_cells, m)} | {seed} | {s.text(std=False)} | {s.episodes} | {gate} |")
    if len(lines) == 6:
        lines.append("| – | – | – | – | – |")
    return lines + [""]


def validation_md(task_cells: list[dict], task: str) -> str:
    """The validation scenes' no-distractor success per row × run seed, and their shift sweep if any."""
    from rcp_maniskill.report_shift import shift_lines

    cells = validation(task_cells)
    lines = [f"# {task}: validation figures (scene seed {VALIDATION_SCENES})", "", HEADING, "",
             provenance(cells), "", *variants(task_cells), *gate_lines(task_cells)]
    sweep = [c for c in cells if c["distractor"] == "none"]
    if any(abs(c["shift"]) > 1e-9 for c in sweep):
        lines += ["## Shift sweep on the validation scenes", "",
                  "Mean ± std over run seeds [95 % Wilson interval over the seeds' pooled episodes].", "",
                  *shift_lines(task_cells, sweep), ""]
    return "\n".join(lines)
