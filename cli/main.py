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
from rcp_maniskill.config import TASKS, check_image_size, check_shift, check_task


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
def collect(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    num_traj: Optional[int] = typer.Option(None, "--num-traj", help="number of demos (default: the profile's)"),
    out: Optional[Path] = typer.Option(None, help="output folder (default demos/<task>)"),
    seed: int = typer.Option(0, help="base seed: demo i uses episode seeds derived from (seed, i, attempt)"),
    profile: str = typer.Option("cpu", help="smoke | cpu | paper"),
    workers: int = typer.Option(1, help="processes (rendering uses ~1.2 cores each)"),
    image_size: Optional[int] = typer.Option(None, help="override the profile's image size"),
) -> None:
    """Generate motion-planned reaching demos in ManiSkill's trajectory format (resumable)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from rcp_maniskill.config import CollectConfig
    from rcp_maniskill.demos.collect import collect as run_collect
    from rcp_maniskill.system import check_render_device

    cfg = CollectConfig.from_profile(profile, task=task, num_traj=num_traj, seed=seed, image_size=image_size).validate()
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
def train(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    method: str = typer.Option("rcp", help="rcp | ssm | r3m"),
    data: Optional[list[Path]] = typer.Option(None, help="demos folder (default demos/<task>); repeat to train on several collections"),
    out: Optional[Path] = typer.Option(None, help="runs root (default runs/); the run goes to OUT/<task>/<method>/seed<k>"),
    seed: int = typer.Option(0, help="training seed"),
    profile: str = typer.Option("cpu", help="smoke | cpu | paper"),
    epochs: Optional[int] = typer.Option(None, help="override the profile's epochs"),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="override the profile's batch size"),
    lr: Optional[float] = typer.Option(None, help="override the profile's learning rate"),
    lr_schedule: Optional[str] = typer.Option(None, "--lr-schedule", help="constant | cosine (default: the profile's)"),
    warmup_epochs: Optional[int] = typer.Option(None, "--warmup-epochs", help="RcP: epochs of shifted-copy pairs before crop-and-paste"),
    output_stride: Optional[int] = typer.Option(None, "--output-stride", help="8 | 16 (| 32 with layer4): the feature map's stride (default: the profile's)"),
    cross_negatives: Optional[bool] = typer.Option(None, "--cross-negatives/--paper-negatives",
                                                   help="RcP: add in-batch negatives of the same query / same image (default: the profile's)"),
    width: Optional[int] = typer.Option(None, help="the trunk's base width: 64 (ResNet18) | 32 | 16 (default: the profile's)"),
    ipa_mask_weight: Optional[float] = typer.Option(None, "--ipa-mask-weight",
                                                    help="RcP: weight of the mask-supervised IPA loss (0: the paper's losses; default: the profile's)"),
    ipa_target: Optional[str] = typer.Option(None, "--ipa-target", help="RcP: that loss's target cells: arm (the robot "
                                             "minus its fixed base) | tool (the robot around the TCP) | tool_cell (the one cell holding most of "
                                             "the tool) | tcp (the TCP's own cell) (default: the profile's)"),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="train on frames resized to this size (default: the profile's)"),
    encoder_epochs: Optional[int] = typer.Option(None, "--encoder-epochs", help="RcP: train the encoder alone for this many "
                                                 "epochs first (into OUT/.../encoder), then the policy on it (0: one joint run; default: the profile's)"),
    restarts: Optional[int] = typer.Option(None, "--restarts", help="warm restarts after the run, each a new cosine "
                                           "from --restart-lr into OUT/.../restart<k> (0: none; default: the profile's)"),
    restart_epochs: Optional[int] = typer.Option(None, "--restart-epochs", help="epochs of each warm restart (default: the profile's)"),
    restart_lr: Optional[float] = typer.Option(None, "--restart-lr", help="peak lr of each warm restart (default: the profile's, else --lr)"),
    rcp_stage: str = typer.Option("all", "--rcp-stage", help="RcP: all | joint | encoder | policy: run only this stage of the recipe "
                                   "(encoder: for --encoder-epochs epochs where given or in the profile)"),
    encoder_from: Optional[Path] = typer.Option(None, "--encoder-from", help="RcP policy stage: the trained encoder "
                                                "(an encoder run's checkpoint_best.pt or its shipped weights)"),
    policy_init: Optional[str] = typer.Option(None, "--policy-init", help="RcP policy stage: scratch | encoder: its "
                                              "trunk starts from scratch or as a copy of the encoder's trunk (default: the profile's)"),
    device: str = typer.Option("cpu", help="cpu | cuda"),
    amp: Optional[str] = typer.Option(None, help="none | bf16 | auto: bf16 where the CPU has AMX/AVX512-BF16 or on CUDA, chosen once per run (default: the profile's)"),
    init: Optional[str] = typer.Option(None, help="scratch | imagenet (default: the profile's)"),
    imagenet_weights: Optional[Path] = typer.Option(None, help="local torchvision resnet18 .pth"),
    r3m_weights: Optional[Path] = typer.Option(None, help="local R3M resnet18 checkpoint (keys convnet.*)"),
    init_from: Optional[Path] = typer.Option(None, "--init-from", help="a run folder (its last weights) or a weight "
                                             "file: start from them (same method, task and --seed; e.g. a fresh "
                                             "schedule or --output-stride 8)"),
    max_steps_per_epoch: Optional[int] = typer.Option(None, hidden=True),
) -> None:
    """Train a behaviour-cloning agent (RcP, Spatial-Softmax or R3M-style); resumes after a kill."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from rcp_maniskill.layout import run_dir
    from rcp_maniskill.train import TrainConfig
    from rcp_maniskill.train import train as run_train

    cfg = TrainConfig.from_profile(
        profile, task=task, method=method, seed=seed, epochs=epochs, batch_size=batch_size, lr=lr, lr_schedule=lr_schedule,
        warmup_epochs=warmup_epochs, output_stride=output_stride, cross_negatives=cross_negatives, device=device, amp=amp,
        width=width, ipa_mask_weight=ipa_mask_weight, ipa_target=ipa_target, image_size=image_size,
        init=init, imagenet_weights=str(imagenet_weights) if imagenet_weights else None,
        r3m_weights=str(r3m_weights) if r3m_weights else None, max_steps_per_epoch=max_steps_per_epoch,
        init_from=str(init_from) if init_from else None, encoder_epochs=encoder_epochs, rcp_stage=rcp_stage,
        restarts=restarts, restart_epochs=restart_epochs, restart_lr=restart_lr,
        encoder_from=str(encoder_from) if encoder_from else None, policy_init=policy_init,
    ).validate()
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
    task: str = typer.Option("ur5", help="ur5 | panda"),
    distractor: str = typer.Option("self", help="none | self | franka | plant | all (all adds the no-distractor row)"),
    loc: str = typer.Option("front", help="back_left | back_right | side | front | all"),
    method: Optional[list[str]] = typer.Option(None, help="evaluate only these methods (default: every trained one)"),
    runs: Optional[Path] = typer.Option(None, help="where `rcp train` wrote the runs (default runs/; with no run "
                                                    "of the task there: the shipped weights in OUT/<task>/weights/)"),
    out: Path = typer.Option(Path("results"), help="results root; cells go to OUT/<task>/cells/"),
    episodes: Optional[int] = typer.Option(None, help="episodes per cell (default: the profile's)"),
    seeds: Optional[list[int]] = typer.Option(None, help="run seeds to evaluate (default: all found)"),
    workers: int = typer.Option(1, help="processes (each env uses ~1.2 cores)"),
    shift: float = typer.Option(0.0, help="rolled horizontal pixel shift, fraction of the width"),
    shift_sweep: bool = typer.Option(False, help="no distractor, shifts -10 % ... +35 % in 5 % steps"),
    profile: str = typer.Option("cpu", help="smoke | cpu | paper (episodes, step limit)"),
    eval_seed: int = typer.Option(0, "--seed", help="seed of the paired scenes"),
    video: bool = typer.Option(False, help="save MP4s of the episodes (ManiSkill's recorder)"),
    shard: Optional[str] = typer.Option(None, help="K/N: only every N-th cell from the K-th (K = 0 ... N-1), for N "
                                                   "machines side by side; cells merge by file"),
) -> None:
    """Closed-loop evaluation cells (resumable); `--distractor all --loc all` runs the whole grid."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from rcp_maniskill.evaluate import SHIFT_SWEEP, EvalConfig, check_eval_args, grid_cells, parse_shard, run_grid, shard_cells
    from rcp_maniskill.models.agents import METHODS
    from rcp_maniskill.system import check_render_device
    from rcp_maniskill.checkpoints import weights_to_evaluate

    task_id(task)
    check_eval_args(distractor, loc)
    check_shift(shift)
    for m in method or []:
        if m not in METHODS:
            raise UsageError(f"--method {m!r} is not one of {', '.join(METHODS)}")
    cfg = EvalConfig.from_profile(profile, episodes=episodes, eval_seed=eval_seed).validate()
    part = parse_shard(shard) if shard is not None else None
    ckpts, source = weights_to_evaluate(runs, out, task, method or None, seeds or None)
    if shift_sweep:
        cells = grid_cells(task, list(ckpts), "none", "none", SHIFT_SWEEP)
    else:
        cells = grid_cells(task, list(ckpts), distractor, loc, [shift])
    if part is not None:
        cells = shard_cells(cells, *part)
    typer.echo(f"evaluating {source}" + (f" (shard {shard}: {len(cells)} cells)" if part else ""))
    check_render_device()
    columns = [TextColumn(f"[bold]eval {task}: {len(cells)} cells"), BarColumn(), MofNCompleteColumn(),
               TextColumn("episodes"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn()]
    with Progress(*columns) as progress:
        bar = progress.add_task("eval", total=len(cells) * cfg.episodes)
        records = run_grid(cells, ckpts, cfg, out, workers=workers, video=video,
                           on_progress=lambda d, t: progress.update(bar, completed=d, total=t)).records
    for r in records:
        typer.echo(f"{r['method']:>4} seed{r['seed']} {r['distractor']:>6} @ {r['loc']:<10} shift {r['shift']:+.2f}: "
                   f"success {100 * r['success_rate']:5.1f} %")
    typer.echo(f"cells in {out / task / 'cells'}")


@app.command()
@friendly_errors
def report(
    results: Path = typer.Option(Path("results"), help="results root written by `rcp eval`"),
    runs: Path = typer.Option(Path("runs"), help="where `rcp train` wrote: epoch timings for benchmark.md (if there)"),
) -> None:
    """Regenerate every table and plot from the cell JSONs (never reruns an env)."""
    from rcp_maniskill.report import write_reports

    for path in write_reports(results, runs if runs.is_dir() else None):
        typer.echo(f"wrote {path}")


@app.command()
@friendly_errors
def gate(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    results: Path = typer.Option(Path("results"), help="results root written by `rcp eval`"),
    seeds: Optional[list[int]] = typer.Option(None, help="run seeds to check (default: all evaluated)"),
    threshold: float = typer.Option(0.8, help="minimum no-distractor success of RcP and SSM"),
    runs: Optional[Path] = typer.Option(None, help="where `rcp train` wrote (default runs/, else the shipped weights): "
                                                    "cells of other weights than these do not count"),
) -> None:
    """Exit 3 unless RcP and SSM reach the no-distractor success threshold (the quality bar)."""
    from rcp_maniskill.evaluate import current_cells, load_cells
    from rcp_maniskill.report import quality_gate
    from rcp_maniskill.checkpoints import weights_to_evaluate

    task_id(task)
    if not 0.0 <= threshold <= 1.0:
        raise UsageError(f"--threshold {threshold} must be a success rate in 0 ... 1")
    cells = load_cells(results, task)
    try:
        checkpoints, source = weights_to_evaluate(runs, results, task)
    except FileNotFoundError:
        typer.echo(f"(no checkpoint under {runs or 'runs'}/{task}/ and no shipped weights: the cells are not checked "
                   f"against their weights)")
    else:
        cells, stale = current_cells(cells, checkpoints)
        for c in stale:
            typer.echo(f"{task} {c['method']} seed{c['seed']} {c['distractor']} @ {c['loc']}: its cell was run with "
                       f"other weights than {source} hold for it now; not counted")
    passed, lines = quality_gate(cells, task, seeds or None, threshold=threshold)
    for line in lines:
        typer.echo(line)
    if not passed:
        typer.echo("quality gate not met: the distractor grid is not worth running on these policies", err=True)
        raise typer.Exit(3)
    typer.echo("quality gate met")


@app.command()
@friendly_errors
def reproduce(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    seeds: Optional[list[int]] = typer.Option(None, help="training seeds, e.g. --seeds 0 1 2 (the default)"),
    budget_min: Optional[float] = typer.Option(None, "--budget-min", help="stop cleanly before the first stage that "
                                               "would not finish within this many minutes (a training stage trains to "
                                               "the end and is carried to the next job in results/<task>/carry/; a "
                                               "grid or shift sweep runs cells to the end; default: run every stage)"),
    profile: str = typer.Option("cpu", help="smoke | cpu | paper"),
    demos: Path = typer.Option(Path("demos"), help="demos root (not committed; re-collected when a training stage needs it)"),
    runs: Path = typer.Option(Path("runs"), help="training runs root (checkpoints to resume from)"),
    results: Path = typer.Option(Path("results"), help="results root: shipped weights, cells, tables, the stage log"),
    workers: int = typer.Option(2, help="processes for collection and evaluation"),
    until: Optional[str] = typer.Option(None, help="stop after this stage (a name `rcp status` lists, e.g. 'gate seed0')"),
    only: Optional[list[str]] = typer.Option(None, help="run only these stages (names `rcp status` lists; repeat "
                                             "the option): one job of a cluster array, or a stage out of order"),
) -> None:
    """Run the protocol's next stages (collect, train, gate, grid, shift sweep, explain, report) that fit the budget."""
    from rcp_maniskill.config import load_profile
    from rcp_maniskill.reproduce import GateNotMet, Protocol
    from rcp_maniskill.reproduce import reproduce as run_reproduce
    from rcp_maniskill.system import check_render_device

    from rcp_maniskill.reproduce import check_stage_name

    task_id(task)
    load_profile(profile)
    check_stage_name("--until", until, list(seeds or [0, 1, 2]), profile)
    for name in only or []:
        check_stage_name("--only", name, list(seeds or [0, 1, 2]), profile)
    if budget_min is not None and not budget_min > 0:
        raise UsageError(f"--budget-min {budget_min} must be a positive number of minutes")
    if workers < 1:
        raise UsageError(f"--workers {workers} must be at least 1")
    for flag, path in (("--demos", demos), ("--runs", runs), ("--results", results)):
        check_output_dir(path, flag)
    check_render_device()
    proto = Protocol(task, list(seeds or [0, 1, 2]), profile, demos, runs, results, workers, log=typer.echo)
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
        typer.echo("commit results/ (weights, cells, stages.jsonl, carry/) and rerun `rcp reproduce` in the next job")
    elif only or until:
        typer.echo(f"the selected stages of {task} are done (`rcp status --task {task}` lists the rest): "
                   f"results/{task}/table.md")
    else:
        typer.echo(f"every stage of {task} seeds {' '.join(map(str, proto.seeds))} is done: results/{task}/table.md")


