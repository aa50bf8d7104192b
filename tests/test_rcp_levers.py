"""The levers against the paper's losses' shortcuts: a GroupNorm encoder, randomised paste
backgrounds, the IPA in fp32 under bf16 autocast (each a `ModelConfig` field, off by default)."""

import pytest
import torch
import torch.nn as nn

from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.data.augment import PasteConfig, contrastive_batch
from rcp_maniskill.data.backgrounds import BackgroundRandomizer, procedural_textures
from rcp_maniskill.models.agents import RcPAgent
from rcp_maniskill.models.backbone import resnet18_trunk
from rcp_maniskill.models.processors import build_processor
from rcp_maniskill.models.rcp import ipa_scores
from test_processors import synthetic_demos


def _norms(module: nn.Module) -> set[type]:
    return {type(m) for m in module.modules() if isinstance(m, (nn.BatchNorm2d, nn.GroupNorm))}


def test_a_group_norm_trunk_normalises_each_image_by_its_own_statistics():
    torch.manual_seed(0)
    x = torch.randn(4, 3, 32, 32)
    batch_trunk = resnet18_trunk(16, "layer3", 16).train()
    group_trunk = resnet18_trunk(16, "layer3", 16, norm="group").train()
    assert _norms(batch_trunk) == {nn.BatchNorm2d} and _norms(group_trunk) == {nn.GroupNorm}
    with torch.no_grad():  # in training mode: BatchNorm reads the batch, GroupNorm only the image
        assert torch.allclose(group_trunk(x)[:1], group_trunk(x[:1]), atol=1e-5)
        assert not torch.allclose(batch_trunk(x)[:1], batch_trunk(x[:1]), atol=1e-3)
    with pytest.raises(ValueError, match="norm='layer'"):
        resnet18_trunk(16, "layer3", 16, norm="layer")


def test_only_the_rcp_encoder_and_its_momentum_copy_take_group_norm():
    agent = RcPAgent(ModelConfig(width=16, rcp_norm="group", queue_size=8))
    assert _norms(agent.rcp_trunk) == _norms(agent.momentum_trunk) == {nn.GroupNorm}
    assert _norms(agent.policy_trunk) == {nn.BatchNorm2d}  # the policy branch is not contrastive
    assert _norms(RcPAgent(ModelConfig(width=16, queue_size=8)).rcp_trunk) == {nn.BatchNorm2d}  # the default


def test_randomized_backgrounds_are_fresh_per_image_and_repeat_with_the_seed():
    bgs = torch.rand(2, 3, 24, 24)
    make = BackgroundRandomizer()
    a = make(bgs, 16, torch.Generator().manual_seed(1))
    assert a.shape == (16, 3, 24, 24) and a.min() >= 0 and a.max() <= 1
    assert torch.equal(a, make(bgs, 16, torch.Generator().manual_seed(1)))
    # no two images alike, and none a collection background as it is
    flat = a.flatten(1)
    assert torch.cdist(flat, flat).add(torch.eye(16) * 1e9).min() > 1.0
    assert torch.cdist(flat, bgs.flatten(1)).min() > 1.0
    tex = procedural_textures(3, 24, 24, torch.Generator().manual_seed(2))
    assert tex.shape == (3, 3, 24, 24) and tex.std() > 0.05


def test_own_backgrounds_put_each_pair_on_its_two_backgrounds():
    data = synthetic_demos(n=4, size=32)
    x = data.rgb.permute(0, 3, 1, 2).float() / 255
    colours = torch.linspace(0.05, 0.95, 8)
    bgs = colours[:, None, None, None].expand(8, 3, 32, 32).clone()  # background j: grey level j
    pair = contrastive_batch(x, data.mask, bgs, x, data.mask, PasteConfig(), torch.Generator().manual_seed(0),
                             own_backgrounds=True)
    for i in range(4):
        seen = set()
        for side in ("anchor", "positive"):
            robot = pair[f"{side}_full_mask"][i] | pair[f"{side}_mask"][i]
            other = pair["distractor_mask" if side == "anchor" else "positive_distractor"][i]
            rest = pair[side][i][0][~robot & ~other]
            level = int(torch.argmin((colours - rest.median()).abs()))
            assert torch.allclose(rest, colours[level].expand_as(rest)), (i, side)
            seen.add(level)
        assert seen == {2 * i, 2 * i + 1}
    with pytest.raises(ValueError, match="7 backgrounds for 4 frames"):
        contrastive_batch(x, data.mask, bgs[:7], x, data.mask, PasteConfig(), torch.Generator(), own_backgrounds=True)


