"""Augmentations: the policy's colour jitter + random shift, and RcP's crop-and-paste pairs.

Images are `(B, 3, H, W)` float in [0, 1]; masks `(B, H, W)` bool. Every random choice draws from
the `torch.Generator` passed in, so an epoch's augmentations are a function of (seed, epoch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

IMAGENET_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
IMAGENET_STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)

#: ITU-R 601 luma weights (torchvision's grayscale) and the RGB -> YIQ transform.
_LUMA = torch.tensor([0.299, 0.587, 0.114])
_RGB_TO_YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ_TO_RGB = torch.linalg.inv(_RGB_TO_YIQ)
_GRAY_MAP = torch.ones(3, 1) @ _LUMA[None]  # (3, 3): c -> gray(c) in every channel


def to_float_images(rgb_uint8: torch.Tensor) -> torch.Tensor:
    """`(B, H, W, 3) uint8 -> (B, 3, H, W) float in [0, 1]`."""
    return rgb_uint8.permute(0, 3, 1, 2).float().div_(255.0)


def normalize(x: torch.Tensor) -> torch.Tensor:
    """ImageNet normalisation of `(B, 3, H, W)` images in [0, 1]."""
    return (x - IMAGENET_MEAN.to(x)) / IMAGENET_STD.to(x)


@dataclass(frozen=True)
class ColorJitter:
    """robomimic-style colour jitter with independent factors per image, applied to a whole batch
    as one per-image affine colour map: `(B, 3, H, W) -> (B, 3, H, W)`.

    brightness, contrast and saturation are torchvision's blends (factors uniform in 1 +- the
    setting); hue turns the chroma plane in YIQ space by up to +- `hue` of a full turn (the linear
    form of a hue shift). Composing the four linear maps first and clamping once is ~20x faster on
    the CPU than torchvision's `ColorJitter` called image by image (its HSV round trip dominated
    RcP's data pipeline), at the price of a fixed order and no intermediate clamping.
    """

    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05

    def colour_maps(self, x: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-image `(B, 3, 3)` matrices M and `(B, 3)` offsets t: pixel c -> M c + t."""
        b = x.shape[0]
        u = torch.rand(b, 4, generator=gen) * 2 - 1  # (B, 4) in [-1, 1]
        bright = 1 + self.brightness * u[:, 0]
        contr = 1 + self.contrast * u[:, 1]
        sat = 1 + self.saturation * u[:, 2]
        theta = -2 * math.pi * self.hue * u[:, 3]  # the sign of torchvision's hue shift
        eye = torch.eye(3).expand(b, 3, 3)
        # contrast blends with the mean gray level of the (brightened) image: an offset per image
        mean_gray = bright * (x.mean(dim=(2, 3)) @ _LUMA)  # (B,)
        m = (contr * bright)[:, None, None] * eye
        t = ((1 - contr) * mean_gray)[:, None].expand(b, 3)
        sat_map = sat[:, None, None] * eye + (1 - sat)[:, None, None] * _GRAY_MAP
        m, t = sat_map @ m, (sat_map @ t[..., None])[..., 0]
        cos, sin = torch.cos(theta), torch.sin(theta)
        rot = torch.zeros(b, 3, 3)
        rot[:, 0, 0] = 1
        rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
        hue_map = _YIQ_TO_RGB @ rot @ _RGB_TO_YIQ
        return hue_map @ m, (hue_map @ t[..., None])[..., 0]

    def __call__(self, x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        m, t = self.colour_maps(x, gen)
        out = torch.einsum("bij,bjhw->bihw", m.to(x), x) + t.to(x)[:, :, None, None]
        return out.clamp_(0.0, 1.0)


def color_jitter() -> ColorJitter:
    """The policy's and RcP's colour jitter (robomimic's ranges for brightness/contrast/saturation)."""
    return ColorJitter()


def random_shift(x: torch.Tensor, max_frac: float, gen: torch.Generator) -> torch.Tensor:
    """Translate each image by up to `max_frac` of its size (edge-replicated padding, DrQ-style)."""
    return random_shift_with_masks(x, None, max_frac, gen)[0]


def random_shift_with_masks(x: torch.Tensor, masks: torch.Tensor | None, max_frac: float,
                            gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None]:
    """`random_shift` of images `(B, 3, H, W)` and the same shift of their masks `(B, H, W)` (the
    padding adds no mask pixels); the same draws from `gen` as `random_shift`."""
    b, _, h, w = x.shape
    pad = max(1, int(round(max_frac * max(h, w))))
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=gen)
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=gen)
    out = torch.stack([padded[i, :, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(b)])
    if masks is None:
        return out, None
    pm = F.pad(masks, (pad, pad, pad, pad))
    return out, torch.stack([pm[i, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(b)])


@dataclass
class PasteConfig:
    scale_range: tuple[float, float] = (0.8, 1.2)  # random scaling of the crops
    max_offset: float = 0.2  # robot crop moved by up to this fraction of the image size
    min_visible: float = 0.5  # of the pasted robot, after the self-distractor is pasted on top
    distractor_tries: int = 20


def _bbox(mask: torch.Tensor) -> tuple[int, int, int, int] | None:
    ys = torch.nonzero(mask.any(1)).flatten()
    xs = torch.nonzero(mask.any(0)).flatten()
    if len(ys) == 0:
        return None
    return int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1


def crop_robot(img: torch.Tensor, mask: torch.Tensor, scale: float) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int]]:
    """Cut the robot's bounding box out of `img (3, H, W)`, rescaled; returns rgb, mask, top-left."""
    box = _bbox(mask)
    if box is None:
        return img[:, :0, :0], mask[:0, :0], (0, 0)
    y0, y1, x0, x1 = box
    rgb = img[:, y0:y1, x0:x1]
    if scale != 1.0:
        rgb = F.interpolate(rgb[None], size=_scaled_size(box, scale), mode="bilinear", align_corners=False)[0]
    return rgb, crop_box(mask, box, scale), (y0, x0)


