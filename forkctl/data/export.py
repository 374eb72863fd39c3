"""Exporting a forkctl dataset for other imitation-learning frameworks.

Two formats, written without the frameworks themselves (``lerobot`` pins old torch and
PyAV versions on Python 3.11; robomimic is not needed to write its files):

- **LeRobotDataset v3.0** (pyarrow, PyAV), the layout of ``lerobot``'s
  ``CODEBASE_VERSION = "v3.0"``: ``meta/info.json`` (features with dtype, shape and
  names, path templates, chunk settings), ``meta/stats.json``, ``meta/tasks.parquet``,
  ``meta/episodes/chunk-000/file-000.parquet`` (one row per episode: length, its rows
  in the data files, its span in the video files, per-episode statistics),
  ``data/chunk-000/file-000.parquet`` (``timestamp``, ``frame_index``,
  ``episode_index``, ``index``, ``task_index``, ``observation.state``, ``action``) and
  the top view as ``videos/observation.images.top/chunk-000/file-000.mp4``, several
  episodes per file as v3.0 packs them. Files roll over at the format's default sizes.
- **robomimic HDF5** (h5py): ``data`` with ``total`` and ``env_args`` (JSON naming
  forkctl's Gymnasium environment), ``data/demo_i`` with ``num_samples``, ``actions``,
  ``rewards``, ``dones``, ``states``, ``obs/…`` and ``next_obs/…``, and the filter keys
  ``mask/train`` and ``mask/valid``.

The state is the measured twist (linear m/s, angular rad/s) and, where the run recorded
ground truth, the truck's pose (x, y, yaw); the action is the normalized command
(speed, steer), exactly as recorded (float32). Video: H.264 (``libx264``, yuv420p,
CRF 18, a key frame every 2 frames for random access), or ``video="lossless"``:
``libx264rgb`` at CRF 0, bit-exact RGB.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from forkctl.data.reader import RunData, read_run
from forkctl.data.recorder import Topics, read_dataset_index, run_digest
from forkctl.files import own_entries, refuse_overlap, temporary_beside, user_entries
from forkctl.signals import raise_if_interrupted
from forkctl.types import UserError

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (lerobot's DEFAULT_CHUNK_SIZE)
DATA_FILE_MB = 100  # lerobot's DEFAULT_DATA_FILE_SIZE_IN_MB
VIDEO_FILE_MB = 200  # lerobot's DEFAULT_VIDEO_FILE_SIZE_IN_MB
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
IMAGE_KEY = "observation.images.top"
DEFAULT_TASK = "Drive the forks into the pallet's pockets and stop there."
VIDEO_SETTINGS = {
    "h264": {"codec": "libx264", "pix_fmt": "yuv420p", "options": {"crf": "18", "g": "2"}},
    "lossless": {"codec": "libx264rgb", "pix_fmt": "rgb24", "options": {"crf": "0", "g": "2"}},
}


class ExportError(UserError):
    """A dataset that cannot be exported as asked (the message says why)."""


@dataclass
class ExportReport:
    """What an export wrote: episodes, frames, bytes and seconds."""

    format: str
    out: Path
    episodes: int
    frames: int
    bytes: int
    seconds: float
    files: list[str] = field(default_factory=list)

    def summary(self) -> str:
        rate = self.frames / self.seconds if self.seconds else float("inf")
        return (
            f"{self.format}: {self.episodes} episodes, {self.frames} frames → {self.out} "
            f"({self.bytes / 1e6:.1f} MB, {self.seconds:.1f} s, {rate:,.0f} frames/s)"
        )


def _runs(dataset: str | Path) -> tuple[list[Path], list[dict], Topics]:
    """The dataset's runs to export: each checked against the SHA-256 recorded when it
    was written, as the cache checks it; a damaged run is left out with a warning."""
    root = Path(dataset)
    index = read_dataset_index(root)
    if not index["runs"]:
        raise ExportError(f"{root}: the dataset has no runs to export")
    paths, entries = [], []
    for entry in index["runs"]:
        path = root / entry["path"]
        recorded = entry.get("sha256")
        if recorded and path.exists() and run_digest(path) != recorded:
            warnings.warn(
                f"export: left out {path}: damaged: its contents differ from the SHA-256 "
                "recorded when it was written",
                stacklevel=3,
            )
            continue
        paths.append(path)
        entries.append(entry)
    if not paths:
        raise ExportError(f"{root}: every run is damaged; nothing to export")
    return paths, entries, Topics(**index.get("topics", {}))


def _state(run: RunData) -> tuple[np.ndarray, list[str]]:
    names = ["linear_velocity", "angular_velocity"]
    if len(run.poses) == len(run):
        return np.hstack([run.twists, run.poses]).astype(np.float32), [*names, "x", "y", "yaw"]
    return run.twists.astype(np.float32), names


def _fps(run: RunData) -> int:
    if len(run) < 2:
        return 10
    return int(round(1.0 / float(np.median(np.diff(run.times)))))


@contextlib.contextmanager
def _staged(out: Path, force: bool, dataset: str | Path) -> Iterator[Path]:
    """A fresh hidden folder inside ``out`` to write the export into. When the block
    finishes, its entries take the place of ``out``'s (an earlier export there, allowed
    by ``force``, is replaced only then); on an error, a full disk or an interrupt it is
    removed and ``out`` is as it was: no partial export ever lies under the name given,
    and nothing is written outside ``out``."""
    refuse_overlap(out, [("dataset", dataset)], "export")
    if out.is_symlink():
        raise ExportError(f"{out} is a symbolic link; refusing to write through it")
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out} is a file; an export is a folder: choose another --out")
    if out.exists() and user_entries(out) and not force:
        raise ExportError(f"{out} is not empty; pass --force to replace it")
    created = not out.exists()
    if not created:
        _clear_dead_staging(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        staged = temporary_beside(out / "export")
        staged.mkdir()
    except OSError as error:
        raise ExportError(f"cannot write the export ({error.strerror}): {out}") from None
    try:
        yield staged
        _swap_in(out, staged)
    except OSError as error:  # a full disk, a permission: one line, nothing half written
        shutil.rmtree(staged, ignore_errors=True)
        kept = f"nothing was written to {out}" if created else f"{out} is as it was"
        raise ExportError(f"cannot write the export ({error.strerror}); {kept}") from None
    except BaseException:
        shutil.rmtree(staged, ignore_errors=True)
        raise
    finally:
        if created:
            with contextlib.suppress(OSError):  # empty: the export did not happen
                out.rmdir()


def _clear_dead_staging(out: Path) -> None:
    """Remove what an export killed outright (``kill -9``, a power cut) left in ``out``: its
    hidden ``.export.PID-….partial`` and ``.replaced`` folders, when process PID is gone."""
    for name in own_entries(out):
        if not name.startswith(".export."):
            continue
        try:
            pid = int(name.split(".")[2].split("-")[0])
            os.kill(pid, 0)  # signal 0: only asks whether the process exists
        except ProcessLookupError:
            shutil.rmtree(out / name, ignore_errors=True)
        except (ValueError, IndexError, OSError):  # OSError: PermissionError too
            continue  # not ours to judge, or another user's live process


def _swap_in(out: Path, staged: Path) -> None:
    """Put ``staged``'s entries in place of ``out``'s own (set aside first, removed last):
    renames only, undone in reverse on any error or interrupt."""
    aside = staged.with_suffix(".replaced")
    aside.mkdir()
    moves: list[tuple[Path, Path]] = []
    try:
        for entry in user_entries(out):
            os.replace(entry, aside / entry.name)
            moves.append((entry, aside / entry.name))
        for entry in sorted(staged.iterdir()):
            os.replace(entry, out / entry.name)
            moves.append((entry, out / entry.name))
    except BaseException:
        for source, target in reversed(moves):
            os.replace(target, source)
        aside.rmdir()
        raise
    staged.rmdir()
    shutil.rmtree(aside)


def _numeric_stats(values: np.ndarray) -> dict[str, list]:
    values = values.reshape(len(values), -1).astype(np.float64)
    return {
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "count": [len(values)],
    }


class _Moments:
    """Running per-column min, max, mean and std (Chan et al.'s parallel update)."""

    def __init__(self) -> None:
        self.n, self.mean, self.m2, self.low, self.high = 0, None, None, None, None

    def add(self, values: np.ndarray) -> None:
        values = values.astype(np.float64)
        n, mean = len(values), values.mean(0)
        m2 = ((values - mean) ** 2).sum(0)
        if self.n == 0:
            self.n, self.mean, self.m2 = n, mean, m2
            self.low, self.high = values.min(0), values.max(0)
            return
        total = self.n + n
        delta = mean - self.mean
        self.mean = self.mean + delta * n / total
        self.m2 = self.m2 + m2 + delta**2 * self.n * n / total
        self.n = total
        self.low, self.high = (
            np.minimum(self.low, values.min(0)),
            np.maximum(self.high, values.max(0)),
        )

    def stats(self, shape: tuple[int, ...] | None = None) -> dict[str, list]:
        def shaped(array):
            return (
                np.asarray(array).reshape(shape).tolist() if shape else np.asarray(array).tolist()
            )

        return {
            "min": shaped(self.low),
            "max": shaped(self.high),
            "mean": shaped(self.mean),
            "std": shaped(np.sqrt(self.m2 / max(self.n, 1))),
            "count": [self.n],
        }


def _histograms(images: np.ndarray) -> np.ndarray:
    """Per-channel counts of the 256 levels of ``(N, H, W, 3) uint8`` images."""
    return np.stack([np.bincount(images[..., c].ravel(), minlength=256) for c in range(3)])


def _histogram_stats(counts: np.ndarray) -> dict[str, list]:
    """LeRobot's image statistics (per channel, shape (3, 1, 1), pixels in [0, 1]) from
    level histograms: exact, and far faster than reducing the pixels themselves."""
    levels = np.arange(256) / 255.0
    total = counts.sum(1)
    mean = (counts * levels).sum(1) / total
    variance = np.maximum((counts * levels**2).sum(1) / total - mean**2, 0.0)
    present = counts > 0
    low = levels[present.argmax(1)]
    high = levels[255 - present[:, ::-1].argmax(1)]

    def shaped(values):
        return np.asarray(values, float).reshape(3, 1, 1).tolist()

    return {
        "min": shaped(low),
        "max": shaped(high),
        "mean": shaped(mean),
        "std": shaped(np.sqrt(variance)),
        "count": [int(total[0])],
    }


class _VideoFiles:
    """Episodes appended to mp4 files that roll over at ``VIDEO_FILE_MB``."""

    def __init__(self, out: Path, fps: int, video: str) -> None:
        self.out, self.fps, self.settings = out, fps, VIDEO_SETTINGS[video]
        self.chunk, self.file, self.frames = 0, 0, 0
        self.container = self.stream = None
        self.paths: list[Path] = []

    def path(self) -> Path:
        return self.out / VIDEO_PATH.format(
            video_key=IMAGE_KEY, chunk_index=self.chunk, file_index=self.file
        )

    def append(self, images: np.ndarray) -> dict:
        """Encode one episode's frames; returns its episode-metadata columns."""
        import av

        if self.container is not None and self.path().stat().st_size > VIDEO_FILE_MB * 2**20:
            self.close()
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        if self.container is None:
            path = self.path()
            path.parent.mkdir(parents=True, exist_ok=True)
            self.container = av.open(str(path), "w")
            self.stream = self.container.add_stream(
                self.settings["codec"], rate=self.fps, options=self.settings["options"]
            )
            self.stream.width, self.stream.height = images.shape[2], images.shape[1]
            self.stream.pix_fmt = self.settings["pix_fmt"]
            self.frames = 0
            self.paths.append(path)
        start = self.frames
        for image in images:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            for packet in self.stream.encode(frame):
                self.container.mux(packet)
            self.frames += 1
        key = f"videos/{IMAGE_KEY}"
        return {
            f"{key}/chunk_index": self.chunk,
            f"{key}/file_index": self.file,
            f"{key}/from_timestamp": start / self.fps,
            f"{key}/to_timestamp": self.frames / self.fps,
        }

    def close(self) -> None:
        if self.container is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
            self.container.close()
            self.container = self.stream = None


def _tasks_table(task: str):
    """``meta/tasks.parquet``: the task strings as the (pandas) index, ``task_index``."""
    import pyarrow as pa

    table = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([task])})
    pandas = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas).encode()})


