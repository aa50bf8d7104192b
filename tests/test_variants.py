"""Variants: a named recipe of a method is a row of its own, from its config to its cells and tables."""

import json

import pytest
import torch

from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.config.variants import VARIANTS, check_variant, method_of
from rcp_maniskill.protocol import currency, stages
from rcp_maniskill.protocol.stages import Protocol, Stage, plan
from rcp_maniskill.report_cells import method_order, short_name


def test_a_variant_is_its_methods_recipe_with_its_changes():
    mask = TrainConfig.from_profile("cpu", variant="rcp_mask")
    rcp = TrainConfig.from_profile("cpu", method="rcp")
    assert (mask.method, mask.variant, mask.row) == ("rcp", "rcp_mask", "rcp_mask")
    assert (mask.ipa_mask_weight, mask.ipa_target) == (1.0, "tool")
    # everything it does not change is the method's recipe in the profile (the same budget)
    same = {k: v for k, v in rcp.to_dict().items() if k not in ("variant", *VARIANTS["rcp_mask"].changes)}
    assert same == {k: v for k, v in mask.to_dict().items() if k in same}
    assert "mask-supervised IPA (tool)" in mask.label
    # a method is the variant of itself: its configs record no variant (the shipped weights stay current)
    assert TrainConfig.from_profile("cpu", variant="ssm") == TrainConfig.from_profile("cpu", method="ssm")
    assert TrainConfig.from_profile("cpu", method="ssm").row == "ssm"
    # a flag given beats the variant's change
    assert TrainConfig.from_profile("smoke", variant="rcp_mask", ipa_mask_weight=0.5).ipa_mask_weight == 0.5
    with pytest.raises(ValueError, match="--variant rcp_mask is a variant of --method rcp, not of ssm"):
        TrainConfig.from_profile("cpu", variant="rcp_mask", method="ssm")
    with pytest.raises(ValueError, match="--variant 'nope' is not one of rcp, rcp_mask"):
        TrainConfig.from_profile("cpu", variant="nope")
    with pytest.raises(ValueError, match="--variant rcp_mask is a variant of --method rcp"):
        TrainConfig(method="ssm", variant="rcp_mask")
    assert method_of("rcp_mask") == "rcp" and method_of("my-policy") == "my-policy"
    assert all(check_variant(v).method in ("rcp", "ssm", "r3m") for v in VARIANTS)


def test_the_plan_trains_every_row_the_gated_ones_first():
    rows, gated = ("ssm", "rcp", "rcp_mask", "r3m"), ("ssm",)
    names = [s.name for s in plan([0], encoder_stage=True, rows=rows, gated=gated)]
    assert names[:4] == ["collect", "train ssm seed0", "eval none ssm seed0", "gate seed0"]
    assert names[4:10] == ["train rcp encoder seed0", "train rcp policy seed0", "eval none rcp seed0",
                           "train rcp_mask encoder seed0", "train rcp_mask policy seed0", "eval none rcp_mask seed0"]
    assert names.index("train r3m seed0") < names.index("grid seed0")
    # a variant's stage is planned from its method's measured runs (the same cost)
    assert Stage("train", "rcp_mask", 0, "encoder").key == "train rcp encoder"
    # only the rows named in `encoder_stage` train RcP's encoder apart
    one = [s.name for s in plan([0], encoder_stage=frozenset({"rcp_mask"}), rows=rows, gated=gated)]
    assert "train rcp seed0" in one and "train rcp_mask encoder seed0" in one


def test_report_rows_name_a_variant_by_its_title():
    cells = [dict(method=m, seed=0, distractor="none", loc="none", shift=0.0, label=TrainConfig.from_profile(
        "cpu", variant=m).label) for m in ("ssm", "rcp_mask", "rcp")]
    assert method_order(c["method"] for c in cells) == ["rcp", "rcp_mask", "ssm"]
    assert [short_name(cells, m) for m in ("rcp", "rcp_mask", "ssm")] == ["RcP", "RcP + mask", "SSM"]


