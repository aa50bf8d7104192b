"""Training: the loss goes down for each method, resume equals uninterrupted, checkpoints guarded."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torchvision

from rcp_maniskill.checkpoints import CheckpointError, load_checkpoint
from rcp_maniskill.models.processors import build_processor
from rcp_maniskill.training.loop import train
from rcp_maniskill.config.train import TrainConfig

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def experiment(name):
    """An `experiments/<name>.py` script as a module (run in-process: no cold interpreter start)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_main(module, monkeypatch, *argv):
    threads = torch.get_num_threads()  # a script may pin its own thread count
    monkeypatch.setattr(sys, "argv", [module.__name__, *map(str, argv)])
    try:
        module.main()
    finally:
        torch.set_num_threads(threads)


def _cfg(method, **kw):
    base = dict(task="ur5", method=method, seed=0, image_size=32, batch_size=8, epochs=1, warmup_epochs=0,
                queue_size=32, amp="none", val_fraction=0.34, encoder_epochs=0,  # RcP: one joint run unless asked
                restarts=0)
    base.update(kw)
    return TrainConfig.from_profile("smoke", **base)


def _train_batch(data, idx, cfg):
    """The training batch of frames `idx` in epoch 0, as the loop prepares it for `cfg`'s agent."""
    proc = build_processor(cfg.model_config(data.proprio.shape[1]), cfg.image_size, cfg.max_shift, cfg.warmup_epochs)
    return proc.train_batch(data, idx, 0, torch.Generator().manual_seed(0))


@pytest.mark.parametrize("method", ["rcp", "ssm", "r3m"])
def test_training_lowers_the_loss(ur5_smoke_demos, tmp_path, method):
    """120 steps on the tiny split (~50 frames): the policy loss falls clearly."""
    steps = []
    cfg = _cfg(method, epochs=1, max_steps_per_epoch=120, batch_size=8)
    # a tiny train split: every step sees (almost) the same frames
    train(cfg, ur5_smoke_demos, tmp_path / method, log=lambda s: None, on_step=steps.append)
    first = sum(s["policy"] for s in steps[:15]) / 15
    last = sum(s["policy"] for s in steps[-15:]) / 15
    assert last < 0.8 * first, (first, last)
    if method == "rcp":
        assert all(k in steps[-1] for k in ("moco", "recon"))
        assert sum(s["recon"] for s in steps[-15:]) < sum(s["recon"] for s in steps[:15])
    run = tmp_path / method
    assert {"checkpoint_last.pt", "checkpoint_best.pt", "config.json", "metrics.jsonl"} <= {p.name for p in run.iterdir()}
    assert any((run / "tensorboard").iterdir())
    meta = json.loads((run / "config.json").read_text())
    assert meta["provenance"]["versions"]["torch"] and "git" in meta["provenance"]
    if method == "r3m":
        assert meta["label"] == "R3M-arch (no R3M weights)"
    m = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    assert "val_l1" in m and ("ipa_acc" in m) == (method == "rcp") == ("ipa_acc_arm" in m)
    if method == "rcp":
        assert 0.0 <= m["ipa_acc_arm"] <= m["ipa_acc"] <= 1.0


