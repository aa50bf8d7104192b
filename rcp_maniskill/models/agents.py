"""The three behaviour-cloning agents: RcP, Spatial-Softmax (SSM) and R3M-style average pooling.

All share the interface `act(x, p) -> (B, 6)` normalised twist and `losses(batch) -> dict`.
Images `x` are `(B, 3, H, W)` float, ImageNet-normalised; `p` is `(B, P)` proprioception.
"""

from __future__ import annotations

import copy
import functools

import torch
import torch.nn as nn
import torch.nn.functional as F

from rcp_maniskill.config.choices import METHODS
from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.metrics import ARM_MIN_COVER, TOOL_MIN_COVER, single_target_cell, target_cells
from rcp_maniskill.models.backbone import resnet18_trunk, trunk_channels
from rcp_maniskill.models.moco import NegativeQueue, info_nce, momentum_update
from rcp_maniskill.models.pooling import GlobalAvgPool, SpatialSoftmax
from rcp_maniskill.models.rcp import (
    KeyValueHead,
    ProprioQuery,
    argmax_mask,
    context_vector,
    cross_context_vectors,
    ipa_scores,
    mlp,
    reconstruction_loss,
)

#: The targets that are one cell per frame (`single_target_cell` of the target's pixels).
SINGLE_CELL_TARGETS = ("tool_cell", "tcp")
#: The parts of an RcP agent the encoder stage trains and the policy stage loads and freezes.
ENCODER_PARTS = ("rcp_trunk.", "kv.", "query.", "p_norm.")


def policy_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_policy: L1 between predicted and demonstrated (normalised) twists."""
    return F.l1_loss(pred, target)


def total_loss(l_policy: torch.Tensor, l_moco: torch.Tensor, l_recon: torch.Tensor, lam: float,
               l_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. (12): L = L_policy + lambda (L_moco + L_recon), plus lambda L_mask when the mask-supervised
    variant is on (weighted inside `l_mask`)."""
    rest = l_moco + l_recon if l_mask is None else l_moco + l_recon + l_mask
    return l_policy + lam * rest


def ipa_mask_loss(scores: torch.Tensor, target_cells: torch.Tensor) -> torch.Tensor:
    """`-log sum_{ij in T} s_ij`: IPA scores `(B, hw)` (rows sum to 1) pushed onto the target cells
    `(B, hw)` bool (the robot's own cells); frames without a target cell do not count."""
    has = target_cells.any(dim=1)
    if not bool(has.any()):
        return scores.sum() * 0.0
    mass = (scores.float() * target_cells.float()).sum(dim=1)[has]
    return -torch.log(mass + 1e-6).mean()


