"""ResNet18 trunk (torchvision) with avgpool and fc removed; optional dilation or early stop."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torchvision


def resnet18_trunk(output_stride: int = 32, stop_at: str = "layer4") -> nn.Sequential:
    """torchvision resnet18 up to `stop_at`: `(B, 3, H, W) -> (B, C, H/s, W/s)`.

    `output_stride=16` dilates layer4 instead of striding it (so a 112 px image still gives a
    7 x 7 map); `stop_at="layer3"` drops layer4 (C = 256, stride 16).
    """
    if output_stride not in (16, 32):
        raise ValueError(f"output_stride={output_stride} is not one of 16, 32")
    if stop_at not in ("layer3", "layer4"):
        raise ValueError(f"stop_at={stop_at!r} is not one of layer3, layer4")
    net = torchvision.models.resnet18(weights=None)
    if output_stride == 16:
        _dilate_layer4(net.layer4)
    layers = [net.conv1, net.bn1, net.relu, net.maxpool, net.layer1, net.layer2, net.layer3]
    if stop_at == "layer4":
        layers.append(net.layer4)
    return nn.Sequential(*layers)


def _dilate_layer4(layer4: nn.Sequential) -> None:
    """Replace layer4's stride 2 by dilation 2 (DeepLab style; torchvision's BasicBlock refuses
    `replace_stride_with_dilation`). Weights keep their shapes, so pre-trained files still load."""
    first = layer4[0]
    first.conv1.stride = (1, 1)
    first.downsample[0].stride = (1, 1)
    convs = [first.conv2] + [c for block in list(layer4)[1:] for c in (block.conv1, block.conv2)]
    for conv in convs:
        conv.dilation, conv.padding = (2, 2), (2, 2)


def trunk_channels(stop_at: str) -> int:
    return 512 if stop_at == "layer4" else 256


#: Names of the trunk's children in `resnet18_trunk`, mapped to torchvision's resnet18 names.
_TORCHVISION_NAMES = ["conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4"]


def load_resnet18_state(trunk: nn.Sequential, state: dict[str, torch.Tensor], prefix: str = "") -> int:
    """Copy torchvision-named weights (`conv1.weight`, `layer1.0.conv1.weight`, ...) into the trunk.

    `prefix` is stripped first (e.g. `"module.convnet."` for R3M checkpoints). Returns the number
    of tensors loaded; raises `ValueError` if nothing matched.
    """
    mapped = {}
    for k, v in state.items():
        if prefix and not k.startswith(prefix):
            continue
        name = k[len(prefix):]
        head = name.split(".")[0]
        if head in _TORCHVISION_NAMES and _TORCHVISION_NAMES.index(head) < len(trunk):
            mapped[f"{_TORCHVISION_NAMES.index(head)}.{name[len(head) + 1:]}"] = v
    if not mapped:
        raise ValueError("no ResNet18 weights found in the file (wrong file or key prefix)")
    missing, unexpected = trunk.load_state_dict(mapped, strict=False)
    if unexpected:
        raise ValueError(f"unexpected keys in the weights file: {unexpected[:3]}")
    return len(mapped)


def imagenet_weights_path(path: str | None) -> Path:
    """The local file of torchvision's ImageNet resnet18 weights; never downloads."""
    candidates = [Path(path)] if path else []
    hub = Path(torch.hub.get_dir()) / "checkpoints"
    candidates += sorted(hub.glob("resnet18-*.pth"))
    for c in candidates:
        if c.exists():
            return c
    where = path or f"{hub}/resnet18-f37072fd.pth"
    raise FileNotFoundError(
        f"--init imagenet needs torchvision's resnet18 weights as a local file; put "
        f"resnet18-f37072fd.pth at {where} (or pass --imagenet-weights PATH); nothing is downloaded"
    )
