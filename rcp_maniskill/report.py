"""`rcp report`: every table and plot from the cell JSONs alone (never reruns an env).

    results/<task>/table.md               the paper's Table I layout, ours beside the paper's
    results/<task>/shift.md, shift.png    success vs. rolled pixel shift, mean +- std over seeds
    results/<task>/translation_error.png  paired TCP deviation with vs. without the self-distractor

Cells of other weights than a task's shipped weights (`results/<task>/weights/`) are not counted.
(`benchmark.md`, the stage times of `rcp reproduce`, is the protocol's: `protocol/benchmark.py`.)
"""

from __future__ import annotations

import datetime as dt
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from rcp_maniskill.atomic import atomic_write_text, save_figure
from rcp_maniskill.evaluate import SHIFT_SWEEP, load_cells
from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, METHOD_NAMES, METHODS, SPAWNED_KINDS

LOCS = DISTRACTOR_LOCATIONS
LOC_TITLES = {"back_left": "Back(L)", "back_right": "Back(R)", "side": "Side", "front": "Front"}
KINDS = SPAWNED_KINDS
METHOD_ORDER = METHODS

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
#: The paper's protocol: training seeds per method and episodes per cell.
PROTOCOL_SEEDS, PROTOCOL_EPISODES = 3, 50


def method_order(present) -> list[str]:
    """The built-in methods in their order, then the external policies' names (`rcp eval --policy`)
    in alphabetical order: one row each."""
    present = set(present)
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


def _methods(cells: list[dict]) -> list[str]:
    return method_order(c["method"] for c in cells)


def is_external(cells: list[dict], method: str) -> bool:
    """Whether `method` names an external policy (its cells record `external`)."""
    return any("external" in c for c in cells if c["method"] == method)


def _label(cells: list[dict], method: str) -> str:
    """The full name of `method`'s variant in `cells` (its training config's label)."""
    labels = {c.get("label", METHOD_NAMES.get(method, method)) for c in cells if c["method"] == method}
    return sorted(labels)[0] if labels else METHOD_NAMES.get(method, method)


def short_name(cells: list[dict], method: str) -> str:
    """The short name a table row or plot legend uses: the label's head ('RcP', 'SSM', 'R3M-arch'),
    marked '(external)' for an external policy; `variants` spells the variant out once in the
    header, so the rows stay readable."""
    head = _label(cells, method).split(" (")[0].split(" + ")[0]
    return f"{head} (external)" if is_external(cells, method) else head


def variants(cells: list[dict]) -> list[str]:
    """A header line naming each method's full variant where the short name does not, or none."""
    named = [f"{short_name(cells, m)} = {_label(cells, m)}" for m in _methods(cells) if _label(cells, m) != short_name(cells, m)]
    return [f"**Methods:** {'; '.join(named)}.", ""] if named else []


def _fmt(values: list[float], bold: bool = False) -> str:
    if not values:
        return "–"
    s = f"{np.mean(values):.1f} ± {np.std(values):.1f}"
    return f"**{s}**" if bold else s


def grid_values(cells: list[dict]) -> dict:
    """`{(kind, loc, method): [success % per run seed]}` for the shift-0 cells (kind 'total' pooled)."""
    per: dict = defaultdict(list)
    for c in cells:
        if abs(c["shift"]) > 1e-9:
            continue
        per[(c["distractor"], c["loc"], c["method"])].append(100.0 * c["success_rate"])
    methods = method_order(m for (_, _, m) in per)
    for loc in LOCS:
        for m in methods:
            vals = [v for k in KINDS for v in per.get((k, loc, m), [])]
            if vals:
                per[("total", loc, m)] = vals
    return per


def protocol_cuts(cells: list[dict]) -> list[str]:
    """A header line naming where `cells` fall short of the paper's protocol (seeds, episodes), or none.

    Seeds are counted per entry (distractor, location, shift): while a seed's grid is partial, the
    entries it has reached average one seed more than the rest, and the line says how many."""
    cuts = []
    for m in _methods(cells):
        seeds: dict = defaultdict(set)  # the seeds behind each entry (distractor, location, shift)
        for c in cells:
            if c["method"] == m:
                seeds[(c["distractor"], c["loc"], round(c["shift"], 2))].add(c["seed"])
        counts = Counter(len(s) for s in seeds.values())  # {seeds: entries}
        least = min(counts)
        if least < PROTOCOL_SEEDS and not is_external(cells, m):  # (an external policy has no training seeds)
            more = [f"{n} in {k} of {len(seeds)} entries" for n, k in sorted(counts.items()) if n != least]
            cuts.append(f"{short_name(cells, m)} {least} of {PROTOCOL_SEEDS} training seeds" + (f" ({', '.join(more)})" if more else ""))
    short = sorted({len(c["episodes"]) for c in cells if len(c["episodes"]) < PROTOCOL_EPISODES})
    if short:
        cuts.append(f"{', '.join(map(str, short))} instead of {PROTOCOL_EPISODES} episodes in some cells")
    if not cuts:
        return []
    smoke = {c.get("train_config", {}).get("profile") for c in cells} == {"smoke"}
    why = ("the smoke profile checks the pipeline; its numbers are not a result" if smoke
           else "the run continues: `rcp reproduce` resumes")
    return [f"**Protocol cut:** {'; '.join(cuts)} ({why}).", ""]


