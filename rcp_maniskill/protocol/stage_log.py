"""The stage log `results/<task>/stages.jsonl`: one line per stage a job ran (or began), committed.

Each line records the stage, its key (what times are pooled by), the host's CPU (`system.cpu_summary`),
the profile, its wall-clock seconds and how it ended (`exit`: ok | paused | killed | failed (...) |
gate not met), with what the stage measured (epochs, demos, cells, the training's speed). The estimates
(`estimate.py`) and `benchmark.md` (`benchmark.py`) are read off it; this module is its one reader
and appender.
"""

from __future__ import annotations

import statistics
from pathlib import Path

from rcp_maniskill.atomic import append_jsonl, read_jsonl


def read_stage_log(path: Path) -> list[dict]:
    """Every line of a stage log ([] where there is none yet)."""
    return read_jsonl(path)


def append_stage_log(path: Path, record: dict) -> None:
    """Append one line, atomically."""
    append_jsonl(path, record)


def epoch_speed(epochs: list[dict]) -> dict:
    """The training speed a stage line keeps of its run's finished epochs (`metrics.jsonl`): the
    median epoch and samples/s, which a pause or a side job inflating one epoch leaves alone. The
    line, not the run folder, is what outlives the machine (`benchmark.md` reads them from it)."""
    if not epochs:
        return {}
    return dict(epoch_median_s=round(statistics.median(e["seconds"] for e in epochs), 1),
                samples_per_s_median=round(statistics.median(e["samples_per_s"] for e in epochs), 1))


def stage_minutes(record: dict) -> float:
    """A stage log line's minutes: its wall clock, or its epochs' own time when the training ran
    before the stage (a resumed or separate `rcp train`, or pieces carried from earlier jobs) — the
    median epoch times the epochs where the line keeps it: pieces trained on a slower host, a
    pause or a side job inflate one epoch's time and the sum, not the median."""
    median = record.get("epoch_median_s")
    trained = median * record["epochs"] if median and record.get("epochs") else record.get("train_seconds", 0.0)
    return max(record.get("seconds", 0.0), trained) / 60.0


def host_id(host: dict) -> str:
    """A stage log line's `host` as one comparable value: lines of one machine (its CPU model, cores
    and speed flags) have the same."""
    return repr(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in host.items()))


def latest_finished(log: list[dict]) -> list[dict]:
    """The lines of a stage log that plan: of each stage (per task and host) its latest finished line
    that measured something. A stage redone after it had finished (a new recipe, new code) counts
    from the redo on, as `benchmark.stage_split` reads the log too."""
    latest: dict[tuple, dict] = {}
    for i, r in enumerate(log):
        if r.get("exit") == "ok" and r.get("cells", 1) > 0:  # (a line that found every cell done measured nothing)
            latest[(r.get("task"), r.get("key"), r.get("stage") or i, host_id(r.get("host", {})))] = r
    return list(latest.values())
