"""Why does a distractor make RcP miss? Closed-loop runs under counterfactual frames.

The distractors have no collision shapes, so a distractor-free *twin* env (`distractor="none"`),
reset with the same scene seed and stepped with the same actions, holds the same physical state as
the real env at every step: its frame is what the camera would see without the distractor. Each
step of an episode shows the policy a frame built from the real and the twin frames under one
*condition* (`CONDITIONS`):

- `real`: the real frame as it is (ordinary evaluation, `evaluate.rollout`);
- `attention_oracle`: the real frame's policy features pooled at the twin frame's IPA argmax cell
  (the attention a distractor-free scene gives; the features keep whatever the distractor does);
- `occlusion_removed`: the real frame with the distractor's pixels that stand in front of the targets
  or of the own robot (in the twin's segmentation) replaced by the twin's pixels;
- `receptive_field_clean`: the real frame with the distractor's pixels replaced by the twin's only
  within `k` feature cells (Chebyshev) of the real frame's argmax cell, pooled at that cell (the
  cell the policy chose in the real frame, its neighbourhood cleaned);
- `clean`: the twin's frame (no distractor at all), the reference.

Success under a condition, next to `real` and `clean`, says which part of the failure it removes.
The episode protocol (convergence test, step limit, paired scene seeds, the record of an episode)
is `evaluate.rollout`'s: the twin pair goes through it as one env (`TwinEnv`), and the condition's
frame is built by the policy wrapper (`ConditionPolicy`). Every frame edit is made at the render
size, before the policy's own preprocessing (`Policy.preprocess`).

One cell = (task, condition, distractor, location), written as
`results/<task>/decomposition/<condition>__<distractor>__<loc>.json` (`cell_path`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import torch

from rcp_maniskill.atomic import atomic_write_json
from rcp_maniskill.cell_files import placement_of
from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.evaluate import Cell, Policy, check_cell_args, make_eval_env, rollout
from rcp_maniskill.evaluate import scene_seed as paired_seed
from rcp_maniskill.provenance import git_commit, provenance
from rcp_maniskill.stats import wilson

CONDITIONS = ("real", "attention_oracle", "occlusion_removed", "receptive_field_clean", "clean")
#: Feature cells (Chebyshev distance) around the pooled cell that `receptive_field_clean` cleans.
DEFAULT_K = 1
#: How far (m) the twin's TCP may drift from the real one's before the pair is out of lock-step.
LOCKSTEP_ATOL = 1e-5
#: What a cell file must match to count as done (else it is moved to `decomposition_stale/`).
CURRENT_KEYS = ("checkpoint_sha256", "k", "episodes_requested", "eval_seed", "max_steps", "placement")


class LockstepError(RuntimeError):
    """The twin env's robot no longer follows the real one's: the counterfactual frames are void."""


# ---- pixel and cell geometry (render size) ------------------------------------------------------ #
def ids_mask(seg: torch.Tensor, ids: torch.Tensor | Iterable[torch.Tensor]) -> torch.Tensor:
    """`(..., H, W)` integer segmentation -> bool mask of the pixels whose id is in `ids`."""
    if not isinstance(ids, torch.Tensor):
        ids = list(ids)
        ids = torch.cat([torch.as_tensor(i).reshape(-1) for i in ids]) if ids else torch.zeros(0, dtype=seg.dtype)
    return torch.isin(seg, ids.to(seg.dtype).cpu())


def occlusion_mask(distractor: torch.Tensor, protected: torch.Tensor) -> torch.Tensor:
    """`(H, W)` bool: the real frame's distractor pixels that cover a `protected` pixel of the twin
    (a target's or the own robot's, where the distractor is not)."""
    return distractor & protected


def cell_bins(n: int, size: int) -> torch.Tensor:
    """`(n, size)` bool: pixel row (or column) r lies in cell i, with `adaptive_avg_pool2d`'s bins
    (`metrics.cell_coverage`): from floor(i size / n) to ceil((i + 1) size / n)."""
    i = torch.arange(n)[:, None]
    r = torch.arange(size)[None]
    return (r >= (i * size) // n) & (r < -((-(i + 1) * size) // n))


def cells_to_pixels(cells: torch.Tensor, size: int) -> torch.Tensor:
    """`(h, w)` bool cells -> `(size, size)` bool: every pixel that one of them pools."""
    h, w = cells.shape
    rows, cols = cell_bins(h, size).float(), cell_bins(w, size).float()
    return (rows.T @ cells.float() @ cols) > 0


def cell_window(cell: tuple[int, int], k: int, h: int, w: int) -> torch.Tensor:
    """`(h, w)` bool: the cells within Chebyshev distance `k` of `cell` (row, column)."""
    r, c = cell
    rr, cc = torch.arange(h)[:, None], torch.arange(w)[None]
    return (torch.abs(rr - r) <= k) & (torch.abs(cc - c) <= k)


def window_pixels(cell: tuple[int, int], k: int, h: int, w: int, size: int) -> torch.Tensor:
    """`(size, size)` bool: the pixels of the cells within `k` of `cell` in an `(h, w)` map."""
    return cells_to_pixels(cell_window(cell, k, h, w), size)


def replace_pixels(rgb: torch.Tensor, other: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """`rgb (..., H, W, 3)` with the pixels of `mask (H, W)` taken from `other` (a new tensor)."""
    return torch.where(mask[..., None].to(rgb.device), other.to(rgb.device), rgb)


def argmax_cell(mask: torch.Tensor) -> tuple[int, int]:
    """`(1, h, w)` one-hot (`RcPAgent.rcp_mask`) -> its (row, column)."""
    w = mask.shape[-1]
    i = int(mask.reshape(-1).float().argmax())
    return i // w, i % w


# ---- the twin pair as one env ------------------------------------------------------------------- #
class TwinEnv:
    """The real env and its distractor-free twin, reset and stepped together: `evaluate.rollout`
    sees the real env (its observation, `unwrapped`, `info`); the twin's latest observation is
    `twin_obs`. After every reset and step the robots' TCP positions must agree within
    `LOCKSTEP_ATOL` (`LockstepError` otherwise)."""

    def __init__(self, real, twin, atol: float = LOCKSTEP_ATOL):
        if getattr(twin.unwrapped, "distractor", "none") != "none":
            raise ValueError(f"the twin env has a distractor ({twin.unwrapped.distractor!r}); it must have none")
        self.real, self.twin, self.atol = real, twin, atol
        self.real_obs: dict | None = None
        self.twin_obs: dict | None = None
        self.steps = 0

    @property
    def unwrapped(self):
        return self.real.unwrapped

    def reset(self, seed: int):
        obs, info = self.real.reset(seed=seed)
        self.twin_obs, _ = self.twin.reset(seed=seed)
        self.real_obs, self.steps = obs, 0
        self.check()
        return obs, info

    def step(self, action: np.ndarray):
        out = self.real.step(action)
        self.twin_obs = self.twin.step(action)[0]
        self.real_obs = out[0]
        self.steps += 1
        self.check()
        return out

    def check(self) -> None:
        a = self.real.unwrapped.agent.tcp.pose.p.cpu().numpy()
        b = self.twin.unwrapped.agent.tcp.pose.p.cpu().numpy()
        if not np.allclose(a, b, atol=self.atol, rtol=0.0):
            raise LockstepError(f"the twin env left lock-step at step {self.steps}: TCP differs by "
                                f"{float(np.abs(a - b).max()):.2e} m (> {self.atol:.0e}); the distractor is "
                                f"not purely visual, or the twin was not reset with the same seed")

    def close(self) -> None:
        self.real.close()
        self.twin.close()


# ---- the policy under a condition ---------------------------------------------------------------- #
def _camera(obs: dict) -> dict:
    return obs["sensor_data"]["base_camera"]


def with_rgb(obs: dict, rgb: torch.Tensor) -> dict:
    """An observation like `obs` (its proprioception) whose camera frame is `rgb (1, H, W, 3)`."""
    return {"sensor_data": {"base_camera": {"rgb": rgb}}, "extra": obs["extra"]}


class ConditionPolicy:
    """`obs -> (6,)` twist of an RcP `Policy` shown the frame of `condition` (the real observation
    comes from `evaluate.rollout`, the twin's from `pair.twin_obs`). Keeps per-episode statistics
    (`stats()`), and, with `on_step`, calls `on_step(condition, real_obs, frame_obs, action)`.
    `last_ipa_cell`: (row, column, h, w) of the cell pooled at the last call, as `Policy`'s (what
    `evaluate.rollout`'s sight record counts attention with, on the real frame's segmentation)."""

    def __init__(self, policy: Policy, condition: str, pair: TwinEnv, k: int = DEFAULT_K,
                 on_step: Callable[..., None] | None = None):
        if condition not in CONDITIONS:
            raise ValueError(f"condition {condition!r} is not one of {', '.join(CONDITIONS)}")
        if not hasattr(policy.agent, "rcp_mask"):
            raise ValueError(f"the decomposition needs an RcP agent (IPA argmax pooling), not {policy.method}")
        if k < 0:
            raise ValueError(f"k={k} must be at least 0")
        self.policy, self.condition, self.pair, self.k, self.on_step = policy, condition, pair, int(k), on_step
        self.reset()

    def reset(self) -> None:
        self._replaced: list[float] = []  # share of the frame's pixels taken from the twin
        self._moved: list[bool] = []  # the twin's argmax cell differs from the real frame's (oracle)
        self._seconds: list[float] = []
        self.last_ipa_cell: tuple[int, int, int, int] | None = None

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(seconds_per_step=float(np.mean(self._seconds)) if self._seconds else 0.0)
        if self._replaced:
            out["replaced_share_mean"] = float(np.mean(self._replaced))
        if self._moved:
            out["argmax_differs_share"] = float(np.mean(self._moved))
        return out

    def __call__(self, obs: dict) -> np.ndarray:
        t0 = time.perf_counter()
        frame_obs, a, mask = self._act(obs, self.pair.twin_obs)
        self._seconds.append(time.perf_counter() - t0)
        self.last_ipa_cell = getattr(self.policy, "last_ipa_cell", None) if mask is None else \
            (*argmax_cell(mask), *mask.shape[-2:])
        if self.on_step is not None:
            self.on_step(self.condition, obs, frame_obs, a)
        return a

    # -- the conditions ------------------------------------------------------------------------ #
    def _act(self, obs: dict, twin_obs: dict) -> tuple[dict, np.ndarray, torch.Tensor | None]:
        """The frame shown, the twist, and the one-hot cell pooled `(1, h, w)` (None: `Policy`'s own)."""
        c = self.condition
        if c == "real":
            return obs, self.policy(obs), None
        if c == "clean":
            frame = with_rgb(obs, _camera(twin_obs)["rgb"])
            return frame, self.policy(frame), None
        if c == "occlusion_removed":
            frame = with_rgb(obs, replace_pixels(_camera(obs)["rgb"], _camera(twin_obs)["rgb"],
                                                 self._occluding(obs, twin_obs)))
            return frame, self.policy(frame), None
        x, p = self.policy.preprocess(obs)
        if c == "attention_oracle":
            x_twin, _ = self.policy.preprocess(with_rgb(obs, _camera(twin_obs)["rgb"]))
            with self._autocast():
                mask, real_mask = self.policy.agent.rcp_mask(x_twin, p), self.policy.agent.rcp_mask(x, p)
            self._moved.append(argmax_cell(mask) != argmax_cell(real_mask))
            return obs, self._pooled_act(x, p, mask), mask
        # receptive_field_clean: the real frame's cell, its window cleaned
        with self._autocast():
            mask = self.policy.agent.rcp_mask(x, p)
        frame = with_rgb(obs, self.window_cleaned(obs, twin_obs, mask))
        x_clean, _ = self.policy.preprocess(frame)
        return frame, self._pooled_act(x_clean, p, mask), mask

    def _occluding(self, obs: dict, twin_obs: dict) -> torch.Tensor:
        """`(H, W)`: the distractor's pixels in front of a target or of the own robot."""
        from rcp_maniskill.scene.visibility import target_ids

        real, twin = self.pair.real.unwrapped, self.pair.twin.unwrapped
        seg, seg_twin = _camera(obs)["segmentation"][0, ..., 0].cpu(), _camera(twin_obs)["segmentation"][0, ..., 0].cpu()
        protected = ids_mask(seg_twin, [twin.robot_seg_ids.cpu(), *target_ids(self.pair.twin)])
        mask = occlusion_mask(ids_mask(seg, real.distractor_seg_ids.cpu()), protected)
        self._replaced.append(float(mask.float().mean()))
        return mask

    def window_cleaned(self, obs: dict, twin_obs: dict, mask: torch.Tensor) -> torch.Tensor:
        """`(1, H, W, 3)`: the real frame with its distractor pixels within `k` cells of the
        one-hot `mask (1, h, w)`'s cell taken from the twin."""
        seg = _camera(obs)["segmentation"][0, ..., 0].cpu()
        _, h, w = mask.shape
        window = window_pixels(argmax_cell(mask), self.k, h, w, seg.shape[-1])
        edit = window & ids_mask(seg, self.pair.real.unwrapped.distractor_seg_ids.cpu())
        self._replaced.append(float(edit.float().mean()))
        return replace_pixels(_camera(obs)["rgb"], _camera(twin_obs)["rgb"], edit)

    def _autocast(self):
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.policy.amp)

    @torch.no_grad()
    def _pooled_act(self, x: torch.Tensor, p: torch.Tensor, mask: torch.Tensor) -> np.ndarray:
        """`RcPAgent.act` with the pooling cell given: `head(pooled(mask, features(x)), p)`."""
        from rcp_maniskill.data.dataset import ACTION_SCALE

        agent = self.policy.agent
        with self._autocast():
            a = agent.head(agent.pooled(mask, agent.policy_features(x)), agent.p_norm(p)).float()
        return (a[0] * ACTION_SCALE).numpy().astype(np.float32)


