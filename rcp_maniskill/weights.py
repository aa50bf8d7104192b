"""Shipped weights: a trained run's inference weights, small enough to commit beside its results.

    results/<task>/weights/<method>__seed<k>.pt
    results/<task>/weights/encoders/rcp__seed<k>.pt   (RcP's encoder stage, where the profile has one)
    results/<task>/weights/cycles/<method>__seed<k>__cycle<c>.pt
                                        (the runs before the last warm restart, where the profile has
                                        restarts: the next restart starts from them)

holds the weights `act()` needs (no optimiser, no momentum encoder, no negative queue) in bf16, the
resolved configs, the demos' fingerprint, the validation metrics of the epoch it came from and the
digest of the training checkpoint it was exported from. Like every checkpoint it records the sha256
of its own contents and is refused in one line when they no longer match
(`runs.read_checkpoint`). `rcp eval` without `--runs` evaluates these files, so a fresh clone
reproduces the committed cells without training anything; a cell records the sha of the file it
used (`file_sha`), and a cell of other weights than the shipped ones is not counted.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from rcp_maniskill.runs import (
    CheckpointError,
    checkpoint_path,
    last_metrics,
    load_checkpoint,
    read_metrics,
    run_config,
    write_checkpoint,
)

KIND = "rcp-shipped-weights"
#: Parts of an agent's state that inference does not read (training-only): left out of the file.
TRAINING_ONLY = ("momentum_trunk.", "momentum_kv.", "queue.", "projection.", "query.decoder.")
#: Precision of the stored floating-point tensors (BatchNorm statistics included).
DTYPE = torch.bfloat16
MAX_MB = 12.0


def shipped_path(results: Path, task: str, method: str, seed: int) -> Path:
    """`results/<task>/weights/<method>__seed<k>.pt`."""
    return Path(results) / task / "weights" / f"{method}__seed{seed}.pt"


def encoder_path(results: Path, task: str, seed: int) -> Path:
    """`results/<task>/weights/encoders/rcp__seed<k>.pt`: RcP's encoder stage, which its policy stage
    loads (not an agent to evaluate: its policy branch is untrained)."""
    return Path(results) / task / "weights" / "encoders" / f"rcp__seed{seed}.pt"


def cycle_path(results: Path, task: str, method: str, seed: int, cycle: int) -> Path:
    """`results/<task>/weights/cycles/<method>__seed<k>__cycle<c>.pt`: the weights after schedule
    cycle c (1: the run itself, c: its restart c - 1) of a recipe with warm restarts; restart c
    starts from them. Not a policy the results count (a later cycle is)."""
    return Path(results) / task / "weights" / "cycles" / f"{method}__seed{seed}__cycle{cycle}.pt"


def find_shipped(results: Path, task: str, methods: list[str] | None = None,
                 seeds: list[int] | None = None) -> list[tuple[str, int, Path]]:
    """(method, seed, file) of every shipped weight file under `results/<task>/weights/` ([] if none)."""
    found = []
    for path in sorted((Path(results) / task / "weights").glob("*__seed*.pt")):
        method, _, seed = path.stem.partition("__seed")
        if seed.isdigit() and (methods is None or method in methods) and (seeds is None or int(seed) in seeds):
            found.append((method, int(seed), path))
    return found


def is_shipped(ckpt: dict) -> bool:
    return ckpt.get("kind") == KIND


def export_weights(run: Path, dest: Path, which: str = "best") -> dict:
    """Write run `run`'s `checkpoint_<which>.pt` as shipped weights at `dest` (atomically); returns
    the file's header (everything but the weights). `ValueError` if the result exceeds `MAX_MB`."""
    source = checkpoint_path(run, which)
    ckpt = load_checkpoint(source)
    state = {k: (v.to(DTYPE) if v.is_floating_point() else v) for k, v in ckpt["model"].items()
             if not k.startswith(TRAINING_ONLY)}
    epochs = read_metrics(Path(run) / "metrics.jsonl")
    chosen = next((e for e in epochs if e["epoch"] == ckpt["epoch"] + 1), last_metrics(Path(run) / "metrics.jsonl"))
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
    from rcp_maniskill.models.agents import ModelConfig, build_agent

    agent = build_agent(ModelConfig(**ckpt["model_config"]))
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


def header_json(ckpt: dict) -> str:
    """The shipped file's header as JSON (for `rcp inspect`-style listings)."""
    return json.dumps({k: v for k, v in ckpt.items() if k != "model"}, indent=2, sort_keys=True, default=str)


def weights_to_evaluate(runs: Path | None, results: Path, task: str, methods: list[str] | None = None,
                        seeds: list[int] | None = None) -> tuple[dict[tuple[str, int], Path], str]:
    """What `rcp eval` evaluates: the best checkpoints of the runs under `runs` (default `runs/`);
    without `--runs` and with no run of the task there, the shipped weights in
    `results/<task>/weights/`. Returns `{(method, seed): file}` and a phrase naming the source."""
    from rcp_maniskill.runs import find_runs

    try:
        found = find_runs(runs or Path("runs"), task, methods, seeds)
    except FileNotFoundError:
        shipped = find_shipped(results, task, methods, seeds) if runs is None else []
        if not shipped:
            raise
        return {(m, s): p for m, s, p in shipped}, f"the shipped weights in {Path(results) / task / 'weights'}"
    return {(m, s): p for m, s, p in found}, f"the runs in {runs or Path('runs')}"
