"""The one home of every list of allowed values and of the defaults several modules share.

Everything else (config fields, CLI help, the tasks, the report) imports these; none re-types them.
Light on purpose: the CLI builds its options from here without importing torch or the simulator.
"""

from __future__ import annotations

from typing import Iterable

#: Short task name -> ManiSkill env id.
TASKS = {"ur5": "RcpReachUR5-v1", "panda": "RcpReachPanda-v1"}
#: The settings profiles (`profiles/<name>.toml`); `cpu` is the default.
PROFILES = ("smoke", "cpu", "paper")
METHODS = ("rcp", "ssm", "r3m")
#: How tables and logs name each method.
METHOD_NAMES = {"rcp": "RcP", "ssm": "SSM", "r3m": "R3M"}
#: The training seeds of the protocol and of the commands that take several seeds.
SEEDS = (0, 1, 2)

#: Distractor kinds ("none": no distractor) and where they stand (`scene/distractors.py` says what
#: each location means; each task's file places them, `distractor_layout`).
DISTRACTOR_KINDS = ("none", "self", "franka", "plant")
#: The paper's four locations, in its robot-centric words (Sec. IV.B.1).
PAPER_LOCATIONS = ("back_left", "back_right", "side", "front")
#: Locations beyond the paper: `occluding` stands between the camera and the workspace (a stress test
#: that hides targets and the own tool; it fails the placement rule on purpose).
EXTRA_LOCATIONS = ("occluding",)
DISTRACTOR_LOCATIONS = PAPER_LOCATIONS + EXTRA_LOCATIONS
#: The kinds that spawn something (every kind but "none"): the rows of Table I.
SPAWNED_KINDS = tuple(k for k in DISTRACTOR_KINDS if k != "none")

#: Scene seeds (`rcp eval --seed`, `EvalConfig.eval_seed`): every choice (the gate, checkpoints,
#: recipes, variants) is made on the validation scenes; the reported cells use scenes no choice has seen.
VALIDATION_SCENES = 0
REPORTED_SCENES = 1
SCENE_SETS = {VALIDATION_SCENES: "validation", REPORTED_SCENES: "reported"}

#: Observation size (pixels) the tasks render and the cpu profile trains on: the cans stay 14-19 px long.
IMAGE_SIZE = 128
#: Observation sizes (pixels) the tasks render: smaller frames lose the cans, larger ones the CPU.
IMAGE_SIZE_RANGE = (16, 1024)
#: Rolled horizontal pixel shift, as a fraction of the width (half a turn either way).
SHIFT_RANGE = (-0.5, 0.5)

#: RcP's training stages. The policy loss and the contrastive losses reach disjoint parameters (the
#: argmax mask has no gradient), so training the encoder first and the policy on it after is the
#: same objective in two runs, each with only its own branch's cost.
RCP_STAGES = ("joint", "encoder", "policy")
#: The mask-supervised IPA's target cells (`ModelConfig.ipa_target`): the arm's, the tool's, the one cell
#: holding most of the tool (`tool_cell`: one cell to pool, the same for near-identical states), or the
#: one cell under the projected TCP (`tcp`; the robot covers a quarter of it in half of the frames).
IPA_TARGETS = ("arm", "tool", "tool_cell", "tcp")
#: The RcP image encoder's normalisation (`ModelConfig.rcp_norm`): ResNet18's BatchNorm, or GroupNorm,
#: whose statistics are each image's own (no batch statistics for InfoNCE to read the batch from).
RCP_NORMS = ("batch", "group")
#: What RcP's crop-and-paste pastes the robot onto (`ModelConfig.paste_backgrounds`): the collection's
#: robot-free renders as they are, or each one randomised per pasted image (flips, shifts, strong
#: colour changes, procedural textures), so the two images of a pair share only the robot.
PASTE_BACKGROUNDS = ("collection", "randomized")
#: Stride of each trunk end without dilation (the ResNet18 layers a trunk may stop at).
NATIVE_STRIDE = {"layer3": 16, "layer4": 32}
#: Base widths (channels of conv1 and layer1) a trunk can have: ResNet18's 64, or thinner.
WIDTHS = (16, 32, 64)

LR_SCHEDULES = ("constant", "cosine")
AMP_MODES = ("none", "bf16", "auto")  # auto: bf16 where the hardware has it, resolved once per run
INITS = ("scratch", "imagenet")
#: How RcP's policy stage starts its trunk: from scratch, or from the trained encoder's trunk.
POLICY_INITS = ("scratch", "encoder")
DEVICES = ("cpu", "cuda")


def allowed_output_strides(stop_at: str) -> list[int]:
    """Strides a trunk ending at `stop_at` can give: its native one, or less by dilation."""
    return [s for s in (8, 16, 32) if s <= NATIVE_STRIDE.get(stop_at, 32)]


def check_task(task: str) -> str:
    """Env id of a short task name; `ValueError` naming the allowed names if unknown."""
    if task not in TASKS:
        raise ValueError(f"--task {task!r} is not one of {', '.join(TASKS)}")
    return TASKS[task]


def check_shift(shift: float, flag: str = "--shift") -> float:
    """`ValueError` naming the allowed range unless `shift` lies inside it."""
    lo, hi = SHIFT_RANGE
    if not lo <= float(shift) <= hi:
        sep = "" if flag.endswith("=") else " "
        raise ValueError(f"{flag}{sep}{shift!r} is outside the allowed range {lo} ... {hi} (fraction of the width)")
    return float(shift)


def check_image_size(size: int, flag: str = "--image-size") -> int:
    """`ValueError` naming the allowed range unless `size` is an integer inside it."""
    lo, hi = IMAGE_SIZE_RANGE
    if isinstance(size, bool) or not isinstance(size, int) or not lo <= size <= hi:
        sep = "" if flag.endswith("=") else " "
        raise ValueError(f"{flag}{sep}{size!r} must be an integer in {lo} ... {hi}")
    return size


def one_of(values: Iterable[object]) -> str:
    """How help texts list allowed values: `a | b | c`."""
    return " | ".join(map(str, values))
