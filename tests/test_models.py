"""Models: shapes, the RcP equations, argmax-only pooling, MoCo pieces, crop-and-paste."""

import copy
import dataclasses

import pytest
import torch

from rcp_maniskill.data.augment import PasteConfig, self_distractor_pair
from rcp_maniskill.metrics import ipa_arm_accuracy, ipa_localisation_accuracy, static_robot_cells
from rcp_maniskill.models.agents import build_agent, off_diagonal_negatives
from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.models.backbone import resnet18_trunk
from rcp_maniskill.models.moco import NegativeQueue, info_nce, momentum_update
from rcp_maniskill.models.pooling import GlobalAvgPool, SpatialSoftmax
from rcp_maniskill.models.rcp import (
    argmax_mask,
    context_vector,
    cross_context_vectors,
    frequency_encoding,
    ipa_scores,
)

P = 15


@pytest.mark.parametrize("os_, stop, size, hw, c", [(32, "layer4", 224, 7, 512), (16, "layer4", 112, 7, 512),
                                                     (16, "layer3", 128, 8, 256), (8, "layer3", 128, 16, 256),
                                                     (8, "layer4", 128, 16, 512)])
def test_trunk_shapes(os_, stop, size, hw, c):
    trunk = resnet18_trunk(os_, stop)
    assert trunk(torch.randn(2, 3, size, size)).shape == (2, c, hw, hw)


def test_dilated_trunk_keeps_the_weights_and_refuses_a_stride_above_native():
    """Stride 8 is the stride-16 network evaluated densely: same parameters, and every other cell
    of its map is the stride-16 map (so a stride-16 checkpoint is a valid start for stride 8)."""
    base, dense = resnet18_trunk(16, "layer3").eval(), resnet18_trunk(8, "layer3").eval()
    dense.load_state_dict(base.state_dict())
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(dense(x)[..., ::2, ::2], base(x), atol=1e-4, rtol=1e-4)
        base4, dense4 = resnet18_trunk(16, "layer4").eval(), resnet18_trunk(8, "layer4").eval()
        dense4.load_state_dict(base4.state_dict())  # layer3 dilated 2, layer4 4 (its first conv 2)
        torch.testing.assert_close(dense4(x)[..., ::2, ::2], base4(x), atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="output_stride=32 is not one of 8, 16"):
        resnet18_trunk(32, "layer3")


def test_frequency_encoding_shape_and_values():
    p = torch.tensor([[0.5, 0.25]])
    g = frequency_encoding(p, levels=3)
    assert g.shape == (1, 2 * 3 * 2)
    torch.testing.assert_close(g[0, :2], torch.sin(torch.pi * p[0]))  # l = 0, sin
    torch.testing.assert_close(g[0, 6:8], torch.cos(torch.pi * p[0]))  # l = 0, cos


def test_ipa_scores_softmax_context_and_one_hot_mask():
    q, k, v = torch.randn(3, 8), torch.randn(3, 12, 8), torch.randn(3, 12, 8)
    s = ipa_scores(q, k)
    assert s.shape == (3, 12)
    torch.testing.assert_close(s.sum(-1), torch.ones(3))
    h = context_vector(s, v)
    torch.testing.assert_close(h, (s[..., None] * v).sum(1))
    m = argmax_mask(s, 3, 4)
    assert m.shape == (3, 3, 4) and torch.equal(m.flatten(1).sum(-1), torch.ones(3))
    assert torch.equal(m.flatten(1).argmax(-1), s.argmax(-1))


def test_pooling_heads():
    f = torch.randn(2, 16, 5, 6)
    kp = SpatialSoftmax(16, num_kp=4)(f)
    assert kp.shape == (2, 8) and kp.abs().max() <= 1
    assert GlobalAvgPool()(f).shape == (2, 16)


@pytest.fixture(scope="module")
def small_cfgs():
    return {m: ModelConfig(method=m, proprio_dim=P, stop_at="layer3", output_stride=16, queue_size=16, dim=32)
            for m in ("rcp", "ssm", "r3m")}


@pytest.mark.parametrize("method", ["rcp", "ssm", "r3m"])
def test_agent_action_shape(small_cfgs, method):
    agent = build_agent(small_cfgs[method]).eval()
    assert agent.act(torch.randn(2, 3, 64, 64), torch.randn(2, P)).shape == (2, 6)


