"""`train`: a recipe's runs in order, and each run's epochs of optimiser steps.

The loop holds no state of its own between steps: where the run stands, its checkpoints and its
generators are the `Workspace`'s; the batches come from the agent's processor
(`models/processors.py`), whichever agent it is.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch

from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.data.dataset import DemoData, load_split
from rcp_maniskill.deadline import Deadline, as_deadline
from rcp_maniskill.distributed import DistContext, shutdown
from rcp_maniskill.models.agents import build_agent
from rcp_maniskill.models.processors import FrameProcessor, build_processor, to_device
from rcp_maniskill.training.precision import autocast, warn_if_emulated
from rcp_maniskill.training.recipes import learning_rate, recipe_runs
from rcp_maniskill.training.validation import validate
from rcp_maniskill.training.workspace import Position, Workspace, seed_everything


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
    the run before it (`recipes.recipe_runs`)."""
    try:  # one process group for all the runs (DDP): see `shutdown`
        cfg.validate()
        deadline, metrics = as_deadline(deadline), {}
        for run in recipe_runs(cfg, out_dir):
            if run.note:
                log(run.note)
            metrics = train_run(run.cfg, data_dir, run.out_dir, log, on_step, deadline)
        return metrics
    finally:
        shutdown()


@dataclass
class _Run:
    """What one run's steps work with."""

    ws: Workspace
    model: torch.nn.Module  # the agent, wrapped for DDP where distributed
    processor: FrameProcessor
    train_data: DemoData
    val_data: DemoData
    dist: DistContext
    steps: int  # per epoch
    on_step: Callable[[dict], None] | None
    deadline: Deadline | None


def train_run(cfg: TrainConfig, data_dir: Path | list[Path], out_dir: Path, log: Callable[[str], None],
              on_step: Callable[[dict], None] | None, deadline: Deadline | None = None) -> dict:
    """One run folder: `train` without the split into a recipe's runs."""
    cfg.validate()
    ws = Workspace(cfg, out_dir, log)
    done = ws.finished_metrics()
    if done is not None:
        return done
    run = _open(ws, data_dir, on_step, deadline)
    try:
        metrics: dict = {}
        for epoch in range(ws.epoch, ws.cfg.epochs):
            metrics = _epoch(run, epoch)
        return metrics
    finally:
        ws.close()


def _open(ws: Workspace, data_dir: Path | list[Path], on_step: Callable[[dict], None] | None,
          deadline: Deadline | None) -> _Run:
    """The run's demos, agent, optimiser and processor, resumed where the workspace stands."""
    dist = DistContext.from_env(ws.cfg.device)
    if deadline is not None and dist.world_size != 1:
        raise ValueError("a training deadline needs a single process (its partial checkpoint is not taken under DDP)")
    warn_if_emulated(ws.cfg, dist.device, ws.log)
    train_data, val_data, fingerprint = load_split(data_dir, ws.cfg.val_fraction, ws.cfg.seed)
    cfg = ws.attach_data(train_data, fingerprint, data_dir)
    mcfg = cfg.model_config(proprio_dim=train_data.proprio.shape[1])
    seed_everything(cfg.seed)
    agent = build_agent(mcfg)
    optimizer = torch.optim.AdamW([p for p in agent.parameters() if p.requires_grad], lr=cfg.lr,
                                  weight_decay=cfg.weight_decay, foreach=True)
    ws.restore(agent, optimizer, mcfg, dist.world_size, train_data.proprio)
    agent.to(dist.device).to(memory_format=torch.channels_last)
    model = dist.wrap(agent)
    if dist.is_main:
        ws.write_config(dist.world_size, dict(train=len(train_data), val=len(val_data)))
        ws.open_writer()
    # one pass over the frames, unless `max_steps_per_epoch` fixes the count (cycling the order)
    steps = cfg.max_steps_per_epoch or math.ceil(len(train_data) / (cfg.batch_size * dist.world_size))
    processor = build_processor(mcfg, cfg.image_size, cfg.max_shift, cfg.warmup_epochs)
    return _Run(ws, model, processor, train_data, val_data, dist, steps, on_step, deadline)


def _epoch(run: _Run, epoch: int) -> dict:
    """One epoch's steps (from where a partial checkpoint left it), its validation and checkpoints."""
    ws, dist, cfg = run.ws, run.dist, run.ws.cfg
    pos = ws.begin_epoch(epoch, dist.rank, dist.world_size, run.steps, len(run.train_data))
    last_save = time.time()
    for step in range(pos.first_step, run.steps):
        losses, size = _step(run, pos, step)
        if (dist.world_size == 1 and step + 1 < run.steps
                and time.time() - last_save >= cfg.partial_checkpoint_s):
            ws.save_partial(pos, step)
            last_save = time.time()
        if run.on_step:
            run.on_step(dict(run=str(ws.out_dir), epoch=epoch, epochs=cfg.epochs, step=step, steps=run.steps,
                             samples_per_s=pos.count * size * dist.world_size / (time.time() - pos.t0),
                             **{k: float(v.detach()) for k, v in losses.items()}))
        if run.deadline is not None and run.deadline.passed() and step + 1 < run.steps:
            ws.save_partial(pos, step)
            raise ws.pause(epoch + (step + 1) / run.steps)
    dist.barrier()
    metrics = {f"train_{k}": v / pos.count for k, v in pos.sums.items()}
    metrics.update(validate(ws.agent, run.val_data, cfg, dist.device, run.processor) if dist.is_main else {})
    metrics.update(epoch=epoch + 1, seconds=time.time() - pos.t0,
                   samples_per_s=pos.count * cfg.batch_size * dist.world_size / (time.time() - pos.t0))
    if dist.is_main:
        ws.end_epoch(epoch, metrics)
    dist.barrier()
    if run.deadline is not None and run.deadline.passed() and epoch + 1 < cfg.epochs:
        raise ws.pause(float(epoch + 1))
    return metrics


def _step(run: _Run, pos: Position, step: int) -> tuple[dict[str, torch.Tensor], int]:
    """Optimiser step `step` of this rank's slice of the epoch's order; its losses (summed into
    `pos`) and its batch size."""
    ws, dist, cfg = run.ws, run.dist, run.ws.cfg
    lo = (step * dist.world_size + dist.rank) * cfg.batch_size
    idx = pos.order[lo: lo + cfg.batch_size]
    batch = to_device(run.processor.train_batch(run.train_data, idx, pos.epoch, pos.gen), dist.device)
    for group in ws.optimizer.param_groups:
        group["lr"] = learning_rate(cfg, (pos.epoch + step / run.steps) / cfg.epochs)
    with autocast(cfg):
        losses = run.model(batch)  # forward = losses (through DDP when distributed)
    ws.optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    ws.optimizer.step()
    ws.agent.after_step()
    for k, v in losses.items():
        pos.sums[k] = pos.sums.get(k, 0.0) + float(v.detach())
    pos.count += 1
    return losses, len(idx)
