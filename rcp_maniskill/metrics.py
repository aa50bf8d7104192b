"""Body-ownership metrics computed from IPA score maps, and the feature cells a pixel mask covers
(what the metrics count and what the mask-supervised IPA is trained towards)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def cell_coverage(mask: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """`(B, H, W)` bool pixel mask -> `(B, h, w)` fraction of each feature cell covered by it."""
    return F.adaptive_avg_pool2d(mask[:, None].float(), (h, w))[:, 0]


# A cell is on the robot (or its arm) when this share of its pixels are the robot's.
ARM_MIN_COVER = 0.25
# A cell is on the robot's tool (`data.dataset.DemoData.tool_masks`, a small part of the robot) when
# this share of its pixels are tool pixels: the tool-supervised IPA's target and its metric.
TOOL_MIN_COVER = 0.1


def target_cells(mask: torch.Tensor, h: int, w: int, min_cover: float = ARM_MIN_COVER) -> torch.Tensor:
    """`(B, H, W)` bool pixel mask -> `(B, h w)` bool: the cells it covers as the IPA metrics count
    them (`ipa_localisation_accuracy`)."""
    return (cell_coverage(mask, h, w) >= min_cover).flatten(1)


def single_target_cell(mask: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """`(B, H, W)` bool pixel mask -> `(B, h w)` bool: the one cell holding most of it (none where the
    mask is empty): a small square around the TCP names one cell even where it straddles a border."""
    cover = cell_coverage(mask, h, w).flatten(1)
    one = F.one_hot(cover.argmax(1), h * w).bool()
    return one & (cover.amax(1, keepdim=True) > 0)


def ipa_localisation_accuracy(scores: torch.Tensor, robot_mask: torch.Tensor,
                              min_cover: float = ARM_MIN_COVER) -> torch.Tensor:
    """Fraction of frames whose argmax IPA cell lies on the queried robot.

    `scores (B, h, w)`, `robot_mask (B, H, W)`; a cell is on the robot when at least `min_cover`
    of its pixels are robot pixels. This is the paper's body-ownership picture (Fig. 1) as a number.
    """
    b, h, w = scores.shape
    cover = cell_coverage(robot_mask, h, w).flatten(1)  # (B, hw)
    idx = scores.flatten(1).argmax(-1)
    return (cover[torch.arange(b), idx] >= min_cover).float().mean()


def static_robot_cells(robot_mask: torch.Tensor, h: int, w: int, min_cover: float = ARM_MIN_COVER,
                       share: float = 0.9) -> torch.Tensor:
    """`(N, H, W)` masks of many frames -> `(h, w)` bool: cells on the robot in >= `share` of them.

    These are the robot's base and shoulder, which sit in the same cells whatever the pose: an IPA
    that always picks one of them scores on `ipa_localisation_accuracy` without tracking the body.
    """
    hits = sum((cell_coverage(chunk, h, w) >= min_cover).sum(0) for chunk in robot_mask.split(1024))
    return hits / len(robot_mask) >= share


def ipa_arm_accuracy(scores: torch.Tensor, robot_mask: torch.Tensor, static: torch.Tensor,
                     min_cover: float = ARM_MIN_COVER) -> torch.Tensor:
    """Like `ipa_localisation_accuracy`, but the argmax cell must also not be a `static` cell
    (`static_robot_cells`): the IPA follows the moving arm, not a fixed spot on the base."""
    b, h, w = scores.shape
    cover = cell_coverage(robot_mask, h, w).flatten(1)
    idx = scores.flatten(1).argmax(-1)
    return ((cover[torch.arange(b), idx] >= min_cover) & ~static.flatten()[idx]).float().mean()
