"""Why does a policy miss the yaw? Per-dimension validation errors and linear/MLP probes of its features.

    python experiments/diagnose_yaw.py runs/ur5/ssm/seed0/checkpoint_best.pt demos/ur5 [demos/ur5_s1 ...]
        [--probe-frames 12000] [--out diag.json]

On the checkpoint's own validation split (same seed, same episodes held out) it reports
1. per action dimension: L1 of the policy, of predicting zero, and the correlation (is omega_z
   learned at all, or hedged towards zero?); the sign accuracy of omega_z on first frames;
2. probes fitted on training frames, scored on validation frames, of what the frozen image
   features encode: the target can's yaw (mod 180, as cos 2t, sin 2t) from the pooled features
   (for SSM: the keypoints the policy sees) and from the trunk map's channel means; the relative
   yaw (target minus tool) from pooled features + proprioception; and an oracle that maps the true
   relative yaw to the omega_z label (the ceiling a perfect yaw percept would give).
If the feature probes are poor while the oracle is good, the yaw percept is the bottleneck (not the
policy head, nor the labels).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import h5py
import numpy as np
import torch
import torch.nn as nn

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.data.dataset import load_demos, split_by_trajectory
from rcp_maniskill.demos.storage import check_dataset
from rcp_maniskill.geometry import wrap_half_turn
from rcp_maniskill.checkpoints import agent_from_checkpoint, load_checkpoint
from rcp_maniskill.models.processors import preprocess
from rcp_maniskill.training.precision import autocast
from rcp_maniskill.config.train import train_config_of


def target_yaws(dirs: list[str]) -> torch.Tensor:
    """`(N,)` yaw of the demonstrated target's grasp pose per labelled frame, in `load_demos` order."""
    out = []
    for d in dirs:
        meta = check_dataset(Path(d))
        with h5py.File(Path(d) / "trajectory.h5", "r") as f:
            for ep in meta["episodes"]:
                g = f[f"traj_{ep['episode_id']}"]
                out.append(g["obs/target_pose"][: len(g["actions"])])
    q = torch.from_numpy(np.concatenate(out))[:, 3:]  # wxyz
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def double_angle(t: torch.Tensor) -> torch.Tensor:
    """`(N,) -> (N, 2)`: (cos 2t, sin 2t), continuous for a half-turn-symmetric angle."""
    return torch.stack([torch.cos(2 * t), torch.sin(2 * t)], -1)


def fit_probe(x_tr, y_tr, x_va, hidden: tuple[int, ...], epochs: int = 300, seed: int = 0) -> torch.Tensor:
    """An L1-trained MLP probe (standardised inputs); returns its validation predictions."""
    torch.manual_seed(seed)
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-6
    x_tr, x_va = (x_tr - mu) / sd, (x_va - mu) / sd
    dims, layers = [x_tr.shape[1], *hidden, y_tr.shape[1]], []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    net = nn.Sequential(*layers)
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(epochs):
        perm = torch.randperm(len(x_tr))
        for s in range(0, len(x_tr), 256):
            i = perm[s:s + 256]
            loss = (net(x_tr[i]) - y_tr[i]).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return net(x_va)


def angle_report(pred: torch.Tensor, truth: torch.Tensor) -> dict[str, float]:
    err = wrap_half_turn(torch.atan2(pred[:, 1], pred[:, 0]) / 2 - truth).abs()
    return dict(median_deg=round(float(torch.rad2deg(err.median())), 1), within_10deg=round(float((err < math.radians(10)).float().mean()), 3))