# ---- cells ----------------------------------------------------------------------------------------- #
def condition_tag(condition: str, k: int = DEFAULT_K) -> str:
    """The condition's name in file names: `receptive_field_clean` with a non-default `k` adds `_k<k>`."""
    return f"{condition}_k{k}" if condition == "receptive_field_clean" and k != DEFAULT_K else condition


def cell_path(out: Path, task: str, condition: str, distractor: str, loc: str, k: int = DEFAULT_K) -> Path:
    return Path(out) / task / "decomposition" / f"{condition_tag(condition, k)}__{distractor}__{loc}.json"


def make_pair(task: str, distractor: str, loc: str, size: int, twin=None) -> TwinEnv:
    """The real env (the distractor at `loc`) and its twin (a given `twin` env is reused)."""
    check_cell_args(distractor, loc)
    if distractor == "none":
        raise ValueError("the decomposition needs a distractor (distractor='none' has nothing to remove)")
    real = make_eval_env(task, Cell(task, "rcp", 0, distractor, loc, 0.0), size)
    return TwinEnv(real, twin if twin is not None else make_eval_env(task, Cell(task, "rcp", 0, "none", "none", 0.0), size))


def as_policy(policy: Policy | str | Path, task: str) -> Policy:
    """A `Policy` (kept as it is) or a weights file loaded as one, its `path` noted for the records."""
    if isinstance(policy, Policy):
        return policy
    loaded = Policy(Path(policy), task)
    loaded.path = Path(policy)
    return loaded


