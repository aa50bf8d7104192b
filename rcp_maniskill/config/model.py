"""`ModelConfig`: the architecture an agent is built from, stored in every checkpoint."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from rcp_maniskill.config.choices import (IPA_TARGETS, METHODS, NATIVE_STRIDE, PASTE_BACKGROUNDS, RCP_NORMS,
                                          RCP_STAGES, WIDTHS, allowed_output_strides)
from rcp_maniskill.config.fields import check_fields, setting


@dataclass
class ModelConfig:
    """Architecture hyper-parameters. The fields `TrainConfig` sets (the trunk, the queue, RcP's
    losses) are declared here once and shared with it (`same_setting`)."""

    method: str = setting("rcp", roles=("identity",), choices=METHODS,
                          help="agent: RcP, Spatial-Softmax (SSM) or R3M-style average pooling")
    proprio_dim: int = setting(15, minimum=1, cli=False, help="size of the proprioception vector p")
    action_dim: int = setting(6, minimum=1, cli=False, help="size of the action (a twist)")
    output_stride: int = setting(16, roles=("recipe", "architecture"), choices=(8, 16, 32),
                                 help="the feature map's stride (32 only with a trunk to layer4)")
    stop_at: str = setting("layer3", roles=("recipe", "architecture"), choices=tuple(NATIVE_STRIDE), cli=False,
                           help="the last ResNet18 layer of the trunk")
    width: int = setting(64, roles=("recipe", "architecture"), choices=WIDTHS,
                         help="the trunk's base width (64: ResNet18; 32: half width, ~3.5x the throughput)")
    dim: int = setting(128, minimum=1, cli=False, help="d: key / value / query size")
    freq_levels: int = setting(4, minimum=1, cli=False, help="L of the frequency encoding")
    hidden: int = setting(256, minimum=1, cli=False, help="width of the policy MLP and of Q")
    num_kp: int = setting(32, minimum=1, cli=False, help="spatial-softmax keypoints")
    queue_size: int = setting(1024, roles=("recipe", "architecture"), minimum=1, cli=False,
                              help="RcP: MoCo negative queue length")
    moco_m: float = setting(0.95, minimum=0.0, cli=False, help="MoCo momentum of the key encoder")
    tau: float = setting(0.1, minimum=0.0, cli=False, help="InfoNCE temperature")
    lam: float = setting(0.05, minimum=0.0, cli=False, help="lambda of eq. (11)")
    # without them, z can be a function of p alone (README "Results": positional shortcut)
    cross_negatives: bool = setting(False, roles=("recipe", "rcp"), flag="--cross-negatives/--paper-negatives",
                                    help="RcP: add in-batch negatives of the same query / same image")
    # the IPA scores' mass on the robot's own cells, from the robot masks known at training time only
    ipa_mask_weight: float = setting(0.0, roles=("recipe", "rcp"), minimum=0.0,
                                     help="RcP: weight of the mask-supervised IPA loss (0: the paper's losses)")
    ipa_target: str = setting("arm", roles=("recipe", "rcp"), choices=IPA_TARGETS,
                              help="RcP: that loss's target cells: arm (the robot minus its fixed base), tool (the "
                                   "robot around the TCP), tool_cell (the one cell holding most of the tool), tcp "
                                   "(the TCP's own cell)")
    # the levers against the paper's losses' shortcuts (README "Results"; results/NOTES.md)
    rcp_norm: str = setting("batch", roles=("recipe", "rcp"), choices=RCP_NORMS,
                            help="RcP: the image encoder's normalisation: batch (ResNet18's BatchNorm) or group "
                                 "(GroupNorm: each image's own statistics)")
    paste_backgrounds: str = setting("collection", roles=("recipe", "rcp"), choices=PASTE_BACKGROUNDS,
                                     help="RcP: crop-and-paste onto the collection's backgrounds as they are, or "
                                          "randomized per image (the pair's two images share only the robot)")
    ipa_fp32: bool = setting(False, roles=("recipe", "rcp"), flag="--ipa-fp32/--ipa-autocast",
                             help="RcP: the IPA's logits and softmax in fp32 under bf16 autocast")
    stage: str = setting("joint", choices=RCP_STAGES, cli=False,
                         help="RcP's training stage: joint (the paper: both branches in one run), encoder (the "
                              "contrastive image encoder and the query alone), policy (the policy branch on a "
                              "frozen encoder)")

    def __post_init__(self) -> None:
        check_fields(self)
        allowed = allowed_output_strides(self.stop_at)
        if self.output_stride not in allowed:
            raise ValueError(f"--output-stride {self.output_stride} is not one of {', '.join(map(str, allowed))} "
                             f"(stop_at {self.stop_at})")


#: What `ModelConfig` defaulted to before its defaults were those of `TrainConfig`: a stored model
#: config that lacks one of these keys was built with this value.
_MODEL_BEFORE = dict(output_stride=32, stop_at="layer4", queue_size=4096)


def upgrade_model_config(d: dict[str, Any]) -> dict[str, Any]:
    """A stored model config with every key of this version: a key the file predates gets the value
    it had then (an RcP model then was trained jointly); keys this version no longer has are dropped."""
    known = {f.name for f in dataclasses.fields(ModelConfig)}
    defaults = {f.name: f.default for f in dataclasses.fields(ModelConfig)}
    return {**defaults, **_MODEL_BEFORE, "stage": "joint", **{k: v for k, v in d.items() if k in known}}