def _scaled_size(box: tuple[int, int, int, int], scale: float) -> tuple[int, int]:
    y0, y1, x0, x1 = box
    return max(1, int(round((y1 - y0) * scale))), max(1, int(round((x1 - x0) * scale)))


def crop_box(m: torch.Tensor, box: tuple[int, int, int, int] | None, scale: float) -> torch.Tensor:
    """`m (H, W)` bool cut out of the robot's bounding `box` (`_bbox`) and rescaled (nearest) as
    `crop_robot` cuts the robot: its mask, or its tool pixels, to follow it when it is pasted."""
    if box is None:
        return m[:0, :0]
    y0, y1, x0, x1 = box
    c = m[y0:y1, x0:x1].float()
    if scale != 1.0:
        c = F.interpolate(c[None, None], size=_scaled_size(box, scale), mode="nearest")[0, 0]
    return c > 0.5


def paste(canvas: torch.Tensor, crop: torch.Tensor, crop_mask: torch.Tensor, top: int, left: int):
    """Paste `crop` where `crop_mask` is set, with its top-left at (top, left), clipped to the canvas.

    Returns the new canvas and the `(H, W)` mask of the pasted pixels.
    """
    out = canvas.clone()
    _, h, w = canvas.shape
    pasted = torch.zeros(h, w, dtype=torch.bool)
    ch, cw = crop_mask.shape
    y0, x0 = max(top, 0), max(left, 0)
    y1, x1 = min(top + ch, h), min(left + cw, w)
    if y1 <= y0 or x1 <= x0:
        return out, pasted
    m = crop_mask[y0 - top:y1 - top, x0 - left:x1 - left]
    region = out[:, y0:y1, x0:x1]
    region[:, m] = crop[:, y0 - top:y1 - top, x0 - left:x1 - left][:, m]
    pasted[y0:y1, x0:x1] = m
    return out, pasted


def _paste_robot(img, mask, background, cfg: PasteConfig, gen: torch.Generator, tool: torch.Tensor | None = None):
    """The robot of (img, mask) on `background`, randomly scaled and moved; returns the canvas, the
    pasted robot's mask and, given an `(H, W)` mask of `tool` pixels that move with the robot (its
    tool's, or the square around its TCP, which need not be robot pixels), where they landed (else
    None). The tool draws nothing from `gen`."""
    lo, hi = cfg.scale_range
    scale = float(lo + (hi - lo) * torch.rand((), generator=gen))
    crop, cmask, (y0, x0) = crop_robot(img, mask, scale)
    _, h, w = img.shape
    off = int(cfg.max_offset * max(h, w))
    dy, dx = (torch.randint(-off, off + 1, (2,), generator=gen) if off > 0 else torch.zeros(2, dtype=torch.long)).tolist()
    out, pasted = paste(background, crop, cmask, y0 + dy, x0 + dx)
    if tool is None:
        return out, pasted, None
    tool_crop = crop_box(tool, _bbox(mask), scale)
    _, placed = paste(torch.zeros(1, h, w), tool_crop[None].float(), tool_crop, y0 + dy, x0 + dx)
    return out, pasted, placed


