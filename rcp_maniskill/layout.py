"""Every on-disk path of the project, in one place.

    runs/<task>/<row>/seed<k>/                    a training run (`rcp train`; <row>: its variant or method)
        config.json  metrics.jsonl  checkpoint_{last,best,partial}.pt  tensorboard/
        encoder/  restart<k>/                     RcP's encoder stage, warm restarts (run folders)
    runs/.stages/<task>.running                   the running stage's heartbeat (`rcp reproduce`)
    results/<task>/
        weights/<row>__seed<k>.pt                 shipped inference weights (one per row x seed; a row
                                                  is a variant, `config/variants.py`: a method is one)
        weights/encoders/<row>__seed<k>.pt        an RcP row's encoder, which its policy stage loads
        cells/<cell name>.json                    one evaluated cell (`rcp eval`)
        stages.jsonl                              the stage log (`rcp reproduce`)
        table.md  shift.md  *.png  benchmark.md   the report (`rcp report`)
        resume/                                   resume state of unfinished stages, deleted when
            cycles/<method>__seed<k>__cycle<c>.pt   the stage is done: the weights a warm restart
            carry/<stage>/                          starts from; a training carried between jobs

Nothing here reads a file's contents; `checkpoints.py` does.
"""

from __future__ import annotations

from pathlib import Path

CHECKPOINT_NAMES = ("last", "best", "partial")


# ---- runs/ ------------------------------------------------------------------------------------------ #
def run_dir(runs: Path, task: str, method: str, seed: int) -> Path:
    """`runs/<task>/<method>/seed<k>`: where one training run lives."""
    return Path(runs) / task / method / f"seed{seed}"


def checkpoint_path(run: Path, which: str = "best") -> Path:
    """`run/checkpoint_<which>.pt` (`which` in last | best | partial)."""
    if which not in CHECKPOINT_NAMES:
        raise ValueError(f"checkpoint {which!r} is not one of {', '.join(CHECKPOINT_NAMES)}")
    return Path(run) / f"checkpoint_{which}.pt"


def init_source_path(init_from: str | Path) -> Path:
    """The file `--init-from` loads: a weight file itself, or a run folder's `checkpoint_last.pt`."""
    path = Path(init_from)
    return path if path.is_file() else checkpoint_path(path, "last")


def metrics_path(run: Path) -> Path:
    """`run/metrics.jsonl`: one line per epoch."""
    return Path(run) / "metrics.jsonl"


def restart_run(run: Path, k: int) -> Path:
    """`run/restart<k>`: the k-th warm restart of a run (a run folder of its own)."""
    return Path(run) / f"restart{k}"


def encoder_run(run: Path) -> Path:
    """`run/encoder`: the encoder stage of a two-stage RcP recipe (a run folder of its own)."""
    return Path(run) / "encoder"


def config_path(run: Path) -> Path:
    """`run/config.json`: the resolved configs, the data and the provenance of a run's first start."""
    return Path(run) / "config.json"


def tensorboard_dir(run: Path) -> Path:
    """`run/tensorboard/`: the metrics' scalars for TensorBoard."""
    return Path(run) / "tensorboard"


def final_checkpoint(run: Path) -> Path:
    """A run's best checkpoint, or that of its last warm restart (`<run>/restart<k>`) where its
    recipe restarts: the policy the recipe ends with."""
    restarts = sorted((int(d.name[7:]), d) for d in Path(run).glob("restart*")
                      if d.name[7:].isdigit() and checkpoint_path(d, "best").exists())
    return checkpoint_path(restarts[-1][1] if restarts else run, "best")


