"""`rcp collect`: generate expert demonstrations, resumably, in ManiSkill's trajectory format.

Demo `i` is generated from the episode seed `episode_seed(seed, i, attempt)`; failed attempts
(no plan, no convergence, not successful) are retried with `attempt + 1` and counted. Seeds depend
only on `(seed, i, attempt)`, so a resumed or multi-process run produces exactly the demos of an
uninterrupted single-process run, in the same order.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from rcp_maniskill.atomic import check_output_dir
from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.data.camera import task_camera
from rcp_maniskill.provenance import provenance
from rcp_maniskill.demos.storage import (
    DatasetError,
    Episode,
    atomic_write_text,
    check_dataset,
    merge_parts,
    part_is_valid,
    part_path,
    write_part,
)

BACKGROUND_ATTEMPT = 1_000_000  # attempt index reserved for the background frame's seed


def episode_seed(seed: int, index: int, attempt: int) -> int:
    """Deterministic 31-bit episode seed of demo `index`, try `attempt`."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0] & 0x7FFFFFFF)


def make_collect_env(cfg: CollectConfig):
    import gymnasium as gym

    import rcp_maniskill.tasks  # noqa: F401

    return gym.make(cfg.env_id, obs_mode="rgb+segmentation", image_size=cfg.image_size, reward_mode="dense")


def _to_numpy_state(state: dict) -> dict:
    return {k: _to_numpy_state(v) if isinstance(v, dict) else v[0].cpu().numpy().astype(np.float32)
            for k, v in state.items()}


def observation_record(env, obs: dict, target_pose: np.ndarray) -> dict[str, np.ndarray]:
    """The stored observation: rgb, the robot's own mask, proprioception, the expert's goal."""
    import torch

    cam = obs["sensor_data"]["base_camera"]
    seg = cam["segmentation"][0, ..., 0]
    mask = torch.isin(seg, env.unwrapped.robot_seg_ids.to(seg.dtype))
    return dict(
        rgb=cam["rgb"][0].cpu().numpy(),
        robot_mask=mask.cpu().numpy(),
        proprio=obs["extra"]["proprio"][0].cpu().numpy().astype(np.float32),
        target_pose=target_pose.astype(np.float32),
    )


def rollout(env, expert, index: int, seed: int, attempt: int) -> Episode:
    """Reset with `seed`, plan, and follow the expert's labels until convergence or the step limit."""
    obs, info = env.reset(seed=seed)
    expert.plan(info)
    goal = np.concatenate([expert.goal.p, expert.goal.q])
    ep = Episode(index=index, seed=seed, attempt=attempt)
    ep.info = dict(target_index=expert.target_index, num_targets=int(info["target_mask"][0].sum()))

    def record(o):
        for k, v in observation_record(env, o, goal).items():
            ep.obs.setdefault(k, []).append(v)
        ep.env_states.append(_to_numpy_state(env.unwrapped.get_state_dict()))

    record(obs)
    for _ in range(expert.cfg.max_steps):
        action = expert.act()
        obs, reward, _, _, info = env.step(action)
        ep.actions.append(action)
        ep.rewards.append(float(reward[0]))
        ep.success.append(bool(info["success"][0]))
        record(obs)
        if expert.converged():
            ep.converged = True
            break
    return ep


@contextmanager
def robot_hidden(env) -> Iterator[None]:
    """Make the robot's links invisible to every camera (backgrounds for crop-and-paste)."""
    import sapien.render

    bodies = []
    for link in env.unwrapped.agent.robot.links:
        for obj in link._objs:
            body = obj.entity.find_component_by_type(sapien.render.RenderBodyComponent)
            if body is not None:
                bodies.append((body, body.visibility))
                body.visibility = 0.0
    try:
        yield
    finally:
        for body, vis in bodies:
            body.visibility = vis


def render_background(env, seed: int) -> np.ndarray:
    """(H, W, 3) uint8 frame of a freshly randomised scene with the robot hidden."""
    env.reset(seed=seed)
    with robot_hidden(env):
        obs = env.unwrapped.get_obs()
    return obs["sensor_data"]["base_camera"]["rgb"][0].cpu().numpy()


def generate_demo(env, expert, cfg: CollectConfig, index: int) -> tuple[Episode, int]:
    """Demo `index`: retry with new seeds until success; returns the episode and failure count."""
    from rcp_maniskill.demos.expert import PlanningError

    for attempt in range(cfg.max_attempts):
        seed = episode_seed(cfg.seed, index, attempt)
        try:
            ep = rollout(env, expert, index, seed, attempt)
        except PlanningError:
            continue
        if ep.converged and ep.success[-1]:
            return ep, attempt
    raise RuntimeError(f"demo {index}: no successful demonstration in {cfg.max_attempts} attempts")


def generate_parts(cfg: CollectConfig, out_dir: Path, indices: list[int],
                    report: Callable[[], None] | None = None) -> None:
    """Generate the parts `indices` in this process (rendering uses ~1.2 cores)."""
    from rcp_maniskill.demos.expert import ReachExpert

    env = make_collect_env(cfg)
    expert = ReachExpert(env)
    control_mode = env.unwrapped.control_mode
    for i in indices:
        ep, failures = generate_demo(env, expert, cfg, i)
        bg = None
        if i % cfg.backgrounds_every == 0:
            bg = render_background(env, episode_seed(cfg.seed, i, BACKGROUND_ATTEMPT))
        write_part(Path(out_dir) / "parts", ep, control_mode, bg, failures)
        if report:
            report()
    env.close()


