"""The reference path, the tracking MPC and the MPC expert, closed loop on the simulator."""

import math
from dataclasses import replace
from functools import partial

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from forkctl import DOMAIN, GRIDS, KinematicSim, Pose2D, Situation
from forkctl.bench import evaluate
from forkctl.kinematics import ForkliftParams, midpoint, state_derivative
from forkctl.planning import (
    ApproachShape,
    MPCConfig,
    MPCExpert,
    PathTrackingMPC,
    ReferencePath,
    SolveStatus,
    TrackingWeights,
    final_pose,
)
from forkctl.planning.mpc import RTI_QP_SOLVERS
from forkctl.rollout import run_episode
from forkctl.world import START_POSE, EuroPallet, check_success

REPRESENTATIVE = [
    Situation(0.0, -10.0, 0.0),
    Situation(0.0, -10.0, 45.0),
    Situation(0.0, -10.0, -45.0),
    Situation(5.0, -10.0, -45.0),
    Situation(-5.0, -10.0, 45.0),
    Situation(-6.0, -8.0, -45.0),  # a corner of the domain
]


def straight_reference(n: int, speed: float = 1.0) -> np.ndarray:
    return np.array([[0.0, -0.1 * speed * k, -math.pi / 2, speed] for k in range(n)])


def test_final_pose_puts_the_tines_at_the_target_depth():
    pallet_pose = Situation(2.0, -9.0, 30.0).pallet_pose
    shape = ApproachShape(target_depth=1.10)
    pose = final_pose(pallet_pose, shape, ForkliftParams(), EuroPallet())
    check = check_success(pose, 0.0, pallet_pose)
    assert check.success and check.insertion_depth == pytest.approx(1.10)
    assert abs(check.lateral_error) < 1e-12 and abs(check.heading_error) < 1e-12


def test_reference_path_is_smooth_and_ends_stopped_on_the_axis():
    situation = Situation(5.0, -10.0, -45.0)
    path = ReferencePath.plan(START_POSE, situation.pallet_pose)
    steps = np.hypot(np.diff(path.x), np.diff(path.y))
    assert np.allclose(steps, steps[0], rtol=1e-2)  # uniform in arc length
    heading = np.unwrap(np.arctan2(np.diff(path.y), np.diff(path.x)))
    assert np.max(np.abs(np.diff(heading))) < 0.05  # G1: no kinks
    assert path.yaw[0] == pytest.approx(START_POSE.yaw, abs=1e-6)
    assert path.yaw[-1] % (2 * math.pi) == pytest.approx(situation.pallet_pose.yaw % (2 * math.pi))
    assert path.speed[-1] == 0.0 and path.speed.max() <= ApproachShape().cruise_speed + 1e-9
    assert np.all(np.abs(path.curvature[path.s >= path.staging_s]) < 1e-9)  # straight insertion
    assert np.all(np.diff(path.time) > 0)


def test_mpc_plans_on_the_shared_model():
    mpc = PathTrackingMPC()
    solution = mpc.solve(np.array([0.3, 0.0, -math.pi / 2 + 0.1, 0.0, 0.0]), straight_reference(16))
    assert solution.status is SolveStatus.SOLVED
    step = midpoint(
        lambda s, u: state_derivative(s, u, ForkliftParams().wheelbase),
        solution.states[:-1],
        solution.controls,
        0.1,
    )
    assert np.max(np.abs(step - solution.states[1:])) < 1e-6
    config = mpc.config
    assert np.all(np.abs(solution.controls[:, 0]) <= config.acceleration_limit + 1e-6)
    assert np.all(np.abs(solution.controls[:, 1]) <= config.swivel_rate_limit + 1e-6)


def test_ipopt_is_selectable_and_agrees_with_fatrop():
    state = np.array([0.3, 0.0, -math.pi / 2 + 0.1, 0.2, 0.0])
    reference = straight_reference(16)
    fatrop = PathTrackingMPC(config=MPCConfig(jit=False)).solve(state, reference)
    ipopt = PathTrackingMPC(config=MPCConfig(solver="ipopt", jit=False)).solve(state, reference)
    assert fatrop.ok and ipopt.ok
    assert np.allclose(fatrop.states, ipopt.states, atol=2e-3)
    assert fatrop.cost == pytest.approx(ipopt.cost, rel=1e-3)


