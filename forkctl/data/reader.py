"""Reading recorded runs back with ``rosbags``' own ``AnyReader`` (MCAP or sqlite3)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from forkctl.data.recorder import TYPESTORE, Topics


class BagError(ValueError):
    """A bag that cannot be read: the message names the file and what is wrong."""


class MissingTopicError(BagError):
    """A requested topic is not in the bag; the message lists the topics that are."""


@dataclass
class RunData:
    """One run's aligned arrays (row k is control step k).

    Attributes:
        times: ``(N,)`` s. images: ``(N, H, W, 3) uint8``. twists: ``(N, 2)`` m/s, rad/s.
        commands: ``(N, 2)`` normalized speed, steer. poses: ``(N, 3)`` x, y, yaw (empty
        without ground truth). info: the run's metadata record.
    """

    times: np.ndarray
    images: np.ndarray
    twists: np.ndarray
    commands: np.ndarray
    poses: np.ndarray
    info: dict = field(default_factory=dict)


def read_run(path: str | Path, topics: Topics = Topics()) -> RunData:
    """Read a run written by ``RunRecorder`` (or any bag with these topics and types)."""
    path = Path(path)
    try:
        reader = AnyReader([_bag_file(path)], default_typestore=TYPESTORE)
        reader.open()
    except Exception as error:  # rosbags raises several unrelated types for bad files
        raise BagError(
            f"{path}: cannot open as a ROS 2 bag ({type(error).__name__}: {error})"
        ) from error
    try:
        present = {c.topic for c in reader.connections}
        wanted = [topics.image, topics.twist, topics.command]
        missing = [t for t in wanted if t not in present]
        if missing:
            raise MissingTopicError(
                f"{path}: no topic {', '.join(missing)}; the bag has {', '.join(sorted(present))}"
            )
        columns: dict[str, dict[int, object]] = {
            t: {} for t in (*wanted, topics.pose, topics.run_info)
        }
        connections = [c for c in reader.connections if c.topic in columns]
        try:
            for connection, stamp, raw in reader.messages(connections=connections):
                columns[connection.topic][stamp] = reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise BagError(
                f"{path}: corrupt or truncated ({type(error).__name__}: {error})"
            ) from error
    finally:
        reader.close()
    stamps = sorted(columns[topics.command])
    images = np.stack([_image(columns[topics.image][s]) for s in stamps])
    twists = np.array(
        [
            [columns[topics.twist][s].twist.linear.x, columns[topics.twist][s].twist.angular.z]
            for s in stamps
        ]
    )
    commands = np.array(
        [
            [columns[topics.command][s].twist.linear.x, columns[topics.command][s].twist.angular.z]
            for s in stamps
        ]
    )
    poses = np.array(
        [_pose(columns[topics.pose][s]) for s in stamps if s in columns[topics.pose]]
    ).reshape(-1, 3)
    info = json.loads(columns[topics.run_info][stamps[0]].data) if columns[topics.run_info] else {}
    return RunData(np.array(stamps) * 1e-9, images, twists, commands, poses, info)


def _bag_file(path: Path) -> Path:
    """A rosbag2 folder as it is, or the one MCAP file of a folder without ``metadata.yaml``."""
    if path.is_dir() and not (path / "metadata.yaml").exists():
        files = sorted(path.glob("*.mcap"))
        if len(files) == 1:
            return files[0]
    return path


def _image(message) -> np.ndarray:
    data = np.asarray(message.data, dtype=np.uint8).reshape(message.height, message.step)
    pixels = data[:, : message.width * 3].reshape(message.height, message.width, 3)
    return pixels[..., ::-1] if message.encoding == "bgr8" else pixels


def _pose(message) -> tuple[float, float, float]:
    q = message.pose.orientation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    return message.pose.position.x, message.pose.position.y, yaw
