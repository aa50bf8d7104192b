"""Each agent's batch preparation: demo frames in, the tensors its `losses` and `act` read out.

As robomimic's `process_batch_for_training` and LeRobot's processors, the preparation sits beside
the model it feeds, and the training loop asks the processor for a batch without asking which
agent it trains (`build_processor` picks it once, as `agents.build_agent` picks the agent):

- `FrameProcessor` (SSM, R3M and RcP's policy stage): the frame, shifted and colour-jittered in
  training, with its proprioception and label;
- `RcPProcessor` (RcP's encoder and joint runs): also the crop-and-paste pair of the contrastive
  losses and, with the mask-supervised IPA, the target masks that follow the frame into it.

`preprocess` is the one image preprocessing of training, validation and `rcp eval`'s policy.

Determinism: every random draw comes from the generator passed in, in a fixed order (the frame's
shift, its jitter, then the pair's draws and their jitter), so a batch is a function of the
generator's state and a resumed epoch draws what the uninterrupted one drew.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch

from rcp_maniskill.data.augment import (
    ColorJitter,
    PasteConfig,
    color_jitter,
    contrastive_batch,
    normalize,
    random_shift_with_masks,
    resize_images,
    resize_masks,
    to_float_images,
    warmup_pair,
)
from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.data.backgrounds import BackgroundRandomizer

if TYPE_CHECKING:  # (the dataset module pulls in the simulator's controllers: `rcp eval`'s policy needs neither)
    from rcp_maniskill.data.dataset import DemoData

#: Self-distractors of a batch's pairs are pasted from this many random frames of the dataset.
DISTRACTOR_POOL = 64


def float_frames(rgb: torch.Tensor, size: int) -> torch.Tensor:
    """`(B, H, W, 3) uint8 -> (B, 3, size, size)` float in [0, 1]: frames at the model's size (what
    the augmentations work on)."""
    return resize_images(to_float_images(rgb), size)


def preprocess(rgb: torch.Tensor, size: int) -> torch.Tensor:
    """`(B, H, W, 3) uint8 -> (B, 3, size, size)` float, resized and ImageNet-normalised: what an
    agent's `act` reads, in training, validation and closed-loop evaluation alike."""
    return normalize(float_frames(rgb, size))


