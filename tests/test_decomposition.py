"""`decomposition`: the pixel and cell helpers on synthetic tensors (fast), the cell files and the
figure (fast), and the real/twin pair under every condition on the UR5 (slow)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rcp_maniskill.decomposition import (
    CONDITIONS,
    cell_bins,
    cell_path,
    cell_window,
    cells_to_pixels,
    condition_tag,
    ids_mask,
    is_current,
    load_decomposition,
    occlusion_mask,
    plot_decomposition,
    replace_pixels,
    window_pixels,
)
from rcp_maniskill.metrics import cell_coverage

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "results" / "ur5" / "weights" / "rcp__seed0.pt"


# ---- fast: helpers on synthetic tensors --------------------------------------------------------- #
@pytest.mark.parametrize("size,n", [(128, 8), (100, 8), (64, 4), (30, 7)])
def test_cell_bins_are_cell_coverage_bins(size, n):
    """A cell's pixels (`cells_to_pixels`) are exactly what `cell_coverage` averages over for it."""
    bins = cell_bins(n, size)
    assert bins.any(1).all() and bins.any(0).all()  # every cell has pixels, every pixel a cell
    for i in range(n):
        cells = torch.zeros(n, n, dtype=torch.bool)
        cells[i, n - 1 - i] = True
        px = cells_to_pixels(cells, size)
        cover = cell_coverage(px[None], n, n)[0]
        assert cover[i, n - 1 - i] == 1.0  # the whole cell, and nothing outside its bins
        assert int(px.sum()) == int(bins[i].sum()) * int(bins[n - 1 - i].sum())


def test_cell_window_is_chebyshev():
    assert int(cell_window((3, 3), 1, 8, 8).sum()) == 9
    assert int(cell_window((0, 0), 1, 8, 8).sum()) == 4  # clipped at the corner
    assert int(cell_window((0, 5), 2, 8, 8).sum()) == 3 * 5
    w = cell_window((2, 6), 0, 8, 8)
    assert int(w.sum()) == 1 and bool(w[2, 6])
    rr, cc = torch.meshgrid(torch.arange(8), torch.arange(8), indexing="ij")
    assert torch.equal(cell_window((4, 1), 2, 8, 8), torch.maximum((rr - 4).abs(), (cc - 1).abs()) <= 2)


def test_window_pixels_cover_exactly_the_window_cells():
    px = window_pixels((1, 6), 1, 8, 8, 128)
    assert px.shape == (128, 128) and int(px.sum()) == (3 * 16) * (3 * 16)
    assert bool(px[0, 127]) and bool(px[47, 80]) and not bool(px[48, 80]) and not bool(px[10, 79])
    cover = cell_coverage(px[None], 8, 8)[0]
    assert torch.equal(cover == 1.0, cell_window((1, 6), 1, 8, 8))
    assert torch.equal(cover > 0, cell_window((1, 6), 1, 8, 8))


def test_replace_and_occlusion_masks_on_synthetic_frames():
    gen = torch.Generator().manual_seed(0)
    real = torch.randint(0, 255, (1, 32, 32, 3), generator=gen, dtype=torch.uint8)
    twin = torch.randint(0, 255, (1, 32, 32, 3), generator=gen, dtype=torch.uint8)
    seg = torch.zeros(32, 32, dtype=torch.int32)
    seg[5:15, 5:15] = 7  # the distractor (real frame)
    seg_twin = torch.zeros(32, 32, dtype=torch.int32)
    seg_twin[10:20, 10:20] = 3  # a target (twin frame)
    seg_twin[0:8, 0:8] = 2  # the own robot
    dis = ids_mask(seg, torch.tensor([7, 8]))
    protected = ids_mask(seg_twin, [torch.tensor([2]), torch.tensor([3, 4])])
    assert int(dis.sum()) == 100 and int(protected.sum()) == 164
    m = occlusion_mask(dis, protected)
    expected = torch.zeros(32, 32, dtype=torch.bool)
    expected[10:15, 10:15] = True
    expected[5:8, 5:8] = True
    assert torch.equal(m, expected)
    out = replace_pixels(real, twin, m)
    assert out.shape == real.shape and out.dtype == real.dtype
    assert torch.equal(out[0][m], twin[0][m]) and torch.equal(out[0][~m], real[0][~m])
    assert torch.equal(real, replace_pixels(real, twin, torch.zeros(32, 32, dtype=torch.bool)))
    assert ids_mask(seg, []).sum() == 0


def _record(condition: str, loc: str, successes: list[bool], sha: str = "abc") -> dict:
    return dict(task="ur5", method="rcp", distractor="self", loc=loc, condition=condition, k=1,
                success_rate=float(np.mean(successes)), episodes=[dict(success=s) for s in successes],
                checkpoint="results/ur5/weights/rcp__seed0.pt", checkpoint_sha256=sha, episodes_requested=len(successes),
                eval_seed=1, max_steps=60, placement=dict(x=0.0, y=0.0, yaw=0.0))


