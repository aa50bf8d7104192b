"""`rcp status`: the stages of a part-done reproduction, read off its files."""

import hashlib
import json

from conftest import rcp as rcp_cli
from rcp_maniskill.progress import reproduction_status, status_lines


def _run(root, method, epochs_done, seconds, weights: bytes):
    run = root / "runs" / "ur5" / method / "seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(dict(train_config=dict(epochs=4))))
    (run / "metrics.jsonl").write_text("".join(json.dumps(dict(epoch=e + 1, seconds=seconds, val_l1=0.1 / (e + 1))) + "\n"
                                               for e in range(epochs_done)))
    (run / "checkpoint_best.pt").write_bytes(weights)
    return hashlib.sha256(weights).hexdigest()[:16]


def _cell(results, method, sha, success):
    cells = results / "ur5" / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    rec = dict(task="ur5", method=method, seed=0, distractor="none", loc="none", shift=0.0, success_rate=success,
               position_success_rate=1.0, episodes=[], checkpoint_sha256=sha)
    (cells / f"{method}__seed0__none__none__shift+0.00.json").write_text(json.dumps(rec))


def test_status_of_a_part_done_reproduction(tmp_path):
    parts = tmp_path / "demos" / "ur5" / "parts"
    parts.mkdir(parents=True)
    for i in range(2):  # 2 of the smoke profile's 3 demos
        (parts / f"traj_{i:06d}.h5").write_bytes(b"")
    ssm = _run(tmp_path, "ssm", 4, 600.0, b"ssm weights")
    _run(tmp_path, "rcp", 1, 1800.0, b"rcp weights")
    results = tmp_path / "results"
    _cell(results, "ssm", ssm, 0.9)
    _cell(results, "rcp", "0123456789abcdef", 0.95)  # of weights the run no longer has
    stages = {s.name: s for s in reproduction_status("ur5", tmp_path / "demos", tmp_path / "runs", results, [0],
                                                     profile="smoke")}
    assert (stages["collect"].done, stages["collect"].total) == (2, 3)
    assert stages["train ssm seed0"].finished and "best 0.0250" in stages["train ssm seed0"].detail
    rcp = stages["train rcp seed0"]
    assert (rcp.done, rcp.total, rcp.hours_left) == (1, 4, 1.5)  # 3 epochs x its own 30 min
    assert (stages["eval none seed0"].done, stages["eval none seed0"].total) == (1, 2)  # the stale RcP cell
    assert not stages["gate seed0"].finished and "rcp seed0: no no-distractor cell" in stages["gate seed0"].detail
    assert stages["train r3m seed0"].hours_left is None  # no R3M epoch timed yet
    assert stages["eval grid seed0"].total == 3 * 12 and stages["eval shift sweep seed0"].total == 3 * 9
    lines = status_lines(list(stages.values()))
    assert lines[0].startswith("next  collect") and lines[1].startswith("done  train ssm seed0")
    assert lines[-1] == "known hours left: 1.5 (not yet measurable: collect, train r3m seed0)"
    r = rcp_cli("status", "--profile", "smoke", "--seeds", "0", "--demos", tmp_path / "demos", "--runs", tmp_path / "runs",
            "--results", results)
    assert r.exit_code == 0 and r.stdout.strip().splitlines() == lines, r.output