def test_infeasible_request_returns_a_typed_status_not_an_exception():
    mpc = PathTrackingMPC(config=MPCConfig(jit=False))
    # 5 m/s now, but the set-point may only change by 0.08 m/s per stage and is capped at 1.6.
    solution = mpc.solve(np.array([0.0, 0.0, -math.pi / 2, 5.0, 0.0]), straight_reference(16))
    assert solution.status in (
        SolveStatus.INFEASIBLE,
        SolveStatus.FAILED,
        SolveStatus.MAX_ITERATIONS,
    )
    assert not solution.ok and math.isnan(solution.cost)
    bad = mpc.solve(np.array([0.0, 0.0, math.nan, 0.0, 0.0]), straight_reference(16))
    assert bad.status is SolveStatus.NOT_FINITE and bad.message == "non-finite input"
    assert mpc.solve(np.zeros(5), straight_reference(16)).ok  # and the next solve works again


@pytest.mark.parametrize("qp", RTI_QP_SOLVERS)
def test_rti_agrees_with_the_converged_solve_where_it_starts_and_on_a_closed_loop(qp):
    state = np.array([0.3, 0.0, -math.pi / 2 + 0.1, 0.2, 0.0])
    rti = PathTrackingMPC(config=MPCConfig(solver="rti", rti_qp=qp))
    fatrop = PathTrackingMPC()
    first, converged = (
        rti.solve(state, straight_reference(16)),
        fatrop.solve(state, straight_reference(16)),
    )
    assert first.ok and first.iterations == MPCConfig().rti_start_iterations
    assert np.allclose(first.states, converged.states, atol=2e-3)
    assert first.cost == pytest.approx(converged.cost, rel=1e-3)  # the same objective
    # One iteration a step along a closed loop the converged expert drove.
    expert = MPCExpert(style_seed=0)
    problems = []
    solve = expert.mpc.solve
    expert.mpc.solve = lambda *args: problems.append(args) or solve(*args)
    for situation in REPRESENTATIVE[:3]:
        run_episode(expert, KinematicSim(render=False), situation, seed=0)
        problems.append(None)  # an episode ends: both solvers start afresh
    rti, fatrop, differences = (
        PathTrackingMPC(config=MPCConfig(solver="rti", rti_qp=qp)),
        PathTrackingMPC(),
        [],
    )
    for problem in problems:
        if problem is None:
            rti.reset(), fatrop.reset()
            continue
        a, b = rti.solve(*problem), fatrop.solve(*problem)
        assert a.ok and a.iterations in (1, MPCConfig().rti_start_iterations)
        differences.append(np.abs(a.controls[0] - b.controls[0]))
    differences = np.array(differences)
    assert len(differences) > 300
    assert np.all(np.median(differences, axis=0) < [1e-3, 2e-3])  # m/s², rad/s
    assert np.all(np.percentile(differences, 95, axis=0) < [0.02, 0.05])


@pytest.mark.parametrize("qp", RTI_QP_SOLVERS)
def test_the_real_time_iteration_brakes_a_truck_beyond_its_limits_and_fails_typed(qp):
    mpc = PathTrackingMPC(config=MPCConfig(solver="rti", rti_qp=qp))
    # 5 m/s now, capped at 1.6: the bound is out of reach for 43 stages, so the QP widens it
    # to what braking reaches, and the plan brakes as hard as allowed (FATROP fails here).
    solution = mpc.solve(np.array([0.0, 0.0, -math.pi / 2, 5.0, 0.0]), straight_reference(16))
    assert solution.ok
    assert np.allclose(solution.controls[:, 0], -MPCConfig().acceleration_limit, atol=1e-6)
    mpc.reset()
    bad = mpc.solve(
        np.zeros(5), straight_reference(16), replace(TrackingWeights(), lateral=math.nan)
    )
    assert bad.status in (SolveStatus.FAILED, SolveStatus.NOT_FINITE) and bad.message
    assert not bad.ok and math.isnan(bad.cost)
    nan = mpc.solve(np.array([0.0, 0.0, math.nan, 0.0, 0.0]), straight_reference(16))
    assert nan.status is SolveStatus.NOT_FINITE
    again = mpc.solve(np.zeros(5), straight_reference(16))
    assert again.ok and again.iterations == MPCConfig().rti_start_iterations


