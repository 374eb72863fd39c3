"""KinematicSim: the Vehicle protocol, termination, noise and determinism."""

import math

import numpy as np
import pytest

from forkctl import KNOWN, Command, KinematicSim, Outcome, Situation, Vehicle
from forkctl.sim import RunEndedError, Workspace
from forkctl.world import START_POSE, check_success


def test_kinematic_sim_is_a_vehicle():
    assert isinstance(KinematicSim(render=False), Vehicle)


def test_reset_without_noise_starts_exactly_at_the_nominal_pose(blind_sim):
    observation = blind_sim.reset(KNOWN[0], seed=7)
    assert observation.privileged.truck == START_POSE
    assert observation.privileged.pallet == KNOWN[0].pallet_pose
    assert observation.twist.linear == 0.0 and observation.time == 0.0


def test_steps_advance_time_at_the_control_rate(blind_sim):
    blind_sim.reset(KNOWN[0])
    for _ in range(5):
        result = blind_sim.step(Command(0.3, 0.0))
    assert result.observation.time == pytest.approx(0.5)


def test_stop_policy_times_out_after_60_s(blind_sim):
    blind_sim.reset(KNOWN[0])
    steps = 0
    while True:
        result = blind_sim.step(Command.stop())
        steps += 1
        if result.done:
            break
    assert result.outcome is Outcome.TIMEOUT and steps == 600
    assert result.observation.time == pytest.approx(60.0)
    assert not result.success_check.success
    with pytest.raises(RunEndedError):
        blind_sim.step(Command.stop())


def test_leaving_the_workspace_ends_the_run():
    sim = KinematicSim(noise=False, render=False, workspace=Workspace(x=(-3, 3), y=(-3, 3)))
    sim.reset(KNOWN[0])
    for _ in range(100):
        result = sim.step(Command(-1.0, 0.0))  # reverse, away from the pallet
        if result.done:
            break
    assert result.outcome is Outcome.OUT_OF_WORKSPACE
    assert sim.truck_pose.y > 3


def test_driving_straight_into_an_aligned_pallet_succeeds_cleanly():
    # θ = 0 straight ahead: drive to full depth, then brake to a stop.
    sim = KinematicSim(noise=False, render=False)
    sim.reset(Situation(0.0, -10.0, 0.0))
    target_axle_y = -10.0 + 0.6 - 1.10 + sim.params.tine_tip  # tips 1.10 m past the entry face
    for _ in range(600):
        remaining = sim.truck_pose.y - target_axle_y
        # Brake on v² = 2·a·d at a gentle 0.25 m/s², 3 cm early for the actuator lag.
        speed = min(1.0, math.sqrt(max(0.0, 2 * 0.25 * (remaining - 0.03))) / 1.6)
        result = sim.step(Command(speed, 0.0))
        if result.done:
            break
    assert result.outcome is Outcome.SUCCESS
    check = result.success_check
    assert check.insertion_depth >= 1.05 and check.stopped
    assert result.contact_area == 0.0


def test_ramming_the_pallet_sideways_ends_in_collision():
    sim = KinematicSim(noise=False, render=False)
    sim.reset(Situation(0.0, -4.0, 90.0))  # the pallet's long side faces the truck
    for _ in range(300):
        result = sim.step(Command(0.6, 0.0))
        if result.done:
            break
    assert result.outcome is Outcome.COLLISION
    assert result.contact_area > sim.max_contact_area


def test_same_seed_gives_an_identical_run():
    def run(seed):
        sim = KinematicSim(noise=True, render=True)
        observation = sim.reset(KNOWN[20], seed=seed)
        poses, images, twists = [], [observation.image], []
        for k in range(80):
            result = sim.step(Command(0.6, 0.4 * math.sin(0.1 * k)))
            poses.append(result.observation.privileged.truck.as_array())
            twists.append(result.observation.twist.as_array())
            images.append(result.observation.image)
        return np.array(poses), np.array(twists), np.array(images)

    first, again, other = run(3), run(3), run(4)
    for a, b in zip(first, again):
        assert np.array_equal(a, b)
    assert not np.allclose(first[0], other[0])


def test_noise_false_makes_every_seed_the_same_run():
    def final_pose(seed):
        sim = KinematicSim(noise=False, render=False)
        sim.reset(KNOWN[3], seed=seed)
        for _ in range(50):
            sim.step(Command(0.5, 0.3))
        return sim.truck_pose

    assert final_pose(0) == final_pose(11)


def test_noise_perturbs_the_start_and_the_measured_twist():
    sim = KinematicSim(noise=True, render=False)
    observation = sim.reset(KNOWN[0], seed=1)
    assert observation.privileged.truck != START_POSE
    twists = [sim.step(Command(0.0, 0.0)).observation.twist.linear for _ in range(50)]
    assert 0.002 < np.std(twists) < 0.03  # at rest, the measurement still jitters


def test_internal_integration_has_converged_at_the_default_substeps():
    def final_pose(substeps):
        sim = KinematicSim(noise=False, render=False, substeps=substeps)
        sim.reset(KNOWN[0])
        for k in range(120):
            sim.step(Command(0.8, math.sin(0.05 * k)))
        return sim.truck_pose.as_array()

    assert np.linalg.norm(final_pose(10)[:2] - final_pose(100)[:2]) < 5e-3


def test_clipped_commands_are_counted():
    sim = KinematicSim(noise=False, render=False)
    sim.reset(KNOWN[0])
    sim.step(Command(3.0, 0.0))
    sim.step(Command(0.5, 0.0))
    assert sim.drive.controller.clipped_commands == 1


def test_success_is_judged_with_the_shared_world_test(blind_sim):
    blind_sim.reset(KNOWN[0])
    blind_sim.step(Command(0.1, 0.0))
    ours = blind_sim.success_check()
    shared = check_success(blind_sim.truck_pose, blind_sim.drive.speed, blind_sim.pallet_pose)
    assert ours == shared