@dataclass(frozen=True)
class FrameProcessor:
    """Frames and labels: `x (B, 3, S, S)` normalised, `p (B, P)`, `a (B, 6)` (normalised twist)."""

    image_size: int
    max_shift: float  # random pixel shift of the policy's frame (fraction of the size)
    jitter: ColorJitter = field(default_factory=color_jitter)

    def eval_batch(self, data: DemoData, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """Frames `idx` as `rcp eval` sees them (no augmentation, no random draw)."""
        return dict(p=data.proprio[idx], a=data.action[idx], x=preprocess(data.rgb[idx], self.image_size))

    def train_batch(self, data: DemoData, idx: torch.Tensor, epoch: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """Frames `idx`, shifted and colour-jittered from `gen` (`epoch`: unused by frames alone)."""
        x = float_frames(data.rgb[idx], self.image_size)
        return dict(p=data.proprio[idx], a=data.action[idx], x=self.augmented(x, None, gen)[0])

    def augmented(self, x: torch.Tensor, target: torch.Tensor | None,
                  gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The policy's frame: `x (B, 3, S, S)` in [0, 1] shifted, jittered and normalised, and a
        `target (B, S, S)` mask shifted with it (None stays None)."""
        xs, shifted = random_shift_with_masks(x, target, self.max_shift, gen)
        return normalize(self.jitter(xs, gen)), shifted


@dataclass(frozen=True)
class RcPProcessor(FrameProcessor):
    """RcP's encoder and joint runs: frames and labels, the (anchor, positive) pair of each frame
    (`x_anchor`, `x_pos`, normalised) and, where `mask_weight > 0`, the IPA's target masks
    `x_target` (the policy frame's) and `anchor_target` (the anchor's own pasted robot's), `(B, S, S)`
    bool."""

    warmup_epochs: int = 0  # epochs of warm-up pairs (two shifted copies) before crop-and-paste
    mask_weight: float = 0.0  # the mask-supervised IPA's weight (`ModelConfig.ipa_mask_weight`; 0: off)
    ipa_target: str = "arm"  # its target (`agents.IPA_TARGETS`)
    paste_backgrounds: str = "collection"  # or "randomized": each pasted image its own (`ModelConfig`)

    @property
    def supervised(self) -> bool:
        return self.mask_weight > 0

    def train_batch(self, data: DemoData, idx: torch.Tensor, epoch: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        size = self.image_size
        x = float_frames(data.rgb[idx], size)
        batch = dict(p=data.proprio[idx], a=data.action[idx])
        masks = resize_masks(data.mask[idx], size)
        tools = self.tool_pixels(data, idx, masks)
        batch["x"], target = self.augmented(x, self.target(data, masks, tools), gen)
        if target is not None:
            batch["x_target"] = target
        pair = self.pair(data, x, masks, tools, epoch, gen)
        batch["x_anchor"] = normalize(self.jitter(pair["anchor"], gen))
        batch["x_pos"] = normalize(self.jitter(pair["positive"], gen))
        if self.supervised:  # the anchor's own (pasted, visible) robot; none in the warm-up's shifted copies
            batch["anchor_target"] = pair.get("anchor_mask" if tools is None else "anchor_tool", torch.zeros_like(target))
        return batch

    def tool_pixels(self, data: DemoData, idx: torch.Tensor, masks: torch.Tensor) -> torch.Tensor | None:
        """`(B, S, S)` bool: the target's pixels where it is not the arm (the tool's, or the square
        around the TCP), which follow the frame into its pair; None for the arm, or no mask loss."""
        if self.supervised and self.ipa_target in ("tool", "tool_cell"):
            return data.tool_masks(idx, self.image_size, masks)
        if self.supervised and self.ipa_target == "tcp":
            return data.tcp_masks(idx, self.image_size)
        return None

    def target(self, data: DemoData, masks: torch.Tensor, tools: torch.Tensor | None) -> torch.Tensor | None:
        """The IPA's target in the policy frame (shifted with it): the arm's pixels (the robot but
        its fixed base) or the tool's; None without the mask loss."""
        if not self.supervised:
            return None
        return masks & ~data.static_robot_pixels(self.image_size) if tools is None else tools

    def pair(self, data: DemoData, x: torch.Tensor, masks: torch.Tensor, tools: torch.Tensor | None, epoch: int,
             gen: torch.Generator) -> dict[str, torch.Tensor]:
        """The contrastive pairs of frames `x (B, 3, S, S)` in [0, 1]: two shifted copies during the
        warm-up, then crop-and-paste onto the collection's backgrounds (or, `paste_backgrounds
        "randomized"`, two fresh ones per frame) with a self-distractor from `DISTRACTOR_POOL`
        random frames (`augment.contrastive_batch`)."""
        if epoch < self.warmup_epochs:
            return warmup_pair(x, gen)
        size = self.image_size
        pool = torch.randint(0, len(data), (min(len(data), DISTRACTOR_POOL),), generator=gen)
        backgrounds, own = data.backgrounds_float(size), self.paste_backgrounds == "randomized"
        if own:
            backgrounds = BackgroundRandomizer()(backgrounds, 2 * len(x), gen)
        return contrastive_batch(x, masks, backgrounds, float_frames(data.rgb[pool], size),
                                 resize_masks(data.mask[pool], size), PasteConfig(), gen, tools, own_backgrounds=own)


def build_processor(mcfg: ModelConfig, image_size: int, max_shift: float, warmup_epochs: int) -> FrameProcessor:
    """The batch preparation of the agent `agents.build_agent(mcfg)` builds: RcP's own where the run
    trains its encoder (joint or encoder stage), frames and labels otherwise."""
    if mcfg.method == "rcp" and mcfg.stage != "policy":
        return RcPProcessor(image_size, max_shift, warmup_epochs=warmup_epochs, mask_weight=mcfg.ipa_mask_weight,
                            ipa_target=mcfg.ipa_target, paste_backgrounds=mcfg.paste_backgrounds)
    return FrameProcessor(image_size, max_shift)


def to_device(batch: dict[str, torch.Tensor], device: str) -> dict[str, torch.Tensor]:
    """A batch on `device`, its images `(B, 3, S, S)` channels-last (the trunks' faster layout)."""
    return {k: v.to(device, non_blocking=True).contiguous(memory_format=torch.channels_last) if v.dim() == 4
            else v.to(device) for k, v in batch.items()}