@pytest.mark.parametrize("qp", RTI_QP_SOLVERS)
def test_a_failed_qp_is_a_typed_failure_and_the_next_solve_starts_afresh(qp, monkeypatch):
    mpc = PathTrackingMPC(config=MPCConfig(solver="rti", rti_qp=qp))
    problem, state, reference = mpc._problem, np.zeros(5), straight_reference(16)
    assert mpc.solve(state, reference).ok
    monkeypatch.setattr(problem, "solve_qp", (None, lambda: None))  # writes no answer
    silent = mpc.solve(state, reference)
    assert silent.status is SolveStatus.FAILED and "QP solver failed" in silent.message
    assert math.isnan(silent.cost)
    again = mpc.solve(state, reference)  # a fresh QP memory, from the reference
    assert again.ok and again.iterations == MPCConfig().rti_start_iterations

    def overshoot() -> None:  # an answer far outside the controls' bounds
        problem.step[:] = 10.0

    monkeypatch.setattr(problem, "solve_qp", (None, overshoot))
    wild = mpc.solve(state, reference)
    assert wild.status is SolveStatus.FAILED and "violates its bounds by" in wild.message
    assert not wild.ok and math.isnan(wild.cost)
    assert mpc.solve(state, reference).ok


def test_the_rti_expert_is_clean_on_a_fixed_sample():
    from forkctl.planning.expert import rti_expert

    situations = [*GRIDS["known"], *DOMAIN.sample(20, seed=0)]
    result = evaluate(rti_expert, partial(KinematicSim, render=False), situations, progress=False)
    assert len(result.records) == 385  # 5 attempts each
    assert result.success_rate == 1.0 and result.clean_success_rate == 1.0


def test_expert_without_iterations_falls_back_and_stops_safely():
    expert = MPCExpert(config=MPCConfig(max_iterations=0, jit=False))
    record = run_episode(expert, KinematicSim(render=False), Situation(0.0, -10.0, 0.0), seed=0)
    assert record.outcome.value == "timeout" and not record.success
    assert expert.stats.statuses["solved"] == 0
    assert expert.stats.stops == expert.stats.solves  # no plan ever: a stop every step
    assert np.all(record.commands[:, 0] == 0.0)
    assert np.allclose(record.path[-1, :2], record.path[0, :2])


def test_expert_plays_out_the_last_plan_when_a_solve_fails(monkeypatch):
    expert = MPCExpert(style_seed=None)
    vehicle = KinematicSim(render=False, noise=False)
    observation = vehicle.reset(Situation(0.0, -10.0, 0.0))
    expert.reset()
    for _ in range(30):
        observation = vehicle.step(expert.act(observation)).observation
    solve = expert.mpc.solve
    failed = replace(solve(np.zeros(5), straight_reference(16)), status=SolveStatus.FAILED)
    monkeypatch.setattr(expert.mpc, "solve", lambda *a, **k: failed)
    commands = [expert.act(observation) for _ in range(20)]
    assert expert.stats.fallback_steps == expert.config.horizon - 1
    assert expert.stats.stops == 20 - (expert.config.horizon - 1)
    assert commands[0].speed > 0.3 and commands[-1].speed == 0.0


@pytest.mark.parametrize("situation", REPRESENTATIVE, ids=str)
def test_expert_picks_up_cleanly_with_noise_and_lag(situation):
    expert = MPCExpert(style_seed=3)
    record = run_episode(expert, KinematicSim(render=False), situation, seed=2)
    assert record.success and record.clean_success, record.outcome
    assert 1.05 <= record.insertion_depth < 1.15
    assert abs(record.lateral_error) < 0.03 and abs(record.heading_error) < math.radians(1.5)
    assert expert.stats.statuses["solved"] == expert.stats.solves


def test_same_seed_gives_the_same_run():
    def run():
        return run_episode(
            MPCExpert(style_seed=7), KinematicSim(render=False), REPRESENTATIVE[3], seed=4
        )

    first, again = run(), run()
    assert np.array_equal(first.path, again.path) and np.array_equal(first.commands, again.commands)


def test_style_seeds_give_visibly_different_successful_paths():
    situation = REPRESENTATIVE[1]
    paths = []
    for style_seed in range(5):
        record = run_episode(
            MPCExpert(style_seed=style_seed),
            KinematicSim(render=False, noise=False),
            situation,
            seed=0,
        )
        assert record.clean_success
        paths.append(record.path[:, :2])
    gaps = []
    for i in range(5):
        for j in range(i + 1, 5):
            distances = cdist(paths[i], paths[j])
            gaps.append(max(distances.min(axis=0).max(), distances.min(axis=1).max()))  # Hausdorff
    assert min(gaps) > 0.03 and max(gaps) > 0.25


