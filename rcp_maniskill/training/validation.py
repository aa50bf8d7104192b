"""The metrics of an epoch on the held-out episodes: the policy's L1 and, for RcP, where its IPA looks.

The IPA accuracies say how often the argmax cell (the one RcP's policy pools) lies on the robot
(`ipa_acc`), on the arm rather than its fixed base (`ipa_acc_arm`), on the tool (`ipa_acc_tool`,
the cell holding most of it: `ipa_acc_tool_cell`), on the TCP's own cell (`ipa_acc_tcp`), and on the
queried robot of a crop-and-paste image with a pasted self-distractor (`ipa_acc_self_distractor`).
Every RcP run reports all of them, whatever its own mask target: an A/B of the targets.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.data.augment import PasteConfig, contrastive_batch, normalize, resize_masks
from rcp_maniskill.data.dataset import DemoData
from rcp_maniskill.metrics import (TOOL_MIN_COVER, ipa_arm_accuracy, ipa_localisation_accuracy, single_target_cell,
                                   static_robot_cells)
from rcp_maniskill.models.processors import FrameProcessor, float_frames, to_device
from rcp_maniskill.training.precision import autocast

#: Seed offset of the validation's own generator (the self-distractor pairs): the same pairs every epoch.
VALIDATION_SEED = 977


def selection_value(metrics: dict, cfg: TrainConfig) -> float:
    """What `checkpoint_best.pt` minimises on the validation split: the policy's L1, or for the
    encoder stage (no trained policy yet) the share of frames whose IPA argmax misses the arm."""
    if cfg.rcp_stage == "encoder":
        return 1.0 - metrics["ipa_acc_arm"]
    return metrics["val_l1"]


@torch.no_grad()
def validate(agent: torch.nn.Module, data: DemoData, cfg: TrainConfig, device: str,
             processor: FrameProcessor) -> dict[str, float]:
    """Validation L1 per dimension group (`val_l1`), plus the IPA accuracies for RcP; the frames come
    as `rcp eval` sees them (`processor.eval_batch`)."""
    agent.eval()
    l1, n = 0.0, 0
    gen = torch.Generator().manual_seed(cfg.seed + VALIDATION_SEED)
    ipa = IpaAccuracy(data, cfg.image_size, gen) if cfg.method == "rcp" else None
    for start in range(0, len(data), cfg.batch_size):
        idx = torch.arange(start, min(start + cfg.batch_size, len(data)))
        b = to_device(processor.eval_batch(data, idx), device)
        with autocast(cfg):
            pred = agent.act(b["x"], b["p"]).float()
        l1 += F.l1_loss(pred, b["a"], reduction="sum").item() / pred.shape[1]
        n += len(idx)
        if ipa is not None:
            ipa.add(agent, b, idx, device)
    agent.train()
    out = dict(val_l1=l1 / max(n, 1))
    if ipa is not None and n:
        out.update(ipa.result(n))
    return out


class IpaAccuracy:
    """RcP's IPA accuracies over the validation batches (sums of per-frame hits; `result` divides)."""

    def __init__(self, data: DemoData, size: int, gen: torch.Generator):
        self.data, self.size, self.gen = data, size, gen
        self.static: torch.Tensor | None = None  # the base's cells, from every validation frame
        self.hits: dict[str, list] = {k: [] for k in ("clean", "arm", "tool", "tool_cell", "tcp", "self_distractor")}

    def add(self, agent: torch.nn.Module, b: dict[str, torch.Tensor], idx: torch.Tensor, device: str) -> None:
        """Frames `idx` of the split, `b` their batch on `device` (`x (B, 3, S, S)`, `p (B, P)`)."""
        data, size, hits = self.data, self.size, self.hits
        masks = resize_masks(data.mask[idx], size)
        scores, _ = agent.ipa(b["x"], b["p"])  # fp32: bf16 logits tie, and argmax breaks ties toward cell 0
        s, (h, w) = scores.float().cpu(), scores.shape[-2:]
        arg = s.flatten(1).argmax(1, keepdim=True)
        hits["clean"].append(ipa_localisation_accuracy(s, masks) * len(idx))
        if self.static is None:
            self.static = static_robot_cells(resize_masks(data.mask, size), h, w)
        hits["arm"].append(ipa_arm_accuracy(s, masks, self.static) * len(idx))
        tools = data.tool_masks(idx, size, masks)
        hits["tool"].append(ipa_localisation_accuracy(s, tools, TOOL_MIN_COVER) * len(idx))
        hits["tool_cell"].append(single_target_cell(tools, h, w).gather(1, arg).float().sum())
        hits["tcp"].append(single_target_cell(data.tcp_masks(idx, size), h, w).gather(1, arg).float().sum())
        hits["self_distractor"].append(self.self_distractor(agent, b["p"], idx, masks, device) * len(idx))

    def self_distractor(self, agent: torch.nn.Module, p: torch.Tensor, idx: torch.Tensor, masks: torch.Tensor,
                        device: str) -> float:
        """The share of crop-and-paste images of frames `idx` (self-distractor from another pose, not
        the previous frame) whose argmax lies on the queried robot's visible pixels."""
        data, size = self.data, self.size
        x = float_frames(data.rgb[idx], size)
        bgs = data.backgrounds_float(size)
        other = torch.randint(0, len(data), (len(idx),), generator=self.gen)
        pair = contrastive_batch(x, masks, bgs, float_frames(data.rgb[other], size), resize_masks(data.mask[other], size),
                                 PasteConfig(), self.gen)
        # the image that received the pasted self-distractor, and the queried robot's visible mask
        has_d = pair["distractor_mask"].flatten(1).any(1)[:, None, None, None]
        img = torch.where(has_d, pair["anchor"], pair["positive"])
        own = torch.where(has_d[:, 0], pair["anchor_mask"], pair["positive_mask"])
        scores, _ = agent.ipa(normalize(img).to(device), p)
        return ipa_localisation_accuracy(scores.float().cpu(), own)

    def result(self, n: int) -> dict[str, float]:
        """The metrics.jsonl keys, over `n` frames."""
        names = dict(clean="ipa_acc", arm="ipa_acc_arm", tool="ipa_acc_tool", tool_cell="ipa_acc_tool_cell",
                     tcp="ipa_acc_tcp", self_distractor="ipa_acc_self_distractor")
        return {names[k]: float(sum(v) / n) for k, v in self.hits.items()}
