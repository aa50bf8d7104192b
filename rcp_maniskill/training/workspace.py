"""One run folder's state: where the run stands, its checkpoints, its generators (as diffusion_policy's
Workspace). The loop asks it where to start, hands it each epoch's results, and it alone reads and
writes the folder:

    config.json          resolved TrainConfig + ModelConfig + versions + git commit of the first
                         start; each resume adds its epoch, step and provenance under `resumes`
    checkpoint_last.pt   after every epoch (atomic); `rcp train` resumes from it
    checkpoint_partial.pt  within an epoch, every `partial_checkpoint_s` seconds (single process):
                         weights, optimiser, generator states and the step, so a kill loses minutes,
                         not an epoch (an RcP epoch of the cpu profile takes 20-25 min); removed
                         once the epoch's checkpoint_last.pt is written. A run folder with only
                         this one (a carried run, `protocol/carry.py`) resumes from it alone
    checkpoint_best.pt   lowest validation L1 so far (`validation.selection_value`)
    metrics.jsonl        one line per epoch (train/val losses, IPA localisation accuracy)
    tensorboard/         the same scalars for TensorBoard

Determinism: every random draw of epoch `e` (shuffle, augmentation, colour jitter) comes from
generators seeded with `(seed, e)` (`begin_epoch`); checkpoints are taken at epoch boundaries, and a
partial one also holds the generators' states, so a resumed run equals an uninterrupted one on the
same machine.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from rcp_maniskill.atomic import append_jsonl, atomic_write_text
from rcp_maniskill.checkpoints import (CheckpointError, collect_configs, last_metrics, load_checkpoint, run_config,
                                       save_checkpoint, truncate_metrics)
from rcp_maniskill.config.choices import check_task
from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.config.train import TrainConfig, fixed_keys, upgrade_train_config
from rcp_maniskill.data.dataset import DemoData
from rcp_maniskill.layout import checkpoint_path, config_path, metrics_path, tensorboard_dir
from rcp_maniskill.provenance import provenance
from rcp_maniskill.training.precision import resolve_amp
from rcp_maniskill.training.recipes import start_weights
from rcp_maniskill.training.validation import selection_value


class TrainingPaused(RuntimeError):
    """A run stopped at its deadline, its checkpoints written: `epochs_done` (fractional) of `epochs`."""

    def __init__(self, run: Path, epochs_done: float, epochs: int):
        super().__init__(f"{run}: paused after {epochs_done:.2f} of {epochs} epochs")
        self.epochs_done, self.epochs = epochs_done, epochs


# ---- generators ------------------------------------------------------------------------------------ #
def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def epoch_seed(seed: int, epoch: int) -> int:
    """The seed of every generator of epoch `epoch` of a run seeded `seed`."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def generator_states(gen: torch.Generator) -> dict:
    """`gen`'s state and the global generators' (what `torch.load(weights_only=True)` accepts)."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    return dict(gen=gen.get_state(), torch_rng=torch.get_rng_state(),
                numpy_rng=(name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)),
                python_rng=random.getstate())


def restore_generators(part: dict, gen: torch.Generator) -> None:
    """Put `gen` and the global generators back where `generator_states` found them."""
    gen.set_state(part["gen"])
    torch.set_rng_state(part["torch_rng"])
    name, keys, pos, has_gauss, gauss = part["numpy_rng"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    random.setstate(part["python_rng"])


def check_resumable(ckpt: dict, cfg: TrainConfig, path: Path) -> None:
    """`CheckpointError` where `cfg` changes what a run must keep (`config.train.fixed_keys`)."""
    old = upgrade_train_config(ckpt["train_config"])
    diff = [f"{k}={old.get(k)!r} (now {getattr(cfg, k)!r})" for k in fixed_keys(cfg.method) if old.get(k) != getattr(cfg, k)]
    if diff:
        raise CheckpointError(f"{path} was trained with {', '.join(diff)}: use another --out or delete the run")


@dataclass
class Position:
    """Where a run stands in epoch `epoch`: its generator, its frame order `(n,)`, the step to
    start at, and the loss sums of the steps before it."""

    epoch: int
    gen: torch.Generator
    order: torch.Tensor
    t0: float
    sums: dict
    count: int = 0
    first_step: int = 0


class Workspace:
    """The state of the run in `out_dir`: its config (`--amp auto` resolved as its first start chose),
    the epoch it resumes at, the best validation value so far, and its agent and optimiser once
    `restore` has set them up."""

    def __init__(self, cfg: TrainConfig, out_dir: Path, log: Callable[[str], None]):
        out_dir = Path(out_dir)
        if cfg.init_from and Path(cfg.init_from).resolve() == out_dir.resolve():
            raise ValueError(f"--init-from {cfg.init_from} is the run being trained: pass another run folder")
        self.out_dir, self.log = out_dir, log
        self.old_meta = run_config(out_dir)  # of the run's first start
        self.amp_requested = cfg.amp
        self.cfg = resolve_amp(cfg, self.old_meta.get("train_config", {}).get("amp"))
        if cfg.amp == "auto":
            log(f"--amp auto: {self.cfg.amp} for this run")
        self.last, self.best, self.partial = (checkpoint_path(out_dir, k) for k in ("last", "best", "partial"))
        self.ckpt = load_checkpoint(self.last, cfg.task, cfg.method) if self.last.exists() else None
        if self.ckpt is not None:
            check_resumable(self.ckpt, self.cfg, self.last)
        self.epoch, self.best_val = 0, math.inf
        self.resume: dict | None = None  # the partial checkpoint the epoch `self.epoch` continues from
        self.writer = None

    def finished_metrics(self) -> dict | None:
        """The last epoch's metrics where the run has trained all its epochs (its demos need not be
        loaded, which takes minutes), else None."""
        if self.ckpt is None or self.ckpt["epoch"] + 1 < self.cfg.epochs:
            return None
        self.log(f"{self.out_dir}: already trained ({self.ckpt['epoch'] + 1}/{self.cfg.epochs} epochs)")
        return last_metrics(metrics_path(self.out_dir))

    def attach_data(self, data: DemoData, fingerprint: str, data_dir: Path | list[Path]) -> TrainConfig:
        """Check the training split `data` (of `data_dir`) is of the run's task and, on a resume, the
        demos it started on; returns the config with the demos' frame size."""
        expected = check_task(self.cfg.task)
        if data.env_id != expected:
            raise ValueError(f"{data_dir} holds demos of {data.env_id}, not of --task {self.cfg.task} ({expected})")
        if (self.ckpt is not None or self.partial.exists()) and self.old_meta.get("data_fingerprint", fingerprint) != fingerprint:
            raise CheckpointError(f"{self.out_dir} was trained on other demos (fingerprint "
                                  f"{self.old_meta['data_fingerprint']}) than {data_dir} holds ({fingerprint}): "
                                  f"resume with the demos it started on, or train into a new --out")
        self.data_dir, self.fingerprint = data_dir, fingerprint
        self.cfg = dataclasses.replace(self.cfg, data_image_size=int(data.rgb.shape[1]))
        return self.cfg

    def restore(self, agent: torch.nn.Module, optimizer: torch.optim.Optimizer, mcfg: ModelConfig, world_size: int,
                proprio: torch.Tensor) -> None:
        """The weights and optimiser state the run goes on from (its last checkpoint, or a partial one
        of a later epoch where a carried run has only that), else a new run's (`start_weights`, with
        the training frames' proprioception `(N, P)`); then the partial checkpoint of the epoch it
        resumes, if any."""
        self.agent, self.optimizer, self.mcfg = agent, optimizer, mcfg
        # a run carried without its epoch checkpoint (`carry.py`): the partial one of a later epoch holds
        # everything it would give (the weights and optimiser state loaded below, and more)
        head = load_checkpoint(self.partial, self.cfg.task, self.cfg.method) if self.ckpt is None and self.partial.exists() else None
        if self.ckpt is not None or (head is not None and head["epoch"] > 0):
            self._resume(head, world_size)
        else:
            self.init_desc, self.encoder, self.init_source = start_weights(agent, self.cfg, proprio, self.log)
        self.resume = self._partial_for(world_size, loaded=head)
        if self.resume is not None:
            agent.load_state_dict(self.resume["model"])
            optimizer.load_state_dict(self.resume["optimizer"])

    def _resume(self, head: dict | None, world_size: int) -> None:
        """Go on after the epoch of the last checkpoint, or of the only (partial) one, `head`."""
        if self.ckpt is not None:
            self.agent.load_state_dict(self.ckpt["model"])
            self.optimizer.load_state_dict(self.ckpt["optimizer"])
            self.epoch, self.best_val = self.ckpt["epoch"] + 1, self.ckpt["best_val"]
        else:
            if world_size != 1:  # (`_partial_for` would drop it, and the run go on from untrained weights)
                raise CheckpointError(f"{self.partial} is the only checkpoint of {self.out_dir}, and a partial one is "
                                      f"not resumed under DDP: resume it in one process until its epoch ends")
            self.epoch, self.best_val = head["epoch"], head["best_val"]
        self.log(f"resuming {self.last if self.ckpt is not None else self.partial} after epoch {self.epoch}/{self.cfg.epochs}")
        truncate_metrics(metrics_path(self.out_dir), self.epoch)
        self.init_desc, self.encoder = self.old_meta.get("init", "resumed"), self.old_meta.get("encoder")
        self.init_source = self.old_meta.get("init_source")

    def _partial_for(self, world_size: int, loaded: dict | None = None) -> dict | None:
        """The partial checkpoint to continue epoch `self.epoch` from, or None (a stale one is removed).
        `loaded`: the file's contents, where they have been read already."""
        if not self.partial.exists():
            return None
        part = loaded if loaded is not None else load_checkpoint(self.partial, self.cfg.task, self.cfg.method)
        check_resumable(part, self.cfg, self.partial)
        if part["epoch"] != self.epoch or world_size != 1:
            self.log(f"ignoring {self.partial} (of epoch {part['epoch'] + 1}, now epoch {self.epoch + 1}, "
                     f"{world_size} process(es))")
            self.partial.unlink(missing_ok=True)  # (every DDP rank may get here)
            return None
        return part

    def write_config(self, world_size: int, frames: dict[str, int]) -> None:
        """config.json: the resolved configs, the data, how the weights started; a resume keeps the
        first start's provenance and adds its own under `resumes`."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        data_dir, old_meta = self.data_dir, self.old_meta
        meta = dict(train_config=dataclasses.asdict(self.cfg), model_config=dataclasses.asdict(self.mcfg),
                    init=self.init_desc, label=self.cfg.label, amp_requested=self.amp_requested,
                    data=[str(d) for d in data_dir] if isinstance(data_dir, (list, tuple)) else str(data_dir),
                    data_fingerprint=self.fingerprint, frames=frames,
                    collect_configs=old_meta.get("collect_configs") or collect_configs(data_dir),
                    encoder=self.encoder, init_source=self.init_source, world_size=world_size, provenance=provenance())
        if self.epoch > 0 or self.resume is not None:
            step = self.resume["step"] + 1 if self.resume is not None else 0
            meta["resumes"] = old_meta.get("resumes", []) + [dict(epoch=self.epoch + 1, step=step,
                                                                  provenance=meta["provenance"])]
            meta["provenance"] = old_meta.get("provenance", meta["provenance"])
        atomic_write_text(config_path(self.out_dir), json.dumps(meta, indent=2))

    def open_writer(self) -> None:
        """The TensorBoard writer of the run (the main process's)."""
        from torch.utils.tensorboard import SummaryWriter  # (deferred: seconds to import, for the main process only)

        self.writer = SummaryWriter(str(tensorboard_dir(self.out_dir)))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    # -- within a run ----------------------------------------------------------------------------- #
    def begin_epoch(self, epoch: int, rank: int, world_size: int, steps: int, frames: int) -> Position:
        """Epoch `epoch`'s generators seeded from `(seed, epoch)` and its frame order (`steps` steps of
        every rank, cycling `frames`), or where its partial checkpoint left them."""
        cfg = self.cfg
        es = epoch_seed(cfg.seed, epoch)
        seed_everything(es + rank)
        gen = torch.Generator().manual_seed(es + rank)
        order_gen = torch.Generator().manual_seed(es)
        need = steps * cfg.batch_size * world_size
        order = torch.cat([torch.randperm(frames, generator=order_gen) for _ in range(math.ceil(need / frames))])
        pos = Position(epoch, gen, order, time.time(), {})
        part = self.resume
        if part is not None and part["epoch"] == epoch:  # continue after the partial checkpoint's step
            restore_generators(part, gen)
            pos.t0, pos.sums, pos.count, pos.first_step = (time.time() - part["elapsed"], part["sums"], part["count"],
                                                           part["step"] + 1)
            self.log(f"resuming {self.partial} at step {pos.first_step}/{steps} of epoch {epoch + 1}")
            self.resume = None
        return pos

    def save_partial(self, pos: Position, step: int) -> None:
        """A mid-epoch checkpoint: after optimiser step `step` of `pos.epoch`, with every generator's state."""
        save_checkpoint(self.partial, self.agent, self.optimizer, pos.epoch, self.best_val, self.cfg, self.mcfg,
                        extra=dict(step=step, **generator_states(pos.gen), sums=pos.sums, count=pos.count,
                                   elapsed=time.time() - pos.t0))

    def pause(self, epochs_done: float) -> TrainingPaused:
        """Close the run at its deadline (its checkpoints written); the exception to raise."""
        self.close()
        return TrainingPaused(self.out_dir, epochs_done, self.cfg.epochs)

    def end_epoch(self, epoch: int, metrics: dict) -> None:
        """After epoch `epoch`: its metrics line, the best (if improved) and last checkpoints, the
        partial one removed, the scalars for TensorBoard and the log line."""
        cfg = self.cfg
        value = selection_value(metrics, cfg)
        improved = value < self.best_val
        self.best_val = min(self.best_val, value)
        append_jsonl(metrics_path(self.out_dir), metrics)
        if improved:
            save_checkpoint(self.best, self.agent, None, epoch, self.best_val, cfg, self.mcfg)
        save_checkpoint(self.last, self.agent, self.optimizer, epoch, self.best_val, cfg, self.mcfg)
        self.partial.unlink(missing_ok=True)
        for k, v in metrics.items():
            if k != "epoch":
                self.writer.add_scalar(k.replace("train_", "train/").replace("val_", "val/"), v, epoch + 1)
        self.writer.flush()
        self.log(f"epoch {epoch + 1}/{cfg.epochs}: " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items()
                                                                if k not in ("epoch", "seconds")))
