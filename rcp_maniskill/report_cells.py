"""What the report reads from the cells: which scenes count, the rows, the grid, and the headers
that name where the numbers come from (profile, seeds, scenes, layout, training budgets, commits).

Only the reported scenes (`REPORTED_SCENES`, which no choice has seen) reach the tables; the
validation scenes, on which every choice was made, feed `validation.md` alone (`report_validation.py`).
"""

from __future__ import annotations

import datetime as dt
from collections import Counter, defaultdict

from rcp_maniskill.cell_files import cell_scenes
from rcp_maniskill.config.choices import (DISTRACTOR_LOCATIONS, METHOD_NAMES, PAPER_LOCATIONS, REPORTED_SCENES,
                                          SEEDS, SPAWNED_KINDS, VALIDATION_SCENES)
from rcp_maniskill.config.variants import VARIANTS
from rcp_maniskill.stats import Summary, summarise

LOCS = DISTRACTOR_LOCATIONS
LOC_TITLES = {"back_left": "Back(L)", "back_right": "Back(R)", "side": "Side", "front": "Front", "occluding": "Occluding*"}
KINDS = SPAWNED_KINDS
#: The built-in rows in the tables' order: the methods and their variants (`config/variants.py`).
METHOD_ORDER = tuple(VARIANTS)
#: The reference row's method name (`policies.EXPERT`, which a test checks; not imported: that module
#: loads torch, the report reads JSON).
EXPERT = "expert"
REFERENCE_NAME = "Expert (reference)"
#: The proprioception-only floor's method name (`floor.FLOOR`): a row of the no-distractor line and
#: the shift sweep only (it never sees the image: a distractor cannot change what it does).
FLOOR = "proprio"
FLOOR_NAME = "Proprio-only (floor)"
#: The paper's protocol: training seeds per method and episodes per cell.
PROTOCOL_SEEDS, PROTOCOL_EPISODES = 3, 50
OCCLUDING_NOTE = ("\\* beyond the paper: between the camera and the workspace (hides targets and the tool: "
                  "[placement.md](placement.md)); not in the average.")


def reported(cells: list[dict]) -> list[dict]:
    """The cells of the reported scenes: the only ones a table reads."""
    return [c for c in cells if cell_scenes(c) == REPORTED_SCENES]


def validation(cells: list[dict]) -> list[dict]:
    """The cells of the validation scenes (the gate's and every choice's input): `validation.md` alone."""
    return [c for c in cells if cell_scenes(c) == VALIDATION_SCENES]


def is_reference(cells: list[dict], method: str) -> bool:
    """Whether `method` is the reference row (the expert: cells record `reference`)."""
    return method == EXPERT or any(c.get("reference") for c in cells if c["method"] == method)


def is_floor(cells: list[dict], method: str) -> bool:
    """Whether `method` is the proprioception-only floor (its cells record `floor`)."""
    return method == FLOOR or any(c.get("floor") for c in cells if c["method"] == method)


def is_external(cells: list[dict], method: str) -> bool:
    """Whether `method` names an external policy (its cells record `external`)."""
    return any("external" in c for c in cells if c["method"] == method)


def method_order(present) -> list[str]:
    """The built-in methods in their order, then the external policies' names (`rcp eval --policy`)
    in alphabetical order: one row each. (The expert is not a method: `rows` adds it.)"""
    present = set(present) - {EXPERT}
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


def methods_of(cells: list[dict]) -> list[str]:
    """The compared rows of `cells` (every method but the reference)."""
    return [m for m in method_order(c["method"] for c in cells) if not is_reference(cells, m) and not is_floor(cells, m)]


def rows(cells: list[dict]) -> list[str]:
    """The compared rows, then the reference row if `cells` have it."""
    refs = sorted({c["method"] for c in cells if is_reference(cells, c["method"])})
    return methods_of(cells) + refs


def rows_with_floor(cells: list[dict]) -> list[str]:
    """`rows`, then the floor if `cells` have it (the no-distractor line and the shift sweep)."""
    return rows(cells) + sorted({c["method"] for c in cells if is_floor(cells, c["method"])})


def _label(cells: list[dict], method: str) -> str:
    """The full name of `method`'s variant in `cells` (its training config's label)."""
    labels = {c.get("label", METHOD_NAMES.get(method, method)) for c in cells if c["method"] == method}
    return sorted(labels)[0] if labels else METHOD_NAMES.get(method, method)


