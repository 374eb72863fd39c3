"""BulletSim, the pybullet physics vehicle: it drives like the kinematic model within
stated tolerances, pushes the pallet it hits, judges success on the pallet's current
pose, renders the same top view, and keeps the Vehicle contract."""

import math
from functools import partial

import numpy as np
import pytest

pytest.importorskip("pybullet")

from forkctl import KNOWN, Command, KinematicSim, Situation  # noqa: E402
from forkctl.kinematics.params import ForkliftParams  # noqa: E402
from forkctl.sim.bullet import TOUCH_AREA, BulletSim  # noqa: E402
from forkctl.sim.bullet_scene import DEFAULT_URDF, forklift_urdf  # noqa: E402
from forkctl.testing import check_vehicle  # noqa: E402
from forkctl.types import Outcome, Pose2D  # noqa: E402
from forkctl.world.success import MIN_INSERTION_DEPTH, wrap_angle  # noqa: E402


def drive(sim, command, steps, situation=KNOWN[9]):
    sim.reset(situation, seed=0)
    for _ in range(steps):
        result = sim.step(command)
    return result


def test_checked_in_urdf_is_the_generated_one():
    assert DEFAULT_URDF.read_text() == forklift_urdf(ForkliftParams())


def test_straight_drive_matches_the_commanded_speed_and_the_kinematic_model():
    # 5 s at half speed: 0.8 m/s at the wheel, after the same ramp in both simulators.
    bullet = drive(BulletSim(noise=False, render=False), Command(0.5, 0.0), 50)
    kinematic = drive(KinematicSim(noise=False, render=False), Command(0.5, 0.0), 50)
    assert bullet.observation.twist.linear == pytest.approx(0.8, rel=0.01)
    truck, reference = bullet.observation.privileged.truck, kinematic.observation.privileged.truck
    # Along the path within 1 %, off it by less than 1 cm, heading within 0.2°.
    assert truck.y == pytest.approx(reference.y, rel=0.01)
    assert abs(truck.x - reference.x) < 0.01
    assert abs(math.degrees(truck.yaw - reference.yaw)) < 0.2


def test_full_lock_turns_about_the_front_axle_at_the_kinematic_rate():
    def turn(sim):
        # 2 s to swivel the wheel to 90° while creeping, then 3 s of turning in place.
        at_lock = drive(sim, Command(0.3, 1.0), 20).observation.privileged.truck
        for _ in range(30):
            result = sim.step(Command(0.3, 1.0))
        return at_lock, result

    (lock, bullet), (reference_lock, kinematic) = (
        turn(BulletSim(noise=False, render=False)),
        turn(KinematicSim(noise=False, render=False)),
    )
    truck, reference = bullet.observation.privileged.truck, kinematic.observation.privileged.truck
    assert math.hypot(lock.x - reference_lock.x, lock.y - reference_lock.y) < 0.02
    # At full lock the front-axle point stays put (within 2 cm) while the truck turns
    # by 0.9 rad, within 5 % of the kinematic model's angle and yaw rate.
    assert math.hypot(truck.x - lock.x, truck.y - lock.y) < 0.02
    assert wrap_angle(truck.yaw - lock.yaw) == pytest.approx(
        wrap_angle(reference.yaw - reference_lock.yaw), rel=0.05
    )
    assert bullet.observation.twist.angular == pytest.approx(
        kinematic.observation.twist.angular, rel=0.05
    )


def test_a_truck_driven_into_the_pallet_side_pushes_it_and_ends_in_collision():
    sim = BulletSim(noise=False, render=False)
    sim.reset(Situation(0.0, -6.0, 90.0), seed=0)  # the long side faces the truck
    for _ in range(300):
        result = sim.step(Command(0.4, 0.0))
        if result.done:
            break
    assert result.outcome is Outcome.COLLISION
    assert result.info["pallet_shift"] > sim.max_pallet_shift
    assert result.contact_area >= TOUCH_AREA
    assert not result.success_check.success


