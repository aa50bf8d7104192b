"""`rcp train`: behaviour cloning of RcP / SSM / R3M agents, resumable, optionally with DDP.

Run folder `runs/<task>/<method>/seed<k>/`:

    config.json          resolved TrainConfig + ModelConfig + versions + git commit of the first
                         start; each resume adds its epoch, step and provenance under `resumes`
    checkpoint_last.pt   after every epoch (atomic); `rcp train` resumes from it
    checkpoint_partial.pt  within an epoch, every `partial_checkpoint_s` seconds (single process):
                         weights, optimiser, generator states and the step, so a kill loses minutes,
                         not an epoch (an RcP epoch of the cpu profile takes 20-25 min); removed
                         once the epoch's checkpoint_last.pt is written. A run folder with only
                         this one (a carried run, `carry.py`) resumes from it alone
    checkpoint_best.pt   lowest validation L1 so far
    metrics.jsonl        one line per epoch (train/val losses, IPA localisation accuracy)
    tensorboard/         the same scalars for TensorBoard

Determinism: every random draw of epoch `e` (shuffle, augmentation, colour jitter) comes from
generators seeded with `(seed, e)`; checkpoints are taken at epoch boundaries, and a partial one
also holds the generators' states, so a resumed run equals an uninterrupted one on the same machine.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.config import check_task, profile_section, provenance
from rcp_maniskill.deadline import Deadline, as_deadline
from rcp_maniskill.data.augment import (
    PasteConfig,
    color_jitter,
    contrastive_batch,
    normalize,
    random_shift,
    random_shift_with_masks,
    resize_images,
    resize_masks,
    warmup_pair,
)
from rcp_maniskill.checkpoints import collect_configs
from rcp_maniskill.data.dataset import DemoData, load_split, to_float_images
from rcp_maniskill.metrics import (TOOL_MIN_COVER, ipa_arm_accuracy, ipa_localisation_accuracy, single_target_cell,
                                   static_robot_cells)
from rcp_maniskill.models.agents import IPA_TARGETS, METHOD_NAMES, METHODS, RCP_STAGES, ModelConfig, build_agent
from rcp_maniskill.models.backbone import allowed_output_strides, imagenet_weights_path, load_resnet18_state
from rcp_maniskill.checkpoints import CheckpointError, last_metrics, load_checkpoint, run_config, save_checkpoint, truncate_metrics
from rcp_maniskill.layout import checkpoint_path

LR_SCHEDULES = ("constant", "cosine")
AMP_MODES = ("none", "bf16", "auto")  # auto: bf16 where the hardware has it, resolved once per run
INITS = ("scratch", "imagenet")
#: How RcP's policy stage starts its trunk: from scratch, or from the trained encoder's trunk.
POLICY_INITS = ("scratch", "encoder")
DEVICES = ("cpu", "cuda")


@dataclass
class TrainConfig:
    task: str = "ur5"
    method: str = "rcp"
    seed: int = 0
    profile: str = "cpu"
    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-4
    lr_schedule: str = "constant"  # constant (the paper's) | cosine (decay to 0 over the run)
    weight_decay: float = 1e-6
    image_size: int = 128
    data_image_size: int | None = None  # the demos' frame size (set by `train`): eval renders at it, then resizes
    stop_at: str = "layer3"
    output_stride: int = 16
    width: int = 64  # the trunk's base width (64: ResNet18; 32: half width, ~3.5x the throughput)
    queue_size: int = 1024
    cross_negatives: bool = False  # RcP: in-batch negatives of the same query / same image (ModelConfig)
    ipa_mask_weight: float = 0.0  # RcP: weight of the mask-supervised IPA loss (ours; 0: the paper's losses)
    ipa_target: str = "arm"  # RcP: that loss's target cells: arm (robot minus its base) | tool (around the TCP) | tool_cell | tcp
    # RcP in two runs (`stage_config`): the encoder alone for this many epochs into <out>/encoder, then
    # the policy branch on the frozen encoder for `epochs` (0: one joint run, as the paper)
    encoder_epochs: int = 0
    rcp_stage: str = "all"  # all (the whole recipe) | joint | encoder | policy (one of its runs)
    encoder_from: str | None = None  # policy stage: the trained encoder (a checkpoint or shipped weights)
    # policy stage: its trunk phi starts from scratch, or as a copy of the trained encoder's trunk theta
    # (`POLICY_INITS`; a restart starts from the run before it either way)
    policy_init: str = "scratch"
    warmup_epochs: int = 2
    amp: str = "bf16"  # none | bf16 | auto (resolved at the run's first start, recorded, kept on resume)
    device: str = "cpu"
    init: str = "scratch"  # scratch | imagenet
    imagenet_weights: str | None = None
    r3m_weights: str | None = None
    init_from: str | None = None  # a run folder (its last weights) or a weight file: a new schedule, another stride
    # warm restarts (SGDR): after the run, `restarts` more runs of `restart_epochs`, each a new cosine
    # from `restart_lr` (default lr) and a new optimiser on the previous run's weights (`restart_config`)
    restarts: int = 0
    restart_epochs: int = 0
    restart_lr: float | None = None
    val_fraction: float = 0.1
    max_shift: float = 0.07  # random pixel shift of the policy branch (fraction of the size)
    max_steps_per_epoch: int | None = None  # fixed steps per epoch (tests, quick looks); default one pass
    partial_checkpoint_s: float = 600.0  # mid-epoch checkpoint period (0: after every step); not under DDP

    @classmethod
    def from_profile(cls, profile: str, **overrides: Any) -> "TrainConfig":
        """The profile's `[train]`, then its `[train.<method>]` (e.g. RcP's own epochs), then the flags."""
        from rcp_maniskill.config import load_profile

        method = overrides.get("method") or cls.method
        per_method = load_profile(profile).get("train", {}).get(method, {})
        merged = {**per_method, **{k: v for k, v in overrides.items() if v is not None}}
        return cls(**profile_section(cls, profile, "train", merged))

    def validate(self) -> "TrainConfig":
        check_task(self.task)
        if self.method not in METHODS:
            raise ValueError(f"--method {self.method!r} is not one of {', '.join(METHODS)}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule {self.lr_schedule!r} is not one of {', '.join(LR_SCHEDULES)}")
        for flag, value, allowed in (("--amp", self.amp, AMP_MODES), ("--init", self.init, INITS),
                                     ("--device", self.device, DEVICES),
                                     ("--policy-init", self.policy_init, POLICY_INITS)):
            if value not in allowed:
                raise ValueError(f"{flag} {value!r} is not one of {', '.join(allowed)}")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available here")
        allowed = allowed_output_strides(self.stop_at)
        if self.output_stride not in allowed:
            raise ValueError(f"--output-stride {self.output_stride} is not one of {', '.join(map(str, allowed))} "
                             f"(stop_at {self.stop_at})")
        if self.partial_checkpoint_s < 0:
            raise ValueError(f"partial_checkpoint_s {self.partial_checkpoint_s} must be >= 0")
        for flag, value in (("--epochs", self.epochs), ("--batch-size", self.batch_size)):
            if value < 1:
                raise ValueError(f"{flag} {value} must be at least 1")
        if not (self.lr >= 0 and math.isfinite(self.lr)):  # 0: the weights stay as loaded (a check of a start)
            raise ValueError(f"--lr {self.lr} must be a non-negative number")
        from rcp_maniskill.config import check_image_size
        from rcp_maniskill.models.backbone import WIDTHS

        check_image_size(self.image_size)
        if self.width not in WIDTHS:
            raise ValueError(f"--width {self.width} is not one of {', '.join(map(str, WIDTHS))}")
        if not (self.ipa_mask_weight >= 0 and math.isfinite(self.ipa_mask_weight)):
            raise ValueError(f"--ipa-mask-weight {self.ipa_mask_weight} must be a non-negative number")
        if self.ipa_target not in IPA_TARGETS:
            raise ValueError(f"--ipa-target {self.ipa_target!r} is not one of {', '.join(IPA_TARGETS)}")
        if self.warmup_epochs < 0:
            raise ValueError(f"--warmup-epochs {self.warmup_epochs} must be >= 0")
        if self.rcp_stage not in ("all",) + RCP_STAGES:
            raise ValueError(f"--rcp-stage {self.rcp_stage!r} is not one of all, {', '.join(RCP_STAGES)}")
        if self.rcp_stage != "all" and self.method != "rcp":
            raise ValueError(f"--rcp-stage {self.rcp_stage} is a stage of RcP's training, not of --method {self.method}")
        if self.encoder_epochs < 0:
            raise ValueError(f"--encoder-epochs {self.encoder_epochs} must be >= 0")
        if self.rcp_stage == "policy":
            if not self.encoder_from:
                raise ValueError("--rcp-stage policy needs --encoder-from (a trained encoder's checkpoint or shipped weights)")
            if not Path(self.encoder_from).is_file():
                raise ValueError(f"--encoder-from {self.encoder_from} does not exist (pass an encoder run's "
                                 f"checkpoint_best.pt or its shipped weights)")
        if self.max_steps_per_epoch is not None and self.max_steps_per_epoch < 1:
            raise ValueError(f"--max-steps-per-epoch {self.max_steps_per_epoch} must be at least 1")
        if self.restarts < 0:
            raise ValueError(f"--restarts {self.restarts} must be >= 0")
        if self.restarts and self.restart_epochs < 1:
            raise ValueError(f"--restart-epochs {self.restart_epochs} must be at least 1 where --restarts is {self.restarts}")
        if self.restart_lr is not None and not (self.restart_lr >= 0 and math.isfinite(self.restart_lr)):
            raise ValueError(f"--restart-lr {self.restart_lr} must be a non-negative number")
        if self.init_from is not None:
            source = init_source_path(self.init_from)
            if not source.exists():
                raise ValueError(f"--init-from {self.init_from}: {source} does not exist (pass a run folder of "
                                 f"`rcp train` or a weight file)")
            if self.init != "scratch" or self.r3m_weights:
                raise ValueError("--init-from takes its weights from the run: do not combine it with --init imagenet "
                                 "or --r3m-weights")
        for flag, path in (("--imagenet-weights", self.imagenet_weights), ("--r3m-weights", self.r3m_weights)):
            if path is not None and not Path(path).is_file():
                raise ValueError(f"{flag} {path} does not exist (weights load only from a local file)")
        if (self.init != "scratch" or self.r3m_weights) and self.width != 64:
            raise ValueError(f"--width {self.width}: pre-trained ResNet18 weights fit only --width 64")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def model_config(self, proprio_dim: int) -> ModelConfig:
        return ModelConfig(method=self.method, proprio_dim=proprio_dim, output_stride=self.output_stride,
                           stop_at=self.stop_at, width=self.width, queue_size=self.queue_size,
                           cross_negatives=self.cross_negatives, ipa_mask_weight=self.ipa_mask_weight,
                           ipa_target=self.ipa_target,
                           stage="joint" if self.rcp_stage == "all" else self.rcp_stage)

    @property
    def label(self) -> str:
        """How results name this agent: honest about missing pre-training."""
        if self.method == "r3m":
            return "R3M" if self.r3m_weights else "R3M-arch (no R3M weights)"
        name = METHOD_NAMES[self.method]
        if self.method == "rcp" and self.cross_negatives:
            name += " + cross negatives"
        if self.method == "rcp" and self.ipa_mask_weight > 0:
            name += " + mask-supervised IPA" + {"tool": " (tool)", "tool_cell": " (tool cell)", "tcp": " (TCP cell)"}.get(self.ipa_target, "")
        if self.method == "rcp" and (self.encoder_epochs > 0 or self.rcp_stage in ("encoder", "policy")):
            name += " + encoder trained first"
            if self.policy_init == "encoder":
                name += ", policy trunk from it"
        if self.width != 64:
            name += f" (ResNet18 x{self.width / 64:g} width)"
        return name if self.init == "scratch" else f"{name} (ImageNet init)"

    def keeps_validation_split_of(self, source: dict) -> bool:
        """Whether a run seeded from `source`'s train_config holds out the same episodes."""
        return source.get("seed") == self.seed and source.get("val_fraction") == self.val_fraction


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


