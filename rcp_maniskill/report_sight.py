"""What the cells saw (`saw`, `sight.py`), as the table shows it: where RcP's attention fell, and
what each distractor hid, so that a loss can be read as the policy's or the scene's.

A distractor that hides the tool or a target takes away what any policy needs; one that hides
nothing and still costs success shows what the policy attends to.
"""

from __future__ import annotations

import numpy as np

from rcp_maniskill.config.choices import PAPER_LOCATIONS
from rcp_maniskill.report_cells import KINDS, LOC_TITLES, LOCS

PLACES = ("self", "distractor", "elsewhere")


def _attention(cells: list[dict], place: str) -> float | None:
    """Mean over `cells` of the share of steps RcP's IPA argmax fell on `place` (None: none recorded)."""
    shares = [c["saw"]["attention"][place] for c in cells if (c.get("saw") or {}).get("attention")]
    return float(np.mean(shares)) if shares else None


def _pct(share: float | None) -> str:
    return "–" if share is None else f"{100 * share:.0f} %"


def attention_row(per: dict, kind: str, method: str = "rcp", name: str = "RcP") -> str | None:
    """The table line under a kind's row of an RcP (or a variant of it, `name`): per location (then
    the paper's four together, then occluding) the share of steps whose IPA argmax was on the own
    robot; None if no cell has it (a row that pools no IPA cell)."""
    cols = [[c for c in per.get((kind, loc, method), [])] for loc in PAPER_LOCATIONS]
    cols.append([c for col in cols for c in col])
    cols += [per.get((kind, loc, method), []) for loc in LOCS if loc not in PAPER_LOCATIONS]
    shares = [_attention(col, "self") for col in cols]
    if all(s is None for s in shares):
        return None
    return f"| | *{name} attention on self* | " + " | ".join("–" if s is None else f"*{_pct(s)}*" for s in shares) + " |"


def _visible(cells: list[dict], key: str) -> float | None:
    shares = [c["saw"][key] for c in cells if key in (c.get("saw") or {})]
    return float(np.mean(shares)) if shares else None


def hid_lines(per: dict, methods: list[str], names: dict[str, str] | None = None) -> list[str]:
    """'What the distractor hid': per kind × location, the share of steps with the own tool >= 95 %
    visible and with every target >= 90 % visible (mean over all rows' cells there), and where the
    IPA argmax of each RcP row fell (self / distractor / elsewhere; rows `names` them where there
    are several); [] if no cell records what it saw."""
    body = []
    pooling = [m for m in methods if any(_attention(cells, "self") is not None
                                         for (_, _, row), cells in per.items() if row == m)]
    for kind in KINDS:
        for loc in LOCS:
            cells = [c for m in methods for c in per.get((kind, loc, m), [])]
            tool, targets = _visible(cells, "tool_visible_steps"), _visible(cells, "targets_visible_steps")
            att = {m: [_attention(per.get((kind, loc, m), []), p) for p in PLACES] for m in pooling}
            if tool is None and all(a is None for shares in att.values() for a in shares):
                continue
            parts = [(m, " / ".join(_pct(a).removesuffix(" %") for a in shares) + " %") for m, shares in att.items()
                     if any(a is not None for a in shares)]
            where = ("–" if not parts else parts[0][1] if len(pooling) == 1
                     else "; ".join(f"{(names or {}).get(m, m)} {text}" for m, text in parts))
            body.append(f"| {kind.capitalize()} | {LOC_TITLES[loc]} | {_pct(tool)} | {_pct(targets)} | {where} | "
                        f"{len(cells)} |")
    if not body:
        return []
    return ["## What the distractor hid", "",
            "Share of steps (mean over the cells there, every row's) with the own tool >= 95 % visible and with "
            "every target >= 90 % visible (against the same state rendered without the distractor: "
            "`rcp_maniskill/sight.py`), and where RcP's IPA argmax fell.", "",
            "| | | tool >= 95 % visible | every target >= 90 % visible | RcP attention: self / distractor / elsewhere | cells |",
            "|---|---|---|---|---|---|", *body, ""]