def test_resume_equals_uninterrupted(ur5_smoke_demos, tmp_path):
    full = _cfg("rcp", epochs=2, max_steps_per_epoch=3)
    train(full, ur5_smoke_demos, tmp_path / "full", log=lambda s: None)
    train(_cfg("rcp", epochs=1, max_steps_per_epoch=3), ur5_smoke_demos, tmp_path / "cut", log=lambda s: None)
    train(full, ur5_smoke_demos, tmp_path / "cut", log=lambda s: None)  # resumes after epoch 1
    a = load_checkpoint(tmp_path / "full" / "checkpoint_last.pt")["model"]
    b = load_checkpoint(tmp_path / "cut" / "checkpoint_last.pt")["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    lines = (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(l)["epoch"] for l in lines] == [1, 2]


def test_a_run_resumes_only_on_the_demos_it_was_trained_on(ur5_smoke_demos, tmp_path):
    import shutil

    import h5py

    from rcp_maniskill.data.dataset import data_fingerprint, load_demos

    train(_cfg("ssm", max_steps_per_epoch=1), ur5_smoke_demos, tmp_path / "run", log=lambda s: None)
    fingerprint = json.loads((tmp_path / "run" / "config.json").read_text())["data_fingerprint"]
    assert fingerprint == data_fingerprint(load_demos(ur5_smoke_demos)) and len(fingerprint) == 16
    other = tmp_path / "recollected"  # the same folder layout, one label different
    shutil.copytree(ur5_smoke_demos, other)
    with h5py.File(other / "trajectory.h5", "r+") as f:
        f["traj_0/actions"][0, 0] += 0.01
    assert data_fingerprint(load_demos(other)) != fingerprint
    with pytest.raises(CheckpointError, match=f"trained on other demos \\(fingerprint {fingerprint}\\)"):
        train(_cfg("ssm", epochs=2, max_steps_per_epoch=1), other, tmp_path / "run", log=lambda s: None)
    train(_cfg("ssm", epochs=2, max_steps_per_epoch=1), ur5_smoke_demos, tmp_path / "run", log=lambda s: None)
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 2


def test_bf16_on_a_cpu_that_emulates_it_is_named_in_the_log(ur5_smoke_demos, tmp_path, monkeypatch):
    """bf16 autocast is ~3x slower than fp32 on a CPU without AMX/AVX512-BF16 (measured): say so."""
    import rcp_maniskill.system as system

    for native, expected in ((False, 1), (True, 0)):
        monkeypatch.setattr(system, "cpu_has_native_bf16", lambda native=native: native)
        lines = []
        train(_cfg("ssm", amp="bf16", max_steps_per_epoch=1), ur5_smoke_demos, tmp_path / f"run{native}", log=lines.append)
        assert sum("bf16 on a CPU without AMX" in line for line in lines) == expected, lines


def test_amp_auto_is_chosen_once_per_run_and_kept_on_resume(ur5_smoke_demos, tmp_path, monkeypatch):
    """`--amp auto`: bf16 where the CPU multiplies it natively, fp32 elsewhere; recorded in config.json
    at the first start, and a run resumed on another kind of CPU keeps the precision it began with."""
    import rcp_maniskill.system as system

    for native, expected in ((True, "bf16"), (False, "none")):
        monkeypatch.setattr(system, "cpu_has_native_bf16", lambda native=native: native)
        run = tmp_path / f"run{native}"
        train(_cfg("ssm", amp="auto", max_steps_per_epoch=1), ur5_smoke_demos, run, log=lambda s: None)
        meta = json.loads((run / "config.json").read_text())
        assert (meta["train_config"]["amp"], meta["amp_requested"]) == (expected, "auto")
        assert meta["provenance"]["cpu"]["cores"] >= 1
        monkeypatch.setattr(system, "cpu_has_native_bf16", lambda native=native: not native)  # another CPU
        train(_cfg("ssm", amp="auto", epochs=2, max_steps_per_epoch=1), ur5_smoke_demos, run, log=lambda s: None)
        assert load_checkpoint(run / "checkpoint_last.pt")["train_config"]["amp"] == expected


def test_checkpoints_of_another_method_task_or_architecture_are_refused(ur5_smoke_demos, tmp_path):
    train(_cfg("ssm", max_steps_per_epoch=1), ur5_smoke_demos, tmp_path / "run", log=lambda s: None)
    ckpt = tmp_path / "run" / "checkpoint_last.pt"
    with pytest.raises(CheckpointError, match="method 'ssm', not 'rcp'"):
        load_checkpoint(ckpt, method="rcp")
    with pytest.raises(CheckpointError, match="task 'ur5', not 'panda'"):
        load_checkpoint(ckpt, task="panda")
    with pytest.raises(CheckpointError, match="image_size=32"):
        train(_cfg("ssm", image_size=48, epochs=2, max_steps_per_epoch=1), ur5_smoke_demos, tmp_path / "run", log=lambda s: None)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable rcp checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")


def test_imagenet_init_needs_a_local_file_and_loads_one(ur5_smoke_demos, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "hub"))
    with pytest.raises(FileNotFoundError, match="resnet18-f37072fd.pth"):
        train(_cfg("ssm", init="imagenet", width=64, max_steps_per_epoch=1), ur5_smoke_demos, tmp_path / "a", log=lambda s: None)
    weights = tmp_path / "resnet18.pth"
    ref = torchvision.models.resnet18().state_dict()
    torch.save(ref, weights)
    train(_cfg("ssm", init="imagenet", width=64, imagenet_weights=str(weights), max_steps_per_epoch=1, lr=0.0),
          ur5_smoke_demos, tmp_path / "b", log=lambda s: None)
    meta = json.loads((tmp_path / "b" / "config.json").read_text())
    assert meta["init"].startswith("ImageNet weights from")
    model = load_checkpoint(tmp_path / "b" / "checkpoint_last.pt")["model"]
    torch.testing.assert_close(model["trunk.0.weight"], ref["conv1.weight"])  # lr 0: weights as loaded
    # RcP: both trunks and the momentum copy start from the file (the copy is re-synced after loading)
    train(_cfg("rcp", init="imagenet", width=64, imagenet_weights=str(weights), max_steps_per_epoch=1, lr=0.0),
          ur5_smoke_demos, tmp_path / "c", log=lambda s: None)
    model = load_checkpoint(tmp_path / "c" / "checkpoint_last.pt")["model"]
    for name in ("rcp_trunk", "momentum_trunk", "policy_trunk"):
        torch.testing.assert_close(model[f"{name}.0.weight"], ref["conv1.weight"])


def test_r3m_weights_load_from_convnet_keys(ur5_smoke_demos, tmp_path):
    ref = torchvision.models.resnet18().state_dict()
    path = tmp_path / "r3m.pt"
    torch.save({"r3m": {f"module.convnet.{k}": v for k, v in ref.items()}}, path)
    train(_cfg("r3m", width=64, r3m_weights=str(path), max_steps_per_epoch=1, lr=0.0), ur5_smoke_demos, tmp_path / "r", log=lambda s: None)
    meta = json.loads((tmp_path / "r" / "config.json").read_text())
    assert meta["label"] == "R3M" and meta["init"].startswith("R3M weights from")


