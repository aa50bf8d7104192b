"""All three benchmark ratios in one run, as markdown + JSON.

    python benchmarks/run_all.py [--out benchmarks/latest]

Runs `collect.py`, `train.py` and `eval.py` one after another (each in its own process, so one
does not warm the caches of the next) and writes `<out>.json` (their raw outputs plus the
machine's provenance) and `<out>.md` (the table `benchmarks/README.md` links). Ratios, not
absolute rates, are what to compare across machines: this one is noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> tuple[dict, float]:
    t = time.perf_counter()
    out = subprocess.run([sys.executable, str(HERE / script), *args], check=True, capture_output=True, text=True).stdout
    return json.loads(out[out.index("{"):]), time.perf_counter() - t


#: The throughput table's columns: RcP trained jointly (the goal's ratio), then its two stages as the
#: `cpu` profile trains them (encoder, then the policy on the frozen encoder), then the baselines.
COLUMNS = {"rcp": "RcP (joint)", "rcp_encoder": "RcP encoder", "rcp_policy": "RcP policy", "ssm": "SSM",
           "r3m": "R3M-arch"}


def table(collect: dict, train: dict, evaluate: dict, prov: dict) -> str:
    """The goals' table; the training rows at the precision `--amp auto` trains in on this CPU (bf16
    only with AMX / AVX512-BF16: elsewhere it is emulated and no recipe uses it)."""
    rows = {(r["method"], r["amp"]): r for r in train["results"]}
    ratio, cpu = train["rcp_over_ssm_step"], prov["cpu"]
    amp, other = ("bf16", "fp32") if cpu["native_bf16"] else ("fp32", "bf16")
    peak = max(r["fraction_of_peak"] for r in train["results"] if r["amp"] == amp)
    flags = ", ".join(cpu["flags"]) or "no AVX2"
    width = "" if train.get("width") in (None, 64) else f", {train['width']} channels wide (ResNet18: 64)"
    lines = [
        f"Measured by `python benchmarks/run_all.py` in one run · commit {prov['git']} · "
        f"{cpu['model']} ({flags}; trains in {amp}) · "
        f"{os.cpu_count()} CPU cores, {train['threads']} torch threads · {prov['platform']} · torch {prov['versions']['torch']}",
        "",
        "| benchmark | measured | goal | met |",
        "|---|---|---|---|",
        f"| collect: stored demo step / raw rendered `env.step` | {collect['ratio']:.2f}× "
        f"({collect['stored_step_ms']:.1f} / {collect['raw_step_ms']:.1f} ms) | ≤ 1.3× | {'yes' if collect['ratio'] <= 1.3 else 'no'} |",
        *([f"| collect with {par['workers']} workers: threads of one pool per core each / capped at their share "
           f"({par['demos']} demos) | {par['speedup']:.2f}× ({par['oversubscribed_s']:.0f} / {par['capped_s']:.0f} s) "
           f"| ≥ 1.0× | {'yes' if par['speedup'] >= 1.0 else 'no'} |"] if (par := collect.get("parallel")) else []),
        f"| train: RcP step / SSM step, {amp} | {ratio[amp]:.2f}×"
        f"{f' ({other} {ratio[other]:.2f}×)' if other in ratio else ''} | ≤ 2.5× | "
        f"{'yes' if ratio[amp] <= 2.5 else 'no'} |",
        f"| train: best fraction of the {amp} matmul peak ({train['matmul_gflops'][amp]:.0f} GFLOP/s) | "
        f"{100 * peak:.0f} % | ≥ 15 % | {'yes' if peak >= 0.15 else 'no'} |",
        f"| eval: closed-loop step / (env step + policy) | {evaluate['ratio']:.2f}× "
        f"({evaluate['closed_loop_step_ms']:.1f} / {evaluate['raw_step_ms']:.1f} ms) | ≤ 1.15× | "
        f"{'yes' if evaluate['ratio'] <= 1.15 else 'no'} |",
        "",
        "Training throughput (samples/s, batch "
        f"{train['batch_size']}, {train['image_size']} px, ResNet18 to {train['stop_at']}{width}):",
        "",
    ]
    methods = [m for m in COLUMNS if any(r["method"] == m for r in train["results"])]
    lines += ["| | " + " | ".join(COLUMNS[m] for m in methods) + " |", "|---|" + "---|" * len(methods)]
    for amp in sorted({r["amp"] for r in train["results"]}, key=("fp32", "bf16").index):
        lines.append(f"| {amp} | " + " | ".join(f"{rows[(m, amp)]['samples_per_s']:.1f}" for m in methods) + " |")
        lines.append(f"| {amp} with augmentation | " + " | ".join(
            f"{rows[(m, amp)]['samples_per_s_with_aug']:.1f}" for m in methods) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(HERE / "latest"))
    args = ap.parse_args()
    sys.path.insert(0, str(HERE.parent))
    from rcp_maniskill.atomic import atomic_write_json, atomic_write_text
    from rcp_maniskill.provenance import provenance

    prov = provenance()  # (its CPU facts decide the precisions timed below)
    collect, t_c = run("collect.py")
    # bf16 only where it is native: emulated, its matmul peak alone takes minutes and no recipe uses it
    train, t_t = run("train.py", "--precision", "both" if prov["cpu"]["native_bf16"] else "fp32", "--methods", *COLUMNS)
    evaluate, t_e = run("eval.py")
    atomic_write_json(Path(args.out + ".json"), dict(collect=collect, train=train, eval=evaluate, provenance=prov,
                                                     seconds=dict(collect=t_c, train=t_t, eval=t_e)))
    md = table(collect, train, evaluate, prov)
    atomic_write_text(Path(args.out + ".md"), md)
    print(md)


if __name__ == "__main__":
    main()
