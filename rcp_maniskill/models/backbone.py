"""ResNet18 trunk (torchvision) with avgpool and fc removed; optional dilation or early stop."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torchvision

from rcp_maniskill.config.choices import NATIVE_STRIDE, WIDTHS, allowed_output_strides


def resnet18_trunk(output_stride: int = 32, stop_at: str = "layer4", width: int = 64, norm: str = "batch") -> nn.Sequential:
    """torchvision resnet18 up to `stop_at`: `(B, 3, H, W) -> (B, C, H/s, W/s)`, s = `output_stride`.

    `width` is the base width (64: ResNet18 itself; 32: every layer at half the channels, ~1/4 of the
    FLOPs, ~3.5x the training throughput on a CPU). Pre-trained files fit only `width=64`.

    A stride below the native one (16 for `stop_at="layer3"`, C = 256; 32 for `"layer4"`, C = 512)
    dilates the last layers instead of striding them (DeepLab style): `output_stride=16` with layer4
    gives a 112 px image a 7 x 7 map; `output_stride=8` with layer3 gives a 128 px image a 16 x 16
    map, so a small object spans several cells (~1.9x the trunk's FLOPs of stride 16; a cpu-profile
    epoch took 1.2x, loading and augmentation included).

    `norm="group"` replaces every BatchNorm by a GroupNorm (`group_norm`): each image normalised by
    its own statistics, so a contrastive loss cannot tell a batch's images apart by what their
    batch shares (MoCo's Shuffle-BN addresses the same leak across GPUs).
    """
    if stop_at not in NATIVE_STRIDE:
        raise ValueError(f"stop_at={stop_at!r} is not one of {', '.join(NATIVE_STRIDE)}")
    allowed = allowed_output_strides(stop_at)
    if output_stride not in allowed:
        raise ValueError(f"output_stride={output_stride} is not one of {', '.join(map(str, allowed))} "
                         f"(stop_at={stop_at})")
    if width not in WIDTHS:
        raise ValueError(f"width={width} is not one of {', '.join(map(str, WIDTHS))}")
    net = torchvision.models.resnet18(weights=None)
    if width != 64:
        _thin(net, width)
    dilation = 1
    for name, native in (("layer3", 16), ("layer4", 32)):
        if native > output_stride:  # this layer would stride past the output stride: dilate it
            dilation *= 2
            _dilate_layer(getattr(net, name), dilation)
    layers = [net.conv1, net.bn1, net.relu, net.maxpool, net.layer1, net.layer2, net.layer3]
    if stop_at == "layer4":
        layers.append(net.layer4)
    trunk = nn.Sequential(*layers)
    if norm == "group":
        _to_group_norm(trunk)
    elif norm != "batch":
        raise ValueError(f"norm={norm!r} is not one of batch, group")
    return trunk


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm of `channels` in groups of 8 channels at most 32 groups (Wu & He's 32 at ResNet18's
    width), initialised as torchvision initialises BatchNorm (weight 1, bias 0)."""
    return nn.GroupNorm(min(32, max(1, channels // 8)), channels)


def _to_group_norm(module: nn.Module) -> None:
    """Replace every `BatchNorm2d` under `module` by a `group_norm` of its channels, in place."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, group_norm(child.num_features))
        else:
            _to_group_norm(child)


def _dilate_layer(layer: nn.Sequential, dilation: int) -> None:
    """Replace the layer's stride 2 by `dilation` (torchvision's BasicBlock refuses
    `replace_stride_with_dilation`). The first conv keeps the previous layer's dilation, as in
    torchvision's Bottleneck version. Weights keep their shapes, so pre-trained files still load."""
    first = layer[0]
    first.conv1.stride = (1, 1)
    first.downsample[0].stride = (1, 1)
    if dilation > 2:
        first.conv1.dilation, first.conv1.padding = (dilation // 2,) * 2, (dilation // 2,) * 2
    convs = [first.conv2] + [c for block in list(layer)[1:] for c in (block.conv1, block.conv2)]
    for conv in convs:
        conv.dilation, conv.padding = (dilation, dilation), (dilation, dilation)


def _thin(net: torchvision.models.ResNet, width: int) -> None:
    """Rebuild `net`'s stem and layers at base width `width` (torchvision hard-codes 64), with
    torchvision's initialisation."""
    from torchvision.models.resnet import BasicBlock

    net.inplanes = width
    net.conv1 = nn.Conv2d(3, width, kernel_size=7, stride=2, padding=3, bias=False)
    net.bn1 = nn.BatchNorm2d(width)
    for i, name in enumerate(("layer1", "layer2", "layer3", "layer4")):
        setattr(net, name, net._make_layer(BasicBlock, width * 2 ** i, 2, stride=1 if i == 0 else 2))
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.constant_(m.weight, 1)
            nn.init.constant_(m.bias, 0)


def trunk_channels(stop_at: str, width: int = 64) -> int:
    """Channels C of the trunk's output map."""
    return width * (8 if stop_at == "layer4" else 4)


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