def decompose_cell(policy: Policy | str | Path, task: str, distractor: str, loc: str, condition: str,
                   episodes: int, scene_seed: int, cfg: EvalConfig | None = None, k: int = DEFAULT_K,
                   pair: TwinEnv | None = None, on_step: Callable[..., None] | None = None,
                   on_episode: Callable[[], None] | None = None) -> dict[str, Any]:
    """Run `episodes` paired episodes (scenes `evaluate.scene_seed(scene_seed, j)`) of one cell
    under `condition` and return its record (the keys of an `evaluate_policy` record, plus
    `condition`, `k` and per-episode condition statistics). `policy`: a `Policy` or a weights file;
    `cfg`: the step limit and convergence test (default `EvalConfig()`); `pair`: a `TwinEnv` to use
    (not closed), else one is made and closed."""
    policy = as_policy(policy, task)
    cfg = dataclasses.replace(cfg or EvalConfig(), episodes=int(episodes), eval_seed=int(scene_seed))
    own = pair is None
    pair = pair or make_pair(task, distractor, loc, policy.render_size)
    runner = ConditionPolicy(policy, condition, pair, k, on_step)
    records = []
    try:
        for j in range(cfg.episodes):
            rec = rollout(pair, runner, paired_seed(cfg.eval_seed, j), cfg)
            records.append({**rec, **runner.stats()})
            if on_episode:
                on_episode()
    finally:
        if own:
            pair.close()
    return dict(
        task=task, method=policy.method, seed=int(policy.train_config.get("seed", 0)), distractor=distractor,
        loc=loc, shift=0.0, condition=condition, k=int(k),
        success_rate=float(np.mean([e["success"] for e in records])),
        position_success_rate=float(np.mean([e["position_success"] for e in records])),
        converged_rate=float(np.mean([e["converged"] for e in records])),
        seconds_per_step=float(np.mean([e["seconds_per_step"] for e in records])),
        episodes=records, episodes_requested=cfg.episodes, eval_seed=cfg.eval_seed, max_steps=cfg.max_steps,
        placement=placement_of(task, distractor, loc),
        **policy.record(getattr(policy, "path", "")), config=dataclasses.asdict(cfg), git_commit=git_commit(), provenance=provenance(),
    )



