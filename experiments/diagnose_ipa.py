"""Does RcP's IPA look at the robot, or has its contrastive pipeline found a shortcut?

    python experiments/diagnose_ipa.py runs/ur5/rcp/seed0/checkpoint_best.pt demos/ur5 [demos/ur5_s1 ...]
        [--frames 256] [--out diag.json]

On frames of the checkpoint's own validation split it reports
1. the IPA localisation accuracy (argmax cell on the robot, as `rcp train` logs it; `ipa_acc_arm`:
   on the robot but not on the cells its base covers in >= 90 % of frames) and where the
   argmax lands (a histogram over the h x w cells), and the entropy of the score map (log(hw):
   uniform attention); how far, in cells, the argmax lands from the cell of the TCP's projection
   (the tool), and how often it is on the tool's own cells (`ipa_acc_tool`);
2. what the context vector z = W h (eq. 7, normalised) depends on: its cosine with z of the same
   query on a robot-free background of the collection, and with z of another frame's query on the
   same image. z that is the same on a frame and on an empty background (cosine ~1) while it
   changes with the query is a code of p alone: InfoNCE with negatives of other queries (eq. 9) is
   solved without looking at the image, and the argmax cell says nothing about the robot.
It reads only the validation episodes from disk (`load_validation_split`: 3.2 GB peak on the cpu
profile's 2400 demos against 11 GB for the whole collection, which beside a running training had the
out-of-memory killer stop the training).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.data.augment import normalize
from rcp_maniskill.data.dataset import load_validation_split
from rcp_maniskill.metrics import (TOOL_MIN_COVER, cell_coverage, ipa_arm_accuracy, ipa_localisation_accuracy,
                                   static_robot_cells)
from rcp_maniskill.data.augment import resize_masks
from rcp_maniskill.checkpoints import agent_from_checkpoint, load_checkpoint
from rcp_maniskill.models.processors import preprocess
from rcp_maniskill.config.train import train_config_of


@torch.no_grad()
def diagnose(ckpt_path: Path, data_dirs: list[Path], frames: int = 256, seed: int = 0) -> dict:
    ckpt = load_checkpoint(ckpt_path, method="rcp")
    cfg = train_config_of(ckpt["train_config"])
    agent = agent_from_checkpoint(ckpt).eval()
    val = load_validation_split(data_dirs if len(data_dirs) > 1 else data_dirs[0], cfg.val_fraction, cfg.seed)
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(val), generator=gen)[:frames]
    size = cfg.image_size
    x = preprocess(val.rgb[idx], size)
    masks = resize_masks(val.mask[idx], size)
    q = agent.query(agent.p_norm(val.proprio[idx]))
    s, z = agent.context_code(x, q)
    bgs = val.backgrounds_float(size)
    x_bg = normalize(bgs[torch.randint(0, len(bgs), (len(idx),), generator=gen)])
    _, z_bg = agent.context_code(x_bg, q)
    _, z_other_q = agent.context_code(x, q.roll(1, 0))
    h = w = math.isqrt(s.shape[1])  # square images, square map
    arg = s.argmax(1)
    hist = torch.bincount(arg, minlength=h * w).view(h, w)
    tcp_cell = (val.tcp_pixels(size)[idx] / (size / w)).floor().long().clamp(0, w - 1)  # (column, row)
    cells_away = torch.maximum((arg // w - tcp_cell[:, 1]).abs(), (arg % w - tcp_cell[:, 0]).abs())
    cover = cell_coverage(masks, h, w).flatten(1)
    entropy = -(s * (s + 1e-12).log()).sum(1)
    return dict(
        checkpoint=str(ckpt_path), epoch=ckpt["epoch"] + 1, frames=len(idx), cells=[h, w],
        ipa_acc=float(ipa_localisation_accuracy(s.view(-1, h, w), masks)),
        ipa_acc_arm=float(ipa_arm_accuracy(s.view(-1, h, w), masks, static_robot_cells(resize_masks(val.mask, size), h, w))),
        chance=float((cover >= 0.25).float().mean()),
        score_mass_on_robot_cells=float((s * (cover >= 0.25)).sum(1).mean()),
        entropy=float(entropy.mean()), entropy_uniform=math.log(h * w),
        cos_z_frame_vs_empty_background=float((z * z_bg).sum(1).mean()),
        cos_z_own_vs_other_query=float((z * z_other_q).sum(1).mean()),
        cos_z_between_frames=float(((z @ z.T).sum() - len(z)) / (len(z) * (len(z) - 1))),
        ipa_acc_tool=float(ipa_localisation_accuracy(s.view(-1, h, w), val.tool_masks(idx, size, masks), TOOL_MIN_COVER)),
        argmax_cells_from_tcp_cell={str(d) if d < 4 else ">=4": float(((cells_away == d) if d < 4 else (cells_away >= 4))
                                                                     .float().mean()) for d in range(5)},
        argmax_histogram=hist.tolist(),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("data", type=Path, nargs="+")
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    r = diagnose(a.checkpoint, a.data, a.frames)
    for k, v in r.items():
        print(f"{k}: {v if not isinstance(v, float) else round(v, 4)}" if k != "argmax_histogram"
              else "argmax histogram:\n" + "\n".join(" ".join(f"{n:3d}" for n in row) for row in v))
    if a.out:
        atomic_write_text(a.out, json.dumps(r, indent=2))


if __name__ == "__main__":
    main()