def short_name(cells: list[dict], method: str) -> str:
    """The short name a table row or plot legend uses: the label's head ('RcP', 'SSM', 'R3M-arch'),
    marked '(external)' for an external policy, 'Expert (reference)' for the reference row;
    `variants` spells the variant out once in the header, so the rows stay readable."""
    if is_reference(cells, method):
        return REFERENCE_NAME
    if is_floor(cells, method):
        return FLOOR_NAME
    if method in VARIANTS and not VARIANTS[method].is_method and not is_external(cells, method):
        return VARIANTS[method].title  # (two rows of one method: the label's head would name both alike)
    head = _label(cells, method).split(" (")[0].split(" + ")[0]
    return f"{head} (external)" if is_external(cells, method) else head


def variants(cells: list[dict]) -> list[str]:
    """A header line naming each row's full variant where the short name does not, or none."""
    named = [f"{short_name(cells, m)} = {_label(cells, m)}" for m in rows(cells)
             if _label(cells, m) != short_name(cells, m) and not is_reference(cells, m)]
    return [f"**Methods:** {'; '.join(named)}.", ""] if named else []


def grid(cells: list[dict]) -> dict[tuple[str, str, str], list[dict]]:
    """`{(kind, loc, method): [cells]}` of the shift-0 cells; kind 'total' pools the spawned kinds
    at each location (the no-distractor cells sit at ('none', 'none', method))."""
    per: dict = defaultdict(list)
    for c in cells:
        if abs(c["shift"]) < 1e-9:
            per[(c["distractor"], c["loc"], c["method"])].append(c)
    for (kind, loc, m), found in list(per.items()):
        if kind in KINDS:
            per[("total", loc, m)] += found
    return per


def entry(per: dict, kind: str, loc: str, method: str) -> Summary:
    """One entry of the grid; loc 'average': the paper's four locations × seeds pooled."""
    locs = PAPER_LOCATIONS if loc == "average" else (loc,)
    return summarise([c for lo in locs for c in per.get((kind, lo, method), [])])


def expected_seeds(cells: list[dict], method: str) -> set[int]:
    """The run seeds a row should have: the protocol's for a built-in method, the ones it has else."""
    have = {c["seed"] for c in cells if c["method"] == method}
    if is_reference(cells, method):
        return have | {0}
    return have if is_external(cells, method) else have | set(SEEDS)


def grid_count(all_cells: list[dict], shown: list[dict]) -> tuple[int, int]:
    """(N, M): of the M cells the grid of `shown` (reported, shift 0) waits for, the N it has.

    M = rows × their seeds × (no distractor + kinds × locations), the rows and seeds from
    `all_cells` (any scenes), so that a grid nothing has reached yet still says what it waits for."""
    places = [("none", "none")] + [(k, loc) for k in KINDS for loc in LOCS]
    want = {(m, s, k, loc) for m in rows(all_cells) for s in expected_seeds(all_cells, m) for k, loc in places}
    have = {(c["method"], c["seed"], c["distractor"], c["loc"]) for c in shown if abs(c["shift"]) < 1e-9} & want
    return len(have), len(want)


def completeness(all_cells: list[dict], shown: list[dict]) -> list[str]:
    """'N of M cells of this grid are in' where the grid of `shown` is partial (`grid_count`), or none."""
    have, want = grid_count(all_cells, shown)
    if have == want:
        return []
    return [f"**Partial: {have} of {want} cells of this grid are in** (rows × run seeds × "
            f"(no distractor + {len(KINDS)} kinds × {len(LOCS)} locations)); – : not yet; an Average "
            "or Total over fewer cells than the grid's pools those it has.", ""]


def protocol_cuts(cells: list[dict]) -> list[str]:
    """A header line naming where `cells` fall short of the paper's protocol (seeds, episodes), or none.

    Seeds are counted per entry (distractor, location, shift): while a seed's grid is partial, the
    entries it has reached average one seed more than the rest, and the line says how many."""
    cuts = []
    for m in methods_of(cells):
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
    smoke = {c.get("train_config", {}).get("profile") for c in cells if not is_reference(cells, c["method"])} == {"smoke"}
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


