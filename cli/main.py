"""`rcp`: the command-line interface (thin: parses, validates, calls the library)."""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Callable, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Robot-centric Pooling on ManiSkill3.")

from rcp_maniskill.atomic import check_output_dir
from rcp_maniskill.cli.argv import spread_lists
from rcp_maniskill.cli.options import config_options
from rcp_maniskill.config.choices import (DISTRACTOR_KINDS, DISTRACTOR_LOCATIONS, IMAGE_SIZE, PROFILES, REPORTED_SCENES, SEEDS,
                                          SPAWNED_KINDS, TASKS, VALIDATION_SCENES, check_image_size, check_shift,
                                          check_task, one_of)
from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.gate import GATE_THRESHOLD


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
        except (NotADirectoryError, IsADirectoryError, PermissionError) as e:  # a path that cannot be used
            fail(f"{e.filename}: {e.strerror}")

    return wrapper


def task_id(task: str) -> str:
    """Env id of `--task`; a ValueError naming the allowed names otherwise (one-line error)."""
    return check_task(task)


def check_scene_seed(seed: int) -> int:
    """`--seed` of a rendered scene: the 31-bit range ManiSkill draws its episode seeds from (numpy's
    RandomState refuses a negative one with a traceback)."""
    if not 0 <= seed < 2**31:
        raise UsageError(f"--seed {seed} must be an integer in 0 ... {2**31 - 1}")
    return seed


@app.command()
@friendly_errors
def render(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    distractor: str = typer.Option("none", help=one_of(DISTRACTOR_KINDS)),
    loc: str = typer.Option("back_left", help=one_of(DISTRACTOR_LOCATIONS)),
    out: Path = typer.Option(Path("frame.png"), help="PNG file (or, with --grid, the output folder)"),
    seed: int = typer.Option(0, help="episode seed"),
    image_size: int = typer.Option(IMAGE_SIZE, help="observation size in pixels"),
    shift: float = typer.Option(0.0, help="rolled horizontal shift, fraction of the width (-0.5 ... 0.5)"),
    masks: bool = typer.Option(False, help="tint the robot's own mask green and the distractor's red"),
    grid: bool = typer.Option(False, help="write the distractor x location contact sheet for both tasks"),
) -> None:
    """Render one observation frame, or (--grid) the contact sheets under OUT/<task>/."""
    from rcp_maniskill.preview import render_frame, render_grid
    from rcp_maniskill.scene.distractors import CLI_FLAGS, check_distractor_args
    from rcp_maniskill.system import check_render_device

    check_distractor_args(distractor, loc, CLI_FLAGS)
    check_scene_seed(seed)
    check_image_size(image_size)
    check_shift(shift)
    if grid:
        out_dir = check_output_dir(out if out.suffix == "" else out.parent, "--out")
    else:
        task_id(task)
        if out.is_dir() or out.suffix.lower() != ".png":
            raise UsageError(f"--out {out} must be a .png file (or pass --grid for a folder)")
        check_output_dir(out.parent, "--out")
    check_render_device()
    if grid:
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