@pytest.mark.slow
def test_ddp_with_gloo_on_two_processes(ur5_smoke_demos, tmp_path):
    torchrun = os.path.join(os.path.dirname(sys.executable), "torchrun")
    cmd = [torchrun, "--nproc-per-node", "2", "-m", "rcp_maniskill.cli", "train", "--task", "ur5", "--method", "rcp",
           "--data", str(ur5_smoke_demos), "--out", str(tmp_path), "--profile", "smoke", "--epochs", "1",
           "--max-steps-per-epoch", "2"]
    # gloo over the loopback interface: on a host whose name resolves elsewhere its pairs may not connect
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": os.environ.get("GLOO_SOCKET_IFNAME", "lo")}
    for _ in range(3):  # gloo's rendezvous on this kind of VM sometimes fails to connect its pairs: a retry, not a pass
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
        if "connectFullMesh failed" not in r.stderr:
            break
    assert r.returncode == 0, r.stderr[-3000:]
    meta = json.loads((tmp_path / "ur5" / "rcp" / "seed0" / "config.json").read_text())
    assert meta["world_size"] == 2
    load_checkpoint(tmp_path / "ur5" / "rcp" / "seed0" / "checkpoint_last.pt", task="ur5", method="rcp")


def test_cosine_schedule_is_a_pure_function_of_progress():
    from rcp_maniskill.training.recipes import learning_rate

    cos = _cfg("ssm", lr=2e-4, lr_schedule="cosine")
    assert learning_rate(cos, 0.0) == pytest.approx(2e-4)
    assert learning_rate(cos, 0.5) == pytest.approx(1e-4)
    assert learning_rate(cos, 0.999) < 1e-7
    assert learning_rate(_cfg("ssm", lr=2e-4), 0.7) == 2e-4  # constant: the paper's
    with pytest.raises(ValueError, match="'step' is not one of constant, cosine"):
        _cfg("ssm", lr_schedule="step").validate()


