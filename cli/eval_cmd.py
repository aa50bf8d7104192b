"""`rcp eval`'s work past parsing: which weights (or which external policy), the run, the summary.

Kept out of `main.py` (thin: options and checks). Every refusal is a `ValueError`, which
`friendly_errors` prints as one line with exit code 2, raised before anything is written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer

from rcp_maniskill.layout import weights_dir

#: Where `rcp eval` finds a task's shipped weights without `--runs` or `--weights`.
DEFAULT_RESULTS = Path("results")


def shipped_folder(weights: Path, task: str) -> Path:
    """`--weights DIR`: DIR itself holds `<method>__seed<k>.pt`, or DIR is a results root that holds
    them in `DIR/<task>/weights/` (a copy of `results/`)."""
    if not weights.exists():
        raise ValueError(f"--weights {weights} does not exist: pass a folder of <method>__seed<k>.pt files "
                         f"(default: {weights_dir(DEFAULT_RESULTS, task)})")
    if not weights.is_dir():
        raise ValueError(f"--weights {weights} is a file: pass the folder that holds it")
    nested = weights_dir(weights, task)
    return nested if not list(weights.glob("*__seed*.pt")) and nested.is_dir() else weights


def shipped_weights(folder: Path, task: str, methods: Optional[list[str]], seeds: Optional[list[int]],
                    flag: str) -> dict[tuple[str, int], Path]:
    """`{(method, seed): file}` of the weight files in `folder` (`ValueError` naming `flag` if none)."""
    from rcp_maniskill.layout import weight_files

    found = {(m, s): p for m, s, p in weight_files(folder, methods, seeds)}
    if not found:
        wanted = "" if methods is None and seeds is None else \
            f" for --method {' '.join(methods or ['*'])} --seeds {' '.join(map(str, seeds or ['*']))}"
        raise ValueError(f"{flag} {folder} holds no shipped weights (<method>__seed<k>.pt){wanted}")
    return found


def eval_weights(runs: Optional[Path], weights: Optional[Path], task: str, methods: Optional[list[str]],
                 seeds: Optional[list[int]], results: Path = DEFAULT_RESULTS) -> tuple[dict[tuple[str, int], Path], str]:
    """What `rcp eval` evaluates (and whose cells `rcp gate` counts): `--runs` (the best checkpoints
    `rcp train` wrote), `--weights DIR` (shipped weight files), or by default the runs in `runs/`
    and, with none of the task there, the task's shipped weights in `<results>/<task>/weights/`.
    `--out` only says where the cells go."""
    from rcp_maniskill.layout import find_runs

    if runs is not None and weights is not None:
        raise ValueError(f"--runs {runs} and --weights {weights}: pass one (checkpoints of `rcp train`, or shipped weights)")
    if weights is not None:
        folder = shipped_folder(weights, task)
        return shipped_weights(folder, task, methods, seeds, "--weights"), f"the shipped weights in {folder}"
    try:
        found = find_runs(runs or Path("runs"), task, methods, seeds)
    except FileNotFoundError:
        if runs is not None:
            raise
        default = weights_dir(results, task)
        if not default.is_dir():
            raise ValueError(f"no run under runs/{task}/ and no shipped weights in {default}/: pass --weights DIR "
                             f"(a folder of <method>__seed<k>.pt files), or --runs the folder `rcp train` wrote") from None
        return shipped_weights(default, task, methods, seeds, "no run under runs/ and"), f"the shipped weights in {default}"
    return {(m, s): p for m, s, p in found}, f"the runs in {runs or Path('runs')}"


def check_external_flags(policy: str, name: Optional[str], runs: Optional[Path], weights: Optional[Path],
                         methods: Optional[list[str]], seeds: Optional[list[int]], workers: int) -> str:
    """`--policy` evaluates one policy under `--name`: the flags that pick built-in weights, and more
    than one worker, do not go with it. Returns the checked name."""
    from rcp_maniskill.external import check_name

    for flag, value in (("--runs", runs), ("--weights", weights), ("--method", methods), ("--seeds", seeds)):
        if value:
            raise ValueError(f"--policy {policy!r} and {flag}: an external policy is evaluated alone, under --name")
    if workers != 1:
        raise ValueError(f"--workers {workers}: an external policy runs in this process (--workers 1)")
    return check_name(name)


def with_progress(task: str, cells: int, total: int, run: Callable[[Callable[[int, int], None]], object]):
    """`run(on_progress)` under the episodes' progress bar; returns what it returns."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = [TextColumn(f"[bold]eval {task}: {cells} cells"), BarColumn(), MofNCompleteColumn(),
               TextColumn("episodes"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    with Progress(*columns) as progress:
        bar = progress.add_task("eval", total=total)
        return run(lambda d, t: progress.update(bar, completed=d, total=t))


def echo_summary(records: list[dict], cells: int, ran: int, episodes: int, out: Path, task: str) -> None:
    """Each cell's success, how many were read and how many run, and where the cells are. A call
    that only read current cells says so, and how to run them again."""
    for r in records:
        typer.echo(f"{r['method']:>4} seed{r['seed']} {r['distractor']:>6} @ {r['loc']:<10} shift {r['shift']:+.2f}: "
                   f"success {100 * r['success_rate']:5.1f} %")
    typer.echo(f"{cells - ran} cells read, {ran * episodes} episodes run")
    if cells and not ran:
        typer.echo(f"every requested cell was already current in {out / task / 'cells'}: pass --rerun to evaluate "
                   f"them again, or another --out")
    typer.echo(f"cells in {out / task / 'cells'}")