def test_rcp_policy_sees_only_the_argmax_cell(small_cfgs):
    agent = build_agent(small_cfgs["rcp"]).eval()
    x, p = torch.randn(2, 3, 64, 64), torch.randn(2, P)
    with torch.no_grad():
        mask = agent.rcp_mask(x, p)
        feats = agent.policy_features(x)
        a = agent.head(agent.pooled(mask, feats), p)
        noise = torch.randn_like(feats) * 10 * (1 - mask[:, None])  # perturb every other cell
        b = agent.head(agent.pooled(mask, feats + noise), p)
        c = agent.head(agent.pooled(mask, feats + 10 * mask[:, None]), p)  # perturb the chosen cell
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)


def test_rcp_gradients_flow_as_documented(small_cfgs):
    agent = build_agent(small_cfgs["rcp"])
    x, p, a = torch.randn(2, 3, 64, 64), torch.randn(2, P), torch.randn(2, 6)
    loss = torch.nn.functional.l1_loss(agent.act(x, p), a)
    loss.backward()
    assert agent.policy_trunk[0].weight.grad.abs().sum() > 0
    assert agent.rcp_trunk[0].weight.grad is None  # L_policy does not reach the RcP encoder
    agent.zero_grad()
    agent.queue.enqueue(torch.nn.functional.normalize(torch.randn(8, agent.cfg.dim), dim=1))
    l_moco, l_recon, _ = agent.contrastive_loss(x, x, p)
    (l_moco + l_recon).backward()
    assert agent.rcp_trunk[0].weight.grad.abs().sum() > 0 and agent.query.query[0].weight.grad is not None
    assert all(prm.grad is None for prm in agent.momentum_trunk.parameters())


def test_momentum_update_is_exact():
    online, copy_ = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = copy.deepcopy(copy_.state_dict())
    momentum_update(online, copy_, m=0.95)
    for k in ("weight", "bias"):
        torch.testing.assert_close(copy_.state_dict()[k], 0.95 * before[k] + 0.05 * online.state_dict()[k])


def test_queue_enqueue_dequeue_fifo():
    q = NegativeQueue(size=5, dim=2)
    assert q.negatives().shape == (0, 2)
    a = torch.arange(6.0).view(3, 2)
    q.enqueue(a)
    torch.testing.assert_close(q.negatives(), a)
    b = torch.arange(6.0, 12.0).view(3, 2)
    q.enqueue(b)  # 6 entries into 5 slots: the oldest one is overwritten
    assert int(q.ptr) == 1 and int(q.filled) == 5
    torch.testing.assert_close(q.z, torch.cat([b[2:], a[1:], b[:2]]))


def test_info_nce_matches_the_formula():
    z = torch.nn.functional.normalize(torch.randn(4, 8), dim=1)
    zp = torch.nn.functional.normalize(torch.randn(4, 8), dim=1)
    neg = torch.nn.functional.normalize(torch.randn(6, 8), dim=1)
    pos = (z * zp).sum(1) / 0.1
    den = torch.logsumexp(torch.cat([pos[:, None], z @ neg.t() / 0.1], 1), 1)
    torch.testing.assert_close(info_nce(z, zp, neg, 0.1), (den - pos).mean())


def test_info_nce_sample_negatives_join_each_samples_denominator():
    z, zp = (torch.nn.functional.normalize(torch.randn(4, 8), dim=1) for _ in range(2))
    neg = torch.nn.functional.normalize(torch.randn(6, 8), dim=1)
    own = torch.nn.functional.normalize(torch.randn(4, 3, 8), dim=2)
    pos = (z * zp).sum(1) / 0.1
    den = torch.logsumexp(torch.cat([pos[:, None], z @ neg.t() / 0.1, (own @ z[:, :, None])[..., 0] / 0.1], 1), 1)
    torch.testing.assert_close(info_nce(z, zp, neg, 0.1, own), (den - pos).mean())


def test_cross_context_vectors_diagonal_is_eq7_and_negatives_are_off_diagonal():
    b, n, d = 3, 5, 4
    q, k, v = torch.randn(b, d), torch.randn(b, n, d), torch.randn(b, n, d)
    h = cross_context_vectors(q, k, v)
    for a in range(b):
        for j in range(b):
            torch.testing.assert_close(h[a, j], context_vector(ipa_scores(q[a:a + 1], k[j:j + 1]), v[j:j + 1])[0])
    neg = off_diagonal_negatives(h)
    assert neg.shape == (b, 2 * (b - 1), d)
    torch.testing.assert_close(neg[0], torch.stack([h[0, 1], h[0, 2], h[1, 0], h[2, 0]]))