def test_randomized_backgrounds_change_the_pair_and_not_the_policy_frame():
    data, idx = synthetic_demos(), torch.tensor([5, 0, 9, 3])
    plain = build_processor(ModelConfig(), 32, 0.07, 0).train_batch(data, idx, 1, torch.Generator().manual_seed(7))
    fresh = build_processor(ModelConfig(paste_backgrounds="randomized"), 32, 0.07, 0).train_batch(
        data, idx, 1, torch.Generator().manual_seed(7))
    assert torch.equal(plain["x"], fresh["x"])
    assert not torch.allclose(plain["x_anchor"], fresh["x_anchor"])


def test_ipa_fp32_keeps_the_scores_in_fp32_under_bf16_autocast():
    torch.manual_seed(0)
    q, k = torch.randn(3, 16), torch.randn(3, 64, 16) * 4
    exact = ipa_scores(q, k)
    for flag, dtype in ((False, torch.bfloat16), (True, torch.float32)):
        agent = RcPAgent(ModelConfig(width=16, queue_size=8, dim=16, ipa_fp32=flag))
        with torch.autocast("cpu", dtype=torch.bfloat16):
            s = agent.scores(q, k)
            cross = agent.cross_contexts(q, k, torch.randn(3, 64, 16))
        assert s.dtype == dtype and cross.shape == (3, 3, 16)
        err = float((s.float() - exact).abs().max())
        assert (err < 1e-6) if flag else (err > 1e-4)  # bf16 rounds the logits


def test_the_label_names_every_lever_and_the_encoder_stage_trains_with_them():
    cfg = TrainConfig(method="rcp", rcp_norm="group", paste_backgrounds="randomized", ipa_fp32=True)
    assert cfg.label == "RcP + GroupNorm encoder + randomized backgrounds + fp32 IPA"
    assert "GroupNorm" not in TrainConfig(method="rcp").label
    mcfg = ModelConfig(width=16, queue_size=16, rcp_norm="group", paste_backgrounds="randomized", ipa_fp32=True,
                       stage="encoder", cross_negatives=True)
    data = synthetic_demos()
    torch.manual_seed(0)
    agent = RcPAgent(mcfg)
    agent.p_norm.set_range(data.proprio)
    proc = build_processor(mcfg, 32, 0.07, 0)
    opt = torch.optim.AdamW([p for p in agent.parameters() if p.requires_grad], lr=1e-3)
    batch = proc.train_batch(data, torch.arange(8), 1, torch.Generator().manual_seed(0))
    losses = []
    for _ in range(12):  # one batch, again and again: the contrastive losses must fall
        out = agent.losses(dict(batch, p=batch["p"]))
        opt.zero_grad()
        out["total"].backward()
        opt.step()
        agent.after_step()
        losses.append(float(out["total"].detach()))
    assert losses[-1] < 0.8 * losses[0], losses


def _ab_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "paper_rcp_ab.py"
    spec = importlib.util.spec_from_file_location("paper_rcp_ab", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_ab_arm_trains_the_paper_losses_alone_and_the_table_reads_its_runs(tmp_path):
    ab = _ab_script()
    configs = {arm: ab.arm_config(arm, steps=50, evals=3, seed=0) for arm in ab.ARMS}
    for arm, cfg in configs.items():
        assert cfg.method == "rcp" and cfg.rcp_stage == "encoder" and cfg.ipa_mask_weight == 0.0, arm
        assert cfg.warmup_epochs == 0 and cfg.max_steps_per_epoch == 50 and cfg.encoder_epochs == 3, arm
    # the arms differ only in their levers, each a distinct set
    levers = [tuple(sorted(ab.ARMS[a].items())) for a in ab.ARMS]
    assert len(set(levers)) == len(levers)
    assert {c.lr for c in configs.values()} == {configs["paper"].lr}
    (tmp_path / "paper").mkdir()
    rows = [dict(ipa_acc_arm=0.25, ipa_acc=0.5, ipa_acc_tool=0.125, ipa_acc_self_distractor=0.375)]
    (tmp_path / "paper" / "metrics.jsonl").write_text("\n".join(__import__("json").dumps(r) for r in rows) + "\n")
    text = ab.table(tmp_path, ["paper", "all"], steps=50, evals=2, seed=0)
    assert "| paper | cross_negatives=False | 25.0 % | – | 50.0 / 12.5 / 37.5 % |" in text
    assert "| all |" in text and text.count("\n| ") == 3  # header + two arms
    # a later job without the run folders reads the finished arms' record
    record = tmp_path / "record"
    record.mkdir()
    (record / "all.jsonl").write_text(__import__("json").dumps(dict(rows[0], ipa_acc_arm=0.75, seconds=90.0)) + "\n")
    text = ab.table(tmp_path / "elsewhere", ["paper", "all"], steps=50, evals=2, seed=0, record=record)
    assert "| all | " in text and "75.0 % | – |" in text and "| paper | cross_negatives=False | – | – |" in text
    assert ab.arm_minutes(ab.arm_rows(tmp_path / "elsewhere", "all", record)) == 1.5
