import math

import numpy as np
import pytest

from forkctl import Command, Observation, Pose2D, Privileged, Twist


@pytest.mark.parametrize("field", ["speed", "steer"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_raises_naming_the_field(field, bad):
    values = {"speed": 0.1, "steer": 0.2, field: bad}
    with pytest.raises(ValueError, match=f"Command.{field}"):
        Command(**values)


def test_pose_and_twist_reject_nan():
    with pytest.raises(ValueError, match="Pose2D.yaw"):
        Pose2D(0.0, 0.0, math.nan)
    with pytest.raises(ValueError, match="Twist.angular"):
        Twist(0.0, math.nan)


def test_records_are_frozen():
    command = Command(0.5, 0.0)
    with pytest.raises(AttributeError):
        command.speed = 1.0  # type: ignore[misc]


def test_pose_local_world_round_trip():
    pose = Pose2D(1.0, -2.0, 0.7)
    local = pose.to_local(3.0, 4.0)
    assert np.allclose(pose.to_world(*local), (3.0, 4.0))
    assert np.allclose(Pose2D(0, 0, math.pi / 2).to_local(0.0, 1.0), (1.0, 0.0))


def test_without_privileged_strips_ground_truth_only():
    image = np.zeros((4, 4, 3), np.uint8)
    truth = Privileged(Pose2D(0, 0, 0), Pose2D(1, 1, 0))
    observation = Observation(image, Twist(0.1, 0.2), 1.5, truth)
    stripped = observation.without_privileged()
    assert stripped.privileged is None
    assert stripped.image is image and stripped.twist == observation.twist and stripped.time == 1.5