def _worker(cfg_dict: dict, out_dir: str, indices: list[int], threads: int) -> None:
    import warnings

    from rcp_maniskill.system import limit_threads

    warnings.filterwarnings("ignore")
    limit_threads(threads)
    generate_parts(CollectConfig(**cfg_dict), Path(out_dir), indices)


def _header(cfg: CollectConfig) -> dict:
    """RecordEpisode's json header (env_info, commit_info, source) + our config, provenance and the
    base camera (training projects the TCP through it; not part of the collection's config, so a
    resumed or re-run collection compares configs as before)."""
    from rcp_maniskill.provenance import git_commit

    env_kwargs = dict(obs_mode="rgb+segmentation", image_size=cfg.image_size, reward_mode="dense",
                      control_mode="pd_ee_twist", sim_backend="physx_cpu")
    return dict(
        env_info=dict(env_id=cfg.env_id, env_kwargs=env_kwargs, max_episode_steps=None),
        commit_info=dict(rcp_maniskill=git_commit()),
        source_type="motionplanning",
        source_desc="rcp-maniskill expert: mplib screw/RRT plan + closed-loop pd_ee_twist labels",
        rcp=dict(config=cfg.to_dict(), provenance=provenance(), camera=task_camera(cfg.env_id).to_json()),
    )


def collect(cfg: CollectConfig, out_dir: Path, workers: int = 1,
            on_progress: Callable[[int, int, int], None] | None = None) -> dict:
    """Generate `cfg.num_traj` demos into `out_dir`, resuming from any finished parts.

    `on_progress(done, total, failures)` is called as parts appear. Returns the dataset json.
    """
    if workers < 1:
        raise ValueError(f"--workers {workers} must be at least 1")
    out_dir = check_output_dir(Path(out_dir), "--out")
    parts = out_dir / "parts"
    cfg_json = json.dumps(cfg.to_dict(), sort_keys=True)
    if (out_dir / "trajectory.json").exists() or (out_dir / "trajectory.h5").exists():
        meta = check_dataset(out_dir)  # raises DatasetError on a corrupt or truncated file
        old = meta.get("rcp", {}).get("config")
        if json.dumps(old, sort_keys=True) != cfg_json:
            raise DatasetError(f"{out_dir} already holds demos collected with {old}; "
                               f"choose another --out or delete it")
        if on_progress:
            on_progress(cfg.num_traj, cfg.num_traj, meta["rcp"]["failures"])
        return meta
    parts.mkdir(parents=True, exist_ok=True)
    cfg_file = parts / "config.json"
    if cfg_file.exists() and json.dumps(json.loads(cfg_file.read_text()), sort_keys=True) != cfg_json:
        raise DatasetError(f"{parts} holds a partial run with config {cfg_file.read_text().strip()}; "
                           f"rerun with the same options or delete {out_dir}")
    atomic_write_text(cfg_file, cfg_json)
    for stale in parts.glob(".*.tmp"):  # a write interrupted by a kill
        stale.unlink()
    for i in range(cfg.num_traj):  # a part that cannot be read is set aside and regenerated
        p = part_path(parts, i)
        if p.exists() and not part_is_valid(p):
            p.rename(p.with_suffix(".corrupt"))
    todo = [i for i in range(cfg.num_traj) if not part_path(parts, i).exists()]

    failures_of: dict[int, int] = {}  # parts already counted: each file is read once

    def report():
        if on_progress:
            for i in range(cfg.num_traj):
                if i not in failures_of and part_path(parts, i).exists():
                    failures_of[i] = _count_failures([part_path(parts, i)])
            on_progress(len(failures_of), cfg.num_traj, sum(failures_of.values()))

    report()
    if todo:
        workers = max(1, min(workers, len(todo)))
        if workers == 1:
            generate_parts(cfg, out_dir, todo, report)
        else:
            from rcp_maniskill.system import threads_per_worker

            ctx = mp.get_context("spawn")
            args = (cfg.to_dict(), str(out_dir))
            procs = [ctx.Process(target=_worker, args=(*args, todo[w::workers], threads_per_worker(workers)))
                     for w in range(workers)]
            for p in procs:
                p.start()
            while any(p.is_alive() for p in procs):
                time.sleep(0.5)
                report()
            bad = [p.exitcode for p in procs if p.exitcode != 0]
            if bad:
                raise RuntimeError(f"collect worker failed with exit code {bad[0]}")
            report()
    meta = merge_parts(parts, cfg.num_traj, out_dir, _header(cfg))
    for i in range(cfg.num_traj):
        part_path(parts, i).unlink()
    cfg_file.unlink()
    if not any(parts.iterdir()):
        parts.rmdir()
    return meta


def _count_failures(paths: list[Path]) -> int:
    import h5py

    total = 0
    for p in paths:
        try:
            with h5py.File(p, "r") as f:
                total += int(f.attrs.get("failures", 0))
        except OSError:
            pass
    return total
