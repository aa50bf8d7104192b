"""Checkpoints and shipped weights: every read and write of a `.pt` file, and the one digest helper.

A training run writes checkpoints (`checkpoint_{last,best,partial}.pt`: weights, optimiser, the
configs, generator states); `rcp train` resumes from them. A finished run is exported as shipped
weights (`results/<task>/weights/<method>__seed<k>.pt`): what `act()` needs (no optimiser, no
momentum encoder, no negative queue) in bf16, the resolved configs, the demos' fingerprint, the
validation metrics of the epoch it came from and the digest of the checkpoint it was exported from.

Every file records the sha256 of its own contents (`state_digest`) when it is saved; a file whose
contents no longer match is refused in one line, so no result is ever computed from weights that
nobody trained. Cells identify their weights by the file's hash (`file_sha`). Paths: `layout.py`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch

from rcp_maniskill.atomic import atomic_write_text, read_jsonl
from rcp_maniskill.models.agents import build_agent
from rcp_maniskill.config.model import ModelConfig, upgrade_model_config
from rcp_maniskill.layout import checkpoint_path, metrics_path

CHECKPOINT_VERSION = 2  # 2: the contents' digest is recorded


class CheckpointError(ValueError):
    """A checkpoint of another method/task/architecture, a modified file, or an unreadable one."""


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


def file_sha(path: Path, digits: int | None = 16) -> str:
    """The file's sha256 (hex): its first 16 digits name the weights a cell was run with; `digits=None`
    gives all 64 (what a carried run's manifest checks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:digits]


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


def weights_record(label: str, train_config: dict, path: Path, sha: str, data_fingerprint: str | None) -> dict:
    """What a cell records of the weights it ran: their label and recipe, the file, its digest, the demos."""
    return dict(label=label, train_config=train_config, checkpoint=str(path), checkpoint_sha256=sha,
                data_fingerprint=data_fingerprint)


def checkpoint_row(ckpt: dict) -> str:
    """The row a checkpoint's agent is: its training's variant (`config/variants.py`), or its method."""
    return ckpt["train_config"].get("variant") or ckpt["model_config"]["method"]


def load_checkpoint(path: Path, task: str | None = None, method: str | None = None, row: str | None = None) -> dict:
    """`read_checkpoint`, refusing checkpoints of another task, method or row (a variant; one line)."""
    ckpt = read_checkpoint(path)
    got_task, got_method = ckpt["train_config"]["task"], ckpt["model_config"]["method"]
    if method is not None and got_method != method:
        raise CheckpointError(f"{path} is a checkpoint of method {got_method!r}, not {method!r}")
    if row is not None and checkpoint_row(ckpt) != row:
        raise CheckpointError(f"{path} is a checkpoint of {checkpoint_row(ckpt)!r}, not {row!r}")
    if task is not None and got_task != task:
        raise CheckpointError(f"{path} is a checkpoint for task {got_task!r}, not {task!r}")
    return ckpt


def agent_from_checkpoint(ckpt: dict) -> torch.nn.Module:
    """The agent a training checkpoint or a shipped weight file holds, in eval mode."""
    if is_shipped(ckpt):
        return agent_from_shipped(ckpt)
    agent = build_agent(ModelConfig(**upgrade_model_config(ckpt["model_config"])))
    agent.load_state_dict(ckpt["model"])
    return agent.eval()


def run_config(run: Path) -> dict:
    """A run's `config.json` (empty if it has none yet)."""
    path = Path(run) / "config.json"
    return json.loads(path.read_text()) if path.exists() else {}


# ---- metrics --------------------------------------------------------------------------------------- #
def read_metrics(path: Path) -> list[dict]:
    """A run's `metrics.jsonl`, one dict per epoch (empty if the run has none yet)."""
    return read_jsonl(path)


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


# ---- shipped weights ------------------------------------------------------------------------------- #
KIND = "rcp-shipped-weights"
#: Parts of an agent's state that inference does not read (training-only): left out of the file.
TRAINING_ONLY = ("momentum_trunk.", "momentum_kv.", "queue.", "projection.", "query.decoder.")
#: Precision of the stored floating-point tensors (BatchNorm statistics included).
DTYPE = torch.bfloat16
MAX_MB = 12.0










def is_shipped(ckpt: dict) -> bool:
    return ckpt.get("kind") == KIND


def export_weights(run: Path, dest: Path, which: str = "best") -> dict:
    """Write run `run`'s `checkpoint_<which>.pt` as shipped weights at `dest` (atomically); returns
    the file's header (everything but the weights). `ValueError` if the result exceeds `MAX_MB`."""
    source = checkpoint_path(run, which)
    ckpt = load_checkpoint(source)
    state = {k: (v.to(DTYPE) if v.is_floating_point() else v) for k, v in ckpt["model"].items()
             if not k.startswith(TRAINING_ONLY)}
    epochs = read_metrics(metrics_path(run))
    chosen = next((e for e in epochs if e["epoch"] == ckpt["epoch"] + 1), last_metrics(metrics_path(run)))
    config = run_config(run)
    header = dict(kind=KIND, collect_configs=config.get("collect_configs") or collect_configs(config.get("data")), task=ckpt["train_config"]["task"], method=ckpt["model_config"]["method"],
                  seed=ckpt["train_config"]["seed"], epoch=ckpt["epoch"], epochs=len(epochs),
                  train_config=ckpt["train_config"], model_config=ckpt["model_config"],
                  label=config.get("label"), data_fingerprint=config.get("data_fingerprint"),
                  init=config.get("init"), init_source=config.get("init_source"),
                  provenance=config.get("provenance"), encoder=config.get("encoder"),
                  validation={k: v for k, v in chosen.items() if k.startswith(("val_", "ipa_"))},
                  source=dict(checkpoint=which, digest=ckpt["digest"]), dtype=str(DTYPE).removeprefix("torch."))
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    write_checkpoint(dest, dict(header, model=state))
    mb = dest.stat().st_size / 2**20
    if mb > MAX_MB:
        dest.unlink()
        raise ValueError(f"{dest}: {mb:.1f} MB of weights is more than the {MAX_MB:g} MB a shipped file may hold "
                         f"(train a thinner trunk, e.g. --width 32)")
    return header


def collect_configs(data: str | Path | list | None) -> list[dict]:
    """The `rcp collect` configs of the demo folders a run was trained on (as far as they are still
    on disk): which collection recipe the weights come from."""
    folders = [] if data is None else [data] if isinstance(data, (str, Path)) else list(data)
    out = []
    for folder in folders:
        meta = Path(folder) / "trajectory.json"
        if meta.exists():
            out.append(json.loads(meta.read_text()).get("rcp", {}).get("config", {}))
    return out


def agent_from_shipped(ckpt: dict) -> torch.nn.Module:
    """The agent a shipped weight file holds (fp32, eval mode); training-only parts stay at their
    initial values and are never read by `act()`."""
    agent = build_agent(ModelConfig(**upgrade_model_config(ckpt["model_config"])))
    load_agent_state(agent, ckpt, f"shipped weights of the {ckpt['model_config']['method']} agent")
    return agent.eval()


def load_agent_state(agent: torch.nn.Module, ckpt: dict, what: str) -> None:
    """Load a checkpoint's or a shipped file's weights into `agent`, in the agent's dtypes; a shipped
    file's training-only parts (`TRAINING_ONLY`) keep the agent's values. `CheckpointError` naming
    `what` if they do not fit."""
    own = agent.state_dict()
    state = {k: v.to(own[k].dtype) if k in own else v for k, v in ckpt["model"].items()}
    try:
        missing, unexpected = agent.load_state_dict(state, strict=not is_shipped(ckpt))
    except RuntimeError as e:
        raise CheckpointError(f"{what}: its weights do not fit this architecture ({str(e).splitlines()[0]})") from None
    missing = [k for k in missing if not k.startswith(TRAINING_ONLY)]
    if missing or unexpected:
        raise CheckpointError(f"{what}: its weights do not fit this architecture "
                              f"(missing {missing[:2]}, unexpected {unexpected[:2]})")
