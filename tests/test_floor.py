"""The proprioception-only floor (`floor.py`): trained in seconds on the demos' labels, evaluated
as a built-in method's cells."""

import json

import numpy as np
import torch

from rcp_maniskill.config.eval import EvalConfig
from rcp_maniskill.data.dataset import data_fingerprint, load_demos, read_state_actions
from rcp_maniskill.evaluate import grid_cells, run_grid
from rcp_maniskill.floor import FLOOR, FloorConfig, FloorPolicy, train_floor


def test_the_labels_are_the_image_policies_split_and_fingerprint(ur5_smoke_demos):
    (p_tr, a_tr), (p_va, a_va), fingerprint = read_state_actions(ur5_smoke_demos, 0.34, 0)
    data = load_demos(ur5_smoke_demos)
    assert fingerprint == data_fingerprint(data)
    assert len(p_tr) + len(p_va) == len(data) and len(p_va) > 0
    assert torch.equal(torch.sort(torch.cat([a_tr, a_va]).flatten()).values, torch.sort(data.action.flatten()).values)


def test_the_floor_learns_and_runs_a_cell(ur5_smoke_demos, tmp_path):
    weights = tmp_path / "weights" / "proprio__seed0.pt"
    metrics = train_floor(ur5_smoke_demos, weights, FloorConfig(epochs=60, batch_size=32, val_fraction=0.34),
                          log=lambda s: None)
    assert metrics["train_l1"] < 0.6 * metrics["initial_train_l1"]
    policy = FloorPolicy(weights, "ur5")
    obs = dict(extra=dict(proprio=torch.zeros(1, policy.train_config["proprio_dim"])))
    assert policy(obs).shape == (6,) and np.isfinite(policy(obs)).all()
    cells = grid_cells("ur5", [(FLOOR, 0)], "none", "none", [0.0], scenes=1)
    cfg = EvalConfig.from_profile("smoke", episodes=1)
    grid = run_grid(cells, {(FLOOR, 0): weights}, cfg, tmp_path / "out")
    rec = json.loads(cells[0].path(tmp_path / "out").read_text())
    assert grid.ran == 1 and rec["method"] == FLOOR and rec["floor"] and rec["scenes"] == 1
    assert rec["checkpoint_sha256"] == policy.checkpoint_sha and len(rec["episodes"]) == 1
