"""The paper's RcP from scratch: which levers put its IPA on the robot's arm (validation split only).

    python experiments/paper_rcp_ab.py demos/ur5 --out runs/paper_rcp_ab [--arms paper cross ...]
        [--steps 500] [--evals 6] [--seed 0] [--budget-min M] [--table results/ur5/paper_rcp_ab.md]
        [--record results/ur5/paper_rcp_ab]

Every arm is RcP's encoder stage alone under the paper's losses (InfoNCE + reconstruction; no mask,
tool or TCP supervision) with one set of levers (`ARMS`), on the same demos, seed, validation split
and schedule: `--evals` epochs of `--steps` steps (batch 32, the `cpu` profile's peak lr and cosine
over the whole arm, no warm-up), each followed by the validation split's IPA accuracies
(`training/validation.py`: `ipa_acc_arm` is the share of held-out frames whose argmax cell is on the
arm, off its fixed base). The arms train in order, one run folder each, and resume where a kill
or `--budget-min` stopped them; the table is rewritten after every arm. `--record DIR` keeps each
finished arm's evaluations (`DIR/<arm>.jsonl`, small: commit it), so a later job on another machine,
without the run folders, skips the arms done and still tables them; an arm starts only when the
arms before it say it fits what is left of `--budget-min`. No evaluation scene is
looked at: the choice of the paper's RcP recipe is made on this table (the highest final
`ipa_acc_arm`; the aim: >= 70 %).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from rcp_maniskill.atomic import atomic_write_text, read_jsonl
from rcp_maniskill.config.train import TrainConfig
from rcp_maniskill.training.loop import train
from rcp_maniskill.training.workspace import TrainingPaused

#: The levers, each arm a set of them (`ModelConfig` fields); every arm shares `COMMON`.
ARMS: dict[str, dict] = {
    "paper": dict(cross_negatives=False),
    "cross": dict(cross_negatives=True),
    "cross+backgrounds": dict(cross_negatives=True, paste_backgrounds="randomized"),
    "cross+groupnorm": dict(cross_negatives=True, rcp_norm="group"),
    "all": dict(cross_negatives=True, paste_backgrounds="randomized", rcp_norm="group", ipa_fp32=True),
    "all-paper-negatives": dict(cross_negatives=False, paste_backgrounds="randomized", rcp_norm="group",
                                ipa_fp32=True),
}
#: The paper's losses only, the encoder stage alone, no warm-up pairs.
COMMON = dict(method="rcp", rcp_stage="encoder", ipa_mask_weight=0.0, warmup_epochs=0, restarts=0)
METRICS = ("ipa_acc_arm", "ipa_acc", "ipa_acc_tool", "ipa_acc_self_distractor")


def arm_config(arm: str, steps: int, evals: int, seed: int) -> TrainConfig:
    return TrainConfig.from_profile("cpu", **COMMON, **ARMS[arm], seed=seed, encoder_epochs=evals, epochs=evals,
                                    max_steps_per_epoch=steps)


def read_metrics(run: Path) -> list[dict]:
    """The run's finished evaluations (`metrics.jsonl`, one line per epoch), none before its first."""
    return read_jsonl(run / "metrics.jsonl")


def arm_rows(out: Path, arm: str, record: Path | None = None) -> list[dict]:
    """An arm's evaluations: its run folder's, or the record's where that holds more (another job's)."""
    rows = read_metrics(out / arm)
    kept = read_jsonl(record / f"{arm}.jsonl") if record is not None and (record / f"{arm}.jsonl").exists() else []
    return kept if len(kept) > len(rows) else rows


def arm_minutes(rows: list[dict]) -> float:
    """Minutes a finished arm's evaluations took (their epochs' own time)."""
    return sum(r.get("seconds", 0.0) for r in rows) / 60.0


def table(out: Path, arms: list[str], steps: int, evals: int, seed: int, record: Path | None = None) -> str:
    """The markdown table of every arm's validation IPA accuracies, evaluation by evaluation."""
    head = [f"RcP's encoder stage under the paper's losses, from scratch: {evals} evaluations every {steps} steps "
            f"(batch 32), training seed {seed}, the validation split of the demos (no evaluation scene). "
            "`ipa_acc_arm`: the argmax cell on the arm (off its fixed base); chance is the arm's share of cells.", "",
            "| arm | levers | " + " | ".join(f"after {steps * (i + 1)}" for i in range(evals))
            + " | final `ipa_acc` / tool / self-distractor |",
            "|---|---|" + "---|" * evals + "---|"]
    for arm in arms:
        rows = arm_rows(out, arm, record)
        levers = ", ".join(f"{k}={v}" for k, v in ARMS[arm].items())
        arm_acc = [f"{100 * r['ipa_acc_arm']:.1f} %" for r in rows] + ["–"] * (evals - len(rows))
        last = rows[-1] if rows else None
        tail = ("–" if last is None else
                f"{100 * last['ipa_acc']:.1f} / {100 * last['ipa_acc_tool']:.1f} / "
                f"{100 * last['ipa_acc_self_distractor']:.1f} %")
        head.append(f"| {arm} | {levers} | " + " | ".join(arm_acc) + f" | {tail} |")
    return "\n".join(head) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--steps", type=int, default=500, help="training steps between two evaluations")
    ap.add_argument("--evals", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget-min", type=float, default=None, help="pause (resumably) after this many minutes")
    ap.add_argument("--table", type=Path, default=None, help="where to write the table (default: OUT/table.md)")
    ap.add_argument("--record", type=Path, default=None, help="keep each finished arm's evaluations in DIR/<arm>.jsonl")
    a = ap.parse_args()
    deadline = None if a.budget_min is None else time.time() + 60 * a.budget_min
    target = a.table or a.out / "table.md"
    done_min: list[float] = []  # (the finished arms' minutes: what the next arm is planned at)
    for arm in a.arms:
        rows = arm_rows(a.out, arm, a.record)
        if len(rows) >= a.evals:
            print(f"arm {arm}: done ({len(rows)} evaluations)", flush=True)
            done_min.append(arm_minutes(rows))
            continue
        need = max(done_min) * (1 - len(rows) / a.evals) if done_min else 0.0
        if deadline is not None and need > (deadline - time.time()) / 60:
            print(f"arm {arm} needs ~{need:.0f} min and {(deadline - time.time()) / 60:.0f} are left: stopping "
                  f"(run again to go on)", flush=True)
            break
        cfg = arm_config(arm, a.steps, a.evals, a.seed)
        print(f"arm {arm}: {cfg.label}", flush=True)
        try:
            train(cfg, a.data, a.out / arm, deadline=deadline)
            rows = read_metrics(a.out / arm)
            done_min.append(arm_minutes(rows))
            if a.record is not None:
                a.record.mkdir(parents=True, exist_ok=True)
                atomic_write_text(a.record / f"{arm}.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
        except TrainingPaused:
            print(f"paused in arm {arm} (budget); run again to resume", flush=True)
            break
        finally:
            atomic_write_text(target, table(a.out, a.arms, a.steps, a.evals, a.seed, a.record))
    print(f"table: {target}")


if __name__ == "__main__":
    main()
