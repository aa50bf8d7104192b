"""`rcp collect`: ManiSkill-format demos, replayable, resumable after SIGKILL, deterministic."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import make_env, one_line_error, rcp

from rcp_maniskill.config.collect import CollectConfig
from rcp_maniskill.demos.collect import collect
from rcp_maniskill.demos.storage import DatasetError

RCP = [sys.executable, "-m", "rcp_maniskill.cli"]


def _collect(task, out, workers=1, seed=0):
    cfg = CollectConfig.from_profile("smoke", task=task, seed=seed)
    return collect(cfg, out, workers=workers)


@pytest.fixture(scope="module")
def demos(tmp_path_factory, ur5_smoke_demos, panda_smoke_demos):
    """3 smoke demos per task; the Panda's with two worker processes."""
    root = tmp_path_factory.mktemp("demos")
    shutil.copytree(ur5_smoke_demos, root / "ur5")
    shutil.copytree(panda_smoke_demos, root / "panda")
    return root


def _actions(path):
    with h5py.File(Path(path) / "trajectory.h5", "r") as f:
        return {k: f[k]["actions"][()] for k in f}


@pytest.mark.parametrize("task", ["ur5", "panda"])
def test_files_follow_maniskills_trajectory_format(demos, task):
    d = demos / task
    meta = json.loads((d / "trajectory.json").read_text())
    assert meta["env_info"]["env_id"] == {"ur5": "RcpReachUR5-v1", "panda": "RcpReachPanda-v1"}[task]
    assert meta["env_info"]["env_kwargs"]["control_mode"] == "pd_ee_twist"
    assert len(meta["episodes"]) == 3 and not (d / "parts").exists()
    with h5py.File(d / "trajectory.h5", "r") as f:
        assert sorted(f) == ["traj_0", "traj_1", "traj_2"]
        for ep in meta["episodes"]:
            assert set(ep) >= {"episode_id", "episode_seed", "reset_kwargs", "control_mode", "elapsed_steps", "success"}
            assert ep["reset_kwargs"]["seed"] == ep["episode_seed"] and ep["success"]
            g = f[f"traj_{ep['episode_id']}"]
            T = ep["elapsed_steps"]
            assert 10 <= T <= 60
            assert g["actions"].shape == (T, 6) and g["actions"].dtype == np.float32
            for k in ("terminated", "truncated", "success"):
                assert g[k].shape == (T,) and g[k].dtype == bool
            assert g["success"][-1] and g["terminated"][-1]
            o = g["obs"]
            assert o["rgb"].shape == (T + 1, 64, 64, 3) and o["rgb"].dtype == np.uint8
            assert o["rgb"].compression == "gzip" and o["robot_mask"].compression == "gzip"
            assert o["robot_mask"].shape == (T + 1, 64, 64) and o["robot_mask"].dtype == bool
            assert o["proprio"].shape[0] == T + 1 and o["proprio"].dtype == np.float32
            assert o["target_pose"].shape == (T + 1, 7)
            assert g["env_states/articulations"][list(g["env_states/articulations"])[0]].shape[0] == T + 1
    with h5py.File(d / "backgrounds.h5", "r") as f:
        assert f["rgb"].shape[0] >= 1 and f["rgb"].shape[1:] == (64, 64, 3)


@pytest.mark.parametrize("task", ["ur5", "panda"])
def test_masks_are_the_robot_and_actions_replay_to_success(demos, task):
    d = demos / task
    meta = json.loads((d / "trajectory.json").read_text())
    env = make_env(task, image_size=64)
    try:
        with h5py.File(d / "trajectory.h5", "r") as f:
            for ep in meta["episodes"]:
                g = f[f"traj_{ep['episode_id']}"]
                masks = g["obs/robot_mask"][()]
                assert masks.reshape(len(masks), -1).any(1).all(), "a frame with an empty robot mask"
                obs, _ = env.reset(seed=ep["episode_seed"])
                cam = obs["sensor_data"]["base_camera"]
                seg = cam["segmentation"][0, ..., 0]
                robot = torch.isin(seg, env.unwrapped.robot_seg_ids.to(seg.dtype)).numpy()
                np.testing.assert_array_equal(masks[0], robot)
                np.testing.assert_array_equal(g["obs/rgb"][0], cam["rgb"][0].numpy())
                for a in g["actions"][()]:
                    _, _, _, _, info = env.step(a)
                assert info["success"].item()
    finally:
        env.close()


