"""What a training recipe runs, and where each run's weights start.

A recipe is one run, or for RcP with `encoder_epochs` two (the encoder stage into `<out>/encoder`,
then the policy stage on its best checkpoint into `<out>`), followed by `restarts` warm restarts
into `<out>/restart<k>`, each from the run before it (`recipe_runs`). A new run's weights come from
scratch, ImageNet or R3M files, another run (`--init-from`) and, for the policy stage, the trained
encoder (`start_weights`); its learning rate is a pure function of its progress (`learning_rate`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable, NamedTuple

import torch

from rcp_maniskill.checkpoints import CheckpointError, load_agent_state, load_checkpoint, read_checkpoint
from rcp_maniskill.config.fields import keys_with
from rcp_maniskill.config.train import TrainConfig, upgrade_train_config
from rcp_maniskill.layout import checkpoint_path, encoder_run, init_source_path, restart_run
from rcp_maniskill.models.backbone import imagenet_weights_path, load_resnet18_state


# ---- the runs of a recipe -------------------------------------------------------------------------- #
def stage_config(cfg: TrainConfig, stage: str) -> TrainConfig:
    """The config of one run of an RcP recipe: the encoder stage trains `encoder_epochs` epochs, the
    policy stage (and a joint run) `epochs`; how the policy trunk starts is the policy stage's alone."""
    if stage == "encoder":
        return dataclasses.replace(cfg, rcp_stage="encoder", epochs=cfg.encoder_epochs, policy_init="scratch")
    return dataclasses.replace(cfg, rcp_stage=stage)


def restart_config(cfg: TrainConfig, source: str | Path | None) -> TrainConfig:
    """One warm restart of a recipe with `restarts`: a run of `restart_epochs` at `restart_lr` from the
    weights of `source` (the previous run's folder or its weight file), with no restarts of its own."""
    return dataclasses.replace(cfg, epochs=cfg.restart_epochs, lr=cfg.lr if cfg.restart_lr is None else cfg.restart_lr,
                               restarts=0, init_from=None if source is None else str(source))


class Run(NamedTuple):
    """One run folder of a recipe: its config, its folder and what the log says before it starts."""

    cfg: TrainConfig
    out_dir: Path
    note: str | None


def recipe_runs(cfg: TrainConfig, out_dir: Path) -> list[Run]:
    """The runs `train(cfg, ..., out_dir)` trains, in order. `rcp_stage` all: the whole recipe (RcP's
    stages, then the warm restarts); a single stage is one run (the encoder stage alone trains the
    recipe's `encoder_epochs` where it has them)."""
    out_dir = Path(out_dir)
    restarts = cfg.restarts if cfg.rcp_stage == "all" else 0
    runs: list[Run] = []
    if cfg.method == "rcp" and cfg.rcp_stage == "encoder" and cfg.encoder_epochs > 0:
        cfg = stage_config(cfg, "encoder")
    note = None
    if cfg.method == "rcp" and cfg.rcp_stage == "all":
        if cfg.encoder_epochs == 0:
            cfg = stage_config(cfg, "joint")
        else:
            enc = encoder_run(out_dir)
            runs.append(Run(stage_config(cfg, "encoder"), enc, f"RcP encoder stage ({cfg.encoder_epochs} epochs) into {enc}"))
            cfg = dataclasses.replace(stage_config(cfg, "policy"), encoder_from=str(checkpoint_path(enc, "best")))
            note = f"RcP policy stage ({cfg.epochs} epochs) on the frozen encoder {cfg.encoder_from}"
    runs.append(Run(cfg, out_dir, note))
    source = out_dir
    for k in range(1, restarts + 1):
        restart = restart_config(cfg, source)
        source = restart_run(out_dir, k)
        runs.append(Run(restart, source, f"warm restart {k}/{restarts} ({restart.epochs} epochs from lr "
                                         f"{restart.lr:g}) into {source}"))
    return runs


def learning_rate(cfg: TrainConfig, progress: float) -> float:
    """Learning rate at `progress` in [0, 1) of the run: a pure function of the step, so a resumed
    run follows the same schedule without any scheduler state in the checkpoint."""
    if cfg.lr_schedule == "cosine":
        return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * progress))
    return cfg.lr