def is_current(path: Path, want: dict[str, Any]) -> bool:
    """Whether the cell file at `path` holds what `want` asks for (`CURRENT_KEYS`); one that does
    not (other weights, seeds, episodes, k) or does not parse moves to `decomposition_stale/`."""
    if not path.exists():
        return False
    rec: dict = {}
    try:
        rec = json.loads(path.read_text())
        ok = all(rec.get(key) == want[key] for key in CURRENT_KEYS)
    except (OSError, ValueError, AttributeError):
        ok = False
    if not ok:
        sha = rec.get("checkpoint_sha256") if isinstance(rec, dict) else None
        stale = path.parent.parent / "decomposition_stale" / f"{path.stem}.{sha or 'unreadable'}.{time.time_ns()}.json"
        stale.parent.mkdir(parents=True, exist_ok=True)
        path.replace(stale)
    return ok


def run_decomposition(task: str, weights: Path, kind: str = "self", locs: Iterable[str] | None = None,
                      conditions: Iterable[str] = CONDITIONS, episodes: int = 50, scene_seed: int = 1,
                      cfg: EvalConfig | None = None, k: int = DEFAULT_K, out: Path = Path("results"),
                      log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Every (condition, location) cell of `kind` not yet on disk, each written atomically to
    `cell_path` (a killed run resumes losing only the cell in flight); returns all the records of
    the requested cells. One twin env serves every location, one real env every condition of one."""
    from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS

    locs = list(locs or DISTRACTOR_LOCATIONS)
    conditions = list(conditions)
    for c in conditions:
        if c not in CONDITIONS:
            raise ValueError(f"condition {c!r} is not one of {', '.join(CONDITIONS)}")
    for loc in locs:
        check_cell_args(kind, loc)
    policy = as_policy(weights, task)
    cfg = dataclasses.replace(cfg or EvalConfig(), episodes=int(episodes), eval_seed=int(scene_seed))
    want = dict(checkpoint_sha256=policy.checkpoint_sha, episodes_requested=cfg.episodes, eval_seed=cfg.eval_seed,
                max_steps=cfg.max_steps)
    twin = None
    try:
        for loc in locs:
            here = {**want, "k": int(k), "placement": placement_of(task, kind, loc)}
            todo = [c for c in conditions if not is_current(cell_path(out, task, c, kind, loc, k), here)]
            if not todo:
                continue
            if twin is None:
                twin = make_eval_env(task, Cell(task, "rcp", 0, "none", "none", 0.0), policy.render_size)
            pair = make_pair(task, kind, loc, policy.render_size, twin=twin)
            try:
                for c in todo:
                    t0 = time.time()
                    rec = decompose_cell(policy, task, kind, loc, c, cfg.episodes, cfg.eval_seed, cfg, k, pair=pair)
                    atomic_write_json(cell_path(out, task, c, kind, loc, k), rec)
                    log(f"{task} {kind} {loc:10s} {condition_tag(c, k):24s} success {rec['success_rate']:.2f} "
                        f"({time.time() - t0:.0f} s)")
            finally:
                pair.real.close()
    finally:
        if twin is not None:
            twin.close()
    return load_decomposition(out, task, kind, locs, conditions, k)


def load_decomposition(out: Path, task: str, kind: str, locs: Iterable[str], conditions: Iterable[str],
                       k: int = DEFAULT_K) -> list[dict[str, Any]]:
    """The records of the cells on disk (those missing are left out)."""
    paths = [cell_path(out, task, c, kind, loc, k) for c in conditions for loc in locs]
    return [json.loads(p.read_text()) for p in paths if p.exists()]


# ---- the figure ------------------------------------------------------------------------------------ #
def plot_decomposition(records: list[dict[str, Any]], path: Path) -> Path:
    """Grouped bars: success per location (x) for each condition, with 95 % Wilson intervals, titled
    with the task, distractor kind, weights file and scene seed of the records."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rcp_maniskill.config.choices import DISTRACTOR_LOCATIONS

    if not records:
        raise ValueError("plot_decomposition: no records to plot")
    locs = [l for l in DISTRACTOR_LOCATIONS if any(r["loc"] == l for r in records)]
    locs += sorted({r["loc"] for r in records} - set(locs))
    tag_of = {id(r): condition_tag(r["condition"], r.get("k", DEFAULT_K)) for r in records}
    order = sorted(records, key=lambda r: (CONDITIONS.index(r["condition"]), r.get("k", DEFAULT_K)))
    tags = list(dict.fromkeys(tag_of[id(r)] for r in order))
    by = {(tag_of[id(r)], r["loc"]): r for r in records}
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(locs) + 2), 4.0))
    width = 0.8 / max(len(tags), 1)
    for i, tag in enumerate(tags):
        xs, ys, lo, hi = [], [], [], []
        for j, loc in enumerate(locs):
            r = by.get((tag, loc))
            if r is None:
                continue
            n = len(r["episodes"])
            s = sum(bool(e["success"]) for e in r["episodes"])
            a, b = wilson(s, n)
            rate = s / n if n else 0.0
            xs.append(j - 0.4 + width * (i + 0.5))
            ys.append(rate)
            lo.append(rate - a)
            hi.append(b - rate)
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=tag)
    ax.set_xticks(range(len(locs)), locs)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95 % Wilson)")
    first = records[0]
    kinds = ", ".join(sorted({r["distractor"] for r in records}))
    n_eps = sorted({len(r["episodes"]) for r in records})
    ax.set_title(f"{first['task']}: {kinds} distractor, {Path(first.get('checkpoint') or '?').name}, "
                 f"scene seed {first.get('eval_seed')}, {'/'.join(map(str, n_eps))} episodes", fontsize=9)
    ax.legend(fontsize=7, ncol=min(len(tags), 3), loc="upper right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path
