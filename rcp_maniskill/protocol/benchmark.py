"""`results/<task>/benchmark.md`: each stage's time from the stage log, the protocol planned from it,
each training's epoch speed. (The protocol's own report: `report.py`, below it, writes the tables.)
"""

from __future__ import annotations

from pathlib import Path

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.checkpoints import task_metrics
from rcp_maniskill.config.choices import SEEDS
from rcp_maniskill.layout import stage_log_path, task_results
from rcp_maniskill.protocol.estimate import DEFAULT_MIN, projected_min
from rcp_maniskill.protocol.stage_log import epoch_speed, read_stage_log
from rcp_maniskill.protocol.stages import Protocol
from rcp_maniskill.report import write_reports

HOST_KINDS = {True: "AMX/AVX512-BF16", False: "no AMX"}  # a stage log line's host, by `native_bf16`


def stage_split(log: Path) -> list[tuple[str, str, str, str, str, int, int, float]]:
    """`(stage, its key, host kind, precision, demos, runs, killed runs, minutes)` per stage and host
    kind of a stage log (`stage_log.py`), in first-seen order. A stage resumed after a kill, or run in
    pieces carried from job to job, has several lines; its minutes are their sum (a killed run counts
    up to its last heartbeat; its line names no precision or demos, so the attempt's finished line
    does), or a training's epochs' own time where that is longer (its finished line's
    `train_seconds`: every epoch, also those of the earlier lines). A stage redone after it had
    finished (a new recipe, new code) counts from the redo on: the latest attempt."""
    acc: dict[tuple, dict] = {}
    for r in read_stage_log(log):
        host = r.get("host", {})
        kind = HOST_KINDS[bool(host.get("native_bf16"))]
        a = acc.setdefault((r["stage"], r.get("key", r["stage"]), kind), {})
        if not a or a["finished"]:  # the attempt before had finished: this line starts a new one
            a.update(runs=0, killed=0, wall=0.0, epochs=0.0, amp="-", demos="-")
        a["runs"] += 1
        a["killed"] += r.get("exit") == "killed"
        a["wall"] += r.get("seconds", 0.0) / 60.0
        a["epochs"] = max(a["epochs"], r.get("train_seconds", 0.0) / 60.0)
        a["amp"] = r.get("amp") or a["amp"]
        demos = r.get("num_traj") or r.get("demos")  # a training line's recipe, a collection's count
        a["demos"] = str(demos) if demos else a["demos"]
        a["finished"] = r.get("exit") not in ("killed", "paused")
    return [(stage, key, kind, a["amp"], a["demos"], a["runs"], a["killed"], max(a["wall"], a["epochs"]))
            for (stage, key, kind), a in acc.items()]


def epoch_timings(runs: Path, task: str) -> list[tuple[str, int, float, float, float]]:
    """`(run, epochs, median epoch minutes, median samples/s, epoch hours summed)` per run folder
    `runs/<task>/<method>/seed<s>` from its `metrics.jsonl`. The median is the machine's training
    speed whatever the wall clock also holds (a pause for CI, a kill and reload, a side job)."""
    rows = []
    for (method, seed), epochs in task_metrics(runs, task).items():
        if epochs:
            speed = epoch_speed(epochs)
            rows.append((f"{method}/{seed}", len(epochs), speed["epoch_median_s"] / 60, speed["samples_per_s_median"],
                         sum(e["seconds"] for e in epochs) / 3600))
    return rows


def logged_training_speed(records: list[dict]) -> list[tuple[str, str, str, str, float | None, float | None, float | None]]:
    """`(stage, host kind, precision, epochs, median epoch minutes, median samples/s, epoch hours
    summed)` per training stage and kind of host of a stage log, from its latest line that trained
    (finished, or paused with its run carried: its epochs so far), in the log's order. The medians
    are None on lines written before the log kept them."""
    latest: dict[tuple, dict] = {}
    for r in records:
        if r.get("key", "").startswith("train") and (r.get("exit") == "ok" and r.get("epochs")
                                                     or r.get("exit") == "paused" and r.get("epoch_median_s")):
            latest[(r["stage"], bool(r.get("host", {}).get("native_bf16")))] = r
    rows = []
    for (stage, native), r in latest.items():
        med, paused = r.get("epoch_median_s"), r["exit"] == "paused"
        epochs = f"{r['epochs_done']:g} of {r['epochs_planned']} (paused)" if paused else str(r["epochs"])
        rows.append((stage, HOST_KINDS[native], r.get("amp") or "-", epochs,
                     None if med is None else med / 60, r.get("samples_per_s_median"),
                     None if paused else r.get("train_seconds", 0.0) / 3600))
    return rows


