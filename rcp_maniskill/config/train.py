"""`TrainConfig`: everything `rcp train` needs to know, each field declared once with its role.

The key lists other modules compare training configs by come from the field roles
(`recipe_keys`, `fixed_keys`); `upgrade_train_config` is the one place that says what a key an
older checkpoint lacks meant.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rcp_maniskill.config.choices import (AMP_MODES, DEVICES, IMAGE_SIZE, INITS, LR_SCHEDULES, METHOD_NAMES,
                                          POLICY_INITS, PROFILES, RCP_STAGES, TASKS, check_image_size)
from rcp_maniskill.config.fields import check_fields, keys_with, same_setting, setting
from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.config.profiles import load_profile, profile_section
from rcp_maniskill.config.variants import VARIANTS, check_variant
from rcp_maniskill.layout import init_source_path


@dataclass
class TrainConfig:
    task: str = setting("ur5", roles=("identity",), choices=tuple(TASKS), help="task")
    method: str = same_setting(ModelConfig, "method")
    variant: str | None = setting(None, roles=("identity",), choices=tuple(VARIANTS),
                                  help="train this named variant of its method (its row in the tables; "
                                       "config/variants.py); unset: the method itself")
    seed: int = setting(0, minimum=0, help="training seed")
    profile: str = setting("cpu", roles=("recipe",), choices=PROFILES,
                           help="settings profile: what the options left unset default to")
    epochs: int = setting(10, roles=("recipe",), minimum=1, help="epochs of the run")
    batch_size: int = setting(32, roles=("recipe",), minimum=1, help="batch size")
    lr: float = setting(1e-4, roles=("recipe",), minimum=0.0,
                        help="peak learning rate (0: the weights stay as loaded, a check of a start)")
    lr_schedule: str = setting("constant", roles=("recipe",), choices=LR_SCHEDULES,
                               help="constant (the paper's) or cosine (decay to 0 over the run)")
    weight_decay: float = setting(1e-6, roles=("recipe",), minimum=0.0, cli=False, help="AdamW weight decay")
    image_size: int = setting(IMAGE_SIZE, roles=("recipe", "architecture"), help="train on frames resized to this size")
    data_image_size: int | None = setting(None, cli=False,
                                          help="the demos' frame size (set by `train`): eval renders at it, then resizes")
    stop_at: str = same_setting(ModelConfig, "stop_at")
    output_stride: int = same_setting(ModelConfig, "output_stride")
    width: int = same_setting(ModelConfig, "width")
    queue_size: int = same_setting(ModelConfig, "queue_size")
    cross_negatives: bool = same_setting(ModelConfig, "cross_negatives")
    ipa_mask_weight: float = same_setting(ModelConfig, "ipa_mask_weight")
    ipa_target: str = same_setting(ModelConfig, "ipa_target")
    rcp_norm: str = same_setting(ModelConfig, "rcp_norm")
    paste_backgrounds: str = same_setting(ModelConfig, "paste_backgrounds")
    ipa_fp32: bool = same_setting(ModelConfig, "ipa_fp32")
    # RcP in two runs (`stage_config`): the encoder alone into <out>/encoder, then the policy branch
    # on the frozen encoder for `epochs`
    encoder_epochs: int = setting(0, roles=("recipe",), minimum=0,
                                  help="RcP: train the encoder alone for this many epochs first (into OUT/.../encoder), "
                                       "then the policy on it (0: one joint run)")
    rcp_stage: str = setting("all", roles=("recipe", "rcp"), choices=("all",) + RCP_STAGES,
                             help="RcP: run only this stage of the recipe (all: the whole recipe; encoder: for "
                                  "--encoder-epochs epochs where given or in the profile)")
    encoder_from: str | None = setting(None, metavar="PATH", help="RcP policy stage: the trained encoder (an encoder run's "
                                                  "checkpoint_best.pt or its shipped weights)")
    # (a restart starts from the run before it either way)
    policy_init: str = setting("scratch", roles=("recipe", "rcp"), choices=POLICY_INITS,
                               help="RcP policy stage: its trunk starts from scratch or as a copy of the encoder's trunk")
    warmup_epochs: int = setting(2, roles=("recipe",), minimum=0,
                                 help="RcP: epochs of shifted-copy pairs before crop-and-paste")
    amp: str = setting("bf16", choices=AMP_MODES,
                       help="auto: bf16 where the CPU has AMX/AVX512-BF16 or on CUDA, chosen at the run's first "
                            "start, recorded and kept on resume")
    device: str = setting("cpu", choices=DEVICES, help="where to train")
    init: str = setting("scratch", roles=("recipe",), choices=INITS, help="the trunk's initial weights")
    imagenet_weights: str | None = setting(None, metavar="PATH", help="local torchvision resnet18 .pth")
    r3m_weights: str | None = setting(None, metavar="PATH", help="local R3M resnet18 checkpoint (keys convnet.*)")
    init_from: str | None = setting(None, metavar="PATH", help="a run folder (its last weights) or a weight file: start from them "
                                               "(same method, task and --seed; e.g. a fresh schedule or --output-stride 8)")
    # warm restarts (SGDR): each a new cosine and a new optimiser on the previous run's weights (`restart_config`)
    restarts: int = setting(0, minimum=0, help="warm restarts after the run, each a new cosine from --restart-lr "
                                               "into OUT/.../restart<k> (0: none)")
    restart_epochs: int = setting(0, minimum=0, help="epochs of each warm restart")
    restart_lr: float | None = setting(None, minimum=0.0, help="peak lr of each warm restart (unset: --lr)")
    val_fraction: float = setting(0.1, roles=("recipe",), minimum=0.0, cli=False,
                                  help="share of the episodes held out for validation")
    max_shift: float = setting(0.07, roles=("recipe",), minimum=0.0, cli=False,
                               help="random pixel shift of the policy branch (fraction of the size)")
    max_steps_per_epoch: int | None = setting(None, roles=("recipe",), minimum=1, hidden=True,
                                              help="fixed steps per epoch (tests, quick looks); unset: one pass")
    partial_checkpoint_s: float = setting(600.0, minimum=0.0, cli=False,
                                          help="mid-epoch checkpoint period (0: after every step); not under DDP")

    def __post_init__(self) -> None:
        """The checks of the values alone (a config read back from a checkpoint passes them too)."""
        check_fields(self)
        check_image_size(self.image_size)
        if self.variant is not None and VARIANTS[self.variant].method != self.method:
            raise ValueError(f"--variant {self.variant} is a variant of --method {VARIANTS[self.variant].method}, "
                             f"not of {self.method}")
        if self.rcp_stage != "all" and self.method != "rcp":
            raise ValueError(f"--rcp-stage {self.rcp_stage} is a stage of RcP's training, not of --method {self.method}")
        if self.restarts and self.restart_epochs < 1:
            raise ValueError(f"--restart-epochs {self.restart_epochs} must be at least 1 where --restarts is {self.restarts}")
        if self.init_from is not None and (self.init != "scratch" or self.r3m_weights):
            raise ValueError("--init-from takes its weights from the run: do not combine it with --init imagenet "
                             "or --r3m-weights")
        if (self.init != "scratch" or self.r3m_weights) and self.width != 64:
            raise ValueError(f"--width {self.width}: pre-trained ResNet18 weights fit only --width 64")
        self.model_config(1)  # the architecture's own checks (the trunk's stride)

    @classmethod
    def from_profile(cls, profile: str | None = None, **overrides: Any) -> "TrainConfig":
        """The profile's `[train]`, then its `[train.<method>]` (e.g. RcP's own epochs), then the
        overrides that are not None (the CLI passes None for a flag not given)."""
        profile = profile or cls.profile
        method, changes = overrides.get("method"), {}
        if overrides.get("variant") is not None:  # a variant: its method's recipe, then its changes
            v = check_variant(overrides["variant"])
            if method is not None and method != v.method:
                raise ValueError(f"--variant {v.name} is a variant of --method {v.method}, not of {method}")
            method, changes = v.method, dict(v.changes)
            overrides = dict(overrides, method=method, variant=None if v.is_method else v.name)
        method = method or cls.method
        per_method = load_profile(profile).get("train", {}).get(method, {})
        merged = {**per_method, **changes, **{k: v for k, v in overrides.items() if v is not None}}
        return cls(**profile_section(cls, profile, "train", merged))

    def validate(self) -> "TrainConfig":
        """The checks a run needs on this machine: the device is here, the files it names exist."""
        if self.device == "cuda":
            import torch  # (deferred: the config is read where torch is not needed, e.g. `rcp --help`)

            if not torch.cuda.is_available():
                raise ValueError("--device cuda: no CUDA device is available here")
        if self.rcp_stage == "policy":
            if not self.encoder_from:
                raise ValueError("--rcp-stage policy needs --encoder-from (a trained encoder's checkpoint or shipped weights)")
            if not Path(self.encoder_from).is_file():
                raise ValueError(f"--encoder-from {self.encoder_from} does not exist (pass an encoder run's "
                                 f"checkpoint_best.pt or its shipped weights)")
        if self.init_from is not None:
            source = init_source_path(self.init_from)
            if not source.exists():
                raise ValueError(f"--init-from {self.init_from}: {source} does not exist (pass a run folder of "
                                 f"`rcp train` or a weight file)")
        for flag, path in (("--imagenet-weights", self.imagenet_weights), ("--r3m-weights", self.r3m_weights)):
            if path is not None and not Path(path).is_file():
                raise ValueError(f"{flag} {path} does not exist (weights load only from a local file)")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def model_config(self, proprio_dim: int) -> ModelConfig:
        """The architecture of this run's agent: the fields the two configs share, and RcP's stage."""
        shared = {f.name: getattr(self, f.name) for f in dataclasses.fields(ModelConfig) if f.name in _FIELDS}
        return ModelConfig(**shared, proprio_dim=proprio_dim, stage="joint" if self.rcp_stage == "all" else self.rcp_stage)

    @property
    def row(self) -> str:
        """The name results use for what this run trains: its variant, or its method."""
        return self.variant or self.method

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
        if self.method == "rcp" and self.rcp_norm == "group":
            name += " + GroupNorm encoder"
        if self.method == "rcp" and self.paste_backgrounds == "randomized":
            name += " + randomized backgrounds"
        if self.method == "rcp" and self.ipa_fp32:
            name += " + fp32 IPA"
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


_FIELDS = frozenset(f.name for f in dataclasses.fields(TrainConfig))


def recipe_keys() -> tuple[str, ...]:
    """What makes two trainings the same recipe (the rest: paths, the device, the resolved precision;
    a run's `restarts` are not: each restart is a run of its own, compared as one)."""
    return keys_with(TrainConfig, "recipe")


def fixed_keys(method: str) -> tuple[str, ...]:
    """What a resumed run of `method` must share with its checkpoint: the architecture, the task and
    the method, and for RcP the settings of its own training."""
    keys = keys_with(TrainConfig, "architecture") + keys_with(TrainConfig, "identity")
    return keys + (keys_with(TrainConfig, "rcp") if method == "rcp" else ())


def upgrade_train_config(d: dict[str, Any]) -> dict[str, Any]:
    """A stored train config with every key of this version: a key the file predates gets its
    default, which is what it meant then (every option was added with its old behaviour as its
    default), but for `rcp_stage`: an RcP run then was one joint run. Keys it has are kept as they are."""
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    return {**defaults, "rcp_stage": "joint" if d.get("method", TrainConfig.method) == "rcp" else "all", **d}


def train_config_of(d: dict[str, Any]) -> TrainConfig:
    """The `TrainConfig` a stored train config (a checkpoint's, a cell's) describes; keys this version
    does not know are dropped."""
    return TrainConfig(**{k: v for k, v in upgrade_train_config(d).items() if k in _FIELDS})