@app.command()
@friendly_errors
@config_options(CollectConfig, "collect")
def collect(
    out: Optional[Path] = typer.Option(None, help="output folder (default demos/<task>)"),
    workers: int = typer.Option(1, help="processes (rendering uses ~1.2 cores each)"),
    **settings,
) -> None:
    """Generate motion-planned reaching demos in ManiSkill's trajectory format (resumable)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from rcp_maniskill.demos.collect import collect as run_collect
    from rcp_maniskill.system import check_render_device

    cfg = CollectConfig.from_profile(**settings)
    task = cfg.task
    out = out or Path("demos") / task
    check_render_device()
    start = {}
    columns = [TextColumn("[bold]collect {task.fields[name]}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]:.2f} traj/s"), TextColumn("failures {task.fields[failures]}"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    with Progress(*columns) as progress:
        bar = progress.add_task("collect", total=cfg.num_traj, name=task, rate=0.0, failures=0)

        def on_progress(done: int, total: int, failures: int) -> None:
            import time

            start.setdefault("t", time.time())
            start.setdefault("done", done)
            dt = max(time.time() - start["t"], 1e-6)
            progress.update(bar, completed=done, failures=failures, rate=(done - start["done"]) / dt)

        meta = run_collect(cfg, out, workers=workers, on_progress=on_progress)
    r = meta["rcp"]
    typer.echo(f"{out}: {len(meta['episodes'])} demos, {r['failures']} failed attempts "
               f"(failure rate {100 * r['failure_rate']:.1f} %)")


@app.command()
@friendly_errors
def inspect(
    data: Path = typer.Argument(..., help="a folder written by `rcp collect`"),
    sheet: Optional[Path] = typer.Option(None, help="contact sheet PNG (default DATA/contact_sheet.png)"),
) -> None:
    """Print dataset statistics and write a contact sheet of frames with the robot mask overlaid."""
    from rich.console import Console
    from rich.table import Table

    from rcp_maniskill.demos.inspect import ACTION_NAMES, contact_sheet, summarize

    s = summarize(data)
    console = Console()
    console.print(f"[bold]{data}[/bold]  {s['env_id']}: {s['episodes']} episodes, {s['steps_total']} steps "
                  f"(mean {s['steps_mean']:.1f}, min {s['steps_min']}, max {s['steps_max']}), "
                  f"success {100 * s['success_rate']:.0f} %, planner/expert failure rate "
                  f"{100 * s['failure_rate']:.1f} % ({s['failed_attempts']} failed attempts), "
                  f"{s['backgrounds']} backgrounds, robot mask {100 * s['robot_mask_fraction']:.1f} % of pixels")
    table = Table("action", "mean", "std", "min", "max")
    for i, name in enumerate(ACTION_NAMES):
        table.add_row(name, *(f"{s[k][i]:+.3f}" for k in ("action_mean", "action_std", "action_min", "action_max")))
    console.print(table)
    path = contact_sheet(data, sheet or Path(data) / "contact_sheet.png")
    console.print(f"wrote {path}")


@app.command()
@friendly_errors
@config_options(TrainConfig, "train")
def train(
    data: Optional[list[Path]] = typer.Option(None, help="demos folder (default demos/<task>); repeat to train on several collections"),
    out: Optional[Path] = typer.Option(None, help="runs root (default runs/); the run goes to OUT/<task>/<row>/seed<k> "
                                                  "(<row>: --variant, else --method)"),
    **settings,
) -> None:
    """Train a behaviour-cloning agent (RcP, Spatial-Softmax or R3M-style); resumes after a kill."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from rcp_maniskill.layout import run_dir
    from rcp_maniskill.training.loop import train as run_train

    cfg = TrainConfig.from_profile(**settings).validate()
    task, method, seed = cfg.task, cfg.row, cfg.seed
    data = (data[0] if len(data) == 1 else list(data)) if data else Path("demos") / task
    target = run_dir(check_output_dir(out or Path("runs"), "--out"), task, method, seed)
    columns = [TextColumn("[bold]{task.fields[name]}"), TextColumn("epoch {task.fields[epoch]}"), BarColumn(),
               TextColumn("{task.fields[rate]:.1f} samples/s"), TextColumn("{task.fields[losses]}"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    with Progress(*columns) as progress:
        bar = progress.add_task("train", total=None, name=f"{task}/{method}/seed{seed}", epoch="-", rate=0.0, losses="")

        def on_step(s: dict) -> None:
            if progress.tasks[bar].total is None or s["run"] != progress.tasks[bar].fields.get("run"):  # (RcP: per stage)
                progress.update(bar, total=s["steps"] * (s["epochs"] - s["epoch"]), completed=0, run=s["run"])
            losses = " ".join(f"{k} {s[k]:.3f}" for k in ("policy", "moco", "recon", "mask") if k in s)
            progress.update(bar, advance=1, epoch=f"{s['epoch'] + 1}/{s['epochs']}", rate=s["samples_per_s"], losses=losses)

        metrics = run_train(cfg, data, target, log=progress.console.print, on_step=on_step)
    if int(os.environ.get("RANK", "0")) == 0:
        typer.echo(f"{target}: " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items() if isinstance(v, float)))


@app.command(name="eval")
@friendly_errors
def eval_(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    distractor: str = typer.Option("self", help=f"{one_of(DISTRACTOR_KINDS + ('all',))} (all adds the no-distractor row)"),
    loc: str = typer.Option("front", help=one_of(DISTRACTOR_LOCATIONS + ("all",))),
    method: Optional[list[str]] = typer.Option(None, help="evaluate only these rows: methods or variants of them (default: every trained one)"),
    runs: Optional[Path] = typer.Option(None, help="where `rcp train` wrote the runs (default runs/; with no run "
                                                    "of the task there: the shipped weights, as --weights)"),
    weights: Optional[Path] = typer.Option(None, help="a folder of shipped weight files <method>__seed<k>.pt "
                                                       "(default: results/<task>/weights/)"),
    policy: Optional[str] = typer.Option(None, help="MODULE:FACTORY: evaluate your own policy (FACTORY() returns "
                                                     "obs -> (6,) twist); see docs/evaluate-your-own-policy.md"),
    name: Optional[str] = typer.Option(None, help="with --policy: the method name of its cells and table row"),
    out: Path = typer.Option(Path("results"), help="results root; cells go to OUT/<task>/cells/"),
    episodes: Optional[int] = typer.Option(None, help="episodes per cell (default: the profile's)"),
    seeds: Optional[list[int]] = typer.Option(None, help="run seeds to evaluate (default: all found)"),
    workers: int = typer.Option(1, help="processes (each env uses ~1.2 cores)"),
    shift: float = typer.Option(0.0, help="rolled horizontal pixel shift, fraction of the width"),
    shift_sweep: bool = typer.Option(False, help="no distractor, shifts -10 % ... +35 % in 5 % steps"),
    profile: str = typer.Option("cpu", help=f"{one_of(PROFILES)} (episodes, step limit)"),
    eval_seed: int = typer.Option(REPORTED_SCENES, "--seed", help=f"scene seed of the paired episodes: {REPORTED_SCENES} "
                                  f"the reported scenes (the tables), {VALIDATION_SCENES} the validation scenes (every "
                                  f"choice: the gate, checkpoints, recipes)"),
    video: bool = typer.Option(False, help="save MP4s of the episodes (ManiSkill's recorder)"),
    shard: Optional[str] = typer.Option(None, help="K/N: only every N-th cell from the K-th (K = 0 ... N-1), for N "
                                                   "machines side by side; cells merge by file"),
    rerun: bool = typer.Option(False, help="evaluate the cells again even where OUT holds them for these weights"),
) -> None:
    """Closed-loop evaluation cells (resumable); `--distractor all --loc all` runs the whole grid."""
    from rcp_maniskill.cli.eval_cmd import check_external_flags, echo_summary, eval_weights, with_progress
    from rcp_maniskill.evaluate import SHIFT_SWEEP, check_eval_args, check_grid, grid_cells, parse_shard, run_grid, shard_cells
    from rcp_maniskill.config.eval import EvalConfig
    from rcp_maniskill.config.variants import VARIANTS
    from rcp_maniskill.system import check_render_device

    task_id(task)
    check_eval_args(distractor, loc)
    check_shift(shift)
    for m in method or []:
        if m not in VARIANTS:
            raise UsageError(f"--method {m!r} is not one of {', '.join(VARIANTS)}")
    cfg = EvalConfig.from_profile(profile, episodes=episodes, eval_seed=eval_seed)
    part = parse_shard(shard) if shard is not None else None
    if workers < 1:
        raise UsageError(f"--workers {workers} must be at least 1")
    if policy is None and name is not None:
        raise UsageError(f"--name {name!r} names an external policy: pass --policy MODULE:FACTORY with it")
    check_output_dir(out, "--out")
    if policy is not None:
        from rcp_maniskill.external import all_current, check_first_action, load_external, run_external_grid

        name = check_external_flags(policy, name, runs, weights, method, seeds, workers)
        ext = load_external(policy)
        keys, source = [(name, 0)], f"{policy} as {name!r} (external)"
    else:
        ckpts, source = eval_weights(runs, weights, task, method or None, seeds or None)
        keys = list(ckpts)
    sweep = ("none", "none", SHIFT_SWEEP) if shift_sweep else (distractor, loc, [shift])
    cells = grid_cells(task, keys, *sweep, scenes=cfg.eval_seed)
    if part is not None:
        cells = shard_cells(cells, *part)
    check_render_device()
    if policy is not None:  # its first action checked before the progress bar, before any cell (unless none runs)
        if cells and (rerun or not all_current(cells, ext, out)):
            check_first_action(ext, policy, cells[0], cfg.eval_seed)
        run = lambda on: run_external_grid(cells, ext, cfg, out, rerun=rerun, video=video, on_progress=on)  # noqa: E731
    else:
        shas = check_grid(cells, ckpts, out, workers)  # every input checked before the progress bar is drawn
        run = lambda on: run_grid(cells, ckpts, cfg, out, workers=workers, video=video, shas=shas,  # noqa: E731
                                  rerun=rerun, on_progress=on)
    typer.echo(f"evaluating {source}" + (f" (shard {shard}: {len(cells)} cells)" if part else ""))
    grid = with_progress(task, len(cells), len(cells) * cfg.episodes, run)
    echo_summary(grid.records, len(cells), grid.ran, cfg.episodes, out, task)


@app.command()
@friendly_errors
def report(
    results: Path = typer.Option(Path("results"), help="results root written by `rcp eval`"),
    runs: Path = typer.Option(Path("runs"), help="where `rcp train` wrote: epoch timings for benchmark.md (if there)"),
) -> None:
    """Regenerate every table and plot from the cell JSONs (never reruns an env), and the results
    tables between the `<!-- rcp report: <task> results -->` markers of the README.md beside --results."""
    from rcp_maniskill.readme import write_readme_tables
    from rcp_maniskill.protocol.benchmark import write_all_reports

    if not results.is_dir():
        what = "is a file" if results.exists() else "does not exist"
        raise UsageError(f"--results {results} {what}: pass the folder `rcp eval --out` wrote the cells under "
                         f"(<task>/cells/; default: results)")
    for path in write_all_reports(results, runs if runs.is_dir() else None) + write_readme_tables(results):
        typer.echo(f"wrote {path}")


@app.command()
@friendly_errors
def gate(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    results: Path = typer.Option(Path("results"), help="results root written by `rcp eval`"),
    seeds: Optional[list[int]] = typer.Option(None, help="run seeds to check (default: all evaluated)"),
    threshold: float = typer.Option(GATE_THRESHOLD, help="minimum no-distractor success of the gated rows"),
    runs: Optional[Path] = typer.Option(None, help="where `rcp train` wrote (default runs/, else the shipped weights): "
                                                    "cells of other weights than these do not count"),
    profile: str = typer.Option("cpu", help=f"{one_of(PROFILES)}: its `[protocol] gated` rows are checked "
                                            "(cpu: RcP and SSM)"),
) -> None:
    """Exit 3 unless the profile's gated rows reach the no-distractor success threshold (the quality bar)."""
    from rcp_maniskill.cell_files import current_cells, load_cells
    from rcp_maniskill.config.profiles import profile_gated
    from rcp_maniskill.gate import quality_gate
    from rcp_maniskill.cli.eval_cmd import eval_weights

    task_id(task)
    gated = profile_gated(profile)
    if not 0.0 <= threshold <= 1.0:
        raise UsageError(f"--threshold {threshold} must be a success rate in 0 ... 1")
    cells = load_cells(results, task)
    try:
        checkpoints, source = eval_weights(runs, None, task, None, None, results)
    except (FileNotFoundError, ValueError):
        typer.echo(f"(no checkpoint under {runs or 'runs'}/{task}/ and no shipped weights: the cells are not checked "
                   f"against their weights)")
    else:
        cells, stale = current_cells(cells, checkpoints)
        for c in stale:
            typer.echo(f"{task} {c['method']} seed{c['seed']} {c['distractor']} @ {c['loc']}: its cell was run with "
                       f"other weights than {source} hold for it now; not counted")
    passed, lines = quality_gate(cells, task, seeds or None, gated, threshold=threshold)
    for line in lines:
        typer.echo(line)
    if not passed:
        typer.echo("quality gate not met: the distractor grid is not worth running on these policies", err=True)
        raise typer.Exit(3)
    typer.echo("quality gate met")


@app.command()
@friendly_errors
def reproduce(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    seeds: Optional[list[int]] = typer.Option(None, help=f"training seeds, e.g. --seeds {' '.join(map(str, SEEDS))} (the default)"),
    budget_min: Optional[float] = typer.Option(None, "--budget-min", help="stop cleanly before the first stage that "
                                               "would not finish within this many minutes (a training stage trains to "
                                               "the end and is carried to the next job in results/<task>/resume/carry/; "
                                               "a grid or shift sweep runs cells to the end; default: run every stage)"),
    profile: str = typer.Option("cpu", help=one_of(PROFILES)),
    demos: Path = typer.Option(Path("demos"), help="demos root (not committed; re-collected when a training stage needs it)"),
    runs: Path = typer.Option(Path("runs"), help="training runs root (checkpoints to resume from)"),
    results: Path = typer.Option(Path("results"), help="results root: shipped weights, cells, tables, the stage log"),
    workers: int = typer.Option(2, help="processes for collection and evaluation"),
    until: Optional[str] = typer.Option(None, help="stop after this stage (a name `rcp status` lists, e.g. 'gate seed0')"),
    only: Optional[list[str]] = typer.Option(None, help="run only these stages (names `rcp status` lists; repeat "
                                             "the option): one job of a cluster array, or a stage out of order"),
) -> None:
    """Run the protocol's next stages (collect, train, gate, grid, shift sweep, explain, report) that fit the budget."""
    from rcp_maniskill.config.profiles import load_profile
    from rcp_maniskill.protocol.runner import GateNotMet, check_stage_name
    from rcp_maniskill.protocol.runner import reproduce as run_reproduce
    from rcp_maniskill.protocol.stages import Protocol, check_seeds
    from rcp_maniskill.system import check_render_device

    task_id(task)
    load_profile(profile)
    seeds = check_seeds(seeds or list(SEEDS))
    check_stage_name("--until", until, seeds, profile)
    for name in only or []:
        check_stage_name("--only", name, seeds, profile)
    if budget_min is not None and not budget_min > 0:
        raise UsageError(f"--budget-min {budget_min} must be a positive number of minutes")
    if workers < 1:
        raise UsageError(f"--workers {workers} must be at least 1")
    for flag, path in (("--demos", demos), ("--runs", runs), ("--results", results)):
        check_output_dir(path, flag)
    check_render_device()
    proto = Protocol(task, seeds, profile, demos, runs, results, workers, log=typer.echo)
    try:
        outcome = run_reproduce(proto, budget_min, until, only)
    except GateNotMet as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(3)
    for verb, name in outcome.events:  # (in the job's order: a gate shows where it was checked)
        typer.echo(f"{verb}: {name}")
    if outcome.left:
        typer.echo(f"stopped: {outcome.stopped_because}")
        typer.echo(f"left ({len(outcome.left)}): {', '.join(outcome.left)}")
        typer.echo("keep results/ (weights, cells, stages.jsonl, resume/) for the next job and rerun `rcp reproduce` there")
    elif only or until:
        typer.echo(f"the selected stages of {task} are done (`rcp status --task {task}` lists the rest): "
                   f"results/{task}/table.md")
    else:
        typer.echo(f"every stage of {task} seeds {' '.join(map(str, proto.seeds))} is done: results/{task}/table.md")


@app.command()
@friendly_errors
def status(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    profile: str = typer.Option("cpu", help=f"the profile `rcp reproduce` runs ({one_of(PROFILES)})"),
    demos: Path = typer.Option(Path("demos"), help="as `rcp reproduce --demos`"),
    runs: Path = typer.Option(Path("runs"), help="as `rcp reproduce --runs`"),
    results: Path = typer.Option(Path("results"), help="as `rcp reproduce --results`"),
    seeds: Optional[list[int]] = typer.Option(None, help=f"training seeds (default: {' '.join(map(str, SEEDS))}, as `rcp reproduce`)"),
) -> None:
    """Where `rcp reproduce` stands: each stage done or left, and the minutes left on this host."""
    from rcp_maniskill.config.profiles import load_profile
    from rcp_maniskill.protocol.stages import Protocol, check_seeds
    from rcp_maniskill.protocol.status import status_rows

    task_id(task)
    load_profile(profile)
    rows, left = status_rows(Protocol(task, check_seeds(seeds or list(SEEDS)), profile, demos, runs, results))
    for row in rows:
        typer.echo(row)
    typer.echo(f"left: ~{left:.0f} min on this host")


@app.command()
@friendly_errors
def explain(
    task: str = typer.Option("ur5", help=one_of(TASKS)),
    run: Path = typer.Option(..., help="an RcP run folder (runs/<task>/rcp/seed<k>)"),
    baseline: Optional[Path] = typer.Option(None, help="SSM run folder (default: the sibling ssm/seed<k>)"),
    distractor: str = typer.Option("self", help=one_of(SPAWNED_KINDS)),
    loc: str = typer.Option("back_left", help=one_of(DISTRACTOR_LOCATIONS + ("all",)) + " (all: one row each)"),
    seed: int = typer.Option(0, help="scene seed"),
    out: Path = typer.Option(Path("explain.png"), help="output PNG"),
) -> None:
    """The paper's Fig. 1 panels: input, IPA scores and FullGrad saliency for p+ and p-, SSM saliency."""
    from rcp_maniskill.explain import explain_figure
    from rcp_maniskill.scene.distractors import CLI_FLAGS, check_distractor_args
    from rcp_maniskill.system import check_render_device

    task_id(task)
    check_distractor_args(distractor, DISTRACTOR_LOCATIONS[0] if loc == "all" else loc, CLI_FLAGS)
    if distractor == "none":
        raise UsageError("--distractor none: explain needs a distractor (self, franka or plant)")
    check_scene_seed(seed)
    check_output_dir(out.parent, "--out")
    if out.is_dir() or out.suffix.lower() != ".png":
        raise UsageError(f"--out {out} must be a .png file")
    ckpt = run / "checkpoint_best.pt"
    if not ckpt.exists():
        raise UsageError(f"--run {run}: {ckpt} does not exist: pass --run runs/{task}/rcp/seed<k> after `rcp train`")
    ssm = (baseline or run.parent.parent / "ssm" / run.name) / "checkpoint_best.pt"
    if baseline is not None and not ssm.exists():  # (the default sibling may be missing: panel (f) says so)
        raise UsageError(f"--baseline {baseline}: {ssm} does not exist: pass an SSM run folder (runs/{task}/ssm/seed<k>)")
    check_render_device()
    locs = list(DISTRACTOR_LOCATIONS) if loc == "all" else loc
    path = explain_figure(task, ckpt, ssm if ssm.exists() else None, distractor, locs, out, seed=seed)
    typer.echo(f"wrote {path}")


from rcp_maniskill.cli.demo_cmd import demo as _demo  # noqa: E402  (its own file: this one is long enough)

app.command(name="demo")(friendly_errors(_demo))


def main(argv: Optional[list[str]] = None) -> None:
    import warnings

    warnings.filterwarnings("ignore", module="gymnasium")
    app(args=spread_lists(argv if argv is not None else sys.argv[1:], app), prog_name="rcp")


if __name__ == "__main__":
    main()