def restart_run(out_dir: Path, k: int) -> Path:
    """Where `rcp train` puts the k-th warm restart (k = 1 ...) of a run: `<out>/restart<k>`."""
    return Path(out_dir) / f"restart{k}"


def init_source_path(init_from: str | Path) -> Path:
    """The file `--init-from` loads: a weight file itself, or a run folder's `checkpoint_last.pt`."""
    path = Path(init_from)
    return path if path.is_file() else checkpoint_path(path, "last")


def encoder_run(out_dir: Path) -> Path:
    """Where `rcp train` puts the encoder stage of a two-stage RcP run: `<out>/encoder`."""
    return Path(out_dir) / "encoder"


def selection_value(metrics: dict, cfg: TrainConfig) -> float:
    """What `checkpoint_best.pt` minimises on the validation split: the policy's L1, or for the
    encoder stage (no trained policy yet) the share of frames whose IPA argmax misses the arm."""
    if cfg.rcp_stage == "encoder":
        return 1.0 - metrics["ipa_acc_arm"]
    return metrics["val_l1"]


def learning_rate(cfg: TrainConfig, progress: float) -> float:
    """Learning rate at `progress` in [0, 1) of the run: a pure function of the step, so a resumed
    run follows the same schedule without any scheduler state in the checkpoint."""
    if cfg.lr_schedule == "cosine":
        return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * progress))
    return cfg.lr


