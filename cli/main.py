"""`rcp`: the command-line interface (thin: parses, validates, calls the library)."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Callable, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Robot-centric Pooling on ManiSkill3.")

TASKS = {"ur5": "RcpReachUR5-v1", "panda": "RcpReachPanda-v1"}


@app.callback()
def _root() -> None:
    """Robot-centric Pooling on ManiSkill3: collect demos, train, evaluate with distractors."""


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def fail(message: str) -> None:
    typer.secho(f"rcp: error: {message}", err=True, fg="red")
    raise typer.Exit(code=2)


def friendly_errors(fn: Callable) -> Callable:
    """Turn expected failures (bad values, missing render device) into one-line errors."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from rcp_maniskill.system import RenderDeviceError

        try:
            return fn(*args, **kwargs)
        except (UsageError, ValueError, FileNotFoundError, RenderDeviceError) as e:
            fail(str(e))

    return wrapper


def task_id(task: str) -> str:
    if task not in TASKS:
        raise UsageError(f"--task {task!r} is not one of {', '.join(TASKS)}")
    return TASKS[task]


@app.command()
@friendly_errors
def render(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    distractor: str = typer.Option("none", help="none | self | franka | plant"),
    loc: str = typer.Option("back_left", help="back_left | back_right | side | front"),
    out: Path = typer.Option(Path("frame.png"), help="PNG file (or, with --grid, the output folder)"),
    seed: int = typer.Option(0, help="episode seed"),
    image_size: int = typer.Option(128, help="observation size in pixels"),
    shift: float = typer.Option(0.0, help="rolled horizontal shift, fraction of the width (-0.5 ... 0.5)"),
    masks: bool = typer.Option(False, help="tint the robot's own mask green and the distractor's red"),
    grid: bool = typer.Option(False, help="write the distractor x location contact sheet for both tasks"),
) -> None:
    """Render one observation frame, or (--grid) the contact sheets under OUT/<task>/."""
    from rcp_maniskill.preview import render_frame, render_grid
    from rcp_maniskill.scene.distractors import check_distractor_args
    from rcp_maniskill.system import check_render_device

    check_distractor_args(distractor, loc)
    check_render_device()
    if grid:
        out_dir = out if out.suffix == "" else out.parent
        for name, tid in TASKS.items():
            path = render_grid(tid, out_dir / name / "distractor_grid.png", seed=seed, image_size=image_size)
            typer.echo(f"wrote {path}")
        return
    import imageio.v3 as iio

    frame = render_frame(task_id(task), distractor, loc, seed, image_size, shift, overlay_masks=masks)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    iio.imwrite(tmp, frame)
    tmp.replace(out)
    typer.echo(f"wrote {out}")


def main(argv: Optional[list[str]] = None) -> None:
    import warnings

    warnings.filterwarnings("ignore", module="gymnasium")
    app(args=argv if argv is not None else sys.argv[1:], prog_name="rcp")


if __name__ == "__main__":
    main()
