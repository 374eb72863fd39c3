"""The batch set-point shaper: lane for lane what ``SetpointShaper`` (ruckig) gives."""

from __future__ import annotations

import numpy as np
import pytest

from forkctl import KNOWN, KinematicSim
from forkctl.kinematics import ForkliftParams, SetpointShaper, actuators
from forkctl.kinematics.shaping import BatchSetpointShaper
from forkctl.planning import MPCExpert
from forkctl.planning.expert import state_feedback_expert
from forkctl.rollout import run_episode

DT, STEPS = 0.01, 10


def _single_at(batch: BatchSetpointShaper, lane: int) -> SetpointShaper:
    """A fresh ``SetpointShaper`` in the state of ``batch``'s ``lane``."""
    return batch.single_at(lane, SetpointShaper(batch.params, batch.dt))


@pytest.fixture(scope="module")
def target_sequences():
    """Each control period's set-point targets of the experts' runs, one run per lane."""
    runs, current = [], []
    profile = actuators.SetpointShaper.profile

    def recording(self, speed_target, swivel_target, steps):
        current.append((speed_target, swivel_target))
        return profile(self, speed_target, swivel_target, steps)

    actuators.SetpointShaper.profile = recording
    try:
        for factory in (MPCExpert, state_feedback_expert):
            for situation in KNOWN[::4]:
                current = []
                run_episode(factory(style_seed=0), KinematicSim(render=False), situation, seed=3)
                runs.append(current)
    finally:
        actuators.SetpointShaper.profile = profile
    return runs


def test_every_lane_is_the_single_shaper_over_whole_runs(target_sequences):
    params = ForkliftParams()
    lanes = len(target_sequences)
    batch = BatchSetpointShaper(params, DT, lanes)
    singles = [SetpointShaper(params, DT) for _ in range(lanes)]
    longest = max(len(run) for run in target_sequences)
    worst, periods = 0.0, 0
    for period in range(longest):
        # A finished run holds its last targets, as a truck at rest would.
        targets = np.array([run[min(period, len(run) - 1)] for run in target_sequences])
        speeds, swivels = batch.profile(targets[:, 0], targets[:, 1], STEPS)
        for lane, single in enumerate(singles):
            expected_speeds, expected_swivels = single.profile(*targets[lane], STEPS)
            worst = max(
                worst,
                np.abs(speeds[:, lane] - expected_speeds).max(),
                np.abs(swivels[:, lane] - expected_swivels).max(),
            )
        periods += lanes
    assert periods > 4000
    assert worst < 1e-12, worst
    assert batch.handed_to_ruckig < 0.01 * periods  # the closed forms carry the runs


def test_states_the_closed_forms_do_not_cover_go_to_ruckig_and_stay_exact():
    params, lanes = ForkliftParams(), 400
    rng = np.random.default_rng(0)
    batch = BatchSetpointShaper(params, DT, lanes)
    batch.speed[:] = rng.uniform(-0.6, params.max_speed, lanes)
    batch.drive_acceleration[:] = rng.uniform(-1.2, 1.2, lanes) * params.acceleration_limit
    batch.swivel[:] = rng.uniform(-1.2, 1.2, lanes)
    batch.swivel_rate[:] = rng.uniform(-1.0, 1.0, lanes) * params.swivel_rate_limit
    batch.swivel_acceleration[:] = rng.uniform(-1.0, 1.0, lanes) * params.swivel_acceleration_limit
    batch.swivel_rate[:50] = 0.0  # some at rest on their target
    batch.swivel_acceleration[:50] = 0.0
    speed_targets = rng.uniform(-0.6, params.max_speed, lanes)
    swivel_targets = rng.uniform(-1.5, 1.5, lanes)
    swivel_targets[:50] = batch.swivel[:50]
    speed_targets[:50], batch.speed[:50], batch.drive_acceleration[:50] = 0.0, 0.0, 0.0
    singles = [_single_at(batch, lane) for lane in range(lanes)]
    speeds, swivels = batch.profile(speed_targets, swivel_targets, STEPS)
    for lane, single in enumerate(singles):
        expected_speeds, expected_swivels = single.profile(
            speed_targets[lane], swivel_targets[lane], STEPS
        )
        assert np.allclose(speeds[:, lane], expected_speeds, rtol=0, atol=1e-12), lane
        assert np.allclose(swivels[:, lane], expected_swivels, rtol=0, atol=1e-12), lane
        assert batch.swivel_rate[lane] == pytest.approx(single.swivel_rate, abs=1e-12)
    assert 0 < batch.handed_to_ruckig < lanes  # some beyond the limits, most in closed form


def test_without_jerk_limits_it_is_the_rate_limiter():
    params, lanes = ForkliftParams(), 5
    batch = BatchSetpointShaper(params, DT, lanes, jerk_limited=False)
    singles = [SetpointShaper(params, DT, jerk_limited=False) for _ in range(lanes)]
    rng = np.random.default_rng(1)
    for _ in range(20):
        targets = rng.uniform(-1.0, 1.0, (lanes, 2))
        speeds, swivels = batch.profile(targets[:, 0], targets[:, 1], STEPS)
        for lane, single in enumerate(singles):
            expected = single.profile(*targets[lane], STEPS)
            assert np.array_equal(speeds[:, lane], expected[0])
            assert np.array_equal(swivels[:, lane], expected[1])


