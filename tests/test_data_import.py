"""Bags recorded by real ROS 2 systems: import, image decoding, clear errors."""

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from forkctl.cli import main
from forkctl.data import DatasetRecorder, MissingTopicError, read_run
from forkctl.data.cache import Preprocess, open_cache
from forkctl.data.importer import BagMapping, import_bag
from forkctl.data.reader import TYPESTORE, decode_image
from forkctl.kinematics import ForkliftParams, body_rates

ROOT = Path(__file__).resolve().parents[1]
REALBAGS = ROOT / "tests" / "data" / "realbags"  # provenance and licences in its README


def test_an_autoware_sqlite3_bag_with_odometry_imports_at_the_command_rate(tmp_path):
    bag = REALBAGS / "autoware-ins-odometry"
    dataset = DatasetRecorder(root=tmp_path / "ds")
    report = import_bag(bag, dataset, BagMapping(odometry="/ins/odometry", command_from_twist=True))
    assert report.steps == 395  # 39.5 s at 10 Hz
    assert report.used["/ins/odometry"] == 395
    assert report.used["/ins/odometry"] + sum(report.skipped.values()) == 1263  # every message
    data = read_run(tmp_path / "ds" / report.run)
    assert data.images is None and len(data) == 395
    assert np.allclose(np.diff(data.times), 0.1)
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        first = next(
            reader.messages(
                connections=[c for c in reader.connections if c.topic == "/ins/odometry"]
            )
        )
        odometry = reader.deserialize(first[2], first[0].msgtype)
    assert data.twists[0] == pytest.approx(
        [odometry.twist.twist.linear.x, odometry.twist.twist.angular.z]
    )
    assert data.poses[0][:2] == pytest.approx(
        [odometry.pose.pose.position.x, odometry.pose.pose.position.y]
    )
    # The derived command reproduces the measured twist through the truck's model.
    params = ForkliftParams()
    for (forward, yaw_rate), (speed, steer) in zip(data.twists[:50], data.commands[:50]):
        v, delta = speed * params.max_speed, -steer * params.max_swivel
        if abs(speed) < 1 and abs(steer) < 1:  # not clipped
            assert body_rates(v, delta, params.wheelbase) == pytest.approx(
                (forward, yaw_rate), abs=1e-9
            )
    entry = json.loads((tmp_path / "ds" / "dataset.json").read_text())["runs"][0]
    assert entry["source"] == str(bag) and entry["situation"] is None
    cache = open_cache(tmp_path / "ds", progress=False)
    assert cache.images is None and len(cache) == 395


def test_a_mapping_file_and_the_cli_import_the_same_run(tmp_path, capsys):
    mapping = tmp_path / "mapping.toml"
    mapping.write_text('odometry = "/ins/odometry"\ncommand_from_twist = true\nrate_hz = 5.0\n')
    assert BagMapping.from_file(mapping).pose == "/ins/odometry"
    code = main(
        [
            "import-bag",
            str(REALBAGS / "autoware-ins-odometry"),
            "--out",
            str(tmp_path / "ds"),
            "--mapping",
            str(mapping),
            "--storage",
            "sqlite3",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "198 steps" in out and "superseded" in out
    assert len(read_run(tmp_path / "ds" / "run_0001")) == 198


def test_images_of_a_ros2_record_mcap_decode_raw_and_jpeg():
    path = REALBAGS / "ros2-record-mcap" / "rosbag2_2025_09_10-13_03_56_0.mcap"
    with AnyReader([path]) as reader:
        images = {}
        for connection, _, raw in reader.messages(
            connections=[
                c for c in reader.connections if c.topic in ("/image", "/compressed_image")
            ]
        ):
            images[connection.topic] = decode_image(
                reader.deserialize(raw, connection.msgtype), connection.msgtype
            )
    assert images["/image"].shape == (480, 640, 3) and images["/image"].dtype == np.uint8
    assert images["/compressed_image"].ndim == 3 and images["/compressed_image"].shape[2] == 3
    assert images["/compressed_image"].std() > 10  # real pixels, not a blank fallback
    resized = Preprocess(size=(160, 160), crop="square").apply(images["/image"][None])
    assert resized.shape == (1, 160, 160, 3)
    block = images["/image"][:, 80:560].reshape(160, 3, 160, 3, 3).mean(axis=(1, 3))
    assert np.abs(resized[0] - block).max() < 1  # the exact block mean, rounded


def test_unusable_mappings_say_what_is_there(tmp_path):
    dataset = DatasetRecorder(root=tmp_path / "ds")
    bag = REALBAGS / "ros2-record-mcap"
    with pytest.raises(MissingTopicError, match="/compressed_image \\(sensor_msgs/msg/Compressed"):
        import_bag(bag, dataset, BagMapping(twist="/cmd_vel", command_from_twist=True))
    with pytest.raises(ValueError, match="/imu is sensor_msgs/msg/Imu"):
        import_bag(bag, dataset, BagMapping(twist="/imu", command_from_twist=True))
    with pytest.raises(ValueError, match="command"):
        BagMapping(twist="/odom")
    assert dataset.runs == []  # nothing half-written


def test_the_inverse_kinematics_round_trips():
    from forkctl.kinematics import wheel_from_body_rates

    for v in (-1.2, -0.3, 0.4, 1.6):
        for delta in np.linspace(-1.5, 1.5, 7):
            forward, yaw_rate = body_rates(v, float(delta), 1.6)
            assert wheel_from_body_rates(forward, yaw_rate, 1.6) == pytest.approx((v, delta))
    assert wheel_from_body_rates(0.0, 0.5, 1.6) == pytest.approx((0.8, -np.pi / 2))