def test_successive_episodes_draw_new_styles():
    expert = MPCExpert(style_seed=0)
    styles = []
    for _ in range(3):
        expert.reset()
        styles.append(expert.style)
    assert len(set(styles)) == 3
    assert MPCExpert(style_seed=None).style == MPCExpert(style_seed=None).style


def test_expert_replans_from_wherever_the_truck_was_left():
    expert = MPCExpert(style_seed=None)
    vehicle = KinematicSim(render=False)
    situation = Situation(-5.0, -10.0, 30.0)
    observation = vehicle.reset(situation, seed=0, start=Pose2D(2.0, -3.0, -0.6))
    expert.reset()
    while True:
        result = vehicle.step(expert.act(observation))
        observation = result.observation
        if result.done:
            break
    assert result.outcome.value == "success" and result.contact_area == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("grid", sorted(GRIDS))
def test_expert_is_perfect_on_every_grid_of_the_paper(grid):
    result = evaluate(
        MPCExpert, partial(KinematicSim, render=False), GRIDS[grid], attempts=5, progress=False
    )
    assert result.success_rate == 1.0 and result.clean_success_rate == 1.0


@pytest.mark.slow
def test_expert_is_perfect_on_100_random_situations_of_the_domain():
    result = evaluate(
        MPCExpert,
        partial(KinematicSim, render=False),
        DOMAIN.sample(100, seed=0),
        attempts=1,
        progress=False,
    )
    assert result.success_rate == 1.0 and result.clean_success_rate == 1.0


def test_reference_path_continues_the_turn_it_starts_in():
    pallet_pose = Situation(5.0, -10.0, -45.0).pallet_pose
    turning = ReferencePath.plan(START_POSE, pallet_pose, start_curvature=0.3)
    assert turning.curvature[0] == pytest.approx(0.3, abs=0.01)
    assert abs(ReferencePath.plan(START_POSE, pallet_pose).curvature[0]) < 1e-6


def test_reference_path_starts_at_the_given_speed():
    pallet_pose = Situation(0.0, -10.0, 0.0).pallet_pose
    assert ReferencePath.plan(START_POSE, pallet_pose).speed[0] == pytest.approx(0.15)
    assert ReferencePath.plan(START_POSE, pallet_pose, start_speed=0.8).speed[0] == 0.8


@pytest.mark.parametrize("situation", [Situation(0.0, -10.0, 0.0), Situation(-6.0, -8.0, 45.0)])
def test_the_speed_profile_is_the_fastest_within_its_limits(situation):
    shape = ApproachShape()
    path = ReferencePath.plan(START_POSE, situation.pallet_pose, start_speed=0.3)
    v2, ds = path.speed**2, np.diff(path.s)
    near_end = path.s[:-1] >= path.s[-1] - shape.target_depth
    braking = np.where(near_end, shape.stop_deceleration, shape.deceleration)
    tol = 1e-9
    assert path.speed[-1] == 0.0 and path.speed[0] == pytest.approx(0.3)
    assert np.all(path.speed <= shape.cruise_speed + tol)
    assert np.all(v2[:-1] <= v2[1:] + 2 * braking * ds + tol)  # can brake to the next
    assert np.all(v2[1:] <= v2[:-1] + 2 * shape.acceleration * ds + tol)  # can reach it
    # The fastest such profile: every sample sits on one of its bounds (the curve's
    # lateral acceleration, the run's speed limits, braking or acceleration).
    limit = np.minimum(
        shape.cruise_speed,
        np.sqrt(shape.lateral_acceleration / np.maximum(np.abs(path.curvature), 1e-9)),
    )
    limit = np.where(path.s >= path.staging_s, np.minimum(limit, shape.approach_speed), limit)
    creep = path.s >= path.s[-1] - (shape.target_depth + shape.creep_margin)
    limit = np.where(creep, np.minimum(limit, shape.creep_speed), limit)
    bounds = [
        limit[1:-1] ** 2,
        v2[2:] + 2 * braking[1:] * ds[1:],
        v2[:-2] + 2 * shape.acceleration * ds[:-1],
    ]
    assert np.all(np.min(np.abs(np.array(bounds) - v2[1:-1]), axis=0) < 1e-9)


