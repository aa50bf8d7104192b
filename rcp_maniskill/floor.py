"""A floor to compare against: a policy of the robot's own state alone (no image).

An MLP from the proprioception (joints, TCP position and 6-D rotation) to the normalised twist,
trained on the same demos as the image policies (the same training split, L1 as `policy_loss`;
seconds on a CPU). It cannot know where the targets stand: evaluated on the no-distractor cell and
the shift sweep (flat by construction: it never sees the image), it shows how much of every
method's success the robot's state alone gives, and so how much each owes to the image.

Its weights file `results/<task>/weights/proprio__seed<k>.pt` is an rcp checkpoint (version and
digest checked on load) whose configs name method `proprio`; its cells are named and read like a
built-in method's (`evaluate.evaluate_cell` builds `FloorPolicy` for it).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

#: The floor's method name (cells `proprio__seed<k>__none__none__...`).
FLOOR = "proprio"
FLOOR_LABEL = "proprio-only MLP (floor: no image)"


@dataclass
class FloorConfig:
    task: str = "ur5"
    seed: int = 0
    hidden: int = 256
    layers: int = 3
    epochs: int = 40
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.1  # as `TrainConfig.val_fraction`: the same split of the same demos


class ProprioMLP(nn.Module):
    """`(B, P)` raw proprioception -> `(B, 6)` normalised twist."""

    def __init__(self, proprio_dim: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        from rcp_maniskill.models.agents import ProprioNormalizer

        self.p_norm = ProprioNormalizer(proprio_dim)
        dims = [proprio_dim] + [hidden] * layers
        blocks: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            blocks += [nn.Linear(a, b), nn.ReLU()]
        self.net = nn.Sequential(*blocks, nn.Linear(dims[-1], 6))

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.net(self.p_norm(p))


def train_floor(data_dir: Path, out: Path, cfg: FloorConfig, log=print) -> dict:
    """Train on `data_dir`'s training split and write the weights to `out`; returns the metrics
    (`val_l1` on the validation split, as the image policies' `val_l1`)."""
    from rcp_maniskill.checkpoints import write_checkpoint
    from rcp_maniskill.data.dataset import read_state_actions

    torch.manual_seed(cfg.seed)
    (p_tr, a_tr), (p_va, a_va), fingerprint = read_state_actions(data_dir, cfg.val_fraction, cfg.seed)
    model = ProprioMLP(p_tr.shape[1], cfg.hidden, cfg.layers)
    model.p_norm.set_range(p_tr)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    gen = torch.Generator().manual_seed(cfg.seed)
    with torch.no_grad():
        initial_l1 = float(F.l1_loss(model(p_tr), a_tr))
    t0 = time.time()
    for epoch in range(cfg.epochs):
        model.train()
        for idx in torch.randperm(len(p_tr), generator=gen).split(cfg.batch_size):
            loss = F.l1_loss(model(p_tr[idx]), a_tr[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
    model.eval()
    with torch.no_grad():
        val_l1 = float(F.l1_loss(model(p_va), a_va)) if len(p_va) else float("nan")
        train_l1 = float(F.l1_loss(model(p_tr), a_tr))
    metrics = dict(val_l1=val_l1, train_l1=train_l1, initial_train_l1=initial_l1, seconds=round(time.time() - t0, 1),
                   frames=len(p_tr))
    config = dict(dataclasses.asdict(cfg), method=FLOOR, proprio_dim=int(p_tr.shape[1]))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_checkpoint(out, dict(model=model.state_dict(), train_config=config, model_config=dict(method=FLOOR),
                               data_fingerprint=fingerprint, metrics=metrics, label=FLOOR_LABEL))
    log(f"floor {cfg.task} seed{cfg.seed}: val L1 {val_l1:.3f} (train {train_l1:.3f}), {metrics['seconds']} s")
    return metrics


class FloorPolicy:
    """`obs -> (6,)` twist of a floor weights file (the image is never read)."""

    def __init__(self, path: Path, task: str, sha: str | None = None):
        from rcp_maniskill.checkpoints import file_sha, load_checkpoint

        ckpt = load_checkpoint(path, task=task, method=FLOOR)
        cfg = ckpt["train_config"]
        self.model = ProprioMLP(cfg["proprio_dim"], cfg["hidden"], cfg["layers"])
        self.model.load_state_dict(ckpt["model"])
        self.model.eval()
        self.train_config = cfg
        self.method = FLOOR
        self.checkpoint_sha = sha or file_sha(path)
        self.data_fingerprint = ckpt.get("data_fingerprint")

    def record(self, path: Path) -> dict:
        """What its cells record about it (as a trained agent's cells do), marked as the floor's."""
        from rcp_maniskill.checkpoints import weights_record

        return dict(weights_record(FLOOR_LABEL, self.train_config, path, self.checkpoint_sha, self.data_fingerprint),
                    floor=True)

    @torch.no_grad()
    def __call__(self, obs: dict) -> np.ndarray:
        from rcp_maniskill.data.dataset import ACTION_SCALE

        a = self.model(obs["extra"]["proprio"].cpu().float())
        return (a[0] * ACTION_SCALE).numpy().astype(np.float32)