@pytest.mark.slow
def test_maniskill_replay_trajectory_tool_replays_the_file(demos, tmp_path):
    src = demos / "ur5"
    shutil.copytree(src, tmp_path / "ur5")  # the tool may write next to the file
    code = ("import sys, rcp_maniskill.tasks\n"
            "from mani_skill.trajectory.replay_trajectory import main, parse_args\n"
            "main(parse_args(sys.argv[1:]))\n")
    r = subprocess.run([sys.executable, "-c", code, "--traj-path", str(tmp_path / "ur5" / "trajectory.h5"),
                        "-b", "physx_cpu"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "3/3" in r.stdout + r.stderr


@pytest.mark.slow
def test_resume_after_sigkill_gives_the_same_demos(demos, tmp_path):
    out = tmp_path / "killed"
    cmd = [*RCP, "collect", "--task", "ur5", "--profile", "smoke", "--seed", "0", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and not list((out / "parts").glob("traj_*.h5")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert list((out / "parts").glob("traj_*.h5")), "no part was written before the kill"
    assert not (out / "trajectory.h5").exists()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    clean, resumed = _actions(demos / "ur5"), _actions(out)
    assert clean.keys() == resumed.keys()
    for k in clean:
        np.testing.assert_array_equal(clean[k], resumed[k])  # bit for bit


def test_same_seed_same_demos_across_worker_counts(demos, tmp_path):
    _collect("panda", tmp_path / "one", workers=1)
    a, b = _actions(demos / "panda"), _actions(tmp_path / "one")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    with h5py.File(demos / "panda" / "trajectory.h5", "r") as f, h5py.File(tmp_path / "one" / "trajectory.h5", "r") as g:
        np.testing.assert_array_equal(f["traj_1/obs/rgb"][()], g["traj_1/obs/rgb"][()])


def test_other_seed_other_demos(demos, tmp_path):
    a = _actions(demos / "ur5")
    _collect("ur5", tmp_path / "s1", seed=1)
    b = _actions(tmp_path / "s1")
    assert not np.array_equal(a["traj_0"][:5], b["traj_0"][:5])


def test_corrupt_file_is_rejected_with_one_line_and_left_untouched(demos, tmp_path):
    out = tmp_path / "bad"
    shutil.copytree(demos / "ur5", out)
    h5 = out / "trajectory.h5"
    data = h5.read_bytes()
    h5.write_bytes(data[: len(data) // 2])  # truncated
    before = h5.read_bytes()
    assert "truncated or corrupt" in one_line_error(rcp("collect", "--task", "ur5", "--profile", "smoke", "--out", out))
    assert h5.read_bytes() == before
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        _collect("ur5", out)


def test_existing_dataset_of_another_config_is_refused(demos):
    with pytest.raises(DatasetError, match="choose another --out"):
        _collect("ur5", demos / "ur5", seed=5)


def test_rerun_of_a_finished_dataset_is_a_no_op(demos):
    h5 = demos / "ur5" / "trajectory.h5"
    mtime = h5.stat().st_mtime_ns
    _collect("ur5", demos / "ur5")
    assert h5.stat().st_mtime_ns == mtime


def test_inspect_prints_statistics_and_writes_a_contact_sheet(demos, tmp_path):
    sheet = tmp_path / "sheet.png"
    r = rcp("inspect", demos / "ur5", "--sheet", sheet)
    assert r.exit_code == 0, r.output
    assert "3 episodes" in r.stdout and "failure rate" in r.stdout and "wz" in r.stdout
    assert sheet.exists() and sheet.stat().st_size > 10_000


def test_inspect_of_a_missing_dataset_is_one_line(tmp_path):
    assert "rcp collect" in one_line_error(rcp("inspect", tmp_path / "nothing"))


def test_merged_demos_keep_the_parts_compression_and_order(demos):
    """The merge copies each part's compressed chunks (H5Ocopy): the frames stay gzip, one chunk per
    frame, and a demo's datasets keep their order (ManiSkill's trajectory layout)."""
    with h5py.File(demos / "ur5" / "trajectory.h5", "r") as f:
        rgb = f["traj_0/obs/rgb"]
        assert rgb.compression == "gzip" and rgb.chunks == (1, *rgb.shape[1:])
        assert list(f["traj_0"].keys())[:2] == ["obs", "actions"]
        assert len(f["traj_0/actions"]) + 1 == len(rgb)


def test_each_rendering_worker_gets_its_share_of_the_cores():
    """N workers with the default N-thread pools oversubscribe the cores N-fold (measured 1.5x
    slower collection on 2 cores); each worker caps torch and lavapipe at its share."""
    from rcp_maniskill.system import threads_per_worker

    cores = os.cpu_count()
    assert threads_per_worker(1) == cores and threads_per_worker(cores) == 1 and threads_per_worker(4 * cores) == 1
    code = ("import os, torch; from rcp_maniskill.system import limit_threads; limit_threads(1); "
            "print(torch.get_num_threads(), os.environ['LP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.stdout.split() == ["1", "1"], out.stderr
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**env, "LP_NUM_THREADS": "3"})
    assert out.stdout.split() == ["1", "3"], out.stderr  # the user's setting is kept


@pytest.mark.parametrize("task", ["ur5", "panda"])
def test_the_demos_record_the_camera_training_projects_the_tcp_through(request, task):
    """`trajectory.json` holds the base camera (`rcp.camera`): its matrices are the task class's to
    the bit, and the TCP pixels training reads off the file are those projected through the task
    class as before (no look-up through ManiSkill's registry)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    import rcp_maniskill.tasks  # noqa: F401  (registers the tasks)
    from rcp_maniskill.data.camera import BaseCamera
    from rcp_maniskill.data.dataset import load_demos
    from rcp_maniskill.geometry import look_at_camera, project_points

    d = request.getfixturevalue(f"{task}_smoke_demos")
    meta = json.loads((d / "trajectory.json").read_text())
    camera = BaseCamera.from_json(meta["rcp"]["camera"])
    cls = REGISTERED_ENVS[meta["env_info"]["env_id"]].cls
    assert camera == BaseCamera.of_task(cls)
    for size in (64, 128):
        K, E = camera.matrices(size)
        K_task, E_task = look_at_camera(cls.camera_eye, cls.camera_target, cls.camera_fov, size)
        assert np.array_equal(K, K_task) and np.array_equal(E, E_task)
    data = load_demos(d)
    assert data.camera == camera
    tcp = data.proprio[:, cls.PROPRIO_TCP_XYZ].double().numpy()
    before = project_points(tcp + np.asarray(cls.robot_base), *look_at_camera(cls.camera_eye, cls.camera_target,
                                                                               cls.camera_fov, 64))
    assert torch.equal(data.tcp_pixels(64), torch.from_numpy(before).float())


def test_the_camera_record_is_not_part_of_the_fingerprint(ur5_smoke_demos, tmp_path):
    """Demos collected before the camera was recorded load alike (their task's camera) with the same
    `data_fingerprint`; a camera record that differs moves the TCP pixels but not the fingerprint:
    the fingerprint every cell and shipped weight records hashes the labels only."""
    from rcp_maniskill.data.dataset import data_fingerprint, load_demos, load_split

    variants = {}
    for name, edit in (("old", lambda cam: None), ("moved", lambda cam: {**cam, "eye": [e + 0.1 for e in cam["eye"]]})):
        d = tmp_path / name
        shutil.copytree(ur5_smoke_demos, d)
        meta = json.loads((d / "trajectory.json").read_text())
        camera = edit(meta["rcp"].pop("camera"))
        if camera is not None:
            meta["rcp"]["camera"] = camera
        (d / "trajectory.json").write_text(json.dumps(meta))
        variants[name] = load_demos(d)
    new = load_demos(ur5_smoke_demos)
    old, moved = variants["old"], variants["moved"]
    assert data_fingerprint(new) == data_fingerprint(old) == data_fingerprint(moved)
    assert load_split(ur5_smoke_demos, 0.34, 0)[2] == load_split(tmp_path / "old", 0.34, 0)[2] == data_fingerprint(new)
    assert old.camera == new.camera and torch.equal(old.tcp_pixels(64), new.tcp_pixels(64))
    assert moved.camera != new.camera and not torch.equal(moved.tcp_pixels(64), new.tcp_pixels(64))
