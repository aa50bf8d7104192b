"""What each cell saw, from segmentation: where RcP's attention fell and what the distractor hid.

Recorded at every step of every episode, on the frame the policy was shown:

* *attention* (RcP): the IPA argmax cell, the one the policy pools, is on the own robot when at
  least `ARM_MIN_COVER` of its pixels are the robot's (as `ipa_acc` counts it), else on the
  distractor when as many are the distractor's, else elsewhere;
* *visibility* (cells with a distractor): the own tool's and the worst target's visible share,
  measured against the same state rendered with the distractor hidden (`scene.visibility.measure`;
  one extra render per step). A frame counts as hiding nothing when the tool is >= 95 % visible and
  every target >= 90 % (the placement rule's thresholds).

Episodes keep counts (`SightRecorder.episode`); `cell_sight` pools them into the cell's shares.
"""

from __future__ import annotations

from typing import Any

import torch

from rcp_maniskill.metrics import ARM_MIN_COVER, cell_coverage
from rcp_maniskill.scene.visibility import (
    TARGET_VISIBLE,
    TOOL_VISIBLE,
    distractor_entities,
    hidden,
    measure,
    segmentation,
    target_ids,
    tcp_pixel,
)

ATTENTION_PLACES = ("self", "distractor", "elsewhere")


def attention_place(seg: torch.Tensor, robot_ids: torch.Tensor, distractor_ids: torch.Tensor,
                    cell: tuple[int, int, int, int]) -> str:
    """`seg (H, W)`, the argmax `cell` (row, column, h, w) -> "self" | "distractor" | "elsewhere"."""
    row, col, h, w = cell
    for place, ids in (("self", robot_ids), ("distractor", distractor_ids)):
        if len(ids) and cell_coverage(torch.isin(seg, ids.to(seg.dtype))[None], h, w)[0, row, col] >= ARM_MIN_COVER:
            return place
    return "elsewhere"


class SightRecorder:
    """Counts one episode's sights; `observe` once per step, before the env steps."""

    def __init__(self, env):
        self.env = env
        u = env.unwrapped
        self.robot_ids = u.robot_seg_ids.cpu()
        self.distractor_ids = u.distractor_seg_ids.cpu()
        self.objs = distractor_entities(env)
        self.reset()

    def reset(self) -> None:
        self.counts: dict[str, Any] = dict(steps=0, **{f"attention_{p}": 0 for p in ATTENTION_PLACES})
        if self.objs:
            self.counts.update(tool_visible_sum=0.0, tool_visible_steps=0, targets_visible_sum=0.0,
                               targets_visible_steps=0, unhidden_steps=0)

    def observe(self, obs: dict, ipa_cell: tuple[int, int, int, int] | None) -> None:
        """`obs`: the observation the policy acted on; `ipa_cell`: its pooled cell (None: not RcP)."""
        c = self.counts
        c["steps"] += 1
        seg = obs["sensor_data"]["base_camera"]["segmentation"][0, ..., 0].cpu()
        if ipa_cell is not None:
            c[f"attention_{attention_place(seg, self.robot_ids, self.distractor_ids, ipa_cell)}"] += 1
        if not self.objs:
            return
        with hidden(self.objs):
            clean = segmentation(self.env)
        fv = measure(seg, clean, None, target_ids(self.env), self.robot_ids, self.distractor_ids,
                     tcp_pixel(self.env, seg.shape[-1]))
        tool_ok, targets_ok = fv.tool_visible >= TOOL_VISIBLE, fv.min_target_visible >= TARGET_VISIBLE
        c["tool_visible_sum"] += fv.tool_visible
        c["tool_visible_steps"] += int(tool_ok)
        c["targets_visible_sum"] += fv.min_target_visible
        c["targets_visible_steps"] += int(targets_ok)
        c["unhidden_steps"] += int(tool_ok and targets_ok)

    def episode(self, attention: bool) -> dict[str, Any]:
        """The episode's counts (attention keys only for a policy that pools an IPA cell)."""
        out = dict(self.counts)
        if not attention:
            for p in ATTENTION_PLACES:
                out.pop(f"attention_{p}")
        for k in ("tool_visible_sum", "targets_visible_sum"):
            if k in out:
                out[k] = round(out[k], 6)
        return out


def cell_sight(episodes: list[dict]) -> dict[str, Any]:
    """The cell's shares over all its steps: `attention` {self, distractor, elsewhere} (RcP), the
    tool's and the worst target's mean visible share and the share of steps they were visible."""
    sights = [e["saw"] for e in episodes if "saw" in e]
    steps = sum(s["steps"] for s in sights)
    out: dict[str, Any] = dict(steps=steps, attention=None)
    if not steps:
        return out
    if all("attention_self" in s for s in sights):
        out["attention"] = {p: sum(s[f"attention_{p}"] for s in sights) / steps for p in ATTENTION_PLACES}
    if all("tool_visible_sum" in s for s in sights):
        def share(key: str) -> float:
            return sum(s[key] for s in sights) / steps
        out.update(tool_visible_mean=share("tool_visible_sum"), tool_visible_steps=share("tool_visible_steps"),
                   targets_visible_mean=share("targets_visible_sum"), targets_visible_steps=share("targets_visible_steps"),
                   unhidden_steps=share("unhidden_steps"))
    return out