def _commits_label(commits: list[str]) -> str:
    """The commits that made the cells, as short hashes: the full ones are in each cell file (a
    commit with uncommitted changes, `<hash>-dirty`, counts as its commit)."""
    commits = sorted({c[:10] for c in commits})
    if len(commits) == 1:
        return f"commit {commits[0][:10]}"
    return f"{len(commits)} commits ({', '.join(c[:10] for c in commits)}; full hashes in the cell files)"


def profiles_of(cells: list[dict]) -> list[str]:
    """The settings profiles the compared rows were trained with (external and reference rows have none)."""
    return sorted({c.get("train_config", {}).get("profile", "?") for c in cells
                   if "external" not in c and not is_reference(cells, c["method"])})


def provenance(cells: list[dict]) -> str:
    """Profile, run seeds, episodes and commits of the cells a table is made of (its header)."""
    seeds = sorted({c["seed"] for c in cells})
    episodes = sorted({len(c["episodes"]) for c in cells})
    commits = sorted({str(c.get("git_commit")) for c in cells})
    return (f"Profile {', '.join(profiles_of(cells) or ['–'])} · run seeds {seeds} ({len(seeds)}) · episodes per cell "
            f"{', '.join(map(str, episodes)) or '–'} · {_commits_label(commits) if commits else 'no commit'} · "
            f"generated {dt.date.today().isoformat()} by `rcp report` from {len(cells)} cell files.")


SCENES_LINE = (f"**Scenes:** reported scenes: scene seed {REPORTED_SCENES}, which no choice has seen; choices were "
               f"made on the validation scenes, seed {VALIDATION_SCENES} ([validation.md](validation.md)).")


def layout_line(cells: list[dict]) -> list[str]:
    """Where the distractors stood: the task's layout, checked before any policy ran there; in bold
    where cells of one (kind, location) record different placements."""
    spots: dict = defaultdict(set)
    for c in cells:
        if c["distractor"] != "none" and c.get("placement"):
            spots[(c["distractor"], c["loc"])].add(tuple(sorted(c["placement"].items())))
    moved = [f"{k} {loc}" for (k, loc), s in sorted(spots.items()) if len(s) > 1]
    line = ("**Distractor layout:** the placements of [placement.md](placement.md), checked by the placement rule "
            "before any policy ran there (each cell records where its distractor stood).")
    if moved:
        line += f" **Cells of one entry stood at different placements: {', '.join(moved)}.**"
    return [line, ""]


def _budget(profile: str, task: str, row: str) -> tuple[int, str]:
    """A row's training budget from the profile: (its policy's epochs, how the header says it: the
    policy's epochs, its warm restarts, RcP's encoder stage counted apart)."""
    from rcp_maniskill.config.train import TrainConfig

    t = TrainConfig.from_profile(profile, task=task, variant=row)
    policy = t.epochs + t.restarts * t.restart_epochs
    s = f"{t.epochs}"
    if t.restarts:
        s += f" + {t.restarts} warm restarts × {t.restart_epochs} = {policy} policy epochs"
    if t.encoder_epochs and t.method == "rcp":
        s += f"{'' if t.restarts else ' policy epochs'} + {t.encoder_epochs} encoder epochs"
    return policy, s


def budget_lines(cells: list[dict], task: str) -> list[str]:
    """The training budget of each built-in row from its profile, and the demos; in bold when the
    rows' budgets differ (a difference may then be the budget's, not the method's)."""
    from rcp_maniskill.config.collect import CollectConfig

    lines = []
    built_in = [m for m in methods_of(cells) if m in METHOD_ORDER and not is_external(cells, m)]
    for profile in profiles_of([c for c in cells if c["method"] in built_in]):
        if profile == "?":
            continue
        budgets = {m: _budget(profile, task, m) for m in built_in}
        demos = CollectConfig.from_profile(profile, task=task, seed=0).num_traj
        text = ", ".join(f"{short_name(cells, m)} {b}" for m, (_, b) in budgets.items()) + f", of {demos} demos"
        head = (f"**the rows' training budgets differ: {text}**" if len({p for p, _ in budgets.values()}) > 1
                else f"one policy budget for every row: {text} (epochs)")
        lines += [f"Profile {profile}: {head}.", ""]
    return lines
