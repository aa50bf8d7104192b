"""`rcp demo`: the shipped weights on a small grid, beside the committed figures and the paper's
(registered on the app by `cli/main.py`; bad values raise `ValueError`, a one-line error there)."""

from __future__ import annotations

from pathlib import Path

import typer

from rcp_maniskill.config.choices import TASKS, one_of


def demo(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    episodes: int = typer.Option(10, help="paired episodes per cell (the committed cells have 50)"),
    workers: int = typer.Option(2, help="processes"),
    out: Path = typer.Option(Path("results/demo"), help="where the demo's cells and demo.md go (not results/)"),
    results: Path = typer.Option(Path("results"), help="the committed results: shipped weights and cells"),
) -> None:
    """RcP and SSM (run seed 0, shipped weights): no distractor and the self-distractor at every
    location, a few episodes each, the contact sheet, and a table beside the committed and the paper's."""
    from rcp_maniskill.atomic import check_output_dir
    from rcp_maniskill.cli.eval_cmd import with_progress
    from rcp_maniskill.config.choices import check_task
    from rcp_maniskill.demo import demo_cells, demo_report, run_demo
    from rcp_maniskill.preview import render_grid
    from rcp_maniskill.system import check_render_device

    check_task(task)
    if episodes < 1:
        raise ValueError(f"--episodes {episodes} must be at least 1")
    if workers < 1:
        raise ValueError(f"--workers {workers} must be at least 1")
    if out.resolve() == results.resolve():
        raise ValueError(f"--out {out} is the committed results root: the demo writes elsewhere (default results/demo)")
    check_output_dir(out, "--out")
    check_render_device()
    sheet = render_grid(TASKS[task], out / task / "distractor_grid.png")
    typer.echo(f"wrote {sheet}")
    n = len(demo_cells(task))
    records = with_progress(task, n, n * episodes,
                            lambda on: run_demo(task, out, results, episodes, workers, on_progress=on))
    path = demo_report(task, records, out, results)
    typer.echo(path.read_text())
    typer.echo(f"wrote {path}")
