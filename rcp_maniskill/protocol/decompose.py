"""The protocol's `decompose` stage: the failure decomposition of the first seed's RcP (`decomposition.py`).

Three counterfactual conditions (`COUNTERFACTUALS`) × every location, with the self-distractor, on
the reported scenes; each (condition, location) is one cell file under
`results/<task>/decomposition/`, run by a pool of `workers` processes, a cell starting only when it
is expected to end before the job's deadline. The other two bars of the figure need no run: `real`
is the grid's own cell (the same policy, scenes and distractor: the decomposition's `real`
condition reproduces it episode for episode) and `clean` the grid's no-distractor cell (the twin's
frame is that scene without the distractor). `results/<task>/decomposition.png` is drawn from all five.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Callable

from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS, REPORTED_SCENES
from rcp_maniskill.deadline import Deadline, as_deadline

#: What the stage runs (the `real` and `clean` bars are the grid's cells).
COUNTERFACTUALS = ("attention_oracle", "occlusion_removed", "receptive_field_clean")
DECOMPOSE_KIND = "self"
DECOMPOSE_METHOD = "rcp"


def figure_path(results: Path, task: str) -> Path:
    return Path(results) / task / "decomposition.png"


def _want(task: str, weights: Path, loc: str, episodes: int, max_steps: int) -> dict:
    from rcp_maniskill.cell_files import placement_of
    from rcp_maniskill.checkpoints import file_sha
    from rcp_maniskill.decomposition import DEFAULT_K

    return dict(checkpoint_sha256=file_sha(weights), episodes_requested=episodes, eval_seed=REPORTED_SCENES,
                max_steps=max_steps, k=DEFAULT_K, placement=placement_of(task, DECOMPOSE_KIND, loc))


def _is_done(path: Path, want: dict) -> bool:
    """Read only (unlike `decomposition.is_current`, nothing is moved): whether `path` holds `want`."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return all(rec.get(k) == v for k, v in want.items())


def decompose_jobs(task: str, weights: Path, results: Path, episodes: int, max_steps: int) -> tuple[list, int]:
    """The (condition, location) cells not yet done for these weights and this layout, and how many
    cells the stage has in all."""
    from rcp_maniskill.decomposition import cell_path

    jobs = [(c, loc) for loc in DISTRACTOR_LOCATIONS for c in COUNTERFACTUALS
            if not _is_done(cell_path(results, task, c, DECOMPOSE_KIND, loc),
                            _want(task, weights, loc, episodes, max_steps))]
    return jobs, len(COUNTERFACTUALS) * len(DISTRACTOR_LOCATIONS)


def _one(args) -> str:
    import warnings

    warnings.filterwarnings("ignore")
    from rcp_maniskill.decomposition import run_decomposition

    task, weights, condition, loc, episodes, cfg, results = args
    run_decomposition(task, weights, DECOMPOSE_KIND, [loc], [condition], episodes, REPORTED_SCENES, cfg,
                      out=results, log=lambda s: None)
    return f"{condition} {loc}"


def grid_references(task: str, results: Path, weights: Path) -> list[dict]:
    """The `real` and `clean` bars: the grid's cells of these weights, relabelled as conditions."""
    from rcp_maniskill.checkpoints import file_sha
    from rcp_maniskill.evaluate import Cell

    sha, out = file_sha(weights), []
    for loc in DISTRACTOR_LOCATIONS:
        for condition, (kind, where) in (("real", (DECOMPOSE_KIND, loc)), ("clean", ("none", "none"))):
            path = Cell(task, DECOMPOSE_METHOD, 0, kind, where, 0.0, REPORTED_SCENES).path(results)
            if path.exists():
                rec = json.loads(path.read_text())
                if rec.get("checkpoint_sha256") == sha:
                    out.append(dict(rec, condition=condition, loc=loc, distractor=DECOMPOSE_KIND,
                                    eval_seed=REPORTED_SCENES, checkpoint=str(weights)))
    return out


def run_decompose_stage(task: str, weights: Path, results: Path, cfg, workers: int = 2,
                        deadline: float | Deadline | None = None,
                        log: Callable[[str], None] = print) -> tuple[int, int]:
    """Run the cells left (each resumable), then draw the figure; returns (cells run, cells left)."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from rcp_maniskill.decomposition import CONDITIONS, load_decomposition, plot_decomposition
    from rcp_maniskill.system import limit_threads, threads_per_worker

    deadline = as_deadline(deadline)
    jobs, _ = decompose_jobs(task, weights, results, cfg.episodes, cfg.max_steps)
    pending, seconds, ran = iter(jobs), [], 0
    n = max(1, min(workers, len(jobs)))
    if jobs:
        with ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=limit_threads,
                                 initargs=(threads_per_worker(n),)) as pool:
            started: dict = {}

            def submit() -> None:
                if deadline is not None and (deadline.signalled is not None or
                                             (seconds and not deadline.fits(sum(seconds) / len(seconds)))):
                    return
                job = next(pending, None)
                if job is not None:
                    started[pool.submit(_one, (task, weights, *job, cfg.episodes, cfg, results))] = time.time()

            for _ in range(n):
                submit()
            while started:
                done, _ = wait(list(started), return_when=FIRST_COMPLETED)
                for f in done:
                    log(f"  decompose {task}: {f.result()} done")
                    seconds.append(time.time() - started.pop(f))
                    ran += 1
                    submit()
    left = len(decompose_jobs(task, weights, results, cfg.episodes, cfg.max_steps)[0])
    records = load_decomposition(results, task, DECOMPOSE_KIND, DISTRACTOR_LOCATIONS, CONDITIONS)
    records += grid_references(task, results, weights)
    if records:
        plot_decomposition(records, figure_path(results, task))
    return ran, left
