"""Exports for other frameworks, read back against the published layouts."""

import json
import os

import numpy as np
import pytest

from forkctl import KNOWN, Command, KinematicSim
from forkctl.cli import main
from forkctl.data import DatasetRecorder, read_run
from forkctl.data.export import ExportError, export_lerobot, export_robomimic
from forkctl.sim.camera import TopViewCamera

av = pytest.importorskip("av")
pq = pytest.importorskip("pyarrow.parquet")
h5py = pytest.importorskip("h5py")

# LeRobotDataset v3.0 (lerobot's CODEBASE_VERSION "v3.0", create_empty_dataset_info and
# the episode-metadata columns its loader reads).
INFO_KEYS = {
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits",
    "data_path", "video_path", "features",
}  # fmt: skip
DEFAULT_FEATURES = {
    "timestamp": ("float32", [1]),
    "frame_index": ("int64", [1]),
    "episode_index": ("int64", [1]),
    "index": ("int64", [1]),
    "task_index": ("int64", [1]),
}
EPISODE_COLUMNS = {
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
    "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
    "meta/episodes/file_index", "videos/observation.images.top/chunk_index",
    "videos/observation.images.top/file_index", "videos/observation.images.top/from_timestamp",
    "videos/observation.images.top/to_timestamp",
}  # fmt: skip
VIDEO_INFO = {
    "video.height", "video.width", "video.codec", "video.pix_fmt", "video.is_depth_map",
    "video.fps", "video.channels", "has_audio",
}  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Three recorded runs of different lengths with 32² images, poses and commands."""
    root = tmp_path_factory.mktemp("export") / "ds"
    recorder = DatasetRecorder(root=root)
    sim = KinematicSim(camera=TopViewCamera(resolution=32))
    for r, steps in enumerate((9, 12, 7)):
        observation = sim.reset(KNOWN[10 * r], seed=r)
        with recorder.new_run(KNOWN[10 * r], r, "scripted") as run:
            for k in range(steps):
                command = Command(0.3 + 0.05 * k, 0.4 * np.sin(k + r))
                run.record(observation, command)
                observation = sim.step(command).observation
            run.save("success" if r == 1 else "timeout")
    recorder.close()
    return root, [read_run(root / f"run_000{k}") for k in (1, 2, 3)]


def _decode(path):
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


@pytest.mark.parametrize("video", ["lossless", "h264"])
def test_lerobot_v3_layout_values_and_frames(dataset, tmp_path, video):
    root, runs = dataset
    out = tmp_path / "lerobot"
    report = export_lerobot(root, out, video=video, progress=False)
    assert report.episodes == 3 and report.frames == 28
    info = json.loads((out / "meta" / "info.json").read_text())
    assert set(info) == INFO_KEYS and info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["total_episodes"] == 3 and info["total_frames"] == 28
    assert info["splits"] == {"train": "0:3"}
    features = info["features"]
    for key, (dtype, shape) in DEFAULT_FEATURES.items():
        assert features[key]["dtype"] == dtype and features[key]["shape"] == shape
    assert features["observation.state"]["names"] == [
        "linear_velocity", "angular_velocity", "x", "y", "yaw",
    ]  # fmt: skip
    assert features["action"] == {"dtype": "float32", "shape": [2], "names": ["speed", "steer"]}
    image = features["observation.images.top"]
    assert image["dtype"] == "video" and image["shape"] == [32, 32, 3]
    assert image["names"] == ["height", "width", "channels"] and set(image["info"]) == VIDEO_INFO

    data = pq.read_table(out / info["data_path"].format(chunk_index=0, file_index=0))
    assert set(data.column_names) == set(features) - {"observation.images.top"}
    assert data.schema.field("timestamp").type == "float"
    actions = np.array(data.column("action").to_pylist(), np.float32)
    states = np.array(data.column("observation.state").to_pylist(), np.float32)
    recorded = np.concatenate([r.commands for r in runs]).astype(np.float32)
    assert np.array_equal(actions, recorded)
    truth = np.concatenate([np.hstack([r.twists, r.poses]) for r in runs]).astype(np.float32)
    assert np.array_equal(states, truth)
    assert data.column("index").to_pylist() == list(range(28))
    assert data.column("episode_index").to_pylist() == [0] * 9 + [1] * 12 + [2] * 7
    assert data.column("frame_index").to_pylist()[9:12] == [0, 1, 2]

    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert EPISODE_COLUMNS <= set(episodes.column_names)
    rows = episodes.to_pylist()
    assert [(r["dataset_from_index"], r["dataset_to_index"]) for r in rows] == [
        (0, 9), (9, 21), (21, 28),
    ]  # fmt: skip
    assert rows[1]["tasks"] == [json.loads(json.dumps(rows[1]["tasks"]))[0]]
    tasks = pq.read_table(out / "meta" / "tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0]
    assert b"pandas" in tasks.schema.metadata  # the task strings restore as the index

    frames = _decode(out / info["video_path"].format(
        video_key="observation.images.top", chunk_index=0, file_index=0
    ))  # fmt: skip
    images = np.concatenate([r.images for r in runs])
    assert frames.shape == images.shape
    for row, run in zip(rows, runs):  # each episode's span in the file holds its frames
        start = round(row["videos/observation.images.top/from_timestamp"] * 10)
        stop = round(row["videos/observation.images.top/to_timestamp"] * 10)
        assert stop - start == len(run)
    error = np.abs(frames.astype(int) - images)
    if video == "lossless":
        assert error.max() == 0
    else:  # H.264 yuv420p at CRF 18 on 32² images with sharp edges
        assert error.mean() < 3.0

    stats = json.loads((out / "meta" / "stats.json").read_text())
    for key in ("observation.state", "action", "observation.images.top", *DEFAULT_FEATURES):
        assert {"min", "max", "mean", "std", "count"} <= set(stats[key])
    assert np.allclose(stats["action"]["mean"], recorded.mean(0), atol=1e-6)
    assert np.array(stats["observation.images.top"]["mean"]).shape == (3, 1, 1)
    assert np.allclose(
        np.array(stats["observation.images.top"]["mean"]).ravel(),
        (images.reshape(-1, 3) / 255.0).mean(0),
    )


def test_robomimic_layout_and_values(dataset, tmp_path):
    root, runs = dataset
    report = export_robomimic(root, tmp_path / "rm", progress=False)
    with h5py.File(report.out) as handle:
        data = handle["data"]
        assert data.attrs["total"] == 28
        env = json.loads(data.attrs["env_args"])
        assert env["env_name"] == "forkctl/PalletPickup-v0" and "env_kwargs" in env
        assert sorted(data) == ["demo_0", "demo_1", "demo_2"]
        for k, run in enumerate(runs):
            demo = data[f"demo_{k}"]
            assert demo.attrs["num_samples"] == len(run)
            assert np.array_equal(demo["actions"][:], run.commands.astype(np.float32))
            assert np.array_equal(demo["obs/top_image"][:], run.images)
            assert np.array_equal(demo["obs/twist"][:], run.twists.astype(np.float32))
            assert np.array_equal(demo["next_obs/pose"][:-1], demo["obs/pose"][1:])
            assert demo["dones"][-1] == 1 and demo["dones"][:-1].sum() == 0
            assert demo["rewards"][-1] == (1.0 if k == 1 else 0.0)
        train = {name.decode() for name in handle["mask/train"][:]}
        valid = {name.decode() for name in handle["mask/valid"][:]}
        assert train | valid == set(data) and not train & valid and len(valid) == 1


def test_export_refuses_a_non_empty_folder_and_an_empty_dataset(dataset, tmp_path, capsys):
    root, _ = dataset
    out = tmp_path / "mine"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code = main(["export", str(root), "--format", "robomimic", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "--force" in err and (out / "keep.txt").exists()
    assert main(["export", str(root), "--format", "lerobot", "--out", str(out), "--force",
                 "--no-progress"]) == 0  # fmt: skip
    assert "3 episodes, 28 frames" in capsys.readouterr().out
    DatasetRecorder(root=tmp_path / "empty").close()
    with pytest.raises(ExportError, match="no runs"):
        export_robomimic(tmp_path / "empty", tmp_path / "x", progress=False)


@pytest.mark.parametrize("where", ["the dataset", "its parent", "inside it"])
def test_an_export_over_its_own_dataset_is_refused_and_the_dataset_kept(
    dataset, where, capsys, tmp_path
):
    import shutil

    from forkctl.cli import main

    copy = tmp_path / "parent" / "ds"  # a copy: the module's dataset serves other tests
    shutil.copytree(dataset[0], copy)
    out = {"the dataset": copy, "its parent": copy.parent, "inside it": copy / "lerobot"}[where]
    before = sorted(p.relative_to(copy) for p in copy.rglob("*"))
    code = main(["export", str(copy), "--format", "lerobot", "--out", str(out), "--force"])
    assert code == 2
    error = capsys.readouterr().err.strip()
    assert "must go to a folder apart from it" in error and "\n" not in error
    assert sorted(p.relative_to(copy) for p in copy.rglob("*")) == before


def test_a_run_whose_checksum_no_longer_matches_is_left_out_with_a_warning(dataset, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(dataset[0], copy)
    bag = next(p for p in sorted((copy / "run_0002").rglob("*")) if p.suffix == ".mcap")
    data = bytearray(bag.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside the second run
    bag.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="left out .*run_0002: damaged"):
        report = export_robomimic(copy, tmp_path / "rm", progress=False)
    with h5py.File(report.out) as handle:
        assert sorted(handle["data"]) == ["demo_0", "demo_1"]  # runs 1 and 3
        assert handle["data"].attrs["total"] == 28 - 12


@pytest.mark.parametrize("fmt", ["lerobot", "robomimic"])
def test_an_interrupted_export_leaves_the_earlier_one_and_no_partial_under_its_name(
    dataset, tmp_path, monkeypatch, fmt
):
    """Written whole or not at all: an interrupt mid-export (here in the last run), even
    with --force over an earlier export, leaves the earlier one as it was."""
    import forkctl.data.export as export

    dataset, _ = dataset
    out = tmp_path / "out"
    export.EXPORTERS[fmt](dataset, out, progress=False)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    calls = []
    real = export.read_run

    def interrupted_in_the_third(path, topics):
        calls.append(path)
        if len(calls) == 3:
            raise KeyboardInterrupt("SIGINT")
        return real(path, topics)

    monkeypatch.setattr(export, "read_run", interrupted_in_the_third)
    with pytest.raises(KeyboardInterrupt):
        export.EXPORTERS[fmt](dataset, out, force=True, progress=False)
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []


def test_what_a_killed_export_left_inside_its_folder_is_cleared_by_the_next(dataset, tmp_path):
    import subprocess
    import sys

    import forkctl.data.export as export

    dataset, _ = dataset
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a process id that no process holds now
    out = tmp_path / "out"
    (out / f".export.{dead.pid}-1.partial" / "data").mkdir(parents=True)
    (out / f".export.{dead.pid}-1.replaced").mkdir()
    alive = out / f".export.{os.getpid()}-2.partial"  # a live writer's: never touched
    alive.mkdir()
    export.export_robomimic(dataset, out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == [alive.name, "forkctl.hdf5"]


@pytest.mark.parametrize("fmt", ["lerobot", "robomimic"])
def test_a_full_disk_during_an_export_is_one_line_and_leaves_the_earlier_one(
    dataset, tmp_path, monkeypatch, capsys, fmt
):
    import forkctl.data.export as export
    from forkctl.cli import main

    dataset, _ = dataset
    out = tmp_path / "out"
    export.EXPORTERS[fmt](dataset, out, progress=False)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    calls, real = [], export.read_run

    def full_in_the_last(path, topics):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(path, topics)

    monkeypatch.setattr(export, "read_run", full_in_the_last)
    argv = ["export", str(dataset), "--format", fmt, "--out", str(out), "--force"]
    assert main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "No space left on device" in err
    assert f"{out} is as it was" in err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []
