"""`rcp eval`: closed-loop rollouts of trained agents under unseen distractors and pixel shifts.

One *cell* = (task, method, run seed, distractor, location, shift, scene seed), written as one JSON
file `results/<task>/cells/<method>__seed<k>__<distractor>__<loc>__shift<s>[__scenes<e>].json`
(atomic; the validation scenes, `eval_seed 0`, have no suffix). Finished cells are skipped, so a
killed grid resumes losing at most the cells in flight. A distractor cell is current only for the
placement it ran at (`placement_of`): a moved distractor reruns it.

*Scenes*: every choice is made on the validation scenes (`VALIDATION_SCENES`); the tables report
cells on `REPORTED_SCENES`, which no choice has seen. Each cell records what it saw (`sight.py`).

*Paired episodes*: episode j of every cell uses the same scene seed (targets, clutter, start pose),
so methods and distractor settings are compared on identical targets. The distractor's own random
motion is drawn after the scene, from the same episode seed.

An episode ends at *convergence* — for `converge_k` consecutive steps the commanded twist changes
by less than the demos' threshold *and* is nearly zero (`stop_lin`, `stop_ang`: a policy that
cruises at a steady, unsaturated speed also has a small change, but it is still moving) — or at
`max_steps`; success is the env's `evaluate()` at that moment, and the record says which ended it.

`evaluate_policy` runs any policy (`obs -> (6,)` twist) on one cell: the built-in agents
(`Policy`) go through it, and so do external ones (`external.py`, `rcp eval --policy`).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, NamedTuple

import numpy as np
import torch

from rcp_maniskill.atomic import atomic_write_json, check_output_dir
from rcp_maniskill.config.choices import (DISTRACTOR_KINDS, DISTRACTOR_LOCATIONS, IMAGE_SIZE, REPORTED_SCENES,
                                          SCENE_SETS, VALIDATION_SCENES, check_task)
from rcp_maniskill.provenance import git_commit, provenance
from rcp_maniskill.deadline import Deadline, as_deadline
from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.config.train import train_config_of
from rcp_maniskill.cell_files import cell_is_current, placement_of
from rcp_maniskill.checkpoints import (agent_from_checkpoint, checkpoint_row, file_sha, load_checkpoint, run_config,
                                      weights_record)
from rcp_maniskill.models.processors import preprocess
from rcp_maniskill.floor import FLOOR
from rcp_maniskill.policies import EXPERT

#: The paper's pixel-shift sweep (Sec. IV.D): -10 % ... +35 % in 5 % steps.
SHIFT_SWEEP = tuple(round(s, 2) for s in np.arange(-0.10, 0.351, 0.05))


@dataclass(frozen=True)
class Cell:
    task: str
    method: str  # the row: a variant's name (a method is one), the expert, the floor or an external policy's
    seed: int
    distractor: str
    loc: str
    shift: float
    scenes: int = VALIDATION_SCENES  # the scene seed its paired episodes derive from

    @property
    def name(self) -> str:
        suffix = "" if self.scenes == VALIDATION_SCENES else f"__scenes{self.scenes}"
        return f"{self.method}__seed{self.seed}__{self.distractor}__{self.loc}__shift{self.shift:+.2f}{suffix}"

    def path(self, out: Path) -> Path:
        return Path(out) / self.task / "cells" / f"{self.name}.json"


def scene_seed(eval_seed: int, episode: int) -> int:
    """Seed of paired episode `episode`: the same for every method, distractor and location."""
    return int(np.random.SeedSequence([eval_seed, episode, 0xE7A1]).generate_state(1)[0] & 0x7FFFFFFF)


def check_eval_args(distractor: str, loc: str) -> None:
    kinds = (*DISTRACTOR_KINDS, "all")
    locs = (*DISTRACTOR_LOCATIONS, "all")
    if distractor not in kinds:
        raise ValueError(f"--distractor {distractor!r} is not one of {', '.join(kinds)}")
    if distractor == "none":  # no distractor, no location: any --loc (or none) is fine
        return
    if loc not in locs:
        raise ValueError(f"--loc {loc!r} is not one of {', '.join(locs)}")


def check_cell_args(distractor: str, loc: str) -> None:
    """`check_eval_args` for one cell: `all` names a grid, not a cell."""
    check_eval_args(distractor, loc)
    if "all" in (distractor, loc if distractor != "none" else None):
        raise ValueError(f"distractor {distractor!r} at loc {loc!r}: one cell has one distractor and one location "
                         f"(`grid_cells` spreads `all` over the grid)")


def grid_cells(task: str, runs: list[tuple[str, int]], distractor: str, loc: str, shifts: Iterable[float],
               scenes: int = VALIDATION_SCENES) -> list[Cell]:
    """Cells of the requested grid on scene seed `scenes`. `all` distractors adds the no-distractor row."""
    kinds = [k for k in DISTRACTOR_KINDS if k != "none"] if distractor == "all" else [distractor]
    locs = list(DISTRACTOR_LOCATIONS) if loc == "all" else [loc]
    settings = [(k, l) for k in kinds if k != "none" for l in locs]
    if distractor in ("all", "none"):
        settings.insert(0, ("none", "none"))
    return [Cell(task, m, s, k, l, float(sh), scenes) for (m, s) in runs for sh in shifts for (k, l) in settings]




def parse_shard(text: str) -> tuple[int, int]:
    """`"K/N"` -> (K, N) with 0 <= K < N; `ValueError` naming the value otherwise."""
    k, sep, n = str(text).partition("/")
    if not (sep and k.strip().isdigit() and n.strip().isdigit() and 0 <= int(k) < int(n)):
        raise ValueError(f"--shard {text!r} must be K/N with 0 <= K < N (e.g. 0/4 ... 3/4)")
    return int(k), int(n)


def shard_cells(cells: list[Cell], k: int, n: int) -> list[Cell]:
    """Shard `k` of `n`: every n-th cell from the k-th, so n shards are disjoint, cover the grid and
    hold about the same mix of distractors (each cell is one file: shards merge by copying folders)."""
    return cells[k::n]


# ---- the policy in the loop ------------------------------------------------------------------------ #
class Policy:
    """A trained agent as a function of the env's observation: `obs -> twist (6,)`."""

    def __init__(self, ckpt_path: Path, task: str, sha: str | None = None, precision: str = "fp32"):
        """`sha`: the file's `checkpoint_sha` when the caller has already hashed it; `precision`: of
        inference, fp32 (the default, `EvalConfig.precision`) or bf16 autocast."""
        ckpt = load_checkpoint(ckpt_path, task=task)
        self.agent = agent_from_checkpoint(ckpt)
        self.train_config = ckpt["train_config"]
        self.method = ckpt["model_config"]["method"]
        #: the row it is (its variant, or its method): what its cells are named by
        self.row = checkpoint_row(ckpt)
        self.image_size = self.train_config["image_size"]
        # frames are rendered at the demos' size and resized as in training (not rendered smaller)
        self.render_size = self.train_config.get("data_image_size") or self.image_size
        self.amp = precision == "bf16"
        #: (row, column, h, w) of the IPA cell RcP pooled at the last call (None for the other methods)
        self.last_ipa_cell: tuple[int, int, int, int] | None = None
        self.checkpoint_sha = sha or file_sha(ckpt_path)
        # which demos it learnt from
        self.data_fingerprint = ckpt.get("data_fingerprint") or run_config(Path(ckpt_path).parent).get("data_fingerprint")

    def record(self, ckpt_path: Path) -> dict[str, Any]:
        """What its cells record about it: its label, recipe, weights file and their digest, its demos."""
        return weights_record(_label(self.train_config), self.train_config, ckpt_path, self.checkpoint_sha,
                              self.data_fingerprint)

    def preprocess(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The camera's frame `(1, 3, S, S)` as training prepared its frames, and the proprioception `(1, P)`."""
        x = preprocess(obs["sensor_data"]["base_camera"]["rgb"].cpu(), self.image_size)
        return x.contiguous(memory_format=torch.channels_last), obs["extra"]["proprio"].cpu().float()

    @torch.no_grad()
    def __call__(self, obs: dict) -> np.ndarray:
        from rcp_maniskill.data.dataset import ACTION_SCALE

        x, p = self.preprocess(obs)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.amp):
            if hasattr(self.agent, "act_and_mask"):  # RcP: keep the cell it pooled
                a, mask = self.agent.act_and_mask(x, p)
                h, w = mask.shape[-2:]
                i = int(mask[0].flatten().argmax())
                self.last_ipa_cell = (i // w, i % w, h, w)
            else:
                a = self.agent.act(x, p)
        return (a.float()[0] * ACTION_SCALE).numpy().astype(np.float32)


def as_twist(action: Any) -> np.ndarray:
    """A policy's output as the `(6,)` float32 twist the env takes: `(6,)` or a batch of one `(1, 6)`
    (array, tensor or list); `ValueError` naming what came back otherwise, so that a policy of the
    wrong shape is refused in one line rather than deep inside the controller."""
    if isinstance(action, torch.Tensor):
        action = action.detach().float().cpu().numpy()
    try:
        a = np.asarray(action, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"the policy returned {type(action).__name__}, not a (6,) twist "
                         f"(vx, vy, vz in m/s, wx, wy, wz in rad/s)") from None
    if a.shape not in ((6,), (1, 6)):
        raise ValueError(f"the policy returned an action of shape {tuple(a.shape)}, not a (6,) twist "
                         f"(or a batch of one, (1, 6))")
    if not np.isfinite(a).all():
        raise ValueError(f"the policy returned a twist that is not finite: {a.reshape(-1).tolist()}")
    return a.reshape(6)


def frame_size(policy: Any) -> int:
    """The frames' size a policy is shown: its `render_size` (a built-in agent renders at its demos'
    size, then resizes), else its `image_size`, else the tasks' 128 px."""
    return int(getattr(policy, "render_size", None) or getattr(policy, "image_size", None) or IMAGE_SIZE)


def rollout(env, policy: Callable[[dict], np.ndarray], seed: int, cfg: EvalConfig,
            record_sight: bool = True) -> dict[str, Any]:
    """One closed-loop episode; returns its record (see the cell format). A policy with a `reset()`
    has it called before the episode (a recurrent or action-chunking policy forgets the last one);
    `record_sight`: also what it saw, step by step (`sight.py`; one extra render per step with a
    distractor)."""
    from rcp_maniskill.robots.controllers import MAX_ANGULAR_SPEED, MAX_LINEAR_SPEED

    from rcp_maniskill.sight import SightRecorder

    limit = np.array([MAX_LINEAR_SPEED] * 3 + [MAX_ANGULAR_SPEED] * 3, dtype=np.float32)
    if callable(getattr(policy, "reset", None)):
        policy.reset()
    obs, info = env.reset(seed=seed)
    sight = SightRecorder(env) if record_sight else None
    prev, calm, converged, steps = None, 0, False, 0
    for steps in range(1, cfg.max_steps + 1):
        a = np.clip(as_twist(policy(obs)), -limit, limit)
        if sight:
            sight.observe(obs, getattr(policy, "last_ipa_cell", None))
        obs, _, _, _, info = env.step(a)
        stopped = np.linalg.norm(a[:3]) < cfg.stop_lin and np.linalg.norm(a[3:]) < cfg.stop_ang
        if prev is not None and stopped and np.linalg.norm(a[:3] - prev[:3]) < cfg.converge_lin \
                and np.linalg.norm(a[3:] - prev[3:]) < cfg.converge_ang:
            calm += 1
        else:
            calm = 0
        prev = a
        if calm >= cfg.converge_k:
            converged = True
            break
    return dict(
        scene_seed=int(seed), num_targets=int(env.unwrapped.num_targets), success=bool(info["success"][0]),
        position_success=bool(info["position_success"][0]),
        steps=int(steps), converged=converged, translation_error_m=float(info["translation_error"][0]),
        yaw_error_deg=float(info["yaw_error_deg"][0]),
        tcp_position=[float(v) for v in env.unwrapped.agent.tcp.pose.p[0]],
        **({"saw": sight.episode(attention=getattr(policy, "last_ipa_cell", None) is not None)} if sight else {}),
    )


def make_eval_env(task: str, cell: Cell, image_size: int, video_dir: Path | None = None):
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401
    kwargs = dict(image_size=image_size, shift=cell.shift)
    if cell.distractor != "none":
        kwargs.update(distractor=cell.distractor, distractor_loc=cell.loc)
    env = gym.make(check_task(task), render_mode="rgb_array" if video_dir else None, **kwargs)
    if video_dir:
        from mani_skill.utils.wrappers import RecordEpisode

        env = RecordEpisode(env, str(video_dir), save_trajectory=False, save_video=True, video_fps=20,
                            max_steps_per_video=None)
    return env


def evaluate_policy(policy: Callable[[dict], Any], task: str, distractor: str = "none", loc: str = "none",
                    shift: float = 0.0, episodes: int | None = None, scene_seed: int = REPORTED_SCENES,
                    name: str = "external",
                    seed: int = 0, out: Path | None = None, cfg: EvalConfig | None = None, profile: str = "cpu",
                    image_size: int | None = None, record: dict | None = None, video: bool = False,
                    on_episode: Callable[[], None] | None = None) -> dict[str, Any]:
    """Evaluate any policy (`obs -> (6,)` twist, optional `reset()`) on one cell and return the cell
    record, with the keys of a built-in cell; with `out`, also write it to `Cell.path(out)`.

    The benchmark's one entry point (`rcp eval` runs its own agents through it): episode j uses
    paired scene `scene_seed(scene_seed, j)`, so any policy meets the scenes the built-in methods
    met (default: the reported scenes, as `rcp eval`). `cfg`: the step limit and convergence test
    (default: `profile`'s); `episodes` and `scene_seed` override its values. `image_size`: the
    frames' size (default: the policy's `render_size` or `image_size` attribute, else the tasks'
    128 px). `record`: more keys for the record (what the policy is: its checkpoint, or `external`).
    The record also says where the distractor stood (`placement`) and what the policy saw (`saw`,
    `sight.py`); a policy with `bind(env)` gets the env first (the expert reads its state)."""
    check_cell_args(distractor, loc)
    cfg = dataclasses.replace(cfg or EvalConfig.from_profile(profile),
                              **{k: v for k, v in (("episodes", episodes), ("eval_seed", scene_seed)) if v is not None})
    cell = Cell(task, name, seed, distractor, "none" if distractor == "none" else loc, float(shift), cfg.eval_seed)
    size = image_size or frame_size(policy)
    videos = Path(out) / task / "videos" / cell.name if video and out is not None else None
    env = make_eval_env(task, cell, int(size), videos)
    if callable(getattr(policy, "bind", None)):  # a privileged policy (the expert) reads the env's state
        policy.bind(env)
    episodes_ = _episodes(policy, env, cfg, on_episode)
    from rcp_maniskill.sight import cell_sight

    rec = dict(
        task=cell.task, method=cell.method, seed=cell.seed, distractor=cell.distractor, loc=cell.loc, shift=cell.shift,
        scenes=cell.scenes, scene_set=SCENE_SETS.get(cell.scenes, "other"),
        placement=placement_of(task, cell.distractor, cell.loc),
        success_rate=float(np.mean([e["success"] for e in episodes_])),
        position_success_rate=float(np.mean([e["position_success"] for e in episodes_])),
        converged_rate=float(np.mean([e["converged"] for e in episodes_])),
        saw=cell_sight(episodes_), episodes=episodes_, **(record or {}), config=dataclasses.asdict(cfg),
        git_commit=git_commit(), provenance=provenance(),
    )
    if out is not None:
        atomic_write_json(cell.path(out), rec)
    return rec


def _episodes(policy: Callable[[dict], Any], env, cfg: EvalConfig,
              on_episode: Callable[[], None] | None) -> list[dict[str, Any]]:
    """The cell's `cfg.episodes` paired episodes in `env` (closed after them)."""
    episodes = []
    try:
        for j in range(cfg.episodes):
            episodes.append(rollout(env, policy, scene_seed(cfg.eval_seed, j), cfg))
            if on_episode:
                on_episode()
    finally:
        env.close()
    return episodes


def evaluate_cell(cell: Cell, ckpt: Path, cfg: EvalConfig, out: Path, video: bool = False,
                  on_episode: Callable[[], None] | None = None, sha: str | None = None,
                  rerun: bool = False) -> dict[str, Any]:
    """Run one built-in cell through `evaluate_policy` and write its JSON atomically (skipped if its
    file exists, unless `rerun`; `sha`: the checkpoint's hash if already known)."""
    path = cell.path(out)
    if path.exists() and not rerun:
        return json.loads(path.read_text())
    cfg = dataclasses.replace(cfg, eval_seed=cell.scenes)
    policy, about = built_in_policy(cell, ckpt, cfg, sha)
    return evaluate_policy(policy, cell.task, cell.distractor, cell.loc, cell.shift, cfg.episodes, cfg.eval_seed,
                           cell.method, cell.seed, out, cfg, record=about, video=video, on_episode=on_episode)


def built_in_policy(cell: Cell, ckpt: Path, cfg: EvalConfig, sha: str | None = None) -> tuple[Callable, dict]:
    """The policy a built-in cell runs and what its record says of it (label, weights, digest): a
    trained agent (`Policy`), or by the method's name the reference row's expert (the planner on the
    simulator's state) or the proprioception-only floor (an MLP, no image)."""
    if cell.method == EXPERT:
        from rcp_maniskill.policies import ExpertPolicy, expert_record

        return ExpertPolicy(), expert_record()
    if cell.method == FLOOR:
        from rcp_maniskill.floor import FloorPolicy

        policy = FloorPolicy(ckpt, cell.task, sha)
        return policy, policy.record(ckpt)
    policy = Policy(ckpt, cell.task, sha, cfg.precision)
    if policy.row != cell.method:
        raise ValueError(f"{ckpt} holds a {policy.row} agent, not {cell.method}")
    return policy, policy.record(ckpt)


def _label(train_config: dict) -> str:
    return train_config_of(train_config).label


def _cell_worker(args) -> str:
    import warnings

    warnings.filterwarnings("ignore")
    cell, ckpt, cfg, out, video, sha, rerun = args
    evaluate_cell(cell, ckpt, cfg, out, video, sha=sha, rerun=rerun)
    return cell.name


class GridRun(NamedTuple):
    """What `run_grid` leaves: the records of the cells on disk now (in the cells' order) and how
    many of them this call ran (the rest were current already)."""
    records: list[dict]
    ran: int


def check_grid(cells: list[Cell], ckpts: dict[tuple[str, int], Path], out: Path, workers: int) -> dict[tuple[str, int], str]:
    """Refuse (one-line `ValueError`) what `run_grid` could not run, before any cell is touched:
    `workers`, the results root `out`, and each checkpoint the cells use (read, its digest, task and
    method checked). Returns the checkpoints' file digests `{(method, seed): sha}`."""
    if workers < 1:
        raise ValueError(f"--workers {workers} must be at least 1")
    check_output_dir(out, "--out")
    used = {(c.method, c.seed): c.task for c in cells}
    for (method, seed), task in used.items():
        if method != EXPERT:  # (the expert's "checkpoint" is its source file)
            load_checkpoint(ckpts[(method, seed)], task=task, row=method)
    return {key: file_sha(ckpts[key]) for key in used}


def run_grid(cells: list[Cell], ckpts: dict[tuple[str, int], Path], cfg: EvalConfig, out: Path, workers: int = 1,
             video: bool = False, on_progress: Callable[[int, int], None] | None = None,
             deadline: float | Deadline | None = None, shas: dict[tuple[str, int], str] | None = None,
             rerun: bool = False) -> GridRun:
    """Evaluate every cell not yet on disk for its checkpoint (`cell_is_current`);
    `on_progress(done_episodes, total_episodes)`. With a `deadline` (`time.time()`, or a `Deadline`
    a SIGTERM may bring forward), a cell starts only if it is expected to end before it (the mean of
    the cells this call has run; the first cells always start, unless a signal came): the cells left
    are for a later call. `shas`: what `check_grid` of the same arguments returned, where the caller
    has checked them already (`rcp eval`, before it draws its progress bar). `rerun`: evaluate every
    cell again, current or not (more episodes, after a change of the env)."""
    shas = shas if shas is not None else check_grid(cells, ckpts, out, workers)
    todo = [c for c in cells if rerun or not cell_is_current(c.path(out), shas[(c.method, c.seed)],
                                                             placement_of(c.task, c.distractor, c.loc))]
    total = len(cells) * cfg.episodes
    done = (len(cells) - len(todo)) * cfg.episodes
    if on_progress:
        on_progress(done, total)
    n = max(1, min(workers, len(todo)))
    cell_seconds: list[float] = []  # wall clock per cell, as `n` workers run them side by side

    deadline = as_deadline(deadline)

    def may_start() -> bool:
        if deadline is None:
            return True
        if not cell_seconds:
            return deadline.signalled is None
        return deadline.fits(sum(cell_seconds) / len(cell_seconds))

    if n == 1:
        for c in todo:
            if not may_start():
                break
            t0 = time.time()

            def tick():
                nonlocal done
                done += 1
                if on_progress:
                    on_progress(done, total)
            evaluate_cell(c, ckpts[(c.method, c.seed)], cfg, out, video, tick, shas[(c.method, c.seed)], rerun)
            cell_seconds.append(time.time() - t0)
    else:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        from rcp_maniskill.system import limit_threads, threads_per_worker

        jobs = iter([(c, ckpts[(c.method, c.seed)], cfg, out, video, shas[(c.method, c.seed)], rerun) for c in todo])
        started: dict = {}
        with ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=limit_threads,
                                 initargs=(threads_per_worker(n),)) as pool:
            def submit() -> None:  # the next cell, if there is one and it may start
                job = next(jobs, None) if may_start() else None
                if job is not None:
                    started[pool.submit(_cell_worker, job)] = time.time()

            for _ in range(n):
                submit()
            while started:
                finished, _ = wait(list(started), return_when=FIRST_COMPLETED)
                for f in finished:
                    f.result()  # (a worker's error goes on to the caller)
                    cell_seconds.append(time.time() - started.pop(f))
                    done += cfg.episodes
                    if on_progress:
                        on_progress(done, total)
                    submit()
    return GridRun([json.loads(c.path(out).read_text()) for c in cells if c.path(out).exists()], len(cell_seconds))
