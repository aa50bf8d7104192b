"""`rcp explain`: the paper's Fig. 1 panel set for one frame with a distractor.

(a) the input, (b) IPA scores for the robot's own proprioception p+, (c) FullGrad saliency of the
RcP policy for p+, (d) IPA scores for the distractor's proprioception p-, (e) FullGrad saliency for
p-, (f) FullGrad saliency of the Spatial-Softmax baseline. For the self-distractor, p- is its true
proprioception; other distractors have none in the robot's space, so p- is the robot's own
proprioception at another random start configuration (a "phantom self"), and the panel says so.
FullGrad comes from the `grad-cam` package (Srinivas & Fleuret 2019).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


class _PolicyOfImage(nn.Module):
    """`x -> a` with p fixed, holding only the modules the action's gradient flows through (FullGrad
    collects the bias gradients of every conv/BN layer it finds in the model). For RcP the argmax
    mask is computed beforehand: it has no gradient, so the RcP encoder is not part of the map."""

    def __init__(self, agent: nn.Module, x: torch.Tensor, p: torch.Tensor):
        super().__init__()
        self.p, self.p_norm = p, agent.p_norm
        if hasattr(agent, "policy_trunk"):
            self.mask = agent.rcp_mask(x, p)
            self.trunk, self.convs, self.head = agent.policy_trunk, agent.convs, agent.head
            self._pooled = agent.pooled
        else:
            self.trunk, self.pool, self.head = agent.trunk, agent.pool, agent.head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.p_norm(self.p.expand(len(x), -1))
        if hasattr(self, "mask"):
            return self.head(self._pooled(self.mask, self.convs(self.trunk(x))), p)
        return self.head(self.pool(self.trunk(x)), p)


def fullgrad(agent: nn.Module, x: torch.Tensor, p: torch.Tensor) -> np.ndarray:
    """(H, W) FullGrad saliency of |a|_1 of the policy for image x (1, 3, H, W) and p (1, P)."""
    from pytorch_grad_cam import FullGrad

    x = x.float().contiguous()
    model = _PolicyOfImage(agent, x, p).eval()
    with FullGrad(model=model, target_layers=[]) as cam:
        sal = cam(input_tensor=x, targets=[lambda out: out.abs().sum()])
    return sal[0]


def ipa_map(agent: nn.Module, x: torch.Tensor, p: torch.Tensor) -> np.ndarray:
    """(H, W) IPA scores upsampled (nearest) to the image."""
    with torch.no_grad():
        scores, _ = agent.ipa(x.float(), p)
    return F.interpolate(scores[:, None], size=x.shape[-2:], mode="nearest")[0, 0].numpy()


def explained_policies(task: str, rcp_ckpt: Path, ssm_ckpt: Path | None):
    """The RcP policy the panels explain and the SSM one beside it (None without a file), loaded once
    for every location of a figure."""
    from rcp_maniskill.evaluate import Policy

    rcp = Policy(Path(rcp_ckpt), task)
    if rcp.method != "rcp":
        raise ValueError(f"--run {Path(rcp_ckpt).parent} holds a {rcp.method} agent; explain needs an RcP run")
    return rcp, Policy(Path(ssm_ckpt), task) if ssm_ckpt else None


def explain_panels(task: str, rcp_ckpt, ssm_ckpt, distractor: str, loc: str,
                   seed: int = 0, steps: int = 5) -> tuple[np.ndarray, list[tuple[str, np.ndarray | None]]]:
    """The input frame `(H, W, 3)` in [0, 1] and the six `(title, heat map or None)` panels.
    `rcp_ckpt`, `ssm_ckpt`: weights files (or None for SSM), or the `Policy`s already loaded
    (`explained_policies`)."""
    from rcp_maniskill.evaluate import Cell, Policy, make_eval_env

    if isinstance(rcp_ckpt, Policy):
        rcp, ssm = rcp_ckpt, ssm_ckpt
    else:
        rcp, ssm = explained_policies(task, rcp_ckpt, ssm_ckpt)
    env = make_eval_env(task, Cell(task, "rcp", 0, distractor, loc, 0.0), rcp.render_size)
    try:
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            obs, *_ = env.step(np.zeros(6, np.float32))
        x, p_plus = rcp.preprocess(obs)
        p_minus = env.unwrapped.distractor_proprioception()
        phantom = p_minus is None
        if phantom:
            env.reset(seed=seed + 1)
            p_minus = env.unwrapped.proprioception()
        p_minus = p_minus.float()
        rgb = obs["sensor_data"]["base_camera"]["rgb"][0].numpy()
    finally:
        env.close()
    rgb = F.interpolate(torch.from_numpy(rgb).permute(2, 0, 1)[None].float(), size=x.shape[-2:])[0].permute(1, 2, 0).numpy() / 255
    minus = "p− (phantom self)" if phantom else "p− (self-distractor)"
    panels = [
        ("(a) input", None),
        ("(b) IPA scores | p+", ipa_map(rcp.agent, x, p_plus)),
        ("(c) RcP saliency | p+", fullgrad(rcp.agent, x, p_plus)),
        (f"(d) IPA scores | {minus}", ipa_map(rcp.agent, x, p_minus)),
        (f"(e) RcP saliency | {minus}", fullgrad(rcp.agent, x, p_minus)),
        ("(f) SSM saliency" if ssm else "(f) SSM saliency (no SSM run)", fullgrad(ssm.agent, x, p_plus) if ssm else None),
    ]
    return rgb, panels


def explain_figure(task: str, rcp_ckpt: Path, ssm_ckpt: Path | None, distractor: str, loc: str | list[str],
                   out_png: Path, seed: int = 0, steps: int = 5) -> Path:
    """Write the panels of `explain_panels` to `out_png`: 2 x 3 for one location, one row of six per
    location for a list of them (the same scene and state at each: only the distractor moves)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    locs = [loc] if isinstance(loc, str) else list(loc)
    rcp, ssm = explained_policies(task, rcp_ckpt, ssm_ckpt)
    rows = [explain_panels(task, rcp, ssm, distractor, one, seed, steps) for one in locs]
    if len(locs) == 1:
        fig, axes = plt.subplots(2, 3, figsize=(9, 6.4))
        grid = [list(axes.flat)]
    else:
        fig, axes = plt.subplots(len(locs), 6, figsize=(15, 2.6 * len(locs) + 0.4), squeeze=False)
        grid = [list(r) for r in axes]
    for r, ((rgb, panels), row_axes) in enumerate(zip(rows, grid)):
        for ax, (title, heat) in zip(row_axes, panels):
            ax.imshow(rgb)
            if heat is not None:
                ax.imshow(heat, cmap="jet", alpha=0.5)
            ax.set_title(title if r == 0 or len(locs) == 1 else "", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
        if len(locs) > 1:
            row_axes[0].set_ylabel(locs[r], fontsize=10)
    where = locs[0] if len(locs) == 1 else "every location"
    fig.suptitle(f"{task}: {distractor} distractor at {where} (env seed {seed}, after {steps} still steps)", fontsize=10)
    fig.tight_layout()
    from rcp_maniskill.atomic import save_figure

    return save_figure(fig, out_png)