def find_runs(runs_dir: Path, task: str, methods: list[str] | None = None,
              seeds: list[int] | None = None) -> list[tuple[str, int, Path]]:
    """(method, seed, best checkpoint) of every trained run under `runs_dir/<task>/`."""
    root = Path(runs_dir) / task
    found = []
    for ckpt in sorted(root.glob("*/seed*/checkpoint_best.pt")):
        method, seed = ckpt.parent.parent.name, int(ckpt.parent.name[4:])
        ckpt = final_checkpoint(ckpt.parent)
        if (methods is None or method in methods) and (seeds is None or seed in seeds):
            found.append((method, seed, ckpt))
    if not found:
        wanted = "" if methods is None and seeds is None else \
            f" for --method {' '.join(methods or ['*'])} --seeds {' '.join(map(str, seeds or ['*']))}"
        raise FileNotFoundError(f"no checkpoint under {root}/<method>/seed<k>/{wanted}: "
                                f"run `rcp train --task {task}` first")
    return found


def heartbeat_path(runs: Path, task: str) -> Path:
    """The running stage's elapsed time (beside the runs, which outlive a work tree)."""
    return Path(runs) / ".stages" / f"{task}.running"


# ---- results/<task>/ -------------------------------------------------------------------------------- #
def task_results(results: Path, task: str) -> Path:
    return Path(results) / task


def weights_dir(results: Path, task: str) -> Path:
    return Path(results) / task / "weights"


def shipped_path(results: Path, task: str, method: str, seed: int) -> Path:
    """`results/<task>/weights/<method>__seed<k>.pt`."""
    return weights_dir(results, task) / f"{method}__seed{seed}.pt"


def encoder_path(results: Path, task: str, seed: int, row: str = "rcp") -> Path:
    """`results/<task>/weights/encoders/<row>__seed<k>.pt`: the encoder stage of an RcP row (RcP, or a
    variant of it), which its policy stage loads (not an agent to evaluate: its policy branch is untrained)."""
    return weights_dir(results, task) / "encoders" / f"{row}__seed{seed}.pt"


def find_shipped(results: Path, task: str, methods: list[str] | None = None,
                 seeds: list[int] | None = None) -> list[tuple[str, int, Path]]:
    """(method, seed, file) of every shipped weight file under `results/<task>/weights/` ([] if none)."""
    return weight_files(weights_dir(results, task), methods, seeds)


def weight_files(folder: Path, methods: list[str] | None = None,
                 seeds: list[int] | None = None) -> list[tuple[str, int, Path]]:
    """(method, seed, file) of every `<method>__seed<k>.pt` in `folder` ([] if none): a task's
    shipped weights, or a copy of them anywhere (`rcp eval --weights DIR`)."""
    found = []
    for path in sorted(Path(folder).glob("*__seed*.pt")):
        method, _, seed = path.stem.partition("__seed")
        if seed.isdigit() and (methods is None or method in methods) and (seeds is None or int(seed) in seeds):
            found.append((method, int(seed), path))
    return found


def cells_dir(results: Path, task: str) -> Path:
    """`results/<task>/cells/`: one JSON per evaluated cell."""
    return Path(results) / task / "cells"


def cell_path(results: Path, task: str, name: str) -> Path:
    return cells_dir(results, task) / f"{name}.json"


def stage_log_path(results: Path, task: str) -> Path:
    """`results/<task>/stages.jsonl`: one line per stage `rcp reproduce` ran."""
    return Path(results) / task / "stages.jsonl"


def resume_dir(results: Path, task: str) -> Path:
    """`results/<task>/resume/`: what unfinished stages resume from; each entry is deleted when its
    stage is done, so a finished protocol leaves the folder empty."""
    return Path(results) / task / "resume"


def cycle_path(results: Path, task: str, method: str, seed: int, cycle: int) -> Path:
    """`results/<task>/resume/cycles/<method>__seed<k>__cycle<c>.pt`: the weights after schedule
    cycle c (1: the run itself, c: its restart c - 1) of a recipe with warm restarts; restart c
    starts from them. Not a policy the results count (a later cycle is)."""
    return resume_dir(results, task) / "cycles" / f"{method}__seed{seed}__cycle{cycle}.pt"


def carry_dir(results: Path, task: str, stage_name: str) -> Path:
    """`results/<task>/resume/carry/<stage name with underscores>`, e.g. `carry/train_rcp_policy_seed1`."""
    return resume_dir(results, task) / "carry" / stage_name.replace(" ", "_")