def test_long_swivel_moves_are_solved_in_closed_form_as_ruckig_solves_them():
    # From rest to far targets and back mid-motion: the acceleration limit held both ways,
    # the velocity limit reached. Each period against ruckig from the batch's own state:
    # at the velocity limit ruckig's choice jumps with the last bit of the state, so two
    # shapers that drift apart by round-off need not agree there (module docstring).
    params = ForkliftParams()
    targets = np.array([0.05, -0.2, 0.4, -0.55, 0.8, -1.1, 1.4, -1.5])
    lanes = len(targets)
    batch = BatchSetpointShaper(params, DT, lanes)
    for period in range(12):
        swivel_targets = targets if period < 6 else -targets
        singles = [_single_at(batch, lane) for lane in range(lanes)]
        speeds, swivels = batch.profile(np.zeros(lanes), swivel_targets, STEPS)
        for lane, single in enumerate(singles):
            expected = single.profile(0.0, swivel_targets[lane], STEPS)
            assert np.allclose(swivels[:, lane], expected[1], rtol=0, atol=1e-12), (period, lane)
    assert batch.handed_to_ruckig <= 0.2 * 12 * lanes


def test_the_compiled_shaping_is_ruckigs_where_the_numpy_shaper_hands_lanes_over():
    """The compiled step's closed forms (``forkctl.sim.kernel``) on random states within the
    limits: every lane they solve is ruckig's, and they solve every lane the numpy shaper
    solves and more (the acceleration held on the way up alone; only the first jerk's sign
    towards the target from the braking point tried; the lane's last kind of profile
    tried first, and the first valid one taken)."""
    from forkctl.sim import batch as batch_module

    if not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    from forkctl.sim import kernel

    params, lanes = ForkliftParams(), 600
    rng = np.random.default_rng(3)
    batch = BatchSetpointShaper(params, DT, lanes)
    batch.speed[:] = rng.uniform(-0.6, params.max_speed, lanes)
    batch.swivel[:] = rng.uniform(-1.2, 1.2, lanes)
    batch.swivel_rate[:] = rng.uniform(-1.0, 1.0, lanes) * params.swivel_rate_limit
    batch.swivel_acceleration[:] = rng.uniform(-1.0, 1.0, lanes) * params.swivel_acceleration_limit
    speed_targets = rng.uniform(-0.6, params.max_speed, lanes)
    swivel_targets = rng.uniform(-1.5, 1.5, lanes)
    shaping = batch_module.BatchKinematicSim(1, backend="numba")._kernel["shaping"]
    compiled = batch.state.copy()
    speeds, swivels = np.empty(STEPS), np.empty(STEPS)
    scratch = np.empty((8, 7))
    singles = [_single_at(batch, lane) for lane in range(lanes)]
    solved = np.zeros(lanes, dtype=bool)
    hints = rng.integers(0, 5, lanes)  # the kind of profile tried first: any gives ruckig's
    for lane, single in enumerate(singles):
        solved[lane] = kernel._shape(
            lane, speed_targets[lane], swivel_targets[lane], compiled, hints, shaping[0],
            *shaping[1:], speeds, swivels, scratch,
        )  # fmt: skip
        if solved[lane]:
            expected_speeds, expected_swivels = single.profile(
                speed_targets[lane], swivel_targets[lane], STEPS
            )
            assert np.allclose(speeds, expected_speeds, rtol=0, atol=1e-12), lane
            assert np.allclose(swivels, expected_swivels, rtol=0, atol=1e-12), lane
            assert compiled[3, lane] == pytest.approx(single.swivel_rate, abs=1e-12)
    handed_before = batch.handed_to_ruckig
    batch.profile(speed_targets, swivel_targets, STEPS)
    closed_form = lanes - (batch.handed_to_ruckig - handed_before)
    assert solved.sum() > closed_form > lanes // 2, (solved.sum(), closed_form)


def test_where_two_kinds_of_profile_fit_the_compiled_shaping_takes_no_longer_one():
    """Of one first jerk's sign, the profile that reaches no limit and the one with the
    acceleration held on the way up both fit these states (at rest in acceleration,
    moving away from a target a nanoradian off: 48 million random and edge states gave
    no other pair). The compiled shaping, the held one's kind tried first, does not take
    it (it is the longer): the shorter one misses the target by more than the closed
    forms allow here, so the lane goes to ruckig."""
    from forkctl.sim import batch as batch_module

    if not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    from forkctl.sim import kernel

    states = [  # (swivel rate, distance to the target), the swivel and acceleration 0
        (-0.4981651264231337, 8.269714126054415e-10),
        (-0.43621573235688627, 1.4353788075969844e-09),
        (0.5347611243425763, 7.28438022508538e-10),
        (0.4392893846485939, 4.2178220707679406e-09),
    ]
    lanes = len(states)
    batch = BatchSetpointShaper(ForkliftParams(), DT, lanes)
    batch.swivel_rate[:] = [rate for rate, _ in states]
    shaping = batch_module.BatchKinematicSim(1, backend="numba")._kernel["shaping"]
    compiled, scratch = batch.state.copy(), np.empty((8, 7))
    speeds, swivels = np.empty(STEPS), np.empty(STEPS)
    hints = np.full(lanes, kernel._HELD_UP)
    _, limits, powers, braking = shaping
    for lane, (rate, distance) in enumerate(states):
        sign = -np.sign(rate)  # the first jerk back towards the target
        held = kernel._held_on_the_way_up(
            sign, rate, 0.0, distance, limits, powers, scratch, kernel._FIRST, np.inf
        )
        total, kind = kernel._position_one_sign(
            sign, rate, 0.0, distance, limits, powers, braking, scratch, kernel._FIRST, hints[lane]
        )
        assert held < np.inf and total < held and kind == kernel._NO_LIMIT, lane
        single = _single_at(batch, lane)
        if kernel._shape(
            lane, 0.0, distance, compiled, hints, shaping[0], *shaping[1:],
            speeds, swivels, scratch,
        ):  # fmt: skip
            expected = single.profile(0.0, distance, STEPS)[1]
            assert np.allclose(swivels, expected, rtol=0, atol=1e-12), lane
