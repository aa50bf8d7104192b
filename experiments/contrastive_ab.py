"""RcP's contrastive pipeline alone (no policy branch): the paper's negatives vs + cross negatives.

    python experiments/contrastive_ab.py demos/ur5_probe_s0_600 --cross 0|1 [--steps 1400] [--out ab.jsonl]
        [--image-size 128] [--width 64]

Trains the RcP image encoder, the query and the projection on crop-and-paste pairs (lambda (L_moco +
L_recon), AdamW 3e-4, batch 32, one thread; bf16 where the CPU has it natively, else fp32) and every 200 steps (`--every`) reports, on 256 held-out
frames: the IPA localisation accuracy on real frames (`ipa_acc`) and on pasted self-distractor
images (`ipa_acc_sd`), the score maps' entropy (log 64 = 4.16 is uniform), and what z depends on
(`cos_z_frame_vs_background`: the same query on a robot-free background; `cos_z_own_vs_other_query`:
another frame's query on the same image). Cosines near 1 on both mean z is constant; near 1 on
the first only, z is a code of p alone. Run both arms side by side for a like-for-like timing.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from rcp_maniskill.data.augment import PasteConfig, contrastive_batch, normalize, to_float_images
from rcp_maniskill.data.dataset import load_demos, split_by_trajectory
from rcp_maniskill.metrics import ipa_localisation_accuracy
from rcp_maniskill.models.agents import build_agent
from rcp_maniskill.models.moco import momentum_update
from rcp_maniskill.data.augment import resize_masks
from rcp_maniskill.models.processors import build_processor
from rcp_maniskill.training.precision import autocast, resolve_amp
from rcp_maniskill.training.workspace import seed_everything
from rcp_maniskill.config.train import TrainConfig


@torch.no_grad()
def probe(agent, val, idx: torch.Tensor) -> dict[str, float]:
    agent.eval()
    x = normalize(to_float_images(val.rgb[idx]))
    p, m = val.proprio[idx], resize_masks(val.mask[idx], x.shape[-1])
    q = agent.query(agent.p_norm(p))
    s, z = agent.context_code(x, q)
    h = w = math.isqrt(s.shape[1])  # square images, square map
    bgs = val.backgrounds_float(x.shape[-1])
    _, z_bg = agent.context_code(normalize(bgs[torch.randint(0, len(bgs), (len(idx),), generator=torch.Generator().manual_seed(3))]), q)
    _, z_oq = agent.context_code(x, q.roll(1, 0))
    other = idx.roll(1)
    pair = contrastive_batch(to_float_images(val.rgb[idx]), m, bgs, to_float_images(val.rgb[other]),
                             resize_masks(val.mask[other], x.shape[-1]), PasteConfig(), torch.Generator().manual_seed(4))
    has_d = pair["distractor_mask"].flatten(1).any(1)[:, None, None, None]
    img = torch.where(has_d, pair["anchor"], pair["positive"])
    own = torch.where(has_d[:, 0], pair["anchor_mask"], pair["positive_mask"])
    s_d, _ = agent.ipa(normalize(img), p)
    agent.train()
    return dict(ipa_acc=float(ipa_localisation_accuracy(s.view(-1, h, w), m)),
                ipa_acc_sd=float(ipa_localisation_accuracy(s_d, own)),
                entropy=float(-(s * (s + 1e-12).log()).sum(1).mean()),
                cos_z_frame_vs_background=float((z * z_bg).sum(1).mean()),
                cos_z_own_vs_other_query=float((z * z_oq).sum(1).mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--cross", type=int, choices=(0, 1), required=True)
    ap.add_argument("--steps", type=int, default=1400)
    ap.add_argument("--every", type=int, default=200, help="probe every this many steps")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--width", type=int, default=64, help="the trunk's base width (64: ResNet18)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    cfg = resolve_amp(TrainConfig(method="rcp", image_size=a.image_size, width=a.width, batch_size=32, warmup_epochs=0,
                                  amp="auto", cross_negatives=bool(a.cross)), None)
    data = load_demos(a.data)
    train, val = split_by_trajectory(data, 0.1, 0)
    seed_everything(0)
    mcfg = cfg.model_config(data.proprio.shape[1])
    agent = build_agent(mcfg)
    agent.p_norm.set_range(train.proprio)
    params = [p for m in (agent.rcp_trunk, agent.kv, agent.query, agent.projection) for p in m.parameters()]
    opt = torch.optim.AdamW(params, lr=3e-4, weight_decay=1e-6)
    gen = torch.Generator().manual_seed(1)
    processor = build_processor(mcfg, cfg.image_size, cfg.max_shift, cfg.warmup_epochs)
    val_idx = torch.randint(0, len(val), (256,), generator=torch.Generator().manual_seed(2))
    log = open(a.out, "w") if a.out else None
    t0, sums = time.time(), {}
    for step in range(a.steps + 1):
        if step % a.every == 0:
            r = dict(step=step, seconds=round(time.time() - t0), **probe(agent, val, val_idx), **{k: v / a.every for k, v in sums.items()})
            sums = {}
            print(json.dumps(r), flush=True)
            if log:
                log.write(json.dumps(r) + "\n")
                log.flush()
        if step == a.steps:
            break
        batch = processor.train_batch(train, torch.randint(0, len(train), (32,), generator=gen), 1, gen)
        with autocast(cfg):
            l_moco, l_recon, _ = agent.contrastive_loss(batch["x_anchor"], batch["x_pos"], batch["p"])
        opt.zero_grad(set_to_none=True)
        (mcfg.lam * (l_moco + l_recon)).backward()
        opt.step()
        momentum_update(agent.rcp_trunk, agent.momentum_trunk, mcfg.moco_m)
        momentum_update(agent.kv, agent.momentum_kv, mcfg.moco_m)
        sums["moco"] = sums.get("moco", 0.0) + float(l_moco.detach())
        sums["recon"] = sums.get("recon", 0.0) + float(l_recon.detach())


if __name__ == "__main__":
    main()