def export_lerobot(
    dataset: str | Path,
    out: str | Path,
    task: str = DEFAULT_TASK,
    video: str = "h264",
    robot_type: str = "forkctl_rear_steered_forklift",
    force: bool = False,
    progress: bool = True,
) -> ExportReport:
    """Write ``dataset`` as a LeRobotDataset v3.0 folder ``out`` (see the module docstring).

    ``video``: ``"h264"`` (default) or ``"lossless"``. A dataset without images gets no
    video feature. Raises ``ExportError`` for an empty dataset or a non-empty ``out``
    without ``force``. Written whole or not at all (``_staged``): an error, a full disk
    or an interrupt leaves ``out`` as it was.
    """
    with _staged(Path(out), force, dataset) as staged:
        report = _lerobot_into(dataset, staged, task, video, robot_type, progress)
    return replace(report, out=Path(out))


def _lerobot_into(
    dataset: str | Path, out: Path, task: str, video: str, robot_type: str, progress: bool
) -> ExportReport:
    """``export_lerobot``'s work, into the fresh folder ``out``."""
    import time

    import pyarrow as pa
    import pyarrow.parquet as pq

    if video not in VIDEO_SETTINGS:
        raise ExportError(f"video must be one of {', '.join(VIDEO_SETTINGS)}, got {video!r}")
    started = time.perf_counter()
    paths, entries, topics = _runs(dataset)
    first = read_run(paths[0], topics)
    fps = _fps(first)
    state_names = _state(first)[1]
    has_images = first.images is not None
    if has_images and (first.images.shape[1] % 2 or first.images.shape[2] % 2):
        raise ExportError(
            f"{paths[0]}: H.264 needs even image sides, got {first.images.shape[1:3]}"
        )
    videos = _VideoFiles(out, fps, video) if has_images else None
    moments = {"observation.state": _Moments(), "action": _Moments()}
    image_counts = np.zeros((3, 256), np.int64)
    rows: list[pa.Table] = []
    episodes: list[dict] = []
    data_chunk = data_file = 0
    index_columns: dict[str, list[np.ndarray]] = {
        key: [] for key in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    }
    file_bytes = index = 0

    def flush_data() -> None:
        nonlocal rows, file_bytes
        if rows:
            path = out / DATA_PATH.format(chunk_index=data_chunk, file_index=data_file)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.concat_tables(rows), path)
        rows, file_bytes = [], 0

    bar = tqdm(total=len(paths), disable=not progress, unit="episode", desc="lerobot")
    try:
        for number, (path, entry) in enumerate(zip(paths, entries)):
            raise_if_interrupted()
            run = first if number == 0 else read_run(path, topics)
            state, names = _state(run)
            if names != state_names:
                raise ExportError(f"{path}: state {names}, the first run has {state_names}")
            n = len(run)
            action = run.commands.astype(np.float32)
            table = _episode_table(state, action, number, index, fps)
            if file_bytes + table.nbytes > DATA_FILE_MB * 2**20:
                flush_data()
                data_file += 1
                if data_file == CHUNKS_SIZE:
                    data_chunk, data_file = data_chunk + 1, 0
            row = {
                "episode_index": number,
                "tasks": [task],
                "length": n,
                "data/chunk_index": data_chunk,
                "data/file_index": data_file,
                "dataset_from_index": index,
                "dataset_to_index": index + n,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "forkctl/run": entry["path"],
                "forkctl/outcome": entry.get("outcome", ""),
            }
            rows.append(table)
            for key, parts in index_columns.items():
                parts.append(table.column(key).to_numpy())
            file_bytes += table.nbytes
            for key, values in (("observation.state", state), ("action", action)):
                moments[key].add(values)
                for stat, value in _numeric_stats(values).items():
                    row[f"stats/{key}/{stat}"] = value
            if videos is not None:
                if run.images is None or run.images.shape[1:] != first.images.shape[1:]:
                    raise ExportError(f"{path}: its images differ from the first run's")
                row.update(videos.append(run.images))
                counts = _histograms(run.images)
                image_counts += counts
                for stat, value in _histogram_stats(counts).items():
                    row[f"stats/{IMAGE_KEY}/{stat}"] = value
            episodes.append(row)
            index += n
            bar.update()
        flush_data()
    finally:
        if videos is not None:
            videos.close()
        bar.close()

    image_shape = first.images.shape[1:3] if has_images else None
    features = _lerobot_features(state_names, image_shape, video, fps)
    stats = {key: moments[key].stats() for key in ("observation.state", "action")}
    if has_images:
        stats[IMAGE_KEY] = _histogram_stats(image_counts)
    for key, parts in index_columns.items():  # kept while writing, not read back
        stats[key] = _numeric_stats(np.concatenate(parts)[:, None])
    _write_lerobot_meta(out, features, stats, episodes, index, fps, task, robot_type)
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return ExportReport(
        "lerobot", out, len(episodes), index, size, time.perf_counter() - started, files
    )