# ---- initialisation ------------------------------------------------------------------------------ #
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
    from rcp_maniskill.checkpoints import load_agent_state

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
    from rcp_maniskill.checkpoints import read_checkpoint

    path = Path(cfg.encoder_from)
    ckpt = read_checkpoint(path)
    got = {**dataclasses.asdict(TrainConfig()), **ckpt["train_config"]}
    if ckpt["model_config"]["method"] != "rcp" or got["task"] != cfg.task:
        raise CheckpointError(f"--encoder-from {path} is a {ckpt['model_config']['method']} checkpoint of task "
                              f"{got['task']}, not an RcP encoder of {cfg.task}")
    diff = [f"{k}={got[k]!r} (now {getattr(cfg, k)!r})" for k in _ARCH_KEYS + ("seed", "val_fraction")
            if k not in ("method", "queue_size") and got[k] != getattr(cfg, k)]
    if diff:
        raise CheckpointError(f"--encoder-from {path} was trained with {', '.join(diff)}")
    n = agent.load_encoder(ckpt["model"])
    return (f"encoder of {path} ({n} tensors, digest {ckpt['digest'][:16]}), frozen",
            dict(file=str(path), digest=ckpt["digest"]))


# ---- batches -------------------------------------------------------------------------------------- #
def make_batch(data: DemoData, idx: torch.Tensor, cfg: TrainConfig, epoch: int, gen: torch.Generator,
               train: bool, jitter=None) -> dict[str, torch.Tensor]:
    """Images (+ contrastive pair for RcP) of frames `idx`, augmented when `train`."""
    x = resize_images(to_float_images(data.rgb[idx]), cfg.image_size)
    batch = dict(p=data.proprio[idx], a=data.action[idx])
    contrastive = cfg.method == "rcp" and cfg.rcp_stage != "policy"  # the policy stage: frames and labels only
    supervised = contrastive and cfg.ipa_mask_weight > 0
    if train:
        jitter = jitter or color_jitter()
        masks = resize_masks(data.mask[idx], cfg.image_size) if contrastive else None
        tools = None  # the target's pixels where it is not the arm: they follow the frame into the pairs
        if supervised and cfg.ipa_target in ("tool", "tool_cell"):
            tools = data.tool_masks(idx, cfg.image_size, masks)
        elif supervised and cfg.ipa_target == "tcp":
            tools = data.tcp_masks(idx, cfg.image_size)
        if supervised:  # the arm's pixels (not the fixed base) or the tool's, shifted with the frame: the IPA's target
            target = masks & ~data.static_robot_pixels(cfg.image_size) if tools is None else tools
            xs, batch["x_target"] = random_shift_with_masks(x, target, cfg.max_shift, gen)
        else:
            xs = random_shift(x, cfg.max_shift, gen)
        batch["x"] = normalize(jitter(xs, gen))
        if contrastive:
            if epoch < cfg.warmup_epochs:
                pair = warmup_pair(x, gen)
            else:
                bgs = data.backgrounds_float(cfg.image_size)
                pool = torch.randint(0, len(data), (min(len(data), 64),), generator=gen)
                pool_x = resize_images(to_float_images(data.rgb[pool]), cfg.image_size)
                pool_m = resize_masks(data.mask[pool], cfg.image_size)
                pair = contrastive_batch(x, masks, bgs, pool_x, pool_m, PasteConfig(), gen, tools)
            batch["x_anchor"] = normalize(jitter(pair["anchor"], gen))
            batch["x_pos"] = normalize(jitter(pair["positive"], gen))
            if supervised:  # the anchor's own (pasted, visible) robot; none in the warm-up's shifted copies
                batch["anchor_target"] = pair.get("anchor_mask" if tools is None else "anchor_tool",
                                                  torch.zeros_like(batch["x_target"]))
    else:
        batch["x"] = normalize(x)
    return batch