def test_cell_files_resume_and_plot(tmp_path):
    """Cell paths, the current-or-stale test, loading and the grouped-bar figure."""
    assert condition_tag("receptive_field_clean", 2) == "receptive_field_clean_k2"
    assert condition_tag("real", 2) == "real"
    p = cell_path(tmp_path, "ur5", "clean", "self", "side")
    assert p == tmp_path / "ur5" / "decomposition" / "clean__self__side.json"
    want = dict(checkpoint_sha256="abc", k=1, episodes_requested=2, eval_seed=1, max_steps=60,
                placement=dict(x=0.0, y=0.0, yaw=0.0))
    assert not is_current(p, want)
    p.parent.mkdir(parents=True)
    p.write_text(json.dumps(_record("clean", "side", [True, False])))
    assert is_current(p, want) and p.exists()
    assert not is_current(p, {**want, "placement": dict(x=1.0, y=0.0, yaw=0.0)})  # a moved distractor: rerun
    assert not p.exists()
    p.write_text(json.dumps(_record("clean", "side", [True, False])))
    assert not is_current(p, {**want, "checkpoint_sha256": "other"})  # other weights: moved aside
    assert not p.exists() and len(list((tmp_path / "ur5" / "decomposition_stale").glob("*.json"))) == 2
    locs = ["back_left", "side", "front"]
    for c in CONDITIONS:
        for i, loc in enumerate(locs):
            path = cell_path(tmp_path, "ur5", c, "self", loc)
            path.write_text(json.dumps(_record(c, loc, [True] * i + [False] * 2)))
    records = load_decomposition(tmp_path, "ur5", "self", locs + ["occluding"], CONDITIONS)
    assert len(records) == len(CONDITIONS) * len(locs)
    png = plot_decomposition(records, tmp_path / "ur5" / "decomposition.png")
    assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError):
        plot_decomposition([], tmp_path / "x.png")


# ---- slow: the UR5 pair under every condition ----------------------------------------------------- #
@pytest.fixture(scope="module")
def ur5_pair():
    from rcp_maniskill.decomposition import as_policy, make_pair

    policy = as_policy(WEIGHTS, "ur5")
    pair = make_pair("ur5", "self", "occluding", policy.render_size)
    yield policy, pair
    pair.close()


def _cam(obs):
    return obs["sensor_data"]["base_camera"]