def test_staging_lead_gives_a_truck_near_the_pallet_the_straight_remainder():
    pallet_pose = Situation(0.0, -10.0, 20.0).pallet_pose
    goal = final_pose(pallet_pose, ApproachShape(), ForkliftParams(), EuroPallet())
    on_axis = Pose2D(goal.x - 1.5 * math.cos(goal.yaw), goal.y - 1.5 * math.sin(goal.yaw), goal.yaw)
    straight = ReferencePath.plan(on_axis, pallet_pose, staging_lead=0.5)
    assert straight.length == pytest.approx(1.5, abs=0.02)
    assert np.max(np.abs(straight.curvature)) < 1e-6
    # Without the lead the staging pose lies behind this truck: the path loops back to it.
    assert ReferencePath.plan(on_axis, pallet_pose).length > 3.0
    # Beside the axis: a short lane change that ends on the axis at the final pose.
    lateral = (-math.sin(goal.yaw), math.cos(goal.yaw))
    beside = Pose2D(on_axis.x + 0.1 * lateral[0], on_axis.y + 0.1 * lateral[1], goal.yaw)
    change = ReferencePath.plan(beside, pallet_pose, staging_lead=0.5)
    assert change.length < 1.55
    assert (change.x[-1], change.y[-1]) == pytest.approx((goal.x, goal.y), abs=1e-9)
    # Far out, the lead changes nothing.
    far = ReferencePath.plan(START_POSE, pallet_pose, staging_lead=0.5)
    assert np.array_equal(far.x, ReferencePath.plan(START_POSE, pallet_pose).x)


def _pushed_aside(expert_factory, situation, steps=40, push=0.3):
    """Drive ``steps`` with one expert, push the truck ``push`` m sideways; the commands of
    that expert and of a fresh one (same observer state) at the pushed pose."""
    vehicle = KinematicSim(render=False)
    observation = vehicle.reset(situation, seed=0)
    driven = expert_factory()
    driven.reset()
    for _ in range(steps):
        observation = vehicle.step(driven.act(observation)).observation
    truck = observation.privileged.truck
    left = truck.yaw + math.pi / 2
    start = Pose2D(truck.x + push * math.cos(left), truck.y + push * math.sin(left), truck.yaw)
    observation = vehicle.reset(situation, seed=0, start=start)
    actuators = (driven.actuators.speed, driven.actuators.swivel)
    fresh = expert_factory()
    fresh.reset()
    fresh.actuators.reset(*actuators)
    return driven.act(observation), fresh.act(observation)


def test_state_feedback_expert_labels_a_state_whatever_led_to_it():
    situation = Situation(0.0, -10.0, 30.0)
    driven, fresh = _pushed_aside(
        partial(MPCExpert, style_seed=None, state_feedback=True), situation
    )
    assert driven.speed == pytest.approx(fresh.speed, abs=1e-3)
    assert driven.steer == pytest.approx(fresh.steer, abs=1e-3)
    # The path-tracking expert steers back to the path it planned at the start instead.
    driven, fresh = _pushed_aside(partial(MPCExpert, style_seed=None), situation)
    assert abs(driven.steer - fresh.steer) > 0.05


@pytest.mark.parametrize("situation", REPRESENTATIVE)
def test_state_feedback_expert_picks_up(situation):
    expert = MPCExpert(state_feedback=True)
    record = run_episode(expert, KinematicSim(), situation, seed=0)
    assert record.outcome.value == "success"
    assert expert.stats.fallback_steps == 0 and expert.stats.stops == 0


def test_state_feedback_expert_holds_still_at_the_final_pose():
    situation = Situation(0.0, -10.0, 0.0)
    expert = MPCExpert(style_seed=None, state_feedback=True)
    goal = final_pose(situation.pallet_pose, expert.style.shape, ForkliftParams(), EuroPallet())
    observation = KinematicSim(render=False).reset(situation, seed=0, start=goal)
    assert expert.act(observation).speed == 0.0