def test_cross_negatives_penalise_a_z_that_ignores_the_image():
    """The shortcut found in the cpu run: z a function of p alone solves the paper's InfoNCE
    (negatives of other queries) but not the cross negatives (the same query on other images)."""
    b, d = 8, 16
    code = torch.nn.functional.normalize(torch.randn(b, d), dim=1)  # z = f(p), whatever the image
    zc = code[:, None, :].expand(b, b, d)  # query a gives the same z on every image
    queue = torch.nn.functional.normalize(torch.randn(64, d), dim=1)
    paper = info_nce(code, code, queue, 0.1)
    cross = info_nce(code, code, queue, 0.1, off_diagonal_negatives(zc))
    assert paper < 0.1 and cross > 1.0  # ~log(1 + (b - 1)) or more


def test_rcp_cross_negatives_option_changes_only_the_contrastive_loss(small_cfgs):
    x, xp, p = torch.randn(4, 3, 64, 64), torch.randn(4, 3, 64, 64), torch.randn(4, P)
    plain = build_agent(small_cfgs["rcp"])
    cross = build_agent(dataclasses.replace(small_cfgs["rcp"], cross_negatives=True))
    cross.load_state_dict(plain.state_dict())
    l_plain, r_plain, _ = plain.contrastive_loss(x, xp, p, enqueue=False)
    l_cross, r_cross, _ = cross.contrastive_loss(x, xp, p, enqueue=False)
    torch.testing.assert_close(r_plain, r_cross)
    assert l_cross > l_plain  # more negatives in the denominator
    l_cross.backward()
    assert cross.rcp_trunk[0].weight.grad.abs().sum() > 0


def test_the_robots_tool_pixels_follow_it_into_the_pasted_pair():
    """`tool`: the tool-supervised IPA's target moves, scales and hides with the pasted robot, and
    asking for it changes no image (it draws nothing from the generator)."""
    img = torch.full((3, 48, 48), 0.5)
    mask = torch.zeros(48, 48, dtype=torch.bool)
    mask[8:36, 6:22] = True
    tool = torch.zeros_like(mask)
    tool[28:36, 14:22] = True  # the robot's lower right corner
    img[:, tool] = torch.tensor([1.0, 0.0, 0.0])[:, None]  # painted red, to find it again
    other = torch.zeros_like(mask)
    other[5:45, 10:30] = True
    bg, other_img = torch.zeros(3, 48, 48), torch.full((3, 48, 48), 0.25)
    seen = 0
    for seed in range(10):
        with_tool = self_distractor_pair(img, mask, bg, bg, other_img, other, PasteConfig(),
                                         torch.Generator().manual_seed(seed), tool)
        plain = self_distractor_pair(img, mask, bg, bg, other_img, other, PasteConfig(),
                                     torch.Generator().manual_seed(seed))
        assert torch.equal(with_tool["anchor"], plain["anchor"]) and torch.equal(with_tool["positive"], plain["positive"])
        for role in ("anchor", "positive"):
            got, im = with_tool[f"{role}_tool"], with_tool[role]
            assert not (got & ~with_tool[f"{role}_mask"]).any()  # on the visible robot only
            red = (im[0] > 0.9) & (im[1] < 0.1) & (im[2] < 0.1)
            assert (got & red).sum() >= 0.8 * got.sum() and (got & red).sum() >= 0.8 * red.sum()  # hidden: both empty
            seen += int(got.sum() > 0)
    assert seen >= 15


def test_crop_paste_keeps_most_of_the_robot_visible():
    gen = torch.Generator().manual_seed(0)
    img = torch.rand(3, 48, 48)
    mask = torch.zeros(48, 48, dtype=torch.bool)
    mask[10:40, 5:20] = True
    other = torch.zeros(48, 48, dtype=torch.bool)
    other[5:45, 10:30] = True
    bg = torch.zeros(3, 48, 48)
    pasted_any = 0
    for _ in range(30):
        pair = self_distractor_pair(img, mask, bg, bg, torch.rand(3, 48, 48), other, PasteConfig(), gen)
        for role, d_key in (("anchor", "distractor_mask"), ("positive", "positive_distractor")):
            own, full = pair[f"{role}_mask"], pair[f"{role}_full_mask"]
            assert not (own & ~full).any()
            if pair[d_key].any():
                pasted_any += 1
                # > 50% of the pasted robot is still visible, and the masks do not overlap
                assert own.sum() > 0.5 * full.sum()
                assert not (own & pair[d_key]).any()
            else:
                assert torch.equal(own, full)
    assert pasted_any >= 20