def self_distractor_pair(
    img: torch.Tensor,
    mask: torch.Tensor,
    bg_a: torch.Tensor,
    bg_b: torch.Tensor,
    other_img: torch.Tensor,
    other_mask: torch.Tensor,
    cfg: PasteConfig,
    gen: torch.Generator,
    tool: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """One contrastive pair (Fig. 3b) for a single `(3, H, W)` frame.

    The robot is cropped and pasted onto two backgrounds at random positions and scales; a
    self-distractor cropped from `other_img` is pasted onto one of the two where it leaves more
    than `min_visible` of the pasted robot visible (if no such spot is found, none is pasted).
    The two images are assigned to anchor / positive at random.
    Returns `anchor`, `positive` (3, H, W), their visible robot masks (`*_mask`), the robot masks
    before the distractor was pasted (`*_full_mask`) and the distractor's mask in each image; given
    the `(H, W)` mask of the robot's `tool` pixels, also where they are visible (`*_tool`).
    """
    a, mask_a, tool_a = _paste_robot(img, mask, bg_a, cfg, gen, tool)
    b, mask_b, tool_b = _paste_robot(img, mask, bg_b, cfg, gen, tool)
    lo, hi = cfg.scale_range
    scale = float(lo + (hi - lo) * torch.rand((), generator=gen))
    crop, cmask, _ = crop_robot(other_img, other_mask, scale)
    _, h, w = img.shape
    distractor = torch.zeros(h, w, dtype=torch.bool)
    full_a, full_b = mask_a, mask_b
    total = int(mask_b.sum())
    for _ in range(cfg.distractor_tries if cmask.numel() else 0):
        top = int(torch.randint(-cmask.shape[0] // 2, h - cmask.shape[0] // 2 + 1, (), generator=gen))
        left = int(torch.randint(-cmask.shape[1] // 2, w - cmask.shape[1] // 2 + 1, (), generator=gen))
        cand, placed = paste(b, crop, cmask, top, left)
        visible = mask_b & ~placed
        if placed.any() and (total == 0 or visible.sum() > cfg.min_visible * total):
            b, mask_b, distractor = cand, visible, placed
            break
    none = torch.zeros_like(distractor)
    a_is_anchor = bool(torch.rand((), generator=gen) < 0.5)
    if a_is_anchor:
        out = dict(anchor=a, positive=b, anchor_mask=mask_a, positive_mask=mask_b, anchor_full_mask=full_a,
                   positive_full_mask=full_b, distractor_mask=none, positive_distractor=distractor)
    else:
        out = dict(anchor=b, positive=a, anchor_mask=mask_b, positive_mask=mask_a, anchor_full_mask=full_b,
                   positive_full_mask=full_a, distractor_mask=distractor, positive_distractor=none)
    if tool is not None:
        tool_b = tool_b & ~distractor  # hidden under the pasted self-distractor
        out["anchor_tool"], out["positive_tool"] = (tool_a, tool_b) if a_is_anchor else (tool_b, tool_a)
    return out


def contrastive_batch(
    x: torch.Tensor, masks: torch.Tensor, backgrounds: torch.Tensor, pool_x: torch.Tensor,
    pool_masks: torch.Tensor, cfg: PasteConfig, gen: torch.Generator, tools: torch.Tensor | None = None,
    own_backgrounds: bool = False,
) -> dict[str, torch.Tensor]:
    """Crop-and-paste pairs for a batch. `backgrounds (N, 3, H, W)`, two drawn per frame; with
    `own_backgrounds`, `(2B, 3, H, W)`: frame i's pair is pasted onto backgrounds 2i and 2i + 1
    (fresh ones, `backgrounds.BackgroundRandomizer`). Self-distractors come from random frames of
    `pool_x / pool_masks` (other training frames); `tools (B, H, W)`: the robots' tool pixels,
    followed into the pairs (`anchor_tool`). Returns stacked tensors."""
    if own_backgrounds and len(backgrounds) != 2 * len(x):
        raise ValueError(f"own_backgrounds: {len(backgrounds)} backgrounds for {len(x)} frames (2 per frame)")
    out: dict[str, list[torch.Tensor]] = {}
    for i in range(len(x)):
        if own_backgrounds:
            j, k = 2 * i, 2 * i + 1
        else:
            j, k = torch.randint(0, len(backgrounds), (2,), generator=gen).tolist()
        o = int(torch.randint(0, len(pool_x), (), generator=gen))
        pair = self_distractor_pair(x[i], masks[i], backgrounds[j], backgrounds[k], pool_x[o], pool_masks[o], cfg, gen,
                                    None if tools is None else tools[i])
        for key, val in pair.items():
            out.setdefault(key, []).append(val)
    return {k: torch.stack(v) for k, v in out.items()}


def warmup_pair(x: torch.Tensor, gen: torch.Generator, max_frac: float = 0.02) -> dict[str, torch.Tensor]:
    """Warm-up pairs: two lightly shifted copies of the same image."""
    return dict(anchor=random_shift(x, max_frac, gen), positive=random_shift(x, max_frac, gen))


def resize_images(x: torch.Tensor, size: int) -> torch.Tensor:
    """`(B, 3, H, W) -> (B, 3, size, size)`, bilinear (a no-op at the stored size)."""
    return x if x.shape[-1] == size else F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)


def resize_masks(m: torch.Tensor, size: int) -> torch.Tensor:
    """`(B, H, W) bool -> (B, size, size) bool`, nearest."""
    return m if m.shape[-1] == size else F.interpolate(m[:, None].float(), size=(size, size), mode="nearest")[:, 0] > 0.5