def test_state_feedback_expert_keeps_its_lateral_offset_once_the_tines_are_near():
    situation = Situation(0.0, -10.0, 20.0)
    expert = MPCExpert(style_seed=None, state_feedback=True)
    goal = final_pose(situation.pallet_pose, expert.style.shape, ForkliftParams(), EuroPallet())
    normal = (-math.sin(goal.yaw), math.cos(goal.yaw))

    def planned_end(distance: float, expert: MPCExpert) -> float:
        """The lateral offset from the axis at the end of the path planned for a truck
        ``distance`` before the final pose and 2 cm beside the axis."""
        back = (goal.x - distance * math.cos(goal.yaw), goal.y - distance * math.sin(goal.yaw))
        start = Pose2D(back[0] + 0.02 * normal[0], back[1] + 0.02 * normal[1], goal.yaw)
        expert.reset()
        expert.act(KinematicSim(render=False).reset(situation, seed=0, start=start))
        path = expert.path
        return (path.x[-1] - goal.x) * normal[0] + (path.y[-1] - goal.y) * normal[1]

    assert planned_end(1.5, expert) == pytest.approx(0.02, abs=1e-9)  # heading only
    assert planned_end(2.5, expert) == pytest.approx(0.0, abs=1e-9)  # further out: onto the axis
    correcting = MPCExpert(style_seed=None, state_feedback=True, hold_lateral_within=0.0)
    assert planned_end(1.5, correcting) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("grid", sorted(GRIDS))
def test_state_feedback_expert_is_clean_on_every_grid_of_the_paper(grid):
    result = evaluate(
        partial(MPCExpert, state_feedback=True),
        partial(KinematicSim, render=False),
        GRIDS[grid],
        attempts=5,
        progress=False,
    )
    assert result.success_rate == 1.0 and result.clean_success_rate == 1.0


def test_experts_in_threads_of_one_process_share_the_solver_safely():
    """Every MPC of a process shares one compiled solver; a thread pool of experts (demos and
    evaluations with --workers 0 and more threads) must neither crash nor mix their solves."""
    from concurrent.futures import ThreadPoolExecutor

    from forkctl.planning.expert import MPCExpert

    situations = [Situation(x, -10.0, t) for x, t in ((0, 0), (-5, 30), (5, -30), (2, 10))]

    def drive(situation):
        record = run_episode(MPCExpert(), KinematicSim(render=False), situation, seed=0)
        return record.success, record.path[-1].tolist()

    alone = [drive(s) for s in situations]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(drive, situations))
    assert together == alone and all(ok for ok, _ in alone)


def test_the_command_line_drives_the_rti_expert_by_name_and_by_option(tmp_path, capsys):
    import json

    from forkctl.cli import main

    argv = ["--grid", "domain", "--samples", "1", "--workers", "0", "--no-progress"]
    assert main(["eval", "--policy", "mpc-rti", *argv, "--attempts", "1"]) == 0
    assert "success 100.0 %" in capsys.readouterr().out
    assert main(["demos", *argv, "--mpc-solver", "rti", "--out", str(tmp_path / "ds")]) == 0
    assert len(json.loads((tmp_path / "ds" / "dataset.json").read_text())["runs"]) == 5


def test_the_path_lies_on_its_curve_uniformly_in_arc_length(monkeypatch):
    import forkctl.planning.path as path_module

    ds = 0.02
    starts = [(START_POSE, situation.pallet_pose) for situation in DOMAIN.sample(10, seed=1)]
    # A truck facing west beside a pallet that faces west too: the heading crosses ±π.
    starts.append((Pose2D(0.0, 0.0, 3.0), Pose2D(-6.0, 2.0, -3.1)))
    for start, pallet_pose in starts:
        path = ReferencePath.plan(start, pallet_pose, ds=ds, staging_lead=0.25)
        with monkeypatch.context() as patch:  # the arc length from 16 times finer chords
            patch.setattr(path_module, "HERMITE_OVERSAMPLE", 32)
            fine = ReferencePath.plan(start, pallet_pose, ds=ds, staging_lead=0.25)
        assert len(fine.s) == len(path.s)
        assert np.abs(np.c_[fine.x - path.x, fine.y - path.y]).max() < 2e-5  # m
        steps = np.hypot(np.diff(path.x), np.diff(path.y))
        assert np.all(np.abs(steps - np.diff(path.s)) < 1e-3 * ds)  # uniform in arc length
        chord_heading = np.arctan2(np.diff(path.y), np.diff(path.x))
        midway = 0.5 * (path.yaw[1:] + path.yaw[:-1])
        assert np.abs(np.remainder(chord_heading - midway + np.pi, 2 * np.pi) - np.pi).max() < 1e-3
        assert np.abs(np.diff(path.yaw)).max() < 0.05  # unwrapped: no 2π step
        turning = np.diff(path.yaw) / ds
        assert np.abs(turning - 0.5 * (path.curvature[1:] + path.curvature[:-1])).max() < 2e-2
        assert path.yaw[0] == pytest.approx(start.yaw, abs=1e-9)
        assert path.speed[-1] == 0.0 and np.all(path.speed[:-1] > 0.0)
