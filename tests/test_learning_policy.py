"""GIST features, the 7 × 8 command representation and the Hebbian policy."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from forkctl import Command, KinematicSim, Observation, Pose2D, Situation, TopViewCamera, Twist
from forkctl.bench.baselines import ScriptedPolicy
from forkctl.learning import (
    ChannelEncodedFeatures,
    CommandChannels,
    GistFeatures,
    HebbianConfig,
    HebbianPolicy,
    learn_online,
    map_steer,
    qhebb_policy,
    solar_policy,
    unmap_steer,
)
from forkctl.world import START_POSE

GIST = GistFeatures()


def stripes(angle_deg: float, frequency: float = 0.12) -> np.ndarray:
    yy, xx = np.mgrid[0:160, 0:160]
    a = math.radians(angle_deg)
    image = 127 + 100 * np.sin(2 * math.pi * frequency * (xx * math.cos(a) + yy * math.sin(a)))
    return np.dstack([image.astype(np.uint8)] * 3)


def test_gist_has_the_papers_layout_and_range():
    image = TopViewCamera().render(START_POSE, Pose2D(0.0, -10.0, -1.2))
    descriptor = GIST(image)
    assert descriptor.shape == (2048,) and GIST.size == 4 * 8 * 8 * 8
    assert descriptor.min() >= 0.0 and descriptor.max() < 1.0


@pytest.mark.parametrize("angle, channel", [(0, 0), (45, 2), (90, 4), (135, 6)])
def test_gist_orientation_channels_select_the_stripe_orientation(angle, channel):
    energy = GIST(stripes(angle)).reshape(4, 8, 8, 8).mean(axis=(2, 3))
    assert np.argmax(energy[0]) == channel


def test_gist_is_spatially_resolved():
    image = np.full((160, 160, 3), 120, np.uint8)
    image[:20, :20] = stripes(0)[:20, :20]  # texture only in the top-left grid cell
    cells = GIST(image).reshape(4, 8, 8, 8)[0].sum(axis=0)
    assert np.unravel_index(np.argmax(cells), cells.shape) == (0, 0)


def test_gist_accepts_multiples_of_its_resolution_and_rejects_others():
    big = TopViewCamera(resolution=320).render(START_POSE, Pose2D(0.0, -10.0, -1.2))
    small = TopViewCamera(resolution=160).render(START_POSE, Pose2D(0.0, -10.0, -1.2))
    assert np.corrcoef(GIST(big), GIST(small))[0, 1] > 0.95
    with pytest.raises(ValueError, match="160"):
        GIST(np.zeros((100, 100, 3), np.uint8))


def test_encoded_input_has_seven_channels_per_value_and_the_twist():
    features = ChannelEncodedFeatures(GIST)
    assert features.size == 2048 * 7 + 14
    indices, values = features.encode(stripes(30), Twist(0.8, -0.2))
    assert 2 * 2048 <= len(indices) <= 3 * 2048 + 6 and np.all(values > 0)
    assert indices.max() < features.size and len(set(indices.tolist())) == len(indices)


@pytest.mark.parametrize("speed", [-0.25, 0.0, 0.37, 1.0])
@pytest.mark.parametrize("steer", [-1.0, -0.3, 0.0, 0.05, 0.8])
def test_command_representation_round_trips_exactly(speed, steer):
    channels = CommandChannels()
    indices, values = channels.encode(Command(speed, steer))
    y = np.zeros(channels.size)
    y[indices] = values
    decoded, strength = channels.decode(y)
    assert decoded.speed == pytest.approx(speed, abs=1e-9)
    assert decoded.steer == pytest.approx(steer, abs=1e-9)
    assert strength == pytest.approx(1.0)


def test_steer_mapping_gives_resolution_near_zero():
    assert map_steer(0.25) == pytest.approx(0.5) and map_steer(-0.04) == pytest.approx(-0.2)
    values = np.linspace(-1, 1, 101)
    assert np.allclose(unmap_steer(map_steer(values)), values)


def test_command_decode_in_floats_gives_numpys_numbers_bit_for_bit():
    rng = np.random.default_rng(13)
    outputs = CommandChannels()
    decoded = 0
    for k in range(3000):
        y = rng.random(56) ** 4 * (rng.random(56) < rng.random())
        if k % 5 == 0:
            y = np.round(y, 1)  # equal block sums
        if k % 7 == 0:
            y = y * 0.0
        grid = y.reshape(7, 8)
        fast, slow = outputs._decode_floats(grid.tolist()), outputs._decode_arrays(grid)
        assert fast == slow and type(fast[1]) is float
        decoded += fast[0] is not None
    assert decoded > 1000
    y = np.zeros(56)
    y[10] = math.nan
    assert outputs.decode(y) == outputs._decode_arrays(y.reshape(7, 8))  # numpy's path


def test_decode_of_an_empty_prediction_is_none():
    assert CommandChannels().decode(np.zeros(56)) == (None, 0.0)


@dataclass(frozen=True)
class Brightness:
    """A one-value toy extractor: the mean brightness of the image."""

    size: int = 1

    def __call__(self, image):
        return np.array([image.mean() / 255.0])


def toy_observation(brightness: float) -> Observation:
    return Observation(np.full((4, 4, 3), int(255 * brightness), np.uint8), Twist(0.0, 0.0), 0.0)


def test_policy_learns_a_one_dimensional_mapping_online():
    rng = np.random.default_rng(0)
    # No twist input: a constant input votes for the marginal of all commands and pulls
    # every prediction towards it (the dilution the pallet task suffers from, see README).
    policy = HebbianPolicy(
        HebbianConfig(variant="qhebb", gamma=0.05, q=2.0),
        ChannelEncodedFeatures(Brightness(), channels=15, twist_weight=0.0),
    )
    teach = lambda b: Command(0.5, 2 * b - 1)  # noqa: E731 - steer follows brightness
    for _ in range(600):
        b = rng.uniform(0.05, 0.95)
        policy.learn(toy_observation(b), teach(b))
    errors = [
        abs(policy.act(toy_observation(b)).steer - teach(b).steer)
        for b in np.linspace(0.1, 0.9, 17)
    ]
    assert max(errors) < 0.1
    assert all(abs(policy.act(toy_observation(b)).speed - 0.5) < 0.05 for b in (0.2, 0.7))


def test_policy_save_and_load_round_trip(tmp_path):
    policy = HebbianPolicy(HebbianConfig(variant="solar", self_feedback=True))
    observation = KinematicSim(noise=False).reset(Situation(0, -10, 10))
    policy.learn(observation, Command(0.6, 0.2))
    path = tmp_path / "solar.npz"
    policy.save(path)
    loaded = solar_policy(checkpoint=str(path))
    assert np.array_equal(loaded.linkage, policy.linkage)
    assert loaded.config == policy.config and loaded.config.self_feedback
    again, before = loaded.act(observation), policy.act(observation)
    assert again.speed == pytest.approx(before.speed, abs=1e-6)
    assert again.steer == pytest.approx(before.steer, abs=1e-6)


def test_policies_loaded_from_one_file_learn_apart_and_a_rewritten_file_is_read_again(tmp_path):
    observation = KinematicSim(noise=False).reset(Situation(0, -10, 10))
    teacher = HebbianPolicy(HebbianConfig(variant="qhebb"))
    teacher.learn(observation, Command(0.6, 0.2))
    path = tmp_path / "learner.npz"
    teacher.save(path)
    first, second = qhebb_policy(str(path)), qhebb_policy(str(path))
    shared = first.learner._matrix
    assert shared is second.learner._matrix and not shared.flags.writeable  # read once
    first.learn(observation, Command(0.2, -0.4))  # changes first's linkage only
    assert first.learner._matrix is not shared and second.learner._matrix is shared
    second.feedback(-1.0)  # qHebb takes no feedback: still shared
    assert second.learner._matrix is shared
    assert not np.array_equal(first.linkage, second.linkage)
    assert np.array_equal(second.linkage, teacher.linkage)
    assert np.array_equal(qhebb_policy(str(path)).linkage, teacher.linkage)
    first.save(path)  # a new file under the same name
    assert np.array_equal(qhebb_policy(str(path)).linkage, first.linkage)


def test_learn_online_learns_every_frame_the_teacher_drives():
    learner = HebbianPolicy(HebbianConfig(variant="qhebb"))
    teacher = ScriptedPolicy([Command(0.5, 0.3)] * 100)
    vehicle = KinematicSim(noise=False, timeout=3.0)
    stats = learn_online(learner, teacher, vehicle, [(Situation(0, -10, 0), 0)], progress=False)
    assert stats["frames"] == 30 and learner.learner.updates == 30
    observation = vehicle.reset(Situation(0, -10, 0))
    command = learner.act(observation)
    assert command.speed == pytest.approx(0.5, abs=0.1) and command.steer == pytest.approx(
        0.3, abs=0.1
    )


def test_learned_policies_never_ask_for_the_ground_truth():
    assert HebbianPolicy.uses_privileged is False


POSE = None


def pallet_pose_features():
    global POSE
    if POSE is None:
        from forkctl.learning import PalletPoseFeatures

        POSE = PalletPoseFeatures()
    return POSE


@pytest.mark.parametrize(
    "along, lateral, heading_deg", [(1.0, 0.0, 0.0), (2.5, 0.3, -8.0), (6.0, -1.5, 25.0)]
)
def test_pallet_pose_features_read_the_trucks_pose_in_the_pallet_frame(along, lateral, heading_deg):
    # The pallet at the origin facing +x; the truck `along` before its centre.
    truck = Pose2D(-along, lateral, math.radians(heading_deg))
    image = TopViewCamera().render(truck, Pose2D(0.0, 0.0, 0.0))
    estimate = pallet_pose_features().pose(image)
    assert estimate[0] == pytest.approx(along, abs=0.03)
    assert estimate[1] == pytest.approx(lateral, abs=0.03 + 0.01 * along)
    assert math.degrees(estimate[2]) == pytest.approx(heading_deg, abs=1.0)


def test_pallet_pose_features_say_when_no_pallet_is_in_view():
    image = TopViewCamera().render(START_POSE, Pose2D(50.0, 50.0, 0.0))
    features = pallet_pose_features()
    assert features.pose(image) is None
    assert np.all((features(image) >= 0) & (features(image) <= 1))
    with pytest.raises(ValueError, match="expects"):
        features.pose(image[:80])


def _whole_image_pose(features, image):
    """``PalletPoseFeatures.pose`` as every pixel's arithmetic, as it was first written."""
    pixels = image.astype(np.int16)
    difference = np.abs(pixels - features._empty)
    change = difference[..., 0] + difference[..., 1] + difference[..., 2]
    weight = np.clip(change / 90.0, 0.0, 1.0)
    red = pixels[..., 0] - pixels[..., 1]
    mark = np.clip((red - 40) / 70.0, 0.0, 1.0) * (change > 20)

    def centroid(weight):
        total = float(weight.sum())
        if total < 1.0:
            return None
        return (
            float(weight.sum(axis=1) @ features._x_of_row) / total,
            float(weight.sum(axis=0) @ features._y_of_col) / total,
        )

    centre, entry = centroid(weight), centroid(mark)
    if centre is None or entry is None:
        return None
    dx, dy = features._x_of_row - centre[0], features._y_of_col - centre[1]
    total = float(weight.sum())
    xx = float(weight.sum(axis=1) @ dx**2) / total
    yy = float(weight.sum(axis=0) @ dy**2) / total
    xy = float(dx @ weight @ dy) / total
    yaw = 0.5 * math.atan2(2.0 * xy, xx - yy)
    c, s = math.cos(yaw), math.sin(yaw)
    if (centre[0] - entry[0]) * c + (centre[1] - entry[1]) * s < 0:
        yaw = math.remainder(yaw + math.pi, 2 * math.pi)
        c, s = -c, -s
    return centre[0] * c + centre[1] * s, centre[0] * s - centre[1] * c, -yaw