def mixed_demos(cells: list[dict]) -> list[str]:
    """A header line naming the seeds whose methods were trained on different demos, or none.

    A seed's methods are compared on the same scenes; they should also have learned from the same
    collection (the cells' `data_fingerprint`), else a difference may be the data's, not the method's.
    """
    mixed = []
    for seed in sorted({c["seed"] for c in cells}):
        by_demos: dict = defaultdict(set)
        for c in cells:
            if c["seed"] == seed and c.get("data_fingerprint"):
                by_demos[c["data_fingerprint"]].add(short_name(cells, c["method"]))
        if len(by_demos) > 1:
            mixed.append(f"seed {seed}: " + "; ".join(f"{', '.join(sorted(labels))} on demos {fp}"
                                                      for fp, labels in sorted(by_demos.items())))
    if not mixed:
        return []
    return [f"**Trained on different demos:** {' · '.join(mixed)} (retrain to compare like with like).", ""]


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
        avg = {m: [own[(m, s, loc)] for loc in LOCS if (m, s, loc) in own] for m in ("rcp", "ssm")}
        if all(len(v) == len(LOCS) for v in avg.values()):
            gaps[s] = float(np.mean(avg["rcp"]) - np.mean(avg["ssm"]))
    if gaps:
        paper, source = paper_self_gap(task)
        per_seed = ", ".join(f"seed {s} {g:+.1f}" for s, g in gaps.items())
        lines += [f"**RcP − SSM with the self-distractor** (average over the locations): {np.mean(list(gaps.values())):+.1f} "
                  f"points ({per_seed}); {source}: {paper:+.1f}.", ""]
    dev = paired_deviation(cells)
    if dev:
        parts = [f"{short_name(cells, m)} median {100 * np.median(dev[m]):.1f} cm, {100 * np.mean(np.array(dev[m]) < 0.01):.0f} % "
                 f"within 1 cm ({len(dev[m])} episodes)" for m in method_order(dev)]
        lines += ["**Paired TCP deviation with vs. without the self-distractor** (the same scene and run; "
                  f"`translation_error.png`): {'; '.join(parts)}.", ""]
    return lines


def _commits_label(commits: list[str]) -> str:
    """The commits that made the cells, as short hashes: the full ones are in each cell file."""
    if len(commits) == 1:
        return f"commit {commits[0][:10]}"
    return f"{len(commits)} commits ({', '.join(c[:10] for c in commits)}; full hashes in the cell files)"


def _provenance(cells: list[dict]) -> str:
    """Profile, run seeds, episodes and commits of the cells a table is made of (its header)."""
    seeds = sorted({c["seed"] for c in cells})
    episodes = sorted({len(c["episodes"]) for c in cells})
    commits = sorted({str(c.get("git_commit")) for c in cells})
    profiles = sorted({c.get("train_config", {}).get("profile", "?") for c in cells if "external" not in c}) or ["–"]
    return (f"Profile {', '.join(profiles)} · run seeds {seeds} ({len(seeds)}) · episodes per cell "
            f"{', '.join(map(str, episodes))} · {_commits_label(commits)} · generated {dt.date.today().isoformat()} "
            f"by `rcp report` from {len(cells)} cell files.")


def table_md(task_cells: list[dict], task: str) -> str:
    cells = [c for c in task_cells if abs(c["shift"]) < 1e-9]
    methods = _methods(cells)
    vals = grid_values(cells)
    lines = [
        f"# {task}: reaching success (%) with unseen distractors",
        "",
        _provenance(cells) + " Each entry: mean ± std over run seeds (Average: over locations × seeds); best per "
        "column in bold.",
        "",
        *variants(cells),
        *protocol_cuts(cells),
        *mixed_demos(cells),
        "**No distractor:** " + ", ".join(
            f"{short_name(cells, m)} {_fmt(vals.get(('none', 'none', m), []))}" for m in methods),
        "",
        "| | | " + " | ".join(LOC_TITLES[loc] for loc in LOCS) + " | Average |",
        "|---|---|" + "---|" * (len(LOCS) + 1),
    ]
    for kind in (*KINDS, "total"):
        rows = {m: [vals.get((kind, loc, m), []) for loc in LOCS] for m in methods}
        for m in methods:
            rows[m].append([v for loc_vals in rows[m][: len(LOCS)] for v in loc_vals])
        best = [max((np.mean(rows[m][i]) for m in methods if rows[m][i]), default=None) for i in range(len(LOCS) + 1)]
        for j, m in enumerate(methods):
            entries = [_fmt(rows[m][i], bold=bool(rows[m][i]) and np.isclose(np.mean(rows[m][i]), best[i]))
                       for i in range(len(LOCS) + 1)]
            head = f"**{kind.capitalize()}**" if j == 0 else ""
            lines.append(f"| {head} | {short_name(cells, m)} | " + " | ".join(entries) + " |")
    lines += ["", *self_distractor_lines(cells, task)]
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
        "| | | " + " | ".join(LOC_TITLES[loc] for loc in LOCS) + " | Average |",
        "|---|---|" + "---|" * (len(LOCS) + 1),
    ]
    for kind, block in PAPER_TABLE.items():
        for j, (m, row) in enumerate(block.items()):
            head = f"**{kind.capitalize()}**" if j == 0 else ""
            lines.append(f"| {head} | {METHOD_NAMES[m]} | " + " | ".join(f"{a:.1f} ± {b:.1f}" for a, b in row) + " |")
    return lines