def test_cosine_resume_after_a_kill_equals_uninterrupted(ur5_smoke_demos, tmp_path):
    cfg = _cfg("ssm", epochs=2, max_steps_per_epoch=3, lr=1e-3, lr_schedule="cosine")
    train(cfg, ur5_smoke_demos, tmp_path / "full", log=lambda s: None)

    def kill_in_epoch_2(s):
        if s["epoch"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, ur5_smoke_demos, tmp_path / "cut", log=lambda s: None, on_step=kill_in_epoch_2)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint_last.pt")["epoch"] == 0
    train(cfg, ur5_smoke_demos, tmp_path / "cut", log=lambda s: None)
    a = load_checkpoint(tmp_path / "full" / "checkpoint_last.pt")["model"]
    b = load_checkpoint(tmp_path / "cut" / "checkpoint_last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_run_paused_at_its_deadline_resumes_on_another_machine_and_equals_uninterrupted(ur5_smoke_demos, tmp_path):
    """`deadline`: past it, the run saves its partial checkpoint and raises `TrainingPaused`; its
    resume files copied elsewhere (as `rcp reproduce` carries a stage to the next job) finish it
    bit-identical to an uninterrupted run."""
    import shutil
    import time

    from rcp_maniskill.protocol.carry import CARRIED
    from rcp_maniskill.training.workspace import TrainingPaused

    cfg = _cfg("rcp", epochs=2, max_steps_per_epoch=4)  # (no timed partial checkpoints: the deadline's only)
    train(cfg, ur5_smoke_demos, tmp_path / "full", log=lambda s: None)
    steps = []
    with pytest.raises(TrainingPaused) as paused:
        train(cfg, ur5_smoke_demos, tmp_path / "piece", log=lambda s: None, on_step=steps.append, deadline=time.time())
    assert len(steps) == 1 and (paused.value.epochs_done, paused.value.epochs) == (0.25, 2)
    assert load_checkpoint(tmp_path / "piece" / "checkpoint_partial.pt")["step"] == 0
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    for name in CARRIED:
        if (tmp_path / "piece" / name).exists():
            shutil.copy2(tmp_path / "piece" / name, moved / name)
    logs = []
    train(cfg, ur5_smoke_demos, moved, log=logs.append)
    assert any("at step 1/4 of epoch 1" in l for l in logs)
    a = load_checkpoint(tmp_path / "full" / "checkpoint_last.pt")["model"]
    b = load_checkpoint(moved / "checkpoint_last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_kill_mid_epoch_resumes_from_the_partial_checkpoint_and_equals_uninterrupted(ur5_smoke_demos, tmp_path,
                                                                                       monkeypatch):
    """RcP with crop-and-paste (every generator in use): killed after step 2 of epoch 2, the rerun
    continues at step 3 from checkpoint_partial.pt and ends bit-identical to an uninterrupted run."""
    cfg = _cfg("rcp", epochs=2, max_steps_per_epoch=4, partial_checkpoint_s=0.0)
    train(cfg, ur5_smoke_demos, tmp_path / "full", log=lambda s: None)
    assert not (tmp_path / "full" / "checkpoint_partial.pt").exists()  # removed at each epoch's end

    def kill(s):
        if (s["epoch"], s["step"]) == (1, 1):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, ur5_smoke_demos, tmp_path / "cut", log=lambda s: None, on_step=kill)
    part = load_checkpoint(tmp_path / "cut" / "checkpoint_partial.pt")
    assert (part["epoch"], part["step"]) == (1, 1)
    steps, logs = [], []
    train(cfg, ur5_smoke_demos, tmp_path / "cut", log=logs.append, on_step=steps.append)
    assert [(s["epoch"], s["step"]) for s in steps] == [(1, 2), (1, 3)]
    assert any("at step 2/4 of epoch 2" in l for l in logs)
    meta = json.loads((tmp_path / "cut" / "config.json").read_text())
    assert [(r["epoch"], r["step"]) for r in meta["resumes"]] == [(2, 2)]  # the first start's provenance stays
    assert meta["provenance"]["git"] and meta["resumes"][0]["provenance"]["git"]
    a = load_checkpoint(tmp_path / "full" / "checkpoint_last.pt")["model"]
    b = load_checkpoint(tmp_path / "cut" / "checkpoint_last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    full, cut = ((tmp_path / r / "metrics.jsonl").read_text().splitlines() for r in ("full", "cut"))
    for key in ("train_total", "train_moco", "val_l1", "ipa_acc"):
        assert json.loads(full[-1])[key] == json.loads(cut[-1])[key], key
    assert not (tmp_path / "cut" / "checkpoint_partial.pt").exists()

    # a finished run is not retrained, and its demos are not even loaded
    import rcp_maniskill.training.loop as loop

    monkeypatch.setattr(loop, "load_split", lambda *a: pytest.fail("loaded the demos of a finished run"))
    assert train(cfg, ur5_smoke_demos, tmp_path / "cut", log=logs.append)["val_l1"] == json.loads(cut[-1])["val_l1"]
    assert "already trained (2/2 epochs)" in logs[-1]


def _refused_under_ddp(cfg, demos, run: Path, copy: Path, monkeypatch) -> None:
    """A copy of `run` (its only checkpoint a partial one of a later epoch) resumed with two
    processes: refused in one line before it trains (partials are single-process, so the run would
    go on from untrained weights), the partial kept."""
    import shutil

    from rcp_maniskill.distributed import DistContext

    shutil.copytree(run, copy)
    with monkeypatch.context() as m:  # a 2-process world without starting one: refused before any step
        m.setattr(DistContext, "from_env", classmethod(lambda cls, device: cls(0, 2, device)))
        with pytest.raises(CheckpointError, match="a partial one is not resumed under DDP"):
            train(cfg, demos, copy, log=lambda s: None)
    assert (copy / "checkpoint_partial.pt").exists() and not (copy / "checkpoint_last.pt").exists()


def test_a_run_carried_without_its_epoch_checkpoint_resumes_from_the_partial_one(ur5_smoke_demos, tmp_path,
                                                                                  monkeypatch):
    """Paused in its second epoch, a run is carried without checkpoint_last.pt (the partial
    checkpoint holds its weights and optimiser: ~20 MB less in git); restored on another machine,
    it finishes bit-identical to an uninterrupted run."""
    from rcp_maniskill.protocol.carry import restore_carry, save_carry

    cfg = _cfg("ssm", epochs=2, max_steps_per_epoch=4, partial_checkpoint_s=0.0)
    train(cfg, ur5_smoke_demos, tmp_path / "full", log=lambda s: None)

    def kill(s):
        if (s["epoch"], s["step"]) == (1, 1):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, ur5_smoke_demos, tmp_path / "cut", log=lambda s: None, on_step=kill)
    manifest = save_carry(tmp_path / "cut", tmp_path / "carry", "train ssm seed0", 1.5, 2)
    assert "checkpoint_partial.pt" in manifest["files"] and "checkpoint_last.pt" not in manifest["files"]
    assert restore_carry(tmp_path / "carry", tmp_path / "elsewhere", log=lambda s: None)
    _refused_under_ddp(cfg, ur5_smoke_demos, tmp_path / "elsewhere", tmp_path / "ddp", monkeypatch)
    logs = []
    train(cfg, ur5_smoke_demos, tmp_path / "elsewhere", log=logs.append)
    assert any("after epoch 1/2" in l for l in logs) and any("at step 2/4 of epoch 2" in l for l in logs), logs
    a = load_checkpoint(tmp_path / "full" / "checkpoint_last.pt")["model"]
    b = load_checkpoint(tmp_path / "elsewhere" / "checkpoint_last.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    full, moved = ((tmp_path / r / "metrics.jsonl").read_text().splitlines() for r in ("full", "elsewhere"))
    assert len(moved) == 2 and json.loads(full[-1])["val_l1"] == json.loads(moved[-1])["val_l1"]


def test_training_on_two_collections_keeps_episodes_apart(ur5_smoke_demos, tmp_path):
    import shutil

    from rcp_maniskill.data.dataset import load_demos

    shutil.copytree(ur5_smoke_demos, tmp_path / "copy")
    one = load_demos(ur5_smoke_demos)
    both = load_demos([ur5_smoke_demos, tmp_path / "copy"])
    assert len(both) == 2 * len(one) and len(both.backgrounds) == 2 * len(one.backgrounds)
    assert len(torch.unique(both.traj)) == 2 * len(torch.unique(one.traj))
    assert torch.equal(both.rgb[len(one):], one.rgb) and torch.equal(both.action[len(one):], one.action)
    train(_cfg("ssm", max_steps_per_epoch=1), [ur5_smoke_demos, tmp_path / "copy"], tmp_path / "run", log=lambda s: None)
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["data"] == [str(ur5_smoke_demos), str(tmp_path / "copy")]


def test_split_loads_alone_the_same_frames(ur5_smoke_demos, tmp_path):
    """`load_validation_split` reads only the held-out episodes, and they are exactly the ones
    `split_by_trajectory` holds out of the whole dataset; `load_split` (what training reads: each
    part on its own) gives both parts and the whole dataset's fingerprint: for one collection and for two."""
    import shutil

    from rcp_maniskill.data.dataset import data_fingerprint, load_demos, load_split, load_validation_split, split_by_trajectory

    shutil.copytree(ur5_smoke_demos, tmp_path / "copy")
    for dirs in (ur5_smoke_demos, [ur5_smoke_demos, tmp_path / "copy"]):
        for seed in (0, 1):
            full = load_demos(dirs)
            train_part, val = split_by_trajectory(full, 0.3, seed)
            alone = load_validation_split(dirs, 0.3, seed)
            assert 0 < len(alone) < len(full) and len(alone) + len(train_part) == len(full)
            split_train, split_val, fingerprint = load_split(dirs, 0.3, seed)
            assert fingerprint == data_fingerprint(full)
            for name in ("rgb", "mask", "proprio", "action", "traj"):
                assert torch.equal(getattr(alone, name), getattr(val, name)), (dirs, seed, name)
                assert torch.equal(getattr(split_val, name), getattr(val, name)), (dirs, seed, name)
                assert torch.equal(getattr(split_train, name), getattr(train_part, name)), (dirs, seed, name)
            assert torch.equal(alone.backgrounds, full.backgrounds)
            assert torch.equal(split_train.backgrounds, full.backgrounds)


@pytest.mark.slow
def test_yaw_diagnosis_reads_targets_in_frame_order_and_reports_every_probe(ur5_smoke_demos, smoke_runs, tmp_path,
                                                                             monkeypatch):
    """`experiments/diagnose_yaw.py`: the target yaw it reads lines up with the frames (every expert demo
    ends with the tool within 10 deg of its target, mod 180), and a run writes each probe's number."""
    import math

    from rcp_maniskill.data.dataset import load_demos

    diag = experiment("diagnose_yaw")
    data = load_demos(ur5_smoke_demos)
    target = diag.target_yaws([str(ur5_smoke_demos)])
    assert target.shape == (len(data),)
    tool = torch.atan2(data.proprio[:, -5], data.proprio[:, -6])  # x axis of the tool, first 6-D column
    rel = diag.wrap_half_turn(target - tool).abs()
    last = torch.ones(len(data), dtype=torch.bool)
    last[:-1] = data.traj[1:] != data.traj[:-1]
    assert (rel[last] < math.radians(10)).all(), torch.rad2deg(rel[last])
    assert rel.max() > rel[last].max()  # the demos do turn on the way
    out = tmp_path / "diag.json"
    for method in ("ssm", "rcp"):
        ckpt = smoke_runs / "ur5" / method / "seed0" / "checkpoint_last.pt"
        run_main(diag, monkeypatch, ckpt, ur5_smoke_demos, "--probe-epochs", "2", "--out", out)
        report = json.loads(out.read_text())
        assert report["method"] == method and set(report["corr"]) == {"vx", "vy", "vz", "wx", "wy", "wz"}
        assert {"can_yaw_from_pooled_linear", "wz_l1_oracle_from_true_relative_yaw"} <= set(report["probes"])


def test_init_from_starts_a_new_run_from_another_runs_weights(ur5_smoke_demos, smoke_runs, tmp_path):
    """`rcp train --init-from RUN`: the new run starts from the source's last weights (a new schedule),
    at output stride 8 when asked, records the source and its digest, and a rerun continues it."""
    src = smoke_runs / "ur5" / "ssm" / "seed0"
    out = tmp_path / "ft" / "ur5" / "ssm" / "seed0"
    cfg = TrainConfig.from_profile("smoke", task="ur5", method="ssm", epochs=1, lr=0.0, output_stride=8,
                                   max_steps_per_epoch=1, init_from=str(src))
    train(cfg, ur5_smoke_demos, out, log=lambda s: None)
    source, done = load_checkpoint(src / "checkpoint_last.pt"), load_checkpoint(out / "checkpoint_last.pt")
    assert done["epoch"] == 0 and done["model_config"]["output_stride"] == 8
    learnt = [k for k in source["model"] if "running_" not in k and "num_batches" not in k]  # not BN statistics
    assert all(torch.equal(done["model"][k], source["model"][k]) for k in learnt)  # lr 0: as loaded
    meta = json.loads((out / "config.json").read_text())
    assert meta["init"].startswith(f"weights of {src / 'checkpoint_last.pt'} after epoch 1 (digest {source['digest'][:16]}")
    assert meta["train_config"]["init_from"] == str(src)
    with pytest.raises(ValueError, match="use the same --seed"):  # another seed holds out other episodes
        train(TrainConfig.from_profile("smoke", method="ssm", seed=1, init_from=str(src)), ur5_smoke_demos,
              tmp_path / "other", log=lambda s: None)
    with pytest.raises(CheckpointError, match="of method 'ssm', not 'rcp'"):
        train(TrainConfig.from_profile("smoke", method="rcp", init_from=str(src)), ur5_smoke_demos,
              tmp_path / "rcp", log=lambda s: None)
    assert not (tmp_path / "other").exists() and not (tmp_path / "rcp").exists()


def test_a_checkpoint_from_before_cross_negatives_resumes_only_with_the_paper_negatives(tmp_path):
    """Checkpoints written before the option existed have no `cross_negatives` key: they mean False."""
    from rcp_maniskill.training.workspace import check_resumable

    old = {k: v for k, v in _cfg("rcp", cross_negatives=False).to_dict().items() if k != "cross_negatives"}
    check_resumable({"train_config": old}, _cfg("rcp", cross_negatives=False), tmp_path / "c.pt")
    with pytest.raises(CheckpointError, match="cross_negatives=False \\(now True\\)"):
        check_resumable({"train_config": old}, _cfg("rcp", cross_negatives=True), tmp_path / "c.pt")
    ssm = {k: v for k, v in _cfg("ssm").to_dict().items() if k != "cross_negatives"}  # an SSM run is unaffected
    check_resumable({"train_config": ssm}, _cfg("ssm", cross_negatives=True), tmp_path / "c.pt")


@pytest.mark.slow
def test_ipa_diagnosis_reports_an_image_blind_encoder(ur5_smoke_demos, smoke_runs, tmp_path, monkeypatch):
    """`experiments/diagnose_ipa.py` runs on a checkpoint and its key number sees the shortcut: with the
    encoder made blind to the image (LayerNorm gain 0, so keys and values are constants), z is the
    same on a frame and on an empty background (cosine 1), which a trained encoder's z is not."""
    from rcp_maniskill.checkpoints import write_checkpoint

    diag = experiment("diagnose_ipa")
    ckpt_path = smoke_runs / "ur5" / "rcp" / "seed0" / "checkpoint_last.pt"
    out = tmp_path / "diag.json"
    run_main(diag, monkeypatch, ckpt_path, ur5_smoke_demos, "--frames", "16", "--out", out)
    seeing = json.loads(out.read_text())
    assert {"ipa_acc", "ipa_acc_arm", "ipa_acc_tool", "entropy", "argmax_histogram"} <= set(seeing)
    assert abs(sum(seeing["argmax_cells_from_tcp_cell"].values()) - 1.0) < 1e-6
    assert seeing["cos_z_frame_vs_empty_background"] < 0.999
    ckpt = load_checkpoint(ckpt_path)
    ckpt["model"]["kv.norm.weight"].zero_()
    write_checkpoint(tmp_path / "blind.pt", ckpt)  # a new digest: the file is what it claims to be
    blind = diag.diagnose(tmp_path / "blind.pt", [ur5_smoke_demos], frames=16)
    assert blind["cos_z_frame_vs_empty_background"] > 0.9999


@pytest.mark.slow
def test_contrastive_ab_trains_the_encoder_alone_and_reports(ur5_smoke_demos, tmp_path, monkeypatch):
    """`experiments/contrastive_ab.py` (the A/B of the negatives in results/NOTES.md) runs both arms and logs its probes."""
    ab = experiment("contrastive_ab")
    for cross in ("0", "1"):
        out = tmp_path / f"ab{cross}.jsonl"
        run_main(ab, monkeypatch, ur5_smoke_demos, "--cross", cross, "--steps", "4", "--every", "2", "--out", out,
                 "--image-size", "64", "--width", "16")
        rows = [json.loads(line) for line in out.read_text().splitlines()]
        assert [r["step"] for r in rows] == [0, 2, 4] and rows[2]["moco"] > 0
        assert {"ipa_acc", "ipa_acc_sd", "entropy", "cos_z_frame_vs_background"} <= set(rows[2])


def test_two_stage_rcp_trains_the_encoder_then_the_policy_on_it_frozen(ur5_smoke_demos, tmp_path):
    """`encoder_epochs`: the encoder stage (contrastive + mask losses, no policy) into <out>/encoder,
    then the policy stage into <out> on the encoder's best checkpoint, which it leaves unchanged
    (BatchNorm statistics included) while its own policy loss falls."""
    from rcp_maniskill.checkpoints import load_checkpoint, run_config
    from rcp_maniskill.layout import encoder_run

    steps = []
    cfg = _cfg("rcp", epochs=1, encoder_epochs=1, max_steps_per_epoch=60, ipa_mask_weight=1.0, warmup_epochs=0)
    train(cfg, ur5_smoke_demos, tmp_path / "run", log=lambda s: None, on_step=steps.append)
    enc_steps = [s for s in steps if s["run"].endswith("encoder")]
    pol_steps = [s for s in steps if not s["run"].endswith("encoder")]
    assert len(enc_steps) == len(pol_steps) == 60
    assert all("policy" not in s and {"moco", "recon", "mask"} <= set(s) for s in enc_steps)
    assert all(set(s) & {"moco", "recon", "mask"} == set() for s in pol_steps)
    assert sum(s["policy"] for s in pol_steps[-10:]) < 0.8 * sum(s["policy"] for s in pol_steps[:10])
    enc = load_checkpoint(encoder_run(tmp_path / "run") / "checkpoint_best.pt")
    pol = load_checkpoint(tmp_path / "run" / "checkpoint_last.pt")
    assert enc["train_config"]["rcp_stage"] == "encoder" and enc["train_config"]["epochs"] == 1
    assert pol["train_config"]["rcp_stage"] == "policy" and pol["model_config"]["stage"] == "policy"
    for k, v in enc["model"].items():
        if k.startswith(("rcp_trunk.", "kv.", "query.")):
            assert torch.equal(pol["model"][k], v), k  # frozen, running statistics too
    assert not torch.equal(pol["model"]["policy_trunk.0.weight"], enc["model"]["policy_trunk.0.weight"])
    assert run_config(tmp_path / "run")["encoder"]["digest"] == enc["digest"]
    assert "encoder trained first" in run_config(tmp_path / "run")["label"]


def test_the_policy_stage_refuses_a_foreign_encoder_and_may_start_its_trunk_from_it(ur5_smoke_demos, tmp_path):
    from rcp_maniskill.checkpoints import CheckpointError, load_checkpoint, run_config
    from rcp_maniskill.layout import encoder_run
    from rcp_maniskill.training.recipes import stage_config

    cfg = _cfg("rcp", epochs=2, encoder_epochs=1, max_steps_per_epoch=1)
    # `--rcp-stage encoder` alone trains the encoder epochs (1), not the policy's (2)
    train(dataclasses.replace(cfg, rcp_stage="encoder"), ur5_smoke_demos, encoder_run(tmp_path / "a"), log=lambda s: None)
    enc = str(encoder_run(tmp_path / "a") / "checkpoint_best.pt")
    assert load_checkpoint(enc)["train_config"]["epochs"] == 1
    for kw, named in ((dict(seed=1), "seed=0"), (dict(width=16), "width=32")):
        bad = dataclasses.replace(stage_config(_cfg("rcp", epochs=1, max_steps_per_epoch=1, **kw), "policy"), encoder_from=enc)
        with pytest.raises(CheckpointError, match=named):
            train(bad, ur5_smoke_demos, tmp_path / f"b{len(named)}{kw}", log=lambda s: None)
    with pytest.raises(ValueError, match="needs --encoder-from"):
        stage_config(cfg, "policy").validate()
    # a warm restart of the policy stage starts from the source's policy branch (lr 0: kept as loaded)
    policy = dataclasses.replace(stage_config(cfg, "policy"), encoder_from=enc, epochs=1)
    train(policy, ur5_smoke_demos, tmp_path / "p1", log=lambda s: None)
    train(dataclasses.replace(policy, init_from=str(tmp_path / "p1"), lr=0.0), ur5_smoke_demos, tmp_path / "p2",
          log=lambda s: None)
    p1, p2 = (load_checkpoint(tmp_path / p / "checkpoint_last.pt")["model"] for p in ("p1", "p2"))
    for k in ("policy_trunk.0.weight", "convs.0.weight", "head.net.0.weight"):
        assert torch.equal(p1[k], p2[k]), k
    # `policy_init = "encoder"`: the policy trunk starts as a copy of the encoder's (lr 0: kept as copied)
    warm = dataclasses.replace(policy, policy_init="encoder", lr=0.0)
    train(warm, ur5_smoke_demos, tmp_path / "w", log=lambda s: None)
    w, e = load_checkpoint(tmp_path / "w" / "checkpoint_last.pt")["model"], load_checkpoint(enc)["model"]
    convs = [k for k in e if k.startswith("rcp_trunk.") and k.endswith("weight") and e[k].ndim == 4]
    assert convs and all(torch.equal(w["policy_trunk." + k[len("rcp_trunk."):]], e[k]) for k in convs)
    assert not torch.equal(p1["policy_trunk.0.weight"], e["rcp_trunk.0.weight"])  # scratch: its own
    assert "policy trunk from the encoder's trunk" in run_config(tmp_path / "w")["init"]
    with pytest.raises(ValueError, match="--policy-init 'theta' is not one of scratch, encoder"):
        dataclasses.replace(warm, policy_init="theta").validate()


def test_warm_restarts_train_from_the_run_before_them(ur5_smoke_demos, tmp_path):
    """A recipe with `restarts`: each restart is a run of `restart_epochs` at `restart_lr` into
    `<out>/restart<k>`, from the weights of the run before it (lr 0: kept as loaded), recording the
    digest it loaded; `rcp eval` finds the last restart; a restart may start from shipped weights."""
    from rcp_maniskill.checkpoints import load_checkpoint, run_config
    from rcp_maniskill.layout import find_runs
    from rcp_maniskill.checkpoints import export_weights

    out = tmp_path / "ur5" / "ssm" / "seed0"
    cfg = _cfg("ssm", epochs=1, max_steps_per_epoch=1, restarts=2, restart_epochs=1, restart_lr=0.0)
    train(cfg, ur5_smoke_demos, out, log=lambda s: None)
    run, r1, r2 = (load_checkpoint(d / "checkpoint_last.pt") for d in (out, out / "restart1", out / "restart2"))
    learnt = [k for k in run["model"] if "running_" not in k and "num_batches" not in k]
    assert all(torch.equal(r2["model"][k], run["model"][k]) for k in learnt)  # lr 0 twice: as loaded
    assert r1["train_config"]["lr"] == 0.0 and r1["train_config"]["restarts"] == 0
    assert run_config(out / "restart2")["init_source"]["digest"] == r1["digest"]
    assert find_runs(tmp_path, "ur5") == [("ssm", 0, out / "restart2" / "checkpoint_best.pt")]
    shipped = tmp_path / "ssm.pt"
    export_weights(out, shipped)
    train(dataclasses.replace(cfg, restarts=0, lr=0.0, init_from=str(shipped)), ur5_smoke_demos, tmp_path / "f",
          log=lambda s: None)
    got = load_checkpoint(tmp_path / "f" / "checkpoint_last.pt")["model"]
    best = load_checkpoint(out / "checkpoint_best.pt")["model"]
    assert all(torch.equal(got[k], best[k].to(torch.bfloat16).float()) for k in learnt)  # the file's bf16 values
    assert run_config(tmp_path / "f")["init_source"]["file"] == str(shipped)
    with pytest.raises(ValueError, match="--restart-epochs 0 must be at least 1"):
        _cfg("ssm", restarts=1).validate()


def test_the_tool_supervised_ipa_targets_the_robot_around_its_tcp(ur5_smoke_demos, tmp_path):
    """`--ipa-target tool`: the mask loss's target is the part of the (shifted, or pasted) robot
    around the projected TCP; the images are those of the arm target, and a run logs, labels and
    records the variant."""
    from rcp_maniskill.data.dataset import load_demos
    from rcp_maniskill.checkpoints import run_config

    data = load_demos(ur5_smoke_demos)
    arm_cfg = _cfg("rcp", ipa_mask_weight=1.0, image_size=64)
    tool_cfg = dataclasses.replace(arm_cfg, ipa_target="tool")
    idx = torch.arange(16)
    arm = _train_batch(data, idx, arm_cfg)
    tool = _train_batch(data, idx, tool_cfg)
    for k in ("x", "x_anchor", "x_pos"):
        assert torch.equal(arm[k], tool[k]), k
    for k in ("x_target", "anchor_target"):
        t, a = tool[k], arm[k]
        assert t.flatten(1).any(1).float().mean() >= 0.75, k  # the tool is in view (or hidden by the distractor)
        assert t.sum() < 0.5 * a.sum() and (t & a).sum() >= 0.9 * t.sum(), k  # a small part of the arm
    train(dataclasses.replace(tool_cfg, max_steps_per_epoch=4), ur5_smoke_demos, tmp_path / "run", log=lambda s: None)
    m = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    assert 0.0 <= m["ipa_acc_tool"] <= 1.0 and m["train_mask"] > 0
    cfg = run_config(tmp_path / "run")
    assert cfg["train_config"]["ipa_target"] == "tool" and "mask-supervised IPA (tool)" in cfg["label"]


@pytest.mark.parametrize("target", ["tool_cell", "tcp"])
def test_a_single_cell_ipa_target_is_one_cell_at_the_tcp(ur5_smoke_demos, tmp_path, target):
    """`--ipa-target tool_cell | tcp`: the target is one cell per frame, at the projected TCP (the
    cell of the TCP itself, or the one holding most of the tool around it), shifted with the frame
    and pasted with the robot; a run labels the variant and reports how often the argmax is there."""
    from rcp_maniskill.data.dataset import load_demos
    from rcp_maniskill.metrics import single_target_cell
    from rcp_maniskill.checkpoints import run_config

    data = load_demos(ur5_smoke_demos)
    cfg = _cfg("rcp", ipa_mask_weight=1.0, image_size=64, ipa_target=target, max_shift=0.0)
    idx = torch.arange(16)
    b = _train_batch(data, idx, cfg)
    cells = single_target_cell(b["x_target"], 4, 4)
    assert torch.equal(cells.sum(1), torch.ones(16, dtype=torch.long))  # one cell each (the TCP is in view)
    col, row = (data.tcp_pixels(64)[idx] / 16).floor().long().clamp(0, 3).unbind(1)
    away = (cells.view(16, 4, 4).nonzero()[:, 1:] - torch.stack([row, col], 1)).abs().amax(1)
    assert (away <= 1).all() and (away == 0).float().mean() >= 0.5  # at the TCP or beside it
    assert single_target_cell(b["anchor_target"], 4, 4).sum(1).float().mean() >= 0.75  # pasted with its robot
    assert not single_target_cell(torch.zeros(2, 64, 64, dtype=torch.bool), 4, 4).any()  # no pixels: no target
    train(dataclasses.replace(cfg, max_steps_per_epoch=2), ur5_smoke_demos, tmp_path / "run", log=lambda s: None)
    m = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    assert 0.0 <= m["ipa_acc_tcp"] <= 1.0 and 0.0 <= m["ipa_acc_tool_cell"] <= 1.0 and m["train_mask"] > 0
    label = {"tool_cell": "mask-supervised IPA (tool cell)", "tcp": "mask-supervised IPA (TCP cell)"}[target]
    assert label in run_config(tmp_path / "run")["label"]
