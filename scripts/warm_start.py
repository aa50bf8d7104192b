"""Continue a trained run as a new run: a fresh learning-rate schedule (a warm restart), optionally
on a denser feature map. The probe behind README "Results" (does stride 8 fix the yaw misses?).

    python scripts/warm_start.py runs/ur5/ssm/seed0 /tmp/ft8 --data demos/ur5 --data demos/ur5_s1 \\
        --epochs 3 --lr 1.5e-4 [--output-stride 8]

The source run's weights and AdamW moments seed `OUT/checkpoint_last.pt` as "before epoch 1", so
`train()` runs the new schedule from its start and, like any run, resumes there after a kill. The
training seed, and with it the validation split, is the source's: no held-out episode is trained on.
A stride-16 trunk is a valid start for stride 8 (the dilated trunk computes the same features
densely; tests/test_models.py checks it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

from rcp_maniskill.atomic import atomic_write_text
from rcp_maniskill.models.agents import ModelConfig, build_agent
from rcp_maniskill.train import CheckpointError, TrainConfig, load_checkpoint, save_checkpoint, train


def seed_run(src: Path, out: Path, **overrides) -> TrainConfig:
    """Write `out/checkpoint_last.pt` (source weights, epoch -1) and `out/config.json`; returns the new config."""
    ckpt = load_checkpoint(src / "checkpoint_last.pt")
    old = ckpt["train_config"]
    cfg = TrainConfig(**{**old, **{k: v for k, v in overrides.items() if v is not None}}).validate()
    mcfg = ModelConfig(**{**ckpt["model_config"], "output_stride": cfg.output_stride})
    agent = build_agent(mcfg)
    agent.load_state_dict(ckpt["model"])  # same shapes at every stride
    moments = SimpleNamespace(state_dict=lambda: ckpt["optimizer"])  # the source's AdamW state, as is
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "checkpoint_last.pt").exists():
        save_checkpoint(out / "checkpoint_last.pt", agent, moments, -1, float("inf"), cfg, mcfg)
        init = f"warm start from {src} after epoch {ckpt['epoch'] + 1} (output_stride {old['output_stride']})"
        atomic_write_text(out / "config.json", json.dumps(dict(init=init), indent=2))
    return cfg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="a run folder with checkpoint_last.pt")
    ap.add_argument("out", type=Path, help="the new run folder")
    ap.add_argument("--data", type=Path, action="append", required=True)
    ap.add_argument("--epochs", type=int, required=True)
    ap.add_argument("--lr", type=float)
    ap.add_argument("--output-stride", type=int)
    args = ap.parse_args()
    try:
        cfg = seed_run(args.src, args.out, epochs=args.epochs, lr=args.lr, output_stride=args.output_stride)
    except (FileNotFoundError, CheckpointError, ValueError) as e:
        raise SystemExit(f"warm_start: {e}") from None
    print(json.dumps(dataclasses.asdict(cfg)))
    print(train(cfg, args.data, args.out))


if __name__ == "__main__":
    main()