def test_pallet_pose_features_give_the_whole_image_arithmetics_numbers_bit_for_bit():
    features, camera = pallet_pose_features(), TopViewCamera()
    rng = np.random.default_rng(11)
    seen = 0
    for _ in range(300):
        truck = Pose2D(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-0.8, 0.8))
        pallet = Pose2D(rng.uniform(-6, 6), rng.uniform(-11, -1), rng.uniform(-3.2, 3.2))
        image = camera.render(truck, pallet)
        pose = features.pose(image)
        assert pose == _whole_image_pose(features, image)
        seen += pose is not None
        odd = np.ascontiguousarray(image[:, ::-1])  # a view that no render gives
        assert features.pose(odd) == _whole_image_pose(features, odd)
    assert seen > 100  # most of them see the pallet


def test_joint_channel_features_code_in_floats_as_in_numpy_bit_for_bit():
    from forkctl.learning import JointChannelFeatures

    rng = np.random.default_rng(12)
    for weight in (0.0, 0.7):
        joint = JointChannelFeatures(pallet_pose_features(), yaw_rate_weight=weight)
        for _ in range(500):
            values = [*rng.uniform(-0.1, 1.1, 3), float(rng.uniform(0, 1))]
            values[rng.integers(4)] = float(rng.choice([0.0, 1.0, 0.5, values[0]]))
            yaw_rate = float(rng.uniform(-1.5, 1.5))
            fast = joint._encode_floats(values, yaw_rate)
            slow = joint._encode_arrays(values, yaw_rate)
            for a, b in zip(fast, slow):
                assert a.dtype == b.dtype and np.array_equal(a, b)