def test_a_hand_placed_full_insertion_is_a_clean_success():
    situation = KNOWN[9]
    pallet = situation.pallet_pose
    params = ForkliftParams()
    # Front axle on the pallet's axis, tine tips 1.10 m past the entry face.
    back = params.tine_tip - (MIN_INSERTION_DEPTH + 0.05) + 0.6
    start = Pose2D(
        pallet.x - back * math.cos(pallet.yaw), pallet.y - back * math.sin(pallet.yaw), pallet.yaw
    )
    sim = BulletSim(noise=False, render=False)
    sim.reset(situation, seed=0, start=start)
    result = sim.step(Command(0.0, 0.0))
    assert result.outcome is Outcome.SUCCESS
    assert result.success_check.insertion_depth == pytest.approx(1.10, abs=0.01)
    assert result.contact_area == 0.0


def test_bullet_sim_keeps_the_vehicle_contract():
    check_vehicle(partial(BulletSim, timeout=3.0))


def test_the_same_seed_gives_the_same_run():
    def run(seed):
        sim = BulletSim()
        sim.reset(KNOWN[3], seed=seed)
        poses, images = [], []
        for k in range(40):
            result = sim.step(Command(0.7, 0.3 if k < 15 else -0.2))
            poses.append(result.observation.privileged.truck.as_array())
            images.append(result.observation.image)
        return np.array(poses), np.array(images)

    poses, images = run(3)
    again_poses, again_images = run(3)
    other_poses, _ = run(4)
    assert np.array_equal(poses, again_poses) and np.array_equal(images, again_images)
    assert not np.array_equal(poses, other_poses)


def test_the_top_view_is_the_kinematic_camera_s_window():
    bullet_camera = BulletSim(render=False).top_view_camera(160)
    kinematic_camera = KinematicSim(render=False).top_view_camera(160)
    truck = Pose2D(0.0, 0.0, -math.pi / 2)
    for situation in (KNOWN[0], KNOWN[9], KNOWN[30], Situation(4.0, -3.0, 30.0)):
        ours = bullet_camera.render(truck, situation.pallet_pose).astype(int)
        reference = kinematic_camera.render(truck, situation.pallet_pose).astype(int)
        difference = np.abs(ours - reference).sum(axis=-1)
        # Same colours and placement; only the anti-aliasing of edges differs.
        assert difference.mean() < 0.4
        assert (difference > 60).sum() < 128  # edge pixels: under 0.5 % of 25 600


def test_the_view_of_the_mirrored_scene_is_the_view_flipped_left_right():
    from test_camera import SCENES, mirrored_scene

    camera = BulletSim(render=False).top_view_camera(160)
    for truck, pallet in SCENES:
        view = camera.render(truck, pallet)
        assert np.array_equal(camera.render(*mirrored_scene(truck, pallet)), view[:, ::-1])


def test_observations_carry_the_selected_camera():
    top = BulletSim(noise=False, resolution=96)
    mast = BulletSim(noise=False, camera="mast", resolution=96)
    assert top.reset(KNOWN[9]).image.shape == (96, 96, 3)
    view = mast.reset(KNOWN[9]).image
    empty = mast.reset(Situation(0.0, 30.0, 0.0)).image  # the pallet behind the truck
    assert view.shape == (96, 96, 3) and view.dtype == np.uint8
    assert np.abs(view.astype(int) - empty.astype(int)).sum() > 0  # the pallet is in view
    with pytest.raises(ValueError, match="camera"):
        BulletSim(camera="fisheye")


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ValueError, match="timeout"):
        BulletSim(timeout=math.nan)
    with pytest.raises(ValueError, match="multiple"):
        BulletSim(physics_rate=205.0)


@pytest.mark.slow
@pytest.mark.parametrize("grid", ["known", "unknown-position", "unknown-both"])
def test_the_mpc_expert_copes_with_pybullet_physics_on_every_grid(grid):
    from forkctl.bench.evaluate import evaluate
    from forkctl.planning.expert import MPCExpert
    from forkctl.world.situations import GRIDS

    result = evaluate(
        MPCExpert, partial(BulletSim, render=False), GRIDS[grid], attempts=5, progress=False
    )
    # The goal: ≥ 98 % success and ≥ 95 % clean success (measured: 100 % and 100 %).
    assert result.success_rate >= 0.98 and result.clean_success_rate >= 0.95
