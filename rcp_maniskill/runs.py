"""Training runs on disk: run folders, checkpoints and their digests, the per-epoch metrics.

Every reader of a run — `rcp train` (resume), `rcp eval` (which weights a cell used), `rcp report`
(epoch timings), `rcp status` (how far a run is) — goes through this module.

Run folder `runs/<task>/<method>/seed<k>/`:

    config.json            resolved config, versions, git commit, the demos' fingerprint
    checkpoint_last.pt     after every epoch; `rcp train` resumes from it
    checkpoint_partial.pt  within an epoch (weights, optimiser, generator states, the step)
    checkpoint_best.pt     lowest validation L1 so far: what `rcp eval` evaluates
    metrics.jsonl          one line per epoch
    tensorboard/
    encoder/               RcP's encoder stage (a run folder), where the recipe trains it first
    restart1/ ...          warm restarts (run folders), where the recipe has them: `rcp eval`
                           evaluates the last one

A checkpoint records the sha256 of its own contents (`state_digest`) when it is saved; a file whose
contents no longer match is refused in one line, so no result is ever computed from weights that
nobody trained. Cells identify their weights by the file's hash (`file_sha`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch

from rcp_maniskill.atomic import atomic_write_text

CHECKPOINT_VERSION = 2  # 2: the contents' digest is recorded
CHECKPOINT_NAMES = ("last", "best", "partial")


class CheckpointError(ValueError):
    """A checkpoint of another method/task/architecture, a modified file, or an unreadable one."""


def run_dir(runs: Path, task: str, method: str, seed: int) -> Path:
    """`runs/<task>/<method>/seed<k>`: where one training run lives."""
    return Path(runs) / task / method / f"seed{seed}"


def checkpoint_path(run: Path, which: str = "best") -> Path:
    """`run/checkpoint_<which>.pt` (`which` in last | best | partial)."""
    if which not in CHECKPOINT_NAMES:
        raise ValueError(f"checkpoint {which!r} is not one of {', '.join(CHECKPOINT_NAMES)}")
    return Path(run) / f"checkpoint_{which}.pt"


def final_checkpoint(run: Path) -> Path:
    """A run's best checkpoint, or that of its last warm restart (`<run>/restart<k>`, `train.restart_run`)
    where its recipe restarts: the policy the recipe ends with."""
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


# ---- digests --------------------------------------------------------------------------------------- #
def _feed(h: "hashlib._Hash", obj: Any) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy())
    elif isinstance(obj, dict):
        h.update(b"D")
        for k in sorted(obj, key=str):
            h.update(repr(k).encode())
            _feed(h, obj[k])
        h.update(b"/D")
    elif isinstance(obj, (list, tuple)):
        h.update(b"L")
        for v in obj:
            _feed(h, v)
        h.update(b"/L")
    else:
        h.update(repr(obj).encode())


def state_digest(state: dict) -> str:
    """sha256 (hex) of a checkpoint's contents: every tensor's bytes, dtype and shape, every value."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in state.items() if k != "digest"})
    return h.hexdigest()


def file_sha(path: Path) -> str:
    """The first 16 hex digits of the file's sha256: which weights a cell was run with."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


# ---- checkpoints ----------------------------------------------------------------------------------- #
def write_checkpoint(path: Path, state: dict) -> None:
    """Save `state` with its version and digest, atomically (temp file + rename)."""
    state = dict(state, version=CHECKPOINT_VERSION)
    state["digest"] = state_digest(state)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def save_checkpoint(path: Path, agent, optimizer, epoch: int, best_val: float, cfg, mcfg,
                    extra: dict | None = None) -> None:
    """A training checkpoint: weights, optimiser, the epoch, and the configs it was trained with."""
    write_checkpoint(path, dict(
        epoch=epoch, best_val=best_val, model=agent.state_dict(),
        optimizer=optimizer.state_dict() if optimizer is not None else {},
        train_config=dataclasses.asdict(cfg), model_config=dataclasses.asdict(mcfg), **(extra or {})))


def read_checkpoint(path: Path) -> dict:
    """Load with `weights_only=True` and check the version and the recorded digest (one-line errors)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as e:  # truncated, a changed byte in the zip, not a checkpoint, ...
        raise CheckpointError(f"{path} is not a readable rcp checkpoint ({type(e).__name__}): "
                              f"the file is damaged; delete it and retrain") from e
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION:
        got = state.get("version") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path} is not an rcp checkpoint of version {CHECKPOINT_VERSION} (found {got!r})")
    recorded = state.pop("digest", None)
    if recorded != state_digest(state):
        raise CheckpointError(f"{path}: its contents do not match the digest recorded when it was saved "
                              f"({str(recorded)[:16]}...): the file was modified or damaged; delete it and retrain")
    state["digest"] = recorded
    return state


def load_checkpoint(path: Path, task: str | None = None, method: str | None = None) -> dict:
    """`read_checkpoint`, refusing checkpoints of another task or method (one line)."""
    ckpt = read_checkpoint(path)
    got_task, got_method = ckpt["train_config"]["task"], ckpt["model_config"]["method"]
    if method is not None and got_method != method:
        raise CheckpointError(f"{path} is a checkpoint of method {got_method!r}, not {method!r}")
    if task is not None and got_task != task:
        raise CheckpointError(f"{path} is a checkpoint for task {got_task!r}, not {task!r}")
    return ckpt


def agent_from_checkpoint(ckpt: dict) -> torch.nn.Module:
    """The agent a checkpoint (or a shipped weight file, `weights.py`) holds, in eval mode."""
    from rcp_maniskill.models.agents import ModelConfig, build_agent
    from rcp_maniskill.weights import agent_from_shipped, is_shipped

    if is_shipped(ckpt):
        return agent_from_shipped(ckpt)

    agent = build_agent(ModelConfig(**ckpt["model_config"]))
    agent.load_state_dict(ckpt["model"])
    return agent.eval()


def run_config(run: Path) -> dict:
    """A run's `config.json` (empty if it has none yet)."""
    path = Path(run) / "config.json"
    return json.loads(path.read_text()) if path.exists() else {}


# ---- metrics --------------------------------------------------------------------------------------- #
def read_metrics(path: Path) -> list[dict]:
    """A run's `metrics.jsonl`, one dict per epoch (empty if the run has none yet)."""
    return [json.loads(l) for l in Path(path).read_text().splitlines() if l.strip()] if Path(path).exists() else []


def last_metrics(path: Path) -> dict:
    """The last epoch's line of a `metrics.jsonl` ({} if none)."""
    epochs = read_metrics(path)
    return epochs[-1] if epochs else {}


def truncate_metrics(path: Path, epochs_done: int) -> None:
    """Drop metric lines of epochs after the checkpoint (written just before a kill)."""
    if Path(path).exists():
        kept = [e for e in read_metrics(path) if e["epoch"] <= epochs_done]
        atomic_write_text(path, "".join(json.dumps(e) + "\n" for e in kept))


def task_metrics(runs: Path, task: str) -> dict[tuple[str, str], list[dict]]:
    """Every run folder's epochs under `runs/<task>/`: `{(method, "seed<k>"): read_metrics(...)}`,
    in path order (only folders that have a `metrics.jsonl`)."""
    return {(log.parent.parent.name, log.parent.name): read_metrics(log)
            for log in sorted(Path(runs, task).glob("*/seed*/metrics.jsonl"))}