@pytest.mark.slow
def test_a_variant_row_trains_ships_and_evaluates_under_its_own_name(ur5_smoke_demos, tmp_path, monkeypatch):
    """The protocol's stages of an RcP variant (the smoke profile: encoder, policy, a warm restart)
    ship `weights/rcp_mask__seed0.pt` (its encoder in `encoders/rcp_mask__seed0.pt`), current for
    the variant's recipe, and its no-distractor cell is a row of its own."""
    from rcp_maniskill.checkpoints import CheckpointError, load_checkpoint, read_checkpoint, state_digest
    from rcp_maniskill.protocol.runner import run_stage

    monkeypatch.setattr(stages, "profile_rows", lambda profile: ("ssm", "rcp_mask"))
    monkeypatch.setattr(stages, "profile_gated", lambda profile: ("ssm",))
    monkeypatch.setattr(currency, "profile_gated", lambda profile: ("ssm",))
    proto = Protocol("ur5", [0], "smoke", demos=ur5_smoke_demos.parent, runs=tmp_path / "runs",
                     results=tmp_path / "results", log=lambda s: None)
    trains = [s for s in proto.stages() if s.kind == "train" and s.method == "rcp_mask"]
    assert [s.name for s in trains] == ["train rcp_mask encoder seed0", "train rcp_mask policy seed0",
                                        "train rcp_mask restart1 seed0"]
    for s in trains:
        run_stage(s, proto)
        assert currency.stage_weights_current(s, proto), s.name
    weights = tmp_path / "results" / "ur5" / "weights"
    assert (weights / "encoders" / "rcp_mask__seed0.pt").exists() and not (weights / "encoders" / "rcp__seed0.pt").exists()
    shipped = load_checkpoint(weights / "rcp_mask__seed0.pt", task="ur5", method="rcp", row="rcp_mask")
    assert shipped["train_config"]["variant"] == "rcp_mask" and shipped["train_config"]["ipa_mask_weight"] == 1.0
    with pytest.raises(CheckpointError, match="is a checkpoint of 'rcp_mask', not 'rcp'"):
        load_checkpoint(weights / "rcp_mask__seed0.pt", row="rcp")
    assert (tmp_path / "runs" / "ur5" / "rcp_mask" / "seed0" / "encoder").is_dir()
    # the file of one row never counts for another; a file from before files recorded variants counts
    # for the row whose recipe it was trained with (a recipe renamed into a variant keeps its weights)
    monkeypatch.setattr(stages, "profile_rows", lambda profile: ("ssm", "rcp", "rcp_mask"))
    assert not currency.weights_current(weights / "rcp_mask__seed0.pt", proto, row="rcp")
    legacy = read_checkpoint(weights / "encoders" / "rcp_mask__seed0.pt")
    legacy["train_config"].pop("variant"), legacy.pop("digest")
    torch.save(dict(legacy, digest=state_digest(legacy)), tmp_path / "legacy.pt")
    assert currency.weights_current(tmp_path / "legacy.pt", proto, "encoder", row="rcp_mask")
    assert not currency.weights_current(tmp_path / "legacy.pt", proto, "encoder", row="rcp")  # (no mask in rcp's)
    monkeypatch.setattr(stages, "profile_rows", lambda profile: ("ssm", "rcp_mask"))

    run_stage(Stage("eval_none", "rcp_mask", 0), proto)
    cell = json.loads((tmp_path / "results" / "ur5" / "cells" / "rcp_mask__seed0__none__none__shift+0.00.json").read_text())
    assert cell["method"] == "rcp_mask" and "mask-supervised IPA (tool)" in cell["label"]
    assert currency.progress(Stage("eval_none", "rcp_mask", 0), proto, proto.stages())[:2] == (1, 1)
    # a profile that changes the variant's recipe makes its weights stale (retrained, not reused)
    monkeypatch.setitem(VARIANTS["rcp_mask"].__dict__, "changes", dict(ipa_mask_weight=0.5, ipa_target="tool"))
    stages.row_config.cache_clear()
    assert not currency.weights_current(weights / "rcp_mask__seed0.pt", proto)
    stages.row_config.cache_clear()


def test_every_rcp_row_gets_its_attention_line():
    from rcp_maniskill.report_cells import grid
    from rcp_maniskill.report_sight import attention_row, hid_lines

    def cell(m, self_share):
        saw = dict(attention=dict(self=self_share, distractor=0.0, elsewhere=1 - self_share), tool_visible_steps=1.0,
                   targets_visible_steps=1.0) if self_share is not None else dict(tool_visible_steps=1.0,
                                                                                  targets_visible_steps=1.0)
        return dict(method=m, seed=0, distractor="self", loc="side", shift=0.0, success_rate=0.5, saw=saw)

    per = grid([cell("rcp", 0.5), cell("rcp_mask", 0.75), cell("ssm", None)])
    assert "*RcP + mask attention on self* | – | – | *75 %* | – | *75 %* |" in attention_row(per, "self", "rcp_mask", "RcP + mask")
    assert attention_row(per, "self", "ssm", "SSM") is None  # (SSM pools no IPA cell)
    names = {"rcp": "RcP", "rcp_mask": "RcP + mask", "ssm": "SSM"}
    line = next(l for l in hid_lines(per, ["rcp", "rcp_mask", "ssm"], names) if l.startswith("| Self | Side"))
    assert "RcP 50 / 0 / 50 %; RcP + mask 75 / 0 / 25 %" in line
    one = next(l for l in hid_lines(grid([cell("rcp", 0.5), cell("ssm", None)]), ["rcp", "ssm"], names)
               if l.startswith("| Self | Side"))
    assert "| 50 / 0 / 50 % |" in one  # (one RcP row: as the tables have always written it)