@app.command()
@friendly_errors
def status(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    profile: str = typer.Option("cpu", help="the profile `rcp reproduce` runs (smoke | cpu | paper)"),
    demos: Path = typer.Option(Path("demos"), help="as `rcp reproduce --demos`"),
    runs: Path = typer.Option(Path("runs"), help="as `rcp reproduce --runs`"),
    results: Path = typer.Option(Path("results"), help="as `rcp reproduce --results`"),
    seeds: Optional[list[int]] = typer.Option(None, help="training seeds (default: 0 1 2, as `rcp reproduce`)"),
) -> None:
    """Where `rcp reproduce` stands: each stage done or left, and the minutes left on this kind of host."""
    from rcp_maniskill.config import load_profile
    from rcp_maniskill.reproduce import Protocol, status_rows

    task_id(task)
    load_profile(profile)
    rows, left = status_rows(Protocol(task, list(seeds or [0, 1, 2]), profile, demos, runs, results))
    for row in rows:
        typer.echo(row)
    typer.echo(f"left: ~{left:.0f} min on this kind of host")


@app.command()
@friendly_errors
def explain(
    task: str = typer.Option("ur5", help="ur5 | panda"),
    run: Path = typer.Option(..., help="an RcP run folder (runs/<task>/rcp/seed<k>)"),
    baseline: Optional[Path] = typer.Option(None, help="SSM run folder (default: the sibling ssm/seed<k>)"),
    distractor: str = typer.Option("self", help="self | franka | plant"),
    loc: str = typer.Option("back_left", help="back_left | back_right | side | front"),
    seed: int = typer.Option(0, help="scene seed"),
    out: Path = typer.Option(Path("explain.png"), help="output PNG"),
) -> None:
    """The paper's Fig. 1 panels: input, IPA scores and FullGrad saliency for p+ and p-, SSM saliency."""
    from rcp_maniskill.explain import explain_figure
    from rcp_maniskill.scene.distractors import check_distractor_args
    from rcp_maniskill.system import check_render_device

    task_id(task)
    check_distractor_args(distractor, loc)
    if distractor == "none":
        raise UsageError("--distractor none: explain needs a distractor (self, franka or plant)")
    check_output_dir(out.parent, "--out")
    if out.is_dir() or out.suffix.lower() != ".png":
        raise UsageError(f"--out {out} must be a .png file")
    ckpt = run / "checkpoint_best.pt"
    if not ckpt.exists():
        raise UsageError(f"{ckpt} does not exist: pass --run runs/{task}/rcp/seed<k> after `rcp train`")
    baseline = baseline or run.parent.parent / "ssm" / run.name
    ssm = baseline / "checkpoint_best.pt"
    check_render_device()
    path = explain_figure(task, ckpt, ssm if ssm.exists() else None, distractor, loc, out, seed=seed)
    typer.echo(f"wrote {path}")


def spread_seeds(argv: list[str]) -> list[str]:
    """`--seeds 0 1 2` -> `--seeds 0 --seeds 1 --seeds 2` (click options take one value each).

    Only integers after `--seeds` are taken, and no command has an integer argument, so nothing
    else can be swallowed.
    """
    def is_seed(arg: str) -> bool:
        return arg.lstrip("-").isdigit() and not arg.startswith("--")

    out: list[str] = []
    taking = False
    for i, arg in enumerate(argv):
        if taking and is_seed(arg):
            out += ["--seeds", arg]
            continue
        taking = arg == "--seeds"
        if not taking or i + 1 == len(argv) or not is_seed(argv[i + 1]):
            out.append(arg)  # an option without integers after it goes to click as written
    return out


def main(argv: Optional[list[str]] = None) -> None:
    import warnings

    warnings.filterwarnings("ignore", module="gymnasium")
    app(args=spread_seeds(argv if argv is not None else sys.argv[1:]), prog_name="rcp")


if __name__ == "__main__":
    main()
