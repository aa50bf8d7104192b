"""The numbers a table entry gives: mean ± std over run seeds, and a 95 % interval over the episodes.

The std says how much the run seeds (the trainings) differ; the Wilson score interval says how far
the pooled episodes pin the success rate down (50 episodes a cell: about ± 11 points at 80 %).
The two answer different questions, so an entry shows both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (fractions in [0, 1]); z = 1.96: 95 %.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0/n or n/n.
    n = 0 (no episode): (0, 1), nothing known."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"{successes} successes out of {n} episodes")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (0.0 if successes == 0 else max(0.0, centre - half)), (1.0 if successes == n else min(1.0, centre + half))


@dataclass
class Summary:
    """One table entry: success % per run seed (or per cell pooled), and the pooled episodes."""

    values: list[float]  # success (%) of each cell behind the entry
    successes: int  # pooled over those cells' episodes
    episodes: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))

    def text(self, bold: bool = False, std: bool = True, digits: int = 1) -> str:
        """`72.0 ± 6.5 [63–79]` (bold: the whole entry; without `std`: `72.0 [63–79]`); `–` when no
        cell is in. The interval is in whole percent: its width is what it says, not its decimals."""
        if not self.values:
            return "–"
        lo, hi = wilson(self.successes, self.episodes)
        s = f"{self.mean:.{digits}f}" + (f" ± {np.std(self.values):.{digits}f}" if std else "")
        s += f" [{100 * lo:.0f}–{100 * hi:.0f}]"
        return f"**{s}**" if bold else s


def summarise(cells: list[dict]) -> Summary:
    """The `Summary` of cell records (their `success_rate` and `episodes`)."""
    return Summary([100.0 * c["success_rate"] for c in cells],
                   sum(bool(e["success"]) for c in cells for e in c["episodes"]),
                   sum(len(c["episodes"]) for c in cells))