def _episode_table(state: np.ndarray, action: np.ndarray, number: int, first: int, fps):
    """One episode's rows of the data table: the index columns, the state, the action."""
    import pyarrow as pa

    n = len(action)
    frame_index = np.arange(n, dtype=np.int64)
    columns = {
        "timestamp": pa.array((frame_index / fps).astype(np.float32)),
        "frame_index": pa.array(frame_index),
        "episode_index": pa.array(np.full(n, number, np.int64)),
        "index": pa.array(np.arange(first, first + n, dtype=np.int64)),
        "task_index": pa.array(np.zeros(n, np.int64)),
        "observation.state": pa.FixedSizeListArray.from_arrays(
            pa.array(state.reshape(-1)), state.shape[1]
        ),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), 2),
    }
    return pa.table(columns)


def _lerobot_features(state_names: list[str], image_shape, video: str, fps: float) -> dict:
    """``info.json``'s features: the state, the action, the index columns and, for a dataset
    with images of ``image_shape``, the top view's video."""
    features = {
        "observation.state": {
            "dtype": "float32",
            "shape": [len(state_names)],
            "names": state_names,
        },
        "action": {"dtype": "float32", "shape": [2], "names": ["speed", "steer"]},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    if image_shape is None:
        return features
    height, width = image_shape
    settings = VIDEO_SETTINGS[video]
    video_feature = {
        "dtype": "video",
        "shape": [int(height), int(width), 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": int(height),
            "video.width": int(width),
            "video.codec": "h264",
            "video.pix_fmt": settings["pix_fmt"],
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        },
    }
    return {IMAGE_KEY: video_feature, **features}


def _write_lerobot_meta(
    out: Path, features: dict, stats: dict, episodes: list[dict], frames: int, fps, task, robot
) -> None:
    """``meta/``: ``info.json``, ``stats.json``, the tasks and the episodes' table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot,
        "total_episodes": len(episodes),
        "total_frames": frames,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if IMAGE_KEY in features else None,
        "features": features,
    }
    meta = out / "meta"
    meta.mkdir(exist_ok=True)
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    (meta / "stats.json").write_text(json.dumps(stats, indent=4))
    pq.write_table(_tasks_table(task), meta / "tasks.parquet")
    episodes_path = out / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episodes), episodes_path)


def export_robomimic(
    dataset: str | Path,
    out: str | Path,
    validation: float = 0.1,
    seed: int = 0,
    force: bool = False,
    progress: bool = True,
) -> ExportReport:
    """Write ``dataset`` as one robomimic HDF5 file ``out/forkctl.hdf5``.

    Observations: ``top_image`` (uint8 H×W×3, where recorded), ``twist`` and, with ground
    truth, ``pose``; ``next_obs`` is each observation's successor (the last repeats).
    ``rewards`` are 1 at the final step of a successful run, else 0; ``dones`` 1 at the
    final step. ``mask/train`` and ``mask/valid`` split the demos by run (``validation``
    share, seeded). Written whole or not at all, as ``export_lerobot`` is.
    """
    with _staged(Path(out), force, dataset) as staged:
        report = _robomimic_into(dataset, staged, validation, seed, progress)
    return replace(report, out=Path(out) / report.out.name)


def _robomimic_into(
    dataset: str | Path, out: Path, validation: float, seed: int, progress: bool
) -> ExportReport:
    """``export_robomimic``'s work, into the fresh folder ``out``."""
    import time

    import h5py

    started = time.perf_counter()
    paths, entries, topics = _runs(dataset)
    target = out / "forkctl.hdf5"
    names: list[str] = []
    total = 0
    with h5py.File(target, "w") as handle:
        data = handle.create_group("data")
        for number, (path, entry) in enumerate(
            tqdm(list(zip(paths, entries)), disable=not progress, unit="demo", desc="robomimic")
        ):
            raise_if_interrupted()
            run = read_run(path, topics)
            n = len(run)
            demo = data.create_group(f"demo_{number}")
            demo.attrs["num_samples"] = n
            demo.attrs["forkctl_run"] = entry["path"]
            demo.attrs["forkctl_outcome"] = entry.get("outcome", "")
            demo.create_dataset("actions", data=run.commands.astype(np.float32))
            rewards = np.zeros(n, np.float32)
            dones = np.zeros(n, np.int64)
            dones[-1] = 1
            if entry.get("outcome") == "success":
                rewards[-1] = 1.0
            demo.create_dataset("rewards", data=rewards)
            demo.create_dataset("dones", data=dones)
            state, _ = _state(run)
            demo.create_dataset("states", data=state)
            observations = {"twist": run.twists.astype(np.float32)}
            if len(run.poses) == n:
                observations["pose"] = run.poses.astype(np.float32)
            if run.images is not None:
                observations["top_image"] = run.images
            following = np.minimum(np.arange(n) + 1, n - 1)
            for group, rows in (("obs", slice(None)), ("next_obs", following)):
                obs = demo.create_group(group)
                for key, values in observations.items():
                    options = (
                        {"compression": "gzip", "compression_opts": 4} if values.ndim == 4 else {}
                    )
                    obs.create_dataset(key, data=values[rows], **options)
            names.append(f"demo_{number}")
            total += n
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(
            {
                "env_name": "forkctl/PalletPickup-v0",
                "type": 2,  # robomimic's EnvType.GYM_TYPE
                "env_kwargs": {"vehicle": "kinematic"},
            }
        )
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(names))
        held = max(1, int(round(validation * len(names)))) if len(names) > 1 and validation else 0
        valid = sorted(names[k] for k in order[:held])
        train = sorted(names[k] for k in order[held:])
        mask = handle.create_group("mask")
        mask.create_dataset("train", data=np.array(train, dtype="S"))
        mask.create_dataset("valid", data=np.array(valid, dtype="S"))
    size = target.stat().st_size
    return ExportReport(
        "robomimic", target, len(names), total, size, time.perf_counter() - started, [target.name]
    )


EXPORTERS = {"lerobot": export_lerobot, "robomimic": export_robomimic}
"""Format name → exporter."""