def test_joint_channel_features_code_pose_and_speed_as_one_sparse_product():
    from forkctl.learning import JointChannelFeatures

    joint = JointChannelFeatures(pallet_pose_features())
    assert joint.size == 32 * 40 * 32 * 8 + 7
    near = TopViewCamera().render(Pose2D(-1.5, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    far = TopViewCamera().render(Pose2D(-7.0, 2.0, 0.3), Pose2D(0.0, 0.0, 0.0))
    indices, weights = joint.encode(near, Twist(0.4, 0.0))
    assert len(indices) == 3**4 and np.all(np.diff(indices) > 0)
    assert weights.sum() == pytest.approx(1.0)  # a product of partitions of unity
    assert indices.max() < joint.size
    far_indices, _ = joint.encode(far, Twist(0.4, 0.0))
    fast_indices, _ = joint.encode(near, Twist(1.4, 0.0))
    assert not set(indices) & set(far_indices) and not set(indices) & set(fast_indices)
    with pytest.raises(ValueError, match="channel counts"):
        JointChannelFeatures(pallet_pose_features(), channels=(8, 8))


def test_hebbian_policy_with_pallet_pose_features_saves_its_coding(tmp_path):
    config = HebbianConfig(
        variant="qhebb", features="pallet-pose", pose_channels=(12, 10, 8), lateral_scale=0.1, q=1.0
    )
    policy = HebbianPolicy(config)
    assert policy.linkage.shape == (56, 12 * 10 * 8 * 8 + 7)
    assert policy.features.extractor.lateral_scale == 0.1
    observation = KinematicSim(noise=False).reset(Situation(0, -10, 0))
    policy.learn(observation, Command(0.6, -0.2))
    policy.save(tmp_path / "pose.npz")
    loaded = HebbianPolicy.load(tmp_path / "pose.npz")
    assert loaded.config == config and loaded.linkage.shape == policy.linkage.shape
    command = loaded.act(observation)
    assert command.speed == pytest.approx(0.6, abs=0.02)
    assert command.steer == pytest.approx(-0.2, abs=0.02)
    with pytest.raises(ValueError, match="features"):
        HebbianConfig(features="sift")


class _Teacher(ScriptedPolicy):
    def __init__(self, commands):
        super().__init__(commands)
        self.told = []

    def executed(self, command):
        self.told.append(command)


def test_learn_online_lets_the_learner_drive_and_the_teacher_label():
    learner = HebbianPolicy(HebbianConfig(variant="qhebb"))
    teacher = _Teacher([Command(0.5, 0.3)] * 100)
    vehicle = KinematicSim(noise=False, timeout=3.0)
    episodes = [(Situation(0, -10, 0), 0)]
    stats = learn_online(learner, teacher, vehicle, episodes, progress=False, beta=0.0)
    # The learner drives the whole run and is taught every frame: it stands still, untaught,
    # then drives as taught; the teacher is told each command that ran.
    assert stats["frames"] == stats["learner_frames"] == 30 == learner.learner.updates
    assert len(teacher.told) == 30 and teacher.told[0] == Command.stop()
    assert teacher.told[-1].speed == pytest.approx(0.5, abs=0.05)
    assert stats["successes"] == 0
    mixed = learn_online(
        HebbianPolicy(HebbianConfig(variant="qhebb")),
        _Teacher([Command(0.5, 0.3)] * 100),
        KinematicSim(noise=False, timeout=3.0),
        episodes,
        progress=False,
        beta=0.5,
    )
    assert 0 < mixed["learner_frames"] < mixed["frames"]


def test_solar_self_feedback_runs_on_the_joint_pose_coding():
    config = HebbianConfig(features="pallet-pose", pose_channels=(12, 10, 8), self_feedback=True)
    policy = HebbianPolicy(config, None)
    vehicle = KinematicSim(noise=False)
    observation = vehicle.reset(Situation(0, -10, 0))
    policy.learn(observation, Command(0.6, 0.0))
    for _ in range(5):
        command = policy.act(observation)
        observation = vehicle.step(command).observation
    assert command.speed == pytest.approx(0.6, abs=0.05)
    assert policy.coding.prediction.shape == (policy.features.visual_size,)