@pytest.mark.slow
def test_conditions_on_the_ur5_pair(ur5_pair):
    """One 3-step episode per condition: the twin stays in lock-step; `real` acts as `Policy`;
    `clean` differs from the real frame exactly where the distractor is; `occlusion_removed`
    leaves no distractor pixel over a target or the own robot; `receptive_field_clean` cleans the
    pooled cell's window and nothing else; the oracle acts as `Policy` where the cells agree."""
    from rcp_maniskill.config.eval import EvalConfig
    from rcp_maniskill.decomposition import LockstepError, argmax_cell, decompose_cell
    from rcp_maniskill.scene.visibility import target_ids

    policy, pair = ur5_pair
    real_u, twin_u = pair.real.unwrapped, pair.twin.unwrapped
    cfg = EvalConfig(max_steps=3, episodes=1)
    seen = {c: 0 for c in CONDITIONS}
    occluded = [0]

    def on_step(condition, obs, frame, action):
        seen[condition] += 1
        twin_obs = pair.twin_obs
        np.testing.assert_allclose(obs["extra"]["proprio"].numpy(), twin_obs["extra"]["proprio"].numpy(), atol=1e-4)
        rgb, rgb_twin, out = _cam(obs)["rgb"][0], _cam(twin_obs)["rgb"][0], _cam(frame)["rgb"][0]
        seg, seg_twin = _cam(obs)["segmentation"][0, ..., 0], _cam(twin_obs)["segmentation"][0, ..., 0]
        dis = ids_mask(seg, real_u.distractor_seg_ids)
        changed = (out != rgb).any(-1)
        assert not (changed & ~dis).any(), condition  # every condition edits distractor pixels only
        if condition == "real":
            np.testing.assert_array_equal(action, policy(obs))
            assert not changed.any()
        elif condition == "clean":
            assert dis.any() and torch.equal(out, rgb_twin)
            assert int(changed.sum()) >= 0.95 * int(dis.sum())  # (where the distractor matches the background)
        elif condition == "occlusion_removed":
            protected = ids_mask(seg_twin, [twin_u.robot_seg_ids, *target_ids(pair.twin)])
            edited_seg = torch.where(changed, seg_twin, seg)
            assert not (ids_mask(edited_seg, real_u.distractor_seg_ids) & protected).any()
            assert torch.equal(out[dis & protected], rgb_twin[dis & protected])
            assert torch.equal(out[~(dis & protected)], rgb[~(dis & protected)])
            occluded[0] += int((dis & protected).sum())
            np.testing.assert_array_equal(action, policy(frame))
        elif condition in ("receptive_field_clean", "attention_oracle"):
            x, p = policy.preprocess(obs)
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=policy.amp):
                mask = policy.agent.rcp_mask(x, p)
            cell, (h, w) = argmax_cell(mask), mask.shape[1:]
            if condition == "receptive_field_clean":
                window = window_pixels(cell, 1, h, w, seg.shape[-1])
                assert torch.equal(changed, (dis & window) & (rgb != rgb_twin).any(-1))
                left = cell_coverage((dis & ~changed & (rgb != rgb_twin).any(-1))[None], h, w)[0]
                assert not (left[cell_window(cell, 1, h, w)] > 0).any()
            else:
                x_twin, _ = policy.preprocess({**obs, "sensor_data": twin_obs["sensor_data"]})
                with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=policy.amp):
                    twin_cell = argmax_cell(policy.agent.rcp_mask(x_twin, p))
                if twin_cell == cell:  # the oracle's cell is the policy's own: so is its action
                    np.testing.assert_array_equal(action, policy(obs))

    records = {}
    for condition in CONDITIONS:
        records[condition] = decompose_cell(policy, "ur5", "self", "occluding", condition, 1, 1, cfg, pair=pair,
                                            on_step=on_step)
        pair.check()
    for condition, rec in records.items():
        assert rec["condition"] == condition and len(rec["episodes"]) == 1 and 0.0 <= rec["success_rate"] <= 1.0
        assert rec["checkpoint_sha256"] == policy.checkpoint_sha and rec["episodes"][0]["steps"] <= 3
        assert rec["episodes"][0]["seconds_per_step"] > 0
        assert seen[condition] == rec["episodes"][0]["steps"]
        assert rec["placement"] is not None and "saw" in rec["episodes"][0]  # (as `rcp eval`'s records)
        assert sum(v for key, v in rec["episodes"][0]["saw"].items() if key.startswith("attention_")) == seen[condition]
    assert occluded[0] > 0, "the occluding self-distractor covered nothing: occlusion_removed was not exercised"
    assert records["occlusion_removed"]["episodes"][0]["replaced_share_mean"] > 0
    # `real` is ordinary evaluation: the same episode record as `rollout` of the real env alone
    from rcp_maniskill.evaluate import rollout, scene_seed

    alone = rollout(pair.real, policy, scene_seed(1, 0), cfg)
    assert {key: records["real"]["episodes"][0][key] for key in alone} == alone
    # a twin reset to another scene is out of lock-step, and says so
    pair.real.reset(seed=1)
    pair.twin.reset(seed=2)
    with pytest.raises(LockstepError, match="lock-step"):
        pair.check()


def test_the_protocol_stage_counts_its_cells_and_takes_real_and_clean_from_the_grid(tmp_path):
    """`decompose`: 3 counterfactuals x 5 locations to run; a cell of these weights, episodes and
    placement counts as done (one of other weights does not); the grid's RcP cells give the
    `real` and `clean` bars."""
    from rcp_maniskill.cell_files import placement_of
    from rcp_maniskill.checkpoints import file_sha
    from rcp_maniskill.decomposition import DEFAULT_K, cell_path
    from rcp_maniskill.evaluate import Cell
    from rcp_maniskill.protocol.decompose import COUNTERFACTUALS, decompose_jobs, grid_references

    weights = tmp_path / "rcp__seed0.pt"
    weights.write_bytes(b"weights")
    jobs, total = decompose_jobs("ur5", weights, tmp_path, 50, 60)
    assert total == len(jobs) == 15 and {c for c, _ in jobs} == set(COUNTERFACTUALS)
    done = dict(checkpoint_sha256=file_sha(weights), episodes_requested=50, eval_seed=1, max_steps=60, k=DEFAULT_K,
                placement=placement_of("ur5", "self", "side"))
    path = cell_path(tmp_path, "ur5", "occlusion_removed", "self", "side")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(done))
    assert len(decompose_jobs("ur5", weights, tmp_path, 50, 60)[0]) == 14
    path.write_text(json.dumps(dict(done, checkpoint_sha256="0" * 16)))
    assert len(decompose_jobs("ur5", weights, tmp_path, 50, 60)[0]) == 15 and path.exists()  # read only
    for kind, loc in (("self", "front"), ("none", "none")):
        cell = Cell("ur5", "rcp", 0, kind, loc, 0.0, 1)
        cell.path(tmp_path).parent.mkdir(parents=True, exist_ok=True)
        cell.path(tmp_path).write_text(json.dumps(dict(task="ur5", method="rcp", distractor=kind, loc=loc,
                                                       checkpoint_sha256=file_sha(weights), episodes=[])))
    refs = grid_references("ur5", tmp_path, weights)
    assert {(r["condition"], r["loc"]) for r in refs} == {("real", "front")} | {("clean", l) for l in
                                                                               ("back_left", "back_right", "side",
                                                                                "front", "occluding")}