class ProprioNormalizer(nn.Module):
    """`(B, P) -> (B, P)`: maps the training data's per-dimension range onto [-1, 1].

    The frequency encoding gamma(p) = sin/cos(2^l pi p) assumes inputs of order 1 (as NeRF's
    coordinates); raw joint angles span +-pi and positions ~0.5 m. The range is set from the
    training split (`set_range`) and saved in the checkpoint with the weights.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("lo", -torch.ones(dim))
        self.register_buffer("hi", torch.ones(dim))

    @torch.no_grad()
    def set_range(self, p: torch.Tensor, margin: float = 0.05) -> None:
        lo, hi = p.min(0).values, p.max(0).values
        pad = margin * (hi - lo) + 1e-3
        self.lo.copy_(lo - pad)
        self.hi.copy_(hi + pad)

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return 2.0 * (p - self.lo) / (self.hi - self.lo) - 1.0


class PolicyHead(nn.Module):
    """`[g, p] -> a`: the two-layer perceptron pi_xi of Sec. III.C."""

    def __init__(self, feat_dim: int, proprio_dim: int, hidden: int, action_dim: int):
        super().__init__()
        self.net = mlp([feat_dim + proprio_dim, hidden, action_dim])

    def forward(self, g: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([g, p], dim=-1))


class PooledAgent(nn.Module):
    """Baselines: ResNet18 -> pooling -> `[feat, p]` -> MLP."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.trunk = resnet18_trunk(cfg.output_stride, cfg.stop_at, cfg.width)
        c = trunk_channels(cfg.stop_at, cfg.width)
        if cfg.method == "ssm":
            self.pool, feat = SpatialSoftmax(c, cfg.num_kp), 2 * cfg.num_kp
        else:
            self.pool, feat = GlobalAvgPool(), c
        self.head = PolicyHead(feat, cfg.proprio_dim, cfg.hidden, cfg.action_dim)
        self.p_norm = ProprioNormalizer(cfg.proprio_dim)

    def backbones(self) -> list[nn.Sequential]:
        return [self.trunk]

    def act(self, x: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """`x (B, 3, H, W)`, raw `p (B, P)` -> normalised twist `(B, 6)`."""
        return self.head(self.pool(self.trunk(x)), self.p_norm(p))

    def losses(self, batch: dict) -> dict[str, torch.Tensor]:
        l_pol = policy_loss(self.act(batch["x"], batch["p"]), batch["a"])
        return dict(total=l_pol, policy=l_pol)

    forward = losses

    def after_step(self) -> None:
        """Nothing to do after an optimiser step (RcP updates its momentum encoder here)."""


class RcPAgent(nn.Module):
    """Robot-centric Pooling agent (Fig. 2).

    Gradient flow: the argmax mask (eq. 8) has no gradient, so L_policy trains only the policy
    trunk phi, its two 3x3 convs and the MLP, through the features of the selected cell; the RcP
    image encoder theta (trunk + LN + W_k, W_v) and the query Q are trained by lambda (L_moco +
    L_recon) alone. The momentum copy gets no gradient (moving average of theta).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        c = trunk_channels(cfg.stop_at, cfg.width)
        # RcP image encoder f_theta and its momentum copy f_theta_bar
        self.rcp_trunk = resnet18_trunk(cfg.output_stride, cfg.stop_at, cfg.width, cfg.rcp_norm)
        self.kv = KeyValueHead(c, cfg.dim)
        self.momentum_trunk = copy.deepcopy(self.rcp_trunk)
        self.momentum_kv = copy.deepcopy(self.kv)
        for prm in list(self.momentum_trunk.parameters()) + list(self.momentum_kv.parameters()):
            prm.requires_grad_(False)
        self.query = ProprioQuery(cfg.proprio_dim, cfg.dim, cfg.freq_levels, cfg.hidden)
        self.projection = nn.Linear(cfg.dim, cfg.dim, bias=False)  # W, shared by z and z+
        self.queue = NegativeQueue(cfg.queue_size, cfg.dim)
        # policy branch: ResNet_phi + Conv (two 3x3 layers enlarge the receptive field)
        self.policy_trunk = resnet18_trunk(cfg.output_stride, cfg.stop_at, cfg.width)
        self.convs = nn.Sequential(
            nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.head = PolicyHead(c, cfg.proprio_dim, cfg.hidden, cfg.action_dim)
        self.p_norm = ProprioNormalizer(cfg.proprio_dim)
        # each stage trains its own branch only: the policy stage gets its encoder trained (`load_encoder`)
        frozen = {"policy": self.encoder_modules() + [self.projection],
                  "encoder": [self.policy_trunk, self.convs, self.head]}.get(cfg.stage, [])
        for prm in (p for m in frozen for p in m.parameters()):
            prm.requires_grad_(False)
        self.train()  # (a module starts in training mode: this applies the policy stage's frozen BatchNorm)

    def backbones(self) -> list[nn.Sequential]:
        return [self.rcp_trunk, self.policy_trunk]

    def encoder_modules(self) -> list[nn.Module]:
        """What selects the cell: the RcP trunk, its key/value head and the query (`ENCODER_PARTS`)."""
        return [self.rcp_trunk, self.kv, self.query]

    def train(self, mode: bool = True) -> "RcPAgent":
        """In the policy stage the frozen encoder keeps its BatchNorm statistics (eval mode)."""
        super().train(mode)
        if self.cfg.stage == "policy":
            for m in self.encoder_modules():
                m.eval()
        return self

    def load_encoder(self, state: dict) -> int:
        """Load the `ENCODER_PARTS` of an RcP state dict (a trained encoder stage); returns the count."""
        own = self.state_dict()
        part = {k: v.to(own[k].dtype) for k, v in state.items() if k.startswith(ENCODER_PARTS) and k in own}
        missing = [k for k in own if k.startswith(ENCODER_PARTS) and k not in part
                   and not k.startswith("query.decoder.")]  # (L_recon's decoder: not read by `act`, not shipped)
        if missing:
            raise ValueError(f"the encoder state lacks {missing[:2]}")
        self.load_state_dict(part, strict=False)
        return len(part)

    def init_policy_trunk_from_encoder(self) -> None:
        """Start the policy trunk phi as a copy of the (trained) encoder trunk theta, BatchNorm
        statistics included: a warm start whose features already separate the robot and the scene."""
        self.policy_trunk.load_state_dict(self.rcp_trunk.state_dict())

    # -- RcP ---------------------------------------------------------------------------------- #
    def keys_values(self, x: torch.Tensor, momentum: bool = False):
        """`(B, 3, H, W) -> k, v (B, hw, d)` and the map size (h, w)."""
        trunk, kv = (self.momentum_trunk, self.momentum_kv) if momentum else (self.rcp_trunk, self.kv)
        feats = trunk(x)
        k, v = kv(feats)
        return k, v, feats.shape[-2:]

    def ipa(self, x: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, tuple[int, int]]:
        """IPA score map `(B, h, w)` of image x for (raw) proprioception p."""
        k, _, (h, w) = self.keys_values(x)
        return self.scores(self.query(self.p_norm(p)), k).view(-1, h, w), (h, w)

    def scores(self, q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Eq. (6), `(B, d), (B, hw, d) -> (B, hw)`; with `ipa_fp32` outside autocast, in fp32 (bf16
        keeps 8 bits of mantissa: its logits tie cells whose scores differ by under ~1 %)."""
        if not self.cfg.ipa_fp32:
            return ipa_scores(q, k)
        with torch.autocast(device_type=q.device.type, enabled=False):
            return ipa_scores(q.float(), k.float())

    def rcp_mask(self, x: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Eq. (8): `(B, h, w)` one-hot of the argmax IPA cell."""
        with torch.no_grad():
            scores, (h, w) = self.ipa(x, p)
        return argmax_mask(scores.flatten(1), h, w)

    def context_code(self, x: torch.Tensor, q: torch.Tensor, momentum: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Eqs. (6)-(7) and the projection: `x (B, 3, H, W)`, `q (B, d)` -> IPA scores `(B, hw)` and
        the normalised z = W h `(B, d)` that InfoNCE compares."""
        k, v, _ = self.keys_values(x, momentum)
        s = self.scores(q, k)
        return s, self.embed(context_vector(s, v))

    def cross_contexts(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """`cross_context_vectors` (every query on every image, `(B, B, d)`), in fp32 with `ipa_fp32`."""
        if not self.cfg.ipa_fp32:
            return cross_context_vectors(q, k, v)
        with torch.autocast(device_type=q.device.type, enabled=False):
            return cross_context_vectors(q.float(), k.float(), v.float())

    def embed(self, h: torch.Tensor) -> torch.Tensor:
        """`(..., d)` context vectors -> normalised projections z (shared by z and z+)."""
        return F.normalize(self.projection(h), dim=-1)

    # -- policy ------------------------------------------------------------------------------- #
    def policy_features(self, x: torch.Tensor) -> torch.Tensor:
        """`Conv(ResNet_phi(x))`: `(B, 3, H, W) -> (B, C, h, w)`."""
        return self.convs(self.policy_trunk(x))

    def pooled(self, mask: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """Eq. (10): `g = RcP(x, p) (x) Conv(ResNet_phi(x))` summed over space -> `(B, C)`."""
        return (mask[:, None].to(feats.dtype) * feats).sum(dim=(2, 3))

    def act(self, x: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """`x (B, 3, H, W)`, raw `p (B, P)` -> normalised twist `(B, 6)`."""
        return self.act_and_mask(x, p)[0]

    def act_and_mask(self, x: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`act`, and the argmax mask `(B, h, w)` it pooled (what evaluation records it attended to)."""
        mask = self.rcp_mask(x, p)
        return self.head(self.pooled(mask, self.policy_features(x)), self.p_norm(p)), mask

    # -- losses ------------------------------------------------------------------------------- #
    def contrastive_loss(self, x_anchor: torch.Tensor, x_pos: torch.Tensor, p: torch.Tensor,
                         enqueue: bool = True) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """L_moco (eq. 9) and L_recon for an (anchor, positive) pair of images of the same p, and the
        anchor's IPA scores `(B, hw)`."""
        gamma = self.query.encode(self.p_norm(p))
        q = self.query.query(gamma)
        k, v, (h, w) = self.keys_values(x_anchor)
        s_anchor = self.scores(q, k)
        z = self.embed(context_vector(s_anchor, v))
        with torch.no_grad():
            k_pos, v_pos, _ = self.keys_values(x_pos, momentum=True)
            z_pos = self.embed(context_vector(self.scores(q, k_pos), v_pos))
            extra = None
            if self.cfg.cross_negatives:
                extra = off_diagonal_negatives(self.embed(self.cross_contexts(q, k_pos, v_pos)))
        l_moco = info_nce(z.float(), z_pos.float(), self.queue.negatives(), self.cfg.tau,
                          None if extra is None else extra.float())
        l_recon = reconstruction_loss(self.query.decoder(q).float(), gamma.float())
        if enqueue:
            self.queue.enqueue(gather_for_queue(z_pos.float()))
        return l_moco, l_recon, s_anchor

    def losses(self, batch: dict) -> dict[str, torch.Tensor]:
        """The policy's L1 and the contrastive pipeline's losses; with `ipa_mask_weight`, also the
        mask-supervised IPA loss on the policy's frame (target: the arm's cells, `x_target`) and on
        the anchor (its own pasted robot's cells, `anchor_target`), both `(B, H, W)` bool masks.
        The encoder stage computes only the contrastive (and mask) losses, the policy stage only L1."""
        x, p = batch["x"], batch["p"]
        if self.cfg.stage == "policy":
            l_pol = policy_loss(self.act(x, p), batch["a"])
            return dict(total=l_pol, policy=l_pol)
        l_moco, l_recon, s_anchor = self.contrastive_loss(batch["x_anchor"], batch["x_pos"], p)
        if self.cfg.stage == "encoder":  # eq. (12) without L_policy (the same weights as a joint run)
            out = dict(moco=l_moco, recon=l_recon)
            if self.cfg.ipa_mask_weight > 0:
                scores, (h, w) = self.ipa(x, p)
                out["mask"] = self.mask_loss(scores, s_anchor, batch, h, w)
            return dict(total=self.cfg.lam * sum(out.values()), **out)
        if self.cfg.ipa_mask_weight <= 0:
            l_pol = policy_loss(self.act(x, p), batch["a"])
            return dict(total=total_loss(l_pol, l_moco, l_recon, self.cfg.lam), policy=l_pol, moco=l_moco,
                        recon=l_recon)
        scores, (h, w) = self.ipa(x, p)  # with a gradient: the same scores select the policy's cell
        mask = argmax_mask(scores.flatten(1), h, w)
        l_pol = policy_loss(self.head(self.pooled(mask, self.policy_features(x)), self.p_norm(p)), batch["a"])
        l_mask = self.mask_loss(scores, s_anchor, batch, h, w)
        return dict(total=total_loss(l_pol, l_moco, l_recon, self.cfg.lam, l_mask), policy=l_pol, moco=l_moco,
                    recon=l_recon, mask=l_mask)

    def mask_loss(self, scores: torch.Tensor, s_anchor: torch.Tensor, batch: dict, h: int, w: int) -> torch.Tensor:
        """The weighted mask-supervised IPA loss: the policy frame's scores on its target cells and the
        anchor's on its own pasted robot's (`ipa_target`: the arm's, the tool's, or one cell)."""
        if self.cfg.ipa_target in SINGLE_CELL_TARGETS:
            cells = single_target_cell
        else:
            cover = TOOL_MIN_COVER if self.cfg.ipa_target == "tool" else ARM_MIN_COVER
            cells = functools.partial(target_cells, min_cover=cover)
        return self.cfg.ipa_mask_weight * 0.5 * (
            ipa_mask_loss(scores.flatten(1), cells(batch["x_target"], h, w))
            + ipa_mask_loss(s_anchor, cells(batch["anchor_target"], h, w)))

    forward = losses

    def after_step(self) -> None:
        """Momentum update of the RcP image encoder (not of Q, nor of the decoder)."""
        if self.cfg.stage == "policy":
            return
        momentum_update(self.rcp_trunk, self.momentum_trunk, self.cfg.moco_m)
        momentum_update(self.kv, self.momentum_kv, self.cfg.moco_m)


def off_diagonal_negatives(zc: torch.Tensor) -> torch.Tensor:
    """`zc (B, B, d)`, `zc[a, b]` = query a on positive image b -> `(B, 2 (B - 1), d)` negatives of
    anchor a: query a on every other image, and every other query on a's positive image.

    An encoder whose z ignores the image (a code of p alone) cannot tell the first kind from the
    positive; one whose z ignores the query (a pooled picture) cannot tell the second kind.
    """
    b, _, d = zc.shape
    off = ~torch.eye(b, dtype=torch.bool, device=zc.device)
    same_query = zc[off].view(b, b - 1, d)
    same_image = zc.transpose(0, 1)[off].view(b, b - 1, d)
    return torch.cat([same_query, same_image], dim=1)


def gather_for_queue(z: torch.Tensor) -> torch.Tensor:
    """All ranks' z+ (DDP), so every rank's queue stays identical; identity without DDP."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return z
    out = [torch.empty_like(z) for _ in range(dist.get_world_size())]
    dist.all_gather(out, z.contiguous())
    return torch.cat(out)


def build_agent(cfg: ModelConfig) -> nn.Module:
    if cfg.method not in METHODS:
        raise ValueError(f"--method {cfg.method!r} is not one of {', '.join(METHODS)}")
    return RcPAgent(cfg) if cfg.method == "rcp" else PooledAgent(cfg)
