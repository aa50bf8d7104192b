"""The protocol's `floor` stage: the proprioception-only MLP of a run seed (`floor.py`).

Trained in seconds on the protocol's demos (the split a run of that seed trains on), shipped as
`results/<task>/weights/proprio__seed<k>.pt`, then evaluated on the reported scenes: the
no-distractor cell and the shift sweep (10 cells). Its weights are current when they were trained
with today's `FloorConfig` on the same demos as the seed's shipped SSM weights (their
`data_fingerprint`); its cells when they ran those weights.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rcp_maniskill.config.choices import REPORTED_SCENES


def floor_weights(proto, seed: int) -> Path:
    from rcp_maniskill.floor import FLOOR
    from rcp_maniskill.layout import shipped_path

    return shipped_path(proto.results, proto.task, FLOOR, seed)


def floor_cells(proto, seed: int) -> list:
    """The no-distractor cell and the shift sweep of the seed's floor, on the reported scenes."""
    from rcp_maniskill.evaluate import SHIFT_SWEEP, grid_cells
    from rcp_maniskill.floor import FLOOR

    return grid_cells(proto.task, [(FLOOR, seed)], "none", "none", SHIFT_SWEEP, REPORTED_SCENES)


def floor_current(proto, seed: int) -> bool:
    """The seed's floor weights exist, of today's `FloorConfig`, on the demos its SSM learnt from."""
    from rcp_maniskill.checkpoints import read_checkpoint
    from rcp_maniskill.floor import FLOOR, FloorConfig

    path = floor_weights(proto, seed)
    if not path.exists():
        return False
    ckpt = read_checkpoint(path)
    got = {k: v for k, v in ckpt["train_config"].items() if k != "proprio_dim"}
    if got != dict(dataclasses.asdict(FloorConfig(task=proto.task, seed=seed)), method=FLOOR):
        return False
    ssm = proto.weights("ssm", seed)
    return not ssm.exists() or read_checkpoint(ssm).get("data_fingerprint") == ckpt.get("data_fingerprint")


def floor_progress(stage, proto) -> tuple[int, int, str]:
    """(done, total, unit): the weights (1) and each current cell."""
    from rcp_maniskill.cell_files import ran_with, recorded_sha
    from rcp_maniskill.checkpoints import file_sha

    cells = floor_cells(proto, stage.seed)
    if not floor_current(proto, stage.seed):
        return 0, 1 + len(cells), "weights + cells"
    sha = file_sha(floor_weights(proto, stage.seed))
    return 1 + sum(ran_with(recorded_sha(c.path(proto.results)), sha) for c in cells), 1 + len(cells), "weights + cells"


def run_floor_stage(stage, proto, cfg, deadline=None):
    """Train the floor where its weights are not current (the demos must be there), then run its
    cells left; returns (facts, cells left)."""
    from rcp_maniskill.evaluate import run_grid
    from rcp_maniskill.floor import FLOOR, FloorConfig, train_floor

    facts = {}
    if not floor_current(proto, stage.seed):
        metrics = train_floor(proto.demo_dir, floor_weights(proto, stage.seed),
                              FloorConfig(task=proto.task, seed=stage.seed), log=proto.log)
        facts.update(val_l1=metrics["val_l1"], train_seconds=metrics["seconds"])
    cells = floor_cells(proto, stage.seed)
    grid = run_grid(cells, {(FLOOR, stage.seed): floor_weights(proto, stage.seed)}, cfg, proto.results,
                    workers=proto.workers, deadline=deadline)
    facts.update(cells=grid.ran, episodes=cfg.episodes, workers=proto.workers)
    return facts, len(cells) - len(grid.records)
