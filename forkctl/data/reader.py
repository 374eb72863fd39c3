"""Reading recorded runs back with ``rosbags``' own ``AnyReader`` (MCAP or sqlite3).

``read_run`` aligns the topics of one run by stamp: row k holds the image, twist and
command written at control step k. A step where a topic is missing or an image cannot be
decoded is skipped and counted in ``RunData.skipped``; nothing is dropped silently.
"""

from __future__ import annotations

import io
import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from forkctl.data.recorder import TYPESTORE, Topics
from forkctl.types import UserError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


class BagError(UserError, ValueError):
    """A bag that cannot be read: the message names the file and what is wrong."""


class MissingTopicError(BagError):
    """A requested topic is not in the bag; the message lists the topics that are."""


@dataclass
class RunData:
    """One run's aligned arrays (row k is control step k).

    Attributes:
        times: ``(N,)`` s. images: ``(N, H, W, 3) uint8`` (``None`` for a run recorded
        without a camera). twists: ``(N, 2)`` m/s, rad/s. commands: ``(N, 2)`` normalized
        speed, steer. poses: ``(N, 3)`` x, y, yaw (empty without ground truth).
        info: the run's metadata record. skipped: why steps or messages were left out,
        with counts (empty when every message was used).
    """

    times: np.ndarray
    images: np.ndarray | None
    twists: np.ndarray
    commands: np.ndarray
    poses: np.ndarray
    info: dict = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.times)


def open_reader(path: str | Path) -> AnyReader:
    """An opened ``AnyReader`` on a bag (folder, ``.mcap`` or ``.db3``); ``BagError`` if not."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    try:
        reader = AnyReader([bag_file(path)], default_typestore=TYPESTORE)
        reader.open()
    except Exception as error:  # rosbags raises several unrelated types for bad files
        raise BagError(
            f"{path}: cannot open as a ROS 2 bag ({type(error).__name__}: {error})"
        ) from error
    return reader


def read_run(path: str | Path, topics: Topics = Topics()) -> RunData:
    """Read a run written by ``RunRecorder`` (or any bag with these topics and types).

    The image may be raw (``topics.image``) or compressed (``topics.compressed_image``);
    without either the run has ``images=None``. Raises ``MissingTopicError`` when the
    twist or command topic is absent and ``BagError`` for a corrupt or truncated bag.
    """
    path = Path(path)
    reader = open_reader(path)
    try:
        present = {c.topic: c.msgtype for c in reader.connections}
        missing = [t for t in (topics.twist, topics.command) if t not in present]
        if missing:
            raise MissingTopicError(
                f"{path}: no topic {', '.join(missing)}; the bag has {', '.join(sorted(present))}"
            )
        image_topic = next(
            (t for t in (topics.image, topics.compressed_image) if t in present), None
        )
        wanted = {topics.twist, topics.command, topics.pose, topics.run_info, image_topic} - {None}
        columns: dict[str, dict[int, object]] = {t: {} for t in wanted}
        connections = [c for c in reader.connections if c.topic in wanted]
        try:
            for connection, stamp, raw in reader.messages(connections=connections):
                columns[connection.topic][stamp] = reader.deserialize(raw, connection.msgtype)
        except Exception as error:
            raise BagError(
                f"{path}: corrupt or truncated ({type(error).__name__}: {error})"
            ) from error
    finally:
        reader.close()
    skipped: Counter[str] = Counter()
    required = [topics.twist, topics.command] + ([image_topic] if image_topic else [])
    stamps = sorted(set.intersection(*(set(columns[t]) for t in required)))
    for topic in required:
        if len(columns[topic]) > len(stamps):
            skipped[f"{topic}: no matching step"] += len(columns[topic]) - len(stamps)
    images = None
    if image_topic:
        decoded = []
        for s in list(stamps):
            try:
                decoded.append(decode_image(columns[image_topic][s], present[image_topic]))
            except ValueError:
                skipped[f"{image_topic}: undecodable image"] += 1
                stamps.remove(s)
        shapes = {image.shape for image in decoded}
        if len(shapes) > 1:
            raise BagError(f"{path}: images of several sizes {sorted(shapes)} in one run")
        images = np.stack(decoded) if decoded else np.zeros((0, 0, 0, 3), np.uint8)
    twists = _pairs(columns[topics.twist], stamps)
    commands = _pairs(columns[topics.command], stamps)
    poses_by_stamp = columns.get(topics.pose, {})
    poses = np.array([pose_of(poses_by_stamp[s]) for s in stamps if s in poses_by_stamp])
    info_messages = columns.get(topics.run_info, {})
    info = json.loads(next(iter(info_messages.values())).data) if info_messages else {}
    return RunData(
        np.array(stamps, dtype=np.int64) * 1e-9,
        images,
        twists,
        commands,
        poses.reshape(-1, 3),
        info,
        dict(skipped),
    )


def bag_file(path: Path) -> Path:
    """A rosbag2 folder as it is, or the one MCAP file of a folder without ``metadata.yaml``."""
    if path.is_dir() and not (path / "metadata.yaml").exists():
        files = sorted(path.glob("*.mcap"))
        if len(files) == 1:
            return files[0]
    return path


def _pairs(messages: dict[int, object], stamps: list[int]) -> np.ndarray:
    return np.array(
        [(messages[s].twist.linear.x, messages[s].twist.angular.z) for s in stamps], dtype=float
    ).reshape(-1, 2)


_CHANNELS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}


def decode_image(message, msgtype: str) -> np.ndarray:
    """An ``(H, W, 3) uint8`` RGB array from a ``sensor_msgs`` Image or CompressedImage.

    Raw encodings rgb8, bgr8, rgba8, bgra8, mono8 and mono16 (scaled to 8 bits);
    compressed jpeg and png (decoded with Pillow). ``ValueError`` for anything else.
    """
    if msgtype.endswith("CompressedImage"):
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(io.BytesIO(np.asarray(message.data, np.uint8).tobytes())) as picture:
                return np.asarray(picture.convert("RGB"))
        except (UnidentifiedImageError, OSError) as error:
            raise ValueError(f"cannot decode a {message.format!r} image: {error}") from error
    encoding = message.encoding.lower()
    data = np.asarray(message.data, dtype=np.uint8)
    if data.size < message.height * message.step:
        raise ValueError(
            f"image data {data.size} B < height × step {message.height * message.step}"
        )
    rows = data[: message.height * message.step].reshape(message.height, message.step)
    if encoding in _CHANNELS:
        channels, bgr = _CHANNELS[encoding]
        pixels = rows[:, : message.width * channels].reshape(
            message.height, message.width, channels
        )
        pixels = pixels[..., :3]
        return np.ascontiguousarray(pixels[..., ::-1] if bgr else pixels)
    if encoding == "mono8":
        return np.repeat(rows[:, : message.width, None], 3, axis=2)
    if encoding == "mono16":
        dtype = ">u2" if message.is_bigendian else "<u2"
        grey = rows[:, : 2 * message.width].copy().view(dtype) >> 8
        return np.repeat(grey.astype(np.uint8)[..., None], 3, axis=2)
    raise ValueError(f"unsupported image encoding {message.encoding!r}")


def pose_of(message) -> tuple[float, float, float]:
    """``(x, y, yaw)`` of a PoseStamped, PoseWithCovarianceStamped or Odometry message."""
    pose = message.pose
    while hasattr(pose, "pose"):  # duck typing over ROS message classes: nested poses
        pose = pose.pose
    q = pose.orientation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    return pose.position.x, pose.position.y, yaw