def benchmark_md(task_dir: Path, proto: Protocol, timings: list[tuple[str, int, float, float, float]] = ()) -> str:
    """The task's benchmark summary: its wall-clock split, the protocol as planned from it
    (`estimate.projected_min`, any host's runs), each training stage's speed as its stage line keeps
    it (`logged_training_speed`: git holds it, so a new machine's report keeps every row), and the
    `epoch_timings` of local run folders no stage line covers (if any); the one-run benchmark ratios
    are linked, not copied (they have one home: benchmarks/latest.md)."""
    lines = [f"# {task_dir.name}: benchmark summary", ""]
    log = stage_log_path(task_dir.parent, task_dir.name)
    records = read_stage_log(log)
    if records:
        lines += [f"Stage times of `rcp reproduce` (`{log.name}`; a stage resumed after a kill sums its runs; "
                  "a training stage counts its epochs' own time):", "",
                  "| stage | host | precision | demos | runs (killed) | minutes | default (min) |",
                  "|---|---|---|---|---|---|---|"]
        for stage, key, kind, amp, demos, n, k, minutes in stage_split(log):
            default = DEFAULT_MIN.get(key)
            lines.append(f"| {stage} | {kind} | {amp} | {demos} | {n} ({k}) | {minutes:.1f} | "
                         f"{'' if default is None else f'{default:g}'} |")
        total, per = projected_min(proto)
        lines += ["", f"Projected protocol of {proto.task} (seeds {' '.join(map(str, proto.seeds))}, profile "
                  f"{proto.profile}, from nothing): **{total / 60:.1f} h** (each stage the median of its finished "
                  "runs in the stage log, scaled to the recipe now; a stage this task has not run from the other "
                  "tasks' logs; the default for the rest). Each stage, planned:", "",
                  "| stage | minutes |", "|---|---|"]
        lines += [f"| {key} | {minutes:.0f} |" for key, minutes in per.items()]
        lines.append("")
    logged = logged_training_speed(records)
    if logged:
        lines += ["Training speed of each training stage (its latest line in the stage log that trained: finished, "
                  "or a piece paused with its run carried; the median epoch is unaffected by pauses and restarts, "
                  "which the wall clock above includes; - where the line predates the log's epoch medians):", "",
                  "| stage | host | precision | epochs | median epoch (min) | median samples/s | epochs summed (h) |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {stage} | {kind} | {amp} | {n} | {'-' if med is None else f'{med:.1f}'} | "
                  f"{'-' if sps is None else f'{sps:.1f}'} | {'-' if h is None else f'{h:.2f}'} |"
                  for stage, kind, amp, n, med, sps, h in logged]
        lines.append("")
    # a run folder trained outside `rcp reproduce` (`make demo`, a plain `rcp train`) has no stage line
    unlogged = [t for t in timings if not any(stage.startswith(f"train {t[0].split('/')[0]}") and
                                              stage.endswith(f" {t[0].split('/')[1]}") for stage, *_ in logged)]
    if unlogged:
        lines += ["Training speed from each run's own epoch timings (`runs/<task>/<method>/seed<s>/metrics.jsonl`; "
                  "the median epoch is unaffected by pauses and restarts, which the wall clock above includes):", "",
                  "| run | epochs | median epoch (min) | median samples/s | epochs summed (h) |", "|---|---|---|---|---|"]
        lines += [f"| {run} | {n} | {med:.1f} | {sps:.1f} | {h:.2f} |" for run, n, med, sps, h in unlogged]
        lines.append("")
    lines += ["Speed ratios measured within one run (collection, training, evaluation): "
              "[benchmarks/latest.md](../../benchmarks/latest.md), written by `python benchmarks/run_all.py`.", ""]
    return "\n".join(lines)


def write_benchmarks(results: Path, runs: Path | None, tasks: set[str]) -> list[Path]:
    """Write `benchmark.md` of each of `tasks` under `results` that has a stage log or, under `runs`
    (where `rcp train` wrote; optional), run folders with epoch timings."""
    written = []
    for task in sorted(tasks):
        task_dir = task_results(results, task)
        timings = epoch_timings(runs, task) if runs is not None else []
        if stage_log_path(results, task).exists() or timings:
            proto = Protocol(task, list(SEEDS), "cpu", results=Path(results))
            atomic_write_text(task_dir / "benchmark.md", benchmark_md(task_dir, proto, timings=timings))
            written.append(task_dir / "benchmark.md")
    return written


def write_all_reports(results: Path, runs: Path | None = None) -> list[Path]:
    """`report.write_reports` (tables and plots from the cells), then the `benchmark.md` of each task
    it wrote for: what `rcp report` and the `report` stage write."""
    written = write_reports(results)
    return written + write_benchmarks(results, runs, {p.parent.name for p in written})