def test_ipa_accuracy_on_a_constructed_case():
    """Keys match the query only on the robot's cells: accuracy 1.0 (and 0.0 on the complement)."""
    h = w = 4
    robot = torch.zeros(2, 32, 32, dtype=torch.bool)
    robot[0, :16, :16] = True  # top-left quadrant = cells (0..1, 0..1)
    robot[1, 16:, 8:24] = True
    q = torch.randn(2, 8)
    cell_robot = torch.nn.functional.adaptive_avg_pool2d(robot[:, None].float(), (h, w))[:, 0].flatten(1) > 0.5
    k = torch.where(cell_robot[..., None], q[:, None, :] * 3, -q[:, None, :])
    scores = ipa_scores(q, k).view(2, h, w)
    assert ipa_localisation_accuracy(scores, robot) == 1.0
    assert ipa_localisation_accuracy(scores, ~robot) == 0.0


def test_ipa_on_the_fixed_base_scores_on_localisation_but_not_on_the_arm_metric():
    """An IPA that always picks the base's cell is 'on the robot' in every frame, yet tracks nothing."""
    n, h = 10, 4
    robot = torch.zeros(n, 32, 32, dtype=torch.bool)
    robot[:, :8, :8] = True  # the base: cell (0, 0) in every frame
    for i in range(n):  # the arm: a different cell in each frame
        r, c = divmod(1 + i, h)
        robot[i, 8 * r:8 * r + 8, 8 * c:8 * c + 8] = True
    static = static_robot_cells(robot, h, h)
    assert static.sum() == 1 and static[0, 0]
    base = torch.zeros(n, h, h)
    base[:, 0, 0] = 1.0
    arm = torch.zeros(n, h, h)
    for i in range(n):
        arm[i].view(-1)[1 + i] = 1.0
    assert ipa_localisation_accuracy(base, robot) == 1.0 and ipa_arm_accuracy(base, robot, static) == 0.0
    assert ipa_arm_accuracy(arm, robot, static) == 1.0


def test_proprio_normalizer_maps_the_training_range_to_unit_interval(small_cfgs):
    from rcp_maniskill.models.agents import ProprioNormalizer

    norm = ProprioNormalizer(3)
    p = torch.tensor([[0.0, -3.0, 0.2], [1.0, 3.0, 0.6], [0.5, 0.0, 0.4]])
    torch.testing.assert_close(norm(p), p)  # identity before a range is set
    norm.set_range(p, margin=0.0)
    out = norm(p)
    assert out.min() >= -1.0 and out.max() <= 1.0 and torch.allclose(out[2], torch.zeros(3), atol=2e-3)
    agent = build_agent(small_cfgs["rcp"])
    agent.p_norm.set_range(torch.randn(10, P))
    assert {"p_norm.lo", "p_norm.hi"} <= set(agent.state_dict())  # travels with the checkpoint


def _jitter_only(**setting):
    from rcp_maniskill.data.augment import ColorJitter

    base = dict(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)
    base.update(setting)
    return ColorJitter(**base)


@pytest.mark.parametrize("name", ["brightness", "contrast", "saturation"])
def test_batched_colour_jitter_equals_torchvision_per_image(name):
    """Each factor is torchvision's own blend, with an independent factor per image of the batch."""
    from torchvision.transforms.v2 import functional as TF

    x = torch.rand(6, 3, 24, 24) * 0.5 + 0.25  # stays inside [0, 1]: no clamping involved
    out = _jitter_only(**{name: 0.3})(x, torch.Generator().manual_seed(3))
    u = torch.rand(6, 4, generator=torch.Generator().manual_seed(3)) * 2 - 1
    col = {"brightness": 0, "contrast": 1, "saturation": 2}[name]
    fn = {"brightness": TF.adjust_brightness, "contrast": TF.adjust_contrast, "saturation": TF.adjust_saturation}[name]
    ref = torch.stack([fn(x[i], float(1 + 0.3 * u[i, col])) for i in range(6)])
    assert torch.allclose(out, ref, atol=1e-4)
    assert len({round(float(f), 4) for f in u[:, col]}) == 6  # factors differ between images