def _to(batch: dict, device: str) -> dict:
    return {k: v.to(device, non_blocking=True).contiguous(memory_format=torch.channels_last) if v.dim() == 4
            else v.to(device) for k, v in batch.items()}


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def epoch_seed(seed: int, epoch: int) -> int:
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


# ---- checkpoints ---------------------------------------------------------------------------------- #
class TrainingPaused(RuntimeError):
    """A run stopped at its deadline, its checkpoints written: `epochs_done` (fractional) of `epochs`."""

    def __init__(self, run: Path, epochs_done: float, epochs: int):
        super().__init__(f"{run}: paused after {epochs_done:.2f} of {epochs} epochs")
        self.epochs_done, self.epochs = epochs_done, epochs


def save_partial(path: Path, agent, optimizer, epoch: int, step: int, best_val: float, cfg: TrainConfig,
                 mcfg: ModelConfig, gen: torch.Generator, sums: dict, count: int, elapsed: float) -> None:
    """A mid-epoch checkpoint: after optimiser step `step` of `epoch`, with every generator's state."""
    save_checkpoint(path, agent, optimizer, epoch, best_val, cfg, mcfg, extra=dict(
        step=step, gen=gen.get_state(), torch_rng=torch.get_rng_state(), numpy_rng=_numpy_state_out(),
        python_rng=random.getstate(), sums=sums, count=count, elapsed=elapsed))