# ---- a new run's weights --------------------------------------------------------------------------- #
def start_weights(agent: torch.nn.Module, cfg: TrainConfig, proprio: torch.Tensor,
                  log: Callable[[str], None]) -> tuple[str, dict | None, dict | None]:
    """Set up the weights of a run's first start; returns how it started (for its config.json), the
    encoder it loaded and the run it started from (`{file, digest}` each, or None).

    `proprio (N, P)`: the training frames' proprioception, whose range normalises it; a source run
    (or a trained encoder) brings its own."""
    if not cfg.init_from:
        agent.p_norm.set_range(proprio)
    source, init_source = init_from_run(agent, cfg) if cfg.init_from else (None, None)
    if cfg.rcp_stage != "policy":
        return source or initialise(agent, cfg, log), None, init_source
    init_desc, encoder = load_encoder_stage(agent, cfg)  # (with --init-from: the source's policy branch, on it)
    init_desc = f"{source}; {init_desc}" if source else init_desc
    if cfg.policy_init == "encoder" and not source:
        agent.init_policy_trunk_from_encoder()
        init_desc += "; policy trunk from the encoder's trunk"
    return init_desc, encoder, init_source


def initialise(agent: torch.nn.Module, cfg: TrainConfig, log: Callable[[str], None]) -> str:
    """Load ImageNet / R3M weights into the agent; returns a description. Never downloads."""
    if cfg.method == "r3m":
        if not cfg.r3m_weights:
            log("R3M: no --r3m-weights file given: training the R3M architecture from scratch "
                "(results are labelled 'R3M-arch (no R3M weights)')")
            return "scratch (no R3M weights)"
        path = Path(cfg.r3m_weights)
        if not path.exists():
            raise FileNotFoundError(f"--r3m-weights {path} does not exist")
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = state.get("r3m", state)
        prefix = next((p for p in ("module.convnet.", "convnet.") if any(k.startswith(p) for k in state)), "")
        n = load_resnet18_state(agent.trunk, state, prefix)
        return f"R3M weights from {path} ({n} tensors)"
    if cfg.init == "imagenet":
        path = imagenet_weights_path(cfg.imagenet_weights)
        state = torch.load(path, map_location="cpu", weights_only=True)
        n = sum(load_resnet18_state(trunk, state) for trunk in agent.backbones())
        if hasattr(agent, "momentum_trunk"):  # the momentum copy starts as the loaded encoder, not as its random init
            agent.momentum_trunk.load_state_dict(agent.rcp_trunk.state_dict())
        return f"ImageNet weights from {path} ({n} tensors)"
    log(f"{cfg.method}: no pre-trained weights requested (--init scratch): training from scratch")
    return "scratch"


def init_from_run(agent: torch.nn.Module, cfg: TrainConfig) -> tuple[str, dict]:
    """Load the weights of `cfg.init_from` — a run's last checkpoint, or a weight file (shipped weights
    lack the training-only parts: those keep their initial values) — same method and task, its
    validation split kept; returns a description and `{file, digest}` for the run's config."""
    source = init_source_path(cfg.init_from)
    ckpt = load_checkpoint(source, cfg.task, cfg.method)
    if not cfg.keeps_validation_split_of(ckpt["train_config"]):
        raise ValueError(f"--init-from {cfg.init_from} was trained with --seed {ckpt['train_config']['seed']}: "
                         f"use the same --seed, or the new run would train on its held-out episodes")
    load_agent_state(agent, ckpt, f"--init-from {source}")  # the same shapes at every output stride
    old = ckpt["train_config"]
    return (f"weights of {source} after epoch {ckpt['epoch'] + 1} (digest {ckpt['digest'][:16]}, "
            f"output_stride {old['output_stride']})", dict(file=str(source), digest=ckpt["digest"]))


def load_encoder_stage(agent: torch.nn.Module, cfg: TrainConfig) -> tuple[str, dict]:
    """Load the trained encoder `cfg.encoder_from` into a policy-stage RcP agent (same architecture
    and validation split); returns a description and `{file, digest}` for the run's config."""
    path = Path(cfg.encoder_from)
    ckpt = read_checkpoint(path)
    got = upgrade_train_config(ckpt["train_config"])
    if ckpt["model_config"]["method"] != "rcp" or got["task"] != cfg.task:
        raise CheckpointError(f"--encoder-from {path} is a {ckpt['model_config']['method']} checkpoint of task "
                              f"{got['task']}, not an RcP encoder of {cfg.task}")
    keys = keys_with(TrainConfig, "architecture") + ("task", "seed", "val_fraction")
    diff = [f"{k}={got[k]!r} (now {getattr(cfg, k)!r})" for k in keys if k != "queue_size" and got[k] != getattr(cfg, k)]
    if diff:
        raise CheckpointError(f"--encoder-from {path} was trained with {', '.join(diff)}")
    n = agent.load_encoder(ckpt["model"])
    return (f"encoder of {path} ({n} tensors, digest {ckpt['digest'][:16]}), frozen",
            dict(file=str(path), digest=ckpt["digest"]))
