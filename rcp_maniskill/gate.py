"""The quality gate: the distractor grid is worth running only on policies shown to reach.

`rcp gate` and the `gate` stage of `rcp reproduce` check it on the no-distractor cells of the
validation scenes only (a choice never sees the reported scenes). (No heavy import: the CLI reads
the threshold for its help.)
"""

from __future__ import annotations

#: The methods whose no-distractor success gates the distractor grid, and the bar they must reach.
GATED_METHODS = ("rcp", "ssm")
GATE_THRESHOLD = 0.8


def quality_gate(cells: list[dict], task: str, seeds: list[int] | None, methods: tuple[str, ...] = GATED_METHODS,
                 threshold: float = GATE_THRESHOLD) -> tuple[bool, list[str]]:
    """The quality bar: is every `methods` run's no-distractor success >= `threshold`?

    Returns (passed, one line per (method, seed)). A run without its no-distractor cell on the
    validation scenes fails the gate: the grid is worth running only on policies shown to reach.
    """
    from rcp_maniskill.config.choices import VALIDATION_SCENES

    lines, passed = [], True
    none = {(c["method"], c["seed"]): c for c in cells
            if c["distractor"] == "none" and abs(c["shift"]) < 1e-9
            and c.get("scenes", c.get("config", {}).get("eval_seed", VALIDATION_SCENES)) == VALIDATION_SCENES}
    wanted = sorted({s for (_, s) in none} if seeds is None else set(seeds))
    if not wanted:
        return False, [f"{task}: no no-distractor cell on the validation scenes yet: run "
                      f"`rcp eval --task {task} --distractor none --seed {VALIDATION_SCENES}`"]
    for m in methods:
        for s in wanted:
            c = none.get((m, s))
            if c is None:
                passed = False
                lines.append(f"{task} {m} seed{s}: no no-distractor cell")
                continue
            ok = c["success_rate"] >= threshold
            passed &= ok
            lines.append(f"{task} {m} seed{s}: no-distractor success {100 * c['success_rate']:.0f} % "
                         f"(inside the cube {100 * c.get('position_success_rate', float('nan')):.0f} %) "
                         f"{'>=' if ok else '<'} {100 * threshold:.0f} %")
    return passed, lines