def _numpy_state_out() -> tuple:
    """numpy's global state as tensors and numbers (what `torch.load(weights_only=True)` accepts)."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    return name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)


def restore_generators(part: dict, gen: torch.Generator) -> None:
    """Put `gen` and the global generators back where `save_partial` found them."""
    gen.set_state(part["gen"])
    torch.set_rng_state(part["torch_rng"])
    name, keys, pos, has_gauss, gauss = part["numpy_rng"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    random.setstate(part["python_rng"])


_ARCH_KEYS = ("image_size", "stop_at", "output_stride", "width", "queue_size", "method", "task")
_RCP_KEYS = ("cross_negatives", "ipa_mask_weight", "ipa_target", "rcp_stage", "policy_init")  # change only RcP's training


def check_resumable(ckpt: dict, cfg: TrainConfig, path: Path) -> None:
    old = {**dataclasses.asdict(TrainConfig()), "rcp_stage": "joint", **ckpt["train_config"]}  # a key added later: its default
    keys = _ARCH_KEYS + (_RCP_KEYS if cfg.method == "rcp" else ())
    diff = [f"{k}={old.get(k)!r} (now {getattr(cfg, k)!r})" for k in keys if old.get(k) != getattr(cfg, k)]
    if diff:
        raise CheckpointError(f"{path} was trained with {', '.join(diff)}: use another --out or delete the run")


# ---- evaluation on the validation split ------------------------------------------------------------ #
@torch.no_grad()
def validate(agent, data: DemoData, cfg: TrainConfig, device: str) -> dict[str, float]:
    """Validation L1 per dimension group, plus IPA localisation accuracy for RcP."""
    agent.eval()
    l1, n, acc_clean, acc_arm, acc_tool, acc_tool_cell, acc_tcp, acc_aug = 0.0, 0, [], [], [], [], [], []
    gen = torch.Generator().manual_seed(cfg.seed + 977)
    static = None
    for start in range(0, len(data), cfg.batch_size):
        idx = torch.arange(start, min(start + cfg.batch_size, len(data)))
        b = _to(make_batch(data, idx, cfg, 0, gen, train=False), device)
        with autocast(cfg):
            pred = agent.act(b["x"], b["p"]).float()
        l1 += F.l1_loss(pred, b["a"], reduction="sum").item() / pred.shape[1]
        n += len(idx)
        if cfg.method == "rcp":
            masks = resize_masks(data.mask[idx], cfg.image_size)
            scores, _ = agent.ipa(b["x"], b["p"])  # fp32: bf16 logits tie, and argmax breaks ties toward cell 0
            s, (h, w) = scores.float().cpu(), scores.shape[-2:]
            arg = s.flatten(1).argmax(1, keepdim=True)
            acc_clean.append(ipa_localisation_accuracy(s, masks) * len(idx))
            if static is None:  # the base's cells, from every validation frame
                static = static_robot_cells(resize_masks(data.mask, cfg.image_size), h, w)
            acc_arm.append(ipa_arm_accuracy(s, masks, static) * len(idx))
            tools = data.tool_masks(idx, cfg.image_size, masks)  # (every RcP run: an A/B of the targets)
            acc_tool.append(ipa_localisation_accuracy(s, tools, TOOL_MIN_COVER) * len(idx))
            acc_tool_cell.append(single_target_cell(tools, h, w).gather(1, arg).float().sum())
            acc_tcp.append(single_target_cell(data.tcp_masks(idx, cfg.image_size), h, w).gather(1, arg).float().sum())
            x = resize_images(to_float_images(data.rgb[idx]), cfg.image_size)
            bgs = data.backgrounds_float(cfg.image_size)
            other = torch.randint(0, len(data), (len(idx),), generator=gen)  # another pose, not the previous frame
            pair = contrastive_batch(x, masks, bgs, resize_images(to_float_images(data.rgb[other]), cfg.image_size),
                                     resize_masks(data.mask[other], cfg.image_size), PasteConfig(), gen)
            # the image that received the pasted self-distractor, and the queried robot's visible mask
            has_d = pair["distractor_mask"].flatten(1).any(1)[:, None, None, None]
            img = torch.where(has_d, pair["anchor"], pair["positive"])
            own = torch.where(has_d[:, 0], pair["anchor_mask"], pair["positive_mask"])
            scores, _ = agent.ipa(normalize(img).to(device), b["p"])
            acc_aug.append(ipa_localisation_accuracy(scores.float().cpu(), own) * len(idx))
    agent.train()
    out = dict(val_l1=l1 / max(n, 1))
    if acc_clean:
        out["ipa_acc"] = float(sum(acc_clean) / n)
        out["ipa_acc_arm"] = float(sum(acc_arm) / n)
        out["ipa_acc_tool"] = float(sum(acc_tool) / n)
        out["ipa_acc_tool_cell"] = float(sum(acc_tool_cell) / n)  # the argmax on the cell holding most of the tool
        out["ipa_acc_tcp"] = float(sum(acc_tcp) / n)  # the argmax on the TCP's own cell
        out["ipa_acc_self_distractor"] = float(sum(acc_aug) / n)
    return out


def resolve_amp(cfg: TrainConfig, recorded: str | None) -> TrainConfig:
    """`--amp auto` as the precision this run uses: the one its first start recorded (a run resumed on
    another CPU keeps its precision), else bf16 on CUDA or on a CPU with AMX / AVX512-BF16 (where bf16
    autocast is ~2.5x faster than fp32) and fp32 elsewhere (where it is emulated, ~3x slower)."""
    if cfg.amp != "auto":
        return cfg
    if recorded in ("none", "bf16"):
        return dataclasses.replace(cfg, amp=recorded)
    from rcp_maniskill.system import auto_precision, cpu_has_native_bf16

    return dataclasses.replace(cfg, amp=auto_precision(cfg.device == "cuda" or cpu_has_native_bf16()))


def autocast(cfg: TrainConfig):
    """bf16 autocast when the run asks for it, else a no-op context."""
    if cfg.amp == "bf16":
        return torch.autocast(device_type=cfg.device, dtype=torch.bfloat16)
    return torch.autocast(device_type=cfg.device, enabled=False)


# ---- the loop --------------------------------------------------------------------------------------- #
def train(cfg: TrainConfig, data_dir: Path | list[Path], out_dir: Path, log: Callable[[str], None] = print,
          on_step: Callable[[dict], None] | None = None, deadline: float | Deadline | None = None) -> dict:
    """Train (or resume) one agent; returns the final metrics. DDP when WORLD_SIZE > 1.

    `deadline` (a `time.time()` or a `Deadline`, which a SIGTERM may bring forward; single
    process): past it, the run saves where it is (the partial
    checkpoint, or the epoch's) and raises `TrainingPaused`; a later call resumes it exactly, on any
    machine its run folder is copied to (`rcp reproduce` carries a stage that does not fit its job so).

    An RcP recipe with `encoder_epochs` (and `rcp_stage` all) is two runs: the encoder stage into
    `<out>/encoder`, then the policy stage on its best checkpoint into `out_dir`; each resumes.
    `rcp_stage` encoder alone trains `encoder_epochs` epochs where the recipe has them. A recipe
    with `restarts` (and `rcp_stage` all) then trains each warm restart into `<out>/restart<k>` from
    the run before it."""
    from rcp_maniskill.distributed import shutdown

    try:  # one process group for all the runs (DDP): see `shutdown`
        return _train_runs(cfg, data_dir, out_dir, log, on_step, as_deadline(deadline))
    finally:
        shutdown()


def _train_runs(cfg: TrainConfig, data_dir: Path | list[Path], out_dir: Path, log: Callable[[str], None],
                on_step: Callable[[dict], None] | None, deadline: Deadline | None) -> dict:
    """`train`'s runs, in order: RcP's encoder and policy stages, then the warm restarts."""
    cfg.validate()
    restarts = cfg.restarts if cfg.rcp_stage == "all" else 0  # (a stage of RcP's recipe is one run)
    if cfg.method == "rcp" and cfg.rcp_stage == "encoder" and cfg.encoder_epochs > 0:
        cfg = stage_config(cfg, "encoder")  # the encoder stage alone trains the recipe's encoder epochs
    if cfg.method == "rcp" and cfg.rcp_stage == "all":
        if cfg.encoder_epochs == 0:
            cfg = stage_config(cfg, "joint")
        else:
            enc = encoder_run(out_dir)
            log(f"RcP encoder stage ({cfg.encoder_epochs} epochs) into {enc}")
            _train_run(stage_config(cfg, "encoder"), data_dir, enc, log, on_step, deadline)
            cfg = dataclasses.replace(stage_config(cfg, "policy"), encoder_from=str(checkpoint_path(enc, "best")))
            log(f"RcP policy stage ({cfg.epochs} epochs) on the frozen encoder {cfg.encoder_from}")
    metrics = _train_run(cfg, data_dir, out_dir, log, on_step, deadline)
    source = Path(out_dir)
    for k in range(1, restarts + 1):
        restart = restart_config(cfg, source)
        log(f"warm restart {k}/{restarts} ({restart.epochs} epochs from lr {restart.lr:g}) into {restart_run(out_dir, k)}")
        source = restart_run(out_dir, k)
        metrics = _train_run(restart, data_dir, source, log, on_step, deadline)
    return metrics


def _train_run(cfg: TrainConfig, data_dir: Path | list[Path], out_dir: Path, log: Callable[[str], None],
               on_step: Callable[[dict], None] | None, deadline: Deadline | None = None) -> dict:
    """One run folder: `train` without the split into RcP's stages."""
    cfg.validate()
    from rcp_maniskill.distributed import DistContext

    out_dir = Path(out_dir)
    if cfg.init_from and Path(cfg.init_from).resolve() == out_dir.resolve():
        raise ValueError(f"--init-from {cfg.init_from} is the run being trained: pass another run folder")
    old_meta = run_config(out_dir)  # of the run's first start
    amp_requested = cfg.amp
    cfg = resolve_amp(cfg, old_meta.get("train_config", {}).get("amp"))
    if amp_requested == "auto":
        log(f"--amp auto: {cfg.amp} for this run")
    last, best, partial = (checkpoint_path(out_dir, k) for k in ("last", "best", "partial"))
    ckpt = load_checkpoint(last, cfg.task, cfg.method) if last.exists() else None
    if ckpt is not None:
        check_resumable(ckpt, cfg, last)
        if ckpt["epoch"] + 1 >= cfg.epochs:  # nothing to train: do not load the demos (minutes) for it
            log(f"{out_dir}: already trained ({ckpt['epoch'] + 1}/{cfg.epochs} epochs)")
            return last_metrics(out_dir / "metrics.jsonl")
    dist = DistContext.from_env(cfg.device)
    device = dist.device
    if deadline is not None and dist.world_size != 1:
        raise ValueError("a training deadline needs a single process (its partial checkpoint is not taken under DDP)")
    if cfg.amp == "bf16" and str(device).startswith("cpu"):
        from rcp_maniskill.system import cpu_has_native_bf16

        if not cpu_has_native_bf16():
            log("warning: --amp bf16 on a CPU without AMX or AVX512-BF16 is emulated, ~3x slower than "
                "fp32 here: pass --amp none (bf16 and fp32 runs differ numerically; keep one per run)")
    train_data, val_data, fingerprint = load_split(data_dir, cfg.val_fraction, cfg.seed)
    expected = check_task(cfg.task)
    if train_data.env_id != expected:
        raise ValueError(f"{data_dir} holds demos of {train_data.env_id}, not of --task {cfg.task} ({expected})")
    cfg = dataclasses.replace(cfg, data_image_size=int(train_data.rgb.shape[1]))
    mcfg = cfg.model_config(proprio_dim=train_data.proprio.shape[1])
    seed_everything(cfg.seed)
    agent = build_agent(mcfg)
    start_epoch, best_val = 0, math.inf
    config_path = out_dir / "config.json"
    if (ckpt is not None or partial.exists()) and old_meta.get("data_fingerprint", fingerprint) != fingerprint:
        raise CheckpointError(f"{out_dir} was trained on other demos (fingerprint {old_meta['data_fingerprint']}) "
                              f"than {data_dir} holds ({fingerprint}): resume with the demos it started on, "
                              f"or train into a new --out")
    optimizer = torch.optim.AdamW([p for p in agent.parameters() if p.requires_grad], lr=cfg.lr,
                                  weight_decay=cfg.weight_decay, foreach=True)
    # a run carried without its epoch checkpoint (`carry.py`): the partial one of a later epoch holds
    # everything it would give (the weights and optimiser state loaded below, and more)
    head = load_checkpoint(partial, cfg.task, cfg.method) if ckpt is None and partial.exists() else None
    if ckpt is not None or (head is not None and head["epoch"] > 0):
        if ckpt is not None:
            agent.load_state_dict(ckpt["model"])
            optimizer.load_state_dict(ckpt["optimizer"])
            start_epoch, best_val = ckpt["epoch"] + 1, ckpt["best_val"]
        else:
            if dist.world_size != 1:  # (`_partial_for` would drop it, and the run go on from untrained weights)
                raise CheckpointError(f"{partial} is the only checkpoint of {out_dir}, and a partial one is not "
                                      f"resumed under DDP: resume it in one process until its epoch ends")
            start_epoch, best_val = head["epoch"], head["best_val"]
        log(f"resuming {last if ckpt is not None else partial} after epoch {start_epoch}/{cfg.epochs}")
        truncate_metrics(out_dir / "metrics.jsonl", start_epoch)
        init_desc, encoder = old_meta.get("init", "resumed"), old_meta.get("encoder")
        init_source = old_meta.get("init_source")
    else:
        if not cfg.init_from:  # a source run (or a trained encoder, loaded next) brings its own normalisation
            agent.p_norm.set_range(train_data.proprio)
        source, init_source = init_from_run(agent, cfg) if cfg.init_from else (None, None)
        if cfg.rcp_stage == "policy":  # (with --init-from: the source's policy branch, on the encoder file)
            init_desc, encoder = load_encoder_stage(agent, cfg)
            init_desc = f"{source}; {init_desc}" if source else init_desc
            if cfg.policy_init == "encoder" and not source:
                agent.init_policy_trunk_from_encoder()
                init_desc += "; policy trunk from the encoder's trunk"
        else:
            init_desc, encoder = source or initialise(agent, cfg, log), None
    part = _partial_for(partial, cfg, start_epoch, dist.world_size, log, loaded=head)
    if part is not None:
        agent.load_state_dict(part["model"])
        optimizer.load_state_dict(part["optimizer"])
    agent.to(device).to(memory_format=torch.channels_last)
    model = dist.wrap(agent)
    if dist.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        meta = dict(train_config=dataclasses.asdict(cfg), model_config=dataclasses.asdict(mcfg), init=init_desc,
                    label=cfg.label, amp_requested=amp_requested,
                    data=[str(d) for d in data_dir] if isinstance(data_dir, (list, tuple)) else str(data_dir),
                    data_fingerprint=fingerprint, frames=dict(train=len(train_data), val=len(val_data)),
                    collect_configs=old_meta.get("collect_configs") or collect_configs(data_dir),
                    encoder=encoder, init_source=init_source,
                    world_size=dist.world_size, provenance=provenance())
        if start_epoch > 0 or part is not None:  # a resume: the first start's provenance stays, each resume is added
            meta["resumes"] = old_meta.get("resumes", []) + [dict(
                epoch=start_epoch + 1, step=part["step"] + 1 if part is not None else 0, provenance=meta["provenance"])]
            meta["provenance"] = old_meta.get("provenance", meta["provenance"])
        atomic_write_text(config_path, json.dumps(meta, indent=2))
    writer = _tensorboard(out_dir) if dist.is_main else None
    metrics: dict = {}
    jitter = color_jitter()
    # one pass over the frames, unless `max_steps_per_epoch` fixes the count (cycling the order)
    steps_per_epoch = cfg.max_steps_per_epoch or math.ceil(len(train_data) / (cfg.batch_size * dist.world_size))
    for epoch in range(start_epoch, cfg.epochs):
        es = epoch_seed(cfg.seed, epoch)
        seed_everything(es + dist.rank)
        gen = torch.Generator().manual_seed(es + dist.rank)
        order_gen = torch.Generator().manual_seed(es)
        need = steps_per_epoch * cfg.batch_size * dist.world_size
        perm = torch.cat([torch.randperm(len(train_data), generator=order_gen)
                          for _ in range(math.ceil(need / len(train_data)))])
        t0, sums, count, first_step = time.time(), {}, 0, 0
        if part is not None and part["epoch"] == epoch:  # continue after the partial checkpoint's step
            restore_generators(part, gen)
            t0, sums, count, first_step = time.time() - part["elapsed"], part["sums"], part["count"], part["step"] + 1
            log(f"resuming {partial} at step {first_step}/{steps_per_epoch} of epoch {epoch + 1}")
            part = None
        last_save = time.time()
        for step in range(first_step, steps_per_epoch):
            lo = (step * dist.world_size + dist.rank) * cfg.batch_size
            idx = perm[lo: lo + cfg.batch_size]
            batch = _to(make_batch(train_data, idx, cfg, epoch, gen, train=True, jitter=jitter), device)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(cfg, (epoch + step / steps_per_epoch) / cfg.epochs)
            with autocast(cfg):
                losses = model(batch)  # forward = losses (through DDP when distributed)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            optimizer.step()
            agent.after_step()
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            count += 1
            if (dist.world_size == 1 and step + 1 < steps_per_epoch
                    and time.time() - last_save >= cfg.partial_checkpoint_s):
                save_partial(partial, agent, optimizer, epoch, step, best_val, cfg, mcfg, gen, sums, count,
                             time.time() - t0)
                last_save = time.time()
            if on_step:
                on_step(dict(run=str(out_dir), epoch=epoch, epochs=cfg.epochs, step=step, steps=steps_per_epoch, samples_per_s=count * len(idx) * dist.world_size / (time.time() - t0),
                             **{k: float(v.detach()) for k, v in losses.items()}))
            if deadline is not None and deadline.passed() and step + 1 < steps_per_epoch:
                save_partial(partial, agent, optimizer, epoch, step, best_val, cfg, mcfg, gen, sums, count,
                             time.time() - t0)
                writer.close()
                raise TrainingPaused(out_dir, epoch + (step + 1) / steps_per_epoch, cfg.epochs)
        dist.barrier()
        metrics = {f"train_{k}": v / count for k, v in sums.items()}
        metrics.update(validate(agent, val_data, cfg, device) if dist.is_main else {})
        metrics.update(epoch=epoch + 1, seconds=time.time() - t0, samples_per_s=count * cfg.batch_size * dist.world_size / (time.time() - t0))
        if dist.is_main:
            value = selection_value(metrics, cfg)
            improved = value < best_val
            best_val = min(best_val, value)
            with open(out_dir / "metrics.jsonl", "a") as f:
                f.write(json.dumps(metrics) + "\n")
            if improved:
                save_checkpoint(best, agent, None, epoch, best_val, cfg, mcfg)
            save_checkpoint(last, agent, optimizer, epoch, best_val, cfg, mcfg)
            partial.unlink(missing_ok=True)
            for k, v in metrics.items():
                if k not in ("epoch",):
                    writer.add_scalar(k.replace("train_", "train/").replace("val_", "val/"), v, epoch + 1)
            writer.flush()
            log(f"epoch {epoch + 1}/{cfg.epochs}: " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items()
                                                               if k not in ("epoch", "seconds")))
        dist.barrier()
        if deadline is not None and deadline.passed() and epoch + 1 < cfg.epochs:
            writer.close()
            raise TrainingPaused(out_dir, float(epoch + 1), cfg.epochs)
    if writer:
        writer.close()
    return metrics


def _partial_for(path: Path, cfg: TrainConfig, epoch: int, world_size: int, log: Callable[[str], None],
                 loaded: dict | None = None) -> dict | None:
    """The partial checkpoint to continue epoch `epoch` from, or None (a stale one is removed).
    `loaded`: the file's contents, where the caller has read it already."""
    if not path.exists():
        return None
    part = loaded if loaded is not None else load_checkpoint(path, cfg.task, cfg.method)
    check_resumable(part, cfg, path)
    if part["epoch"] != epoch or world_size != 1:
        log(f"ignoring {path} (of epoch {part['epoch'] + 1}, now epoch {epoch + 1}, {world_size} process(es))")
        path.unlink(missing_ok=True)  # (every DDP rank may get here)
        return None
    return part


def _tensorboard(out_dir: Path):
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(out_dir / "tensorboard"))
