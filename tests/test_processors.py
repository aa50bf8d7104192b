"""Each agent's batch preparation (`models/processors.py`): the batches training has always drawn.

`tests/data/batches.json` holds fingerprints of the batches the trainer's former single batch
function produced on the synthetic demos below, and of the generator's state after each: the
processors must draw the same numbers in the same order (a resumed or seeded run repeats its
batches) and compute the same tensors (bool masks exactly, images to float rounding).
"""

import hashlib
import json
from pathlib import Path

import pytest
import torch

from rcp_maniskill.config.model import ModelConfig
from rcp_maniskill.data.augment import normalize, resize_images, to_float_images
from rcp_maniskill.data.camera import BaseCamera
from rcp_maniskill.data.dataset import DemoData
from rcp_maniskill.models.processors import FrameProcessor, RcPProcessor, build_processor, preprocess

REFERENCE = json.loads((Path(__file__).parent / "data" / "batches.json").read_text())
#: The recorded cases: the agent (method, RcP stage) and its batch settings.
CASES = {
    "ssm": dict(method="ssm"),
    "rcp_warmup": dict(method="rcp"),
    "rcp_paste": dict(method="rcp", warmup_epochs=0),
    "rcp_arm": dict(method="rcp", warmup_epochs=0, ipa_mask_weight=1.0),
    "rcp_arm_warmup": dict(method="rcp", ipa_mask_weight=1.0),
    "rcp_tool": dict(method="rcp", warmup_epochs=0, ipa_mask_weight=1.0, ipa_target="tool"),
    "rcp_tcp": dict(method="rcp", warmup_epochs=0, ipa_mask_weight=1.0, ipa_target="tcp"),
    "rcp_policy": dict(method="rcp", warmup_epochs=0, ipa_mask_weight=1.0, stage="policy"),
}


def synthetic_demos(n: int = 12, size: int = 32) -> DemoData:
    """Random frames with a fixed base and a moving arm in the masks, the TCP in view."""
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=g)
    mask = torch.zeros(n, size, size, dtype=torch.bool)
    mask[:, size - 6:, 12:20] = True  # the base: in every frame
    for i in range(n):
        r, c = torch.randint(4, size - 14, (2,), generator=g).tolist()
        mask[i, r:r + 10, c:c + 8] = True  # the arm
    proprio = torch.rand(n, 15, generator=g) * 0.2 - 0.1
    proprio[:, 0:3] = torch.tensor([0.4, 0.0, 0.2]) + 0.1 * (torch.rand(n, 3, generator=g) - 0.5)
    camera = BaseCamera(eye=(1.0, 0.0, 0.8), target=(0.4, 0.0, 0.1), fov_y=1.0, robot_base=(0.0, 0.0, 0.0),
                        proprio_tcp=(0, 3))
    action = torch.rand(n, 6, generator=g) * 2 - 1
    backgrounds = torch.randint(0, 256, (3, size, size, 3), dtype=torch.uint8, generator=g)
    return DemoData(rgb=rgb, mask=mask, proprio=proprio, action=action, traj=torch.arange(n) // 4,
                    backgrounds=backgrounds, env_id="RcpReachUR5-v1", camera=camera)


def fingerprint(t: torch.Tensor):
    """An exact digest of a bool / integer tensor (or a generator's state); for a float tensor its
    sum, a weighted sum and its L1 norm (equal to float rounding where the same ops ran in order)."""
    if not t.is_floating_point():
        return hashlib.sha256(t.contiguous().numpy().tobytes()).hexdigest()[:16]
    d = t.double().flatten()
    w = (torch.arange(len(d)) % 7 - 3).double()
    return [float(d.sum()), float((d * w).sum()), float(d.abs().sum())]


def _processor(name: str, size: int):
    kw = dict(CASES[name])
    warmup, shift = kw.pop("warmup_epochs", 2), 0.07
    return build_processor(ModelConfig(**kw), size, shift, warmup)


@pytest.mark.parametrize("key", sorted(REFERENCE))
def test_each_processor_draws_and_builds_the_recorded_batch(key):
    name, size, mode = key.split("-")
    data, gen = synthetic_demos(), torch.Generator().manual_seed(7)
    proc = _processor(name, int(size))
    idx = torch.tensor([5, 0, 9, 3])
    batch = proc.train_batch(data, idx, 1, gen) if mode == "train" else proc.eval_batch(data, idx)
    ref = dict(REFERENCE[key])
    assert fingerprint(gen.get_state()) == ref.pop("gen")  # the same random draws, in the same order
    assert set(batch) == set(ref)
    for k, v in batch.items():
        got = fingerprint(v)
        if isinstance(got, str):
            assert got == ref[k], k
        else:
            assert got == pytest.approx(ref[k], rel=1e-6, abs=1e-6 * ref[k][2]), k


def test_the_agent_picks_its_processor_and_eval_sees_what_training_validates():
    """RcP's own where it trains its encoder; frames alone for the baselines and RcP's policy stage;
    `preprocess` is the frames of every validation batch (and of `rcp eval`)."""
    assert type(_processor("rcp_arm", 32)) is RcPProcessor and type(_processor("rcp_paste", 32)) is RcPProcessor
    assert type(_processor("ssm", 32)) is FrameProcessor and type(_processor("rcp_policy", 32)) is FrameProcessor
    data, idx = synthetic_demos(), torch.arange(4)
    x = preprocess(data.rgb[idx], 24)
    assert x.shape == (4, 3, 24, 24) and x.dtype == torch.float32
    assert torch.equal(x, normalize(resize_images(to_float_images(data.rgb[idx]), 24)))
    for name in CASES:
        assert torch.equal(_processor(name, 24).eval_batch(data, idx)["x"], x), name