@torch.no_grad()
def features(agent, data, idx, cfg) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pooled features the policy head sees, trunk-map channel means, and the policy's actions."""
    pooled, means, acts = [], [], []
    for s in range(0, len(idx), 128):
        i = idx[s:s + 128]
        x, p = preprocess(data.rgb[i], cfg.image_size), data.proprio[i]
        with autocast(cfg):
            if hasattr(agent, "pool"):
                fm = agent.trunk(x)
                g = agent.pool(fm)
            else:  # RcP: the selected cell of the policy branch
                fm = agent.policy_features(x)
                g = agent.pooled(agent.rcp_mask(x, p), fm)
            pooled.append(g.float())
            means.append(fm.float().mean((2, 3)))
            acts.append(agent.head(g, agent.p_norm(p)).float())  # = agent.act, without a 2nd trunk pass
    return torch.cat(pooled), torch.cat(means), torch.cat(acts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("data", nargs="+")
    ap.add_argument("--probe-frames", type=int, default=12000, help="training frames the probes are fitted on")
    ap.add_argument("--val-frames", type=int, default=4000)
    ap.add_argument("--probe-epochs", type=int, default=300)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    ck = load_checkpoint(args.checkpoint)
    agent = agent_from_checkpoint(ck).eval()
    cfg = train_config_of(ck["train_config"])
    data = load_demos([Path(d) for d in args.data])
    target_yaw = target_yaws(args.data)
    rot6 = data.proprio[:, -6:]
    tool_yaw = torch.atan2(rot6[:, 1], rot6[:, 0])  # heading of the tool x axis (base frame)
    # the checkpoint's own split: index the frames of each part
    ids_tr, ids_va = (torch.unique(part.traj) for part in split_by_trajectory(data, cfg.val_fraction, cfg.seed))
    g = torch.Generator().manual_seed(0)
    tr = torch.nonzero(torch.isin(data.traj, ids_tr)).flatten()
    va = torch.nonzero(torch.isin(data.traj, ids_va)).flatten()
    tr = tr[torch.randperm(len(tr), generator=g)[: args.probe_frames]]
    va = va[torch.randperm(len(va), generator=g)[: args.val_frames]].sort().values

    f_tr, m_tr, _ = features(agent, data, tr, cfg)
    f_va, m_va, a_va = features(agent, data, va, cfg)
    labels = data.action[va]
    report: dict = dict(checkpoint=str(args.checkpoint), method=cfg.method, frames=dict(probe=len(tr), val=len(va)))
    dims = ["vx", "vy", "vz", "wx", "wy", "wz"]
    report["policy_l1"] = dict(zip(dims, (a_va - labels).abs().mean(0).double().numpy().round(3).tolist()))
    report["zero_l1"] = dict(zip(dims, labels.abs().mean(0).double().numpy().round(3).tolist()))
    report["corr"] = {d: round(float(np.corrcoef(a_va[:, i], labels[:, i])[0, 1]), 2) for i, d in enumerate(dims)}
    first = torch.ones(len(va), dtype=torch.bool)
    first[1:] = data.traj[va][1:] != data.traj[va][:-1]
    big = labels[:, 5].abs() > 0.3
    report["wz_sign_acc"] = round(float((a_va[big, 5].sign() == labels[big, 5].sign()).float().mean()), 3)
    report["wz_magnitude"] = dict(policy=round(float(a_va[big, 5].abs().mean()), 3), label=round(float(labels[big, 5].abs().mean()), 3))

    can_tr, can_va = target_yaw[tr], target_yaw[va]
    rel_tr = wrap_half_turn(can_tr - tool_yaw[tr])
    rel_va = wrap_half_turn(can_va - tool_yaw[va])
    pn = lambda i: agent.p_norm(data.proprio[i])  # noqa: E731
    probes = {}
    for name, hidden in (("linear", ()), ("mlp", (256, 256))):
        probes[f"can_yaw_from_pooled_{name}"] = angle_report(fit_probe(f_tr, double_angle(can_tr), f_va, hidden, args.probe_epochs), can_va)
    probes["can_yaw_from_map_means_mlp"] = angle_report(fit_probe(m_tr, double_angle(can_tr), m_va, (256, 256), args.probe_epochs), can_va)
    with torch.no_grad():
        fp_tr, fp_va = torch.cat([f_tr, pn(tr)], 1), torch.cat([f_va, pn(va)], 1)
    probes["relative_yaw_from_pooled_and_proprio_mlp"] = angle_report(fit_probe(fp_tr, double_angle(rel_tr), fp_va, (256, 256), args.probe_epochs), rel_va)
    wz = fit_probe(fp_tr, data.action[tr, 5:6], fp_va, (256, 256), args.probe_epochs)
    probes["wz_l1_from_pooled_and_proprio_mlp"] = round(float((wz - labels[:, 5:6]).abs().mean()), 3)
    oracle_in = lambda r: torch.cat([double_angle(r), r[:, None]], 1)  # noqa: E731
    wz_oracle = fit_probe(oracle_in(rel_tr), data.action[tr, 5:6], oracle_in(rel_va), (64, 64), args.probe_epochs)
    probes["wz_l1_oracle_from_true_relative_yaw"] = round(float((wz_oracle - labels[:, 5:6]).abs().mean()), 3)
    report["probes"] = probes
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        atomic_write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