def test_batched_hue_jitter_keeps_luma_turns_like_torchvision_and_stays_in_range():
    from torchvision.transforms.v2 import functional as TF

    from rcp_maniskill.data.augment import ColorJitter

    x = torch.rand(8, 3, 16, 16) * 0.5 + 0.25
    luma = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    out = _jitter_only(hue=0.05)(x, torch.Generator().manual_seed(0))
    assert torch.allclose((out * luma).sum(1), (x * luma).sum(1), atol=1e-5)  # a rotation of chroma only
    assert not torch.allclose(out, x, atol=1e-3)
    # on a saturated colour the shift goes the way of torchvision's (red turns towards yellow for h > 0)
    red = torch.tensor([0.8, 0.2, 0.2]).view(1, 3, 1, 1).expand(1, 3, 4, 4).contiguous()
    j = _jitter_only(hue=0.05)
    gen = torch.Generator().manual_seed(0)
    u = float(torch.rand(1, 4, generator=torch.Generator().manual_seed(0))[0, 3] * 2 - 1)
    ours = j(red, gen) - red
    ref = TF.adjust_hue(red[0], 0.05 * u) - red[0]
    assert float((ours[0] * ref).sum()) > 0
    wild = ColorJitter(brightness=0.9, contrast=0.9, saturation=0.9, hue=0.5)(torch.rand(8, 3, 8, 8), gen)
    assert wild.min() >= 0 and wild.max() <= 1


@pytest.mark.parametrize("width, stop, c", [(32, "layer3", 128), (16, "layer4", 128), (32, "layer4", 256)])
def test_thin_trunks_keep_the_map_and_scale_the_channels(width, stop, c):
    from rcp_maniskill.models.backbone import trunk_channels

    trunk = resnet18_trunk(16, stop, width)
    assert trunk(torch.randn(2, 3, 128, 128)).shape == (2, c, 8 if stop == "layer3" else 8, 8) and trunk_channels(stop, width) == c
    full = sum(p.numel() for p in resnet18_trunk(16, stop).parameters())
    assert sum(p.numel() for p in trunk.parameters()) < full * (width / 64) ** 2 * 1.1  # ~quadratic in the width
    with pytest.raises(ValueError, match="width=48 is not one of 16, 32, 64"):
        resnet18_trunk(16, stop, 48)


def test_the_mask_supervised_ipa_loss_moves_the_argmax_onto_the_target_cells():
    """The variant's loss alone, a few steps on fixed frames: the score mass on the robot's cells
    rises and the argmax lands there (the metric's cells, `target_cells`)."""
    from rcp_maniskill.metrics import target_cells
    from rcp_maniskill.models.agents import ipa_mask_loss

    torch.manual_seed(0)
    cfg = ModelConfig(method="rcp", proprio_dim=P, stop_at="layer3", output_stride=16, width=16, queue_size=16,
                      dim=32, ipa_mask_weight=1.0)
    agent = build_agent(cfg)
    x, p = torch.randn(4, 3, 64, 64), torch.randn(4, P)
    mask = torch.zeros(4, 64, 64, dtype=torch.bool)
    mask[:, 32:48, 16:32] = True  # one 16 px cell of the 4 x 4 map
    target = target_cells(mask, 4, 4)
    assert target.sum(1).tolist() == [1, 1, 1, 1]
    opt = torch.optim.Adam([*agent.rcp_trunk.parameters(), *agent.kv.parameters(), *agent.query.parameters()], lr=1e-3)
    losses = []
    for _ in range(30):
        scores, _ = agent.ipa(x, p)
        loss = ipa_mask_loss(scores.flatten(1), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    agent.eval()
    with torch.no_grad():
        assert ipa_localisation_accuracy(agent.ipa(x, p)[0], mask) == 1.0
    assert float(ipa_mask_loss(scores.flatten(1), torch.zeros_like(target))) == 0.0  # no target: no loss


def test_the_mask_variant_trains_every_part_through_its_losses():
    cfg = ModelConfig(method="rcp", proprio_dim=P, stop_at="layer3", output_stride=16, width=16, queue_size=16,
                      dim=32, ipa_mask_weight=1.0, cross_negatives=True)
    agent = build_agent(cfg)
    b = 3
    mask = torch.zeros(b, 64, 64, dtype=torch.bool)
    mask[:, 10:40, 10:40] = True
    batch = dict(x=torch.randn(b, 3, 64, 64), x_anchor=torch.randn(b, 3, 64, 64), x_pos=torch.randn(b, 3, 64, 64),
                 p=torch.randn(b, P), a=torch.rand(b, 6), x_target=mask, anchor_target=mask)
    out = agent.losses(batch)
    assert set(out) == {"total", "policy", "moco", "recon", "mask"} and float(out["mask"]) > 0
    out["total"].backward()
    assert agent.rcp_trunk[0].weight.grad.abs().sum() > 0 and agent.policy_trunk[0].weight.grad.abs().sum() > 0
    assert agent.head.net[0].weight.grad.abs().sum() > 0