def shift_values(task_cells: list[dict]) -> dict:
    """`{method: {shift: [success % per seed]}}` over the no-distractor cells."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for c in task_cells:
        if c["distractor"] == "none":
            out[c["method"]][round(c["shift"], 2)].append(100.0 * c["success_rate"])
    return out


def shift_md(task_cells: list[dict], task: str) -> str:
    vals = shift_values(task_cells)
    methods = method_order(vals)
    lines = [f"# {task}: success (%) vs. rolled horizontal pixel shift (no distractor)", "",
             _provenance([c for c in task_cells if c["distractor"] == "none"]) + " Mean ± std over run seeds; "
             "training used random shifts up to 7 %.", "",
             *variants(task_cells),
             *protocol_cuts([c for c in task_cells if c["distractor"] == "none"]),
             "| shift | " + " | ".join(short_name(task_cells, m) for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for s in SHIFT_SWEEP:
        lines.append(f"| {100 * s:+.0f} % | " + " | ".join(_fmt(vals[m].get(round(s, 2), [])) for m in methods) + " |")
    return "\n".join(lines) + "\n"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def shift_png(task_cells: list[dict], task: str, path: Path) -> None:
    plt = _plt()
    vals = shift_values(task_cells)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for m in method_order(vals):
        xs = [s for s in SHIFT_SWEEP if vals[m].get(round(s, 2))]
        mean = np.array([np.mean(vals[m][round(s, 2)]) for s in xs])
        std = np.array([np.std(vals[m][round(s, 2)]) for s in xs])
        ax.plot(100 * np.array(xs), mean, marker="o", label=short_name(task_cells, m))
        ax.fill_between(100 * np.array(xs), mean - std, mean + std, alpha=0.2)
    ax.axvline(7, color="grey", ls=":", lw=1)
    ax.set(xlabel="rolled pixel shift (% of width)", ylabel="success (%)", ylim=(-2, 102), title=f"{task}: pixel shift")
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)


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
    plt = _plt()
    dev = paired_deviation(task_cells)
    fig, ax = plt.subplots(figsize=(5, 3.4))
    bins = np.linspace(0, 0.3, 31)
    for m in method_order(dev):
        d = np.clip(np.array(dev[m]), 0, 0.3)
        ax.hist(100 * d, bins=100 * bins, alpha=0.5, label=f"{short_name(task_cells, m)} (mean {100 * np.mean(dev[m]):.1f} cm)")
    ax.set(xlabel="TCP deviation with vs. without self-distractor (cm)", ylabel="episodes",
           title=f"{task}: paired translation deviation")
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)


def counted_cells(cells: list[dict], results: Path, task: str) -> list[dict]:
    """The cells that describe the shipped weights: a cell of a (method, seed) that has a shipped
    file counts only if it was run with that file; the others count as they are."""
    from rcp_maniskill.evaluate import current_cells
    from rcp_maniskill.layout import find_shipped

    shipped = {(m, s): p for m, s, p in find_shipped(results, task)}
    if not shipped:
        return cells
    own = [c for c in cells if (c["method"], c["seed"]) in shipped]
    current, _ = current_cells(own, shipped)
    return [c for c in cells if (c["method"], c["seed"]) not in shipped] + current


def write_reports(results: Path) -> list[Path]:
    """Regenerate the tables and plots of every task folder under `results`."""
    written = []
    for task_dir in sorted(p for p in Path(results).iterdir() if (p / "cells").is_dir()):
        task = task_dir.name
        cells = counted_cells(load_cells(results, task), results, task)
        if not cells:
            continue
        if any(c["distractor"] != "none" for c in cells) or any(abs(c["shift"]) < 1e-9 for c in cells):
            atomic_write_text(task_dir / "table.md", table_md(cells, task))
            written.append(task_dir / "table.md")
        if any(abs(c["shift"]) > 1e-9 for c in cells):
            atomic_write_text(task_dir / "shift.md", shift_md(cells, task))
            shift_png(cells, task, task_dir / "shift.png")
            written += [task_dir / "shift.md", task_dir / "shift.png"]
        if paired_deviation(cells):
            translation_png(cells, task, task_dir / "translation_error.png")
            written.append(task_dir / "translation_error.png")
    if not written:
        raise FileNotFoundError(f"no cell files under {results}/<task>/cells/: run `rcp eval` first")
    return written
