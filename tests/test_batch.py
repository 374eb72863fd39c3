"""The batch simulator: lane i is ``KinematicSim`` with the same situation, seed and commands."""

from __future__ import annotations

import numpy as np
import pytest

from forkctl import KNOWN, UNKNOWN_BOTH, Command, KinematicSim
from forkctl.planning import MPCExpert
from forkctl.sim import batch as batch_module
from forkctl.sim.batch import BACKENDS, OUTCOMES, BatchKinematicSim
from forkctl.types import Outcome
from forkctl.world.situations import Situation
from forkctl.world.success import PlacementError


@pytest.fixture(params=["numpy", "numba"])
def backend(request):
    """Each test of a batch runs on both backends (the compiled one where numba is)."""
    if request.param == "numba" and not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    return request.param


def _drive_singles(situations, seeds, choose, noise=True):
    """Drive one ``KinematicSim`` per lane with ``choose(lane, step, observation)``; each
    lane's commands, poses, outcome, steps and contact area."""
    runs = []
    for lane, (situation, seed) in enumerate(zip(situations, seeds)):
        sim = KinematicSim(render=False, noise=noise)
        observation = sim.reset(situation, seed)
        commands, poses = [], []
        while True:
            command = choose(lane, len(commands), observation)
            result = sim.step(command)
            commands.append((command.speed, command.steer))
            poses.append(sim.truck_pose.as_array())
            observation = result.observation
            if result.done:
                break
        runs.append((np.array(commands), np.array(poses), result))
    return runs


def _replay(batch, runs):
    """Step ``batch`` with each lane's recorded commands (a finished lane is sent zeros);
    the largest pose difference to the single runs, and the batch's last result."""
    longest = max(len(commands) for commands, _, _ in runs)
    worst = 0.0
    for step in range(longest):
        actions = np.zeros((batch.lanes, 2))
        for lane, (commands, _, _) in enumerate(runs):
            if step < len(commands):
                actions[lane] = commands[step]
        result = batch.step(actions)
        for lane, (commands, poses, _) in enumerate(runs):
            if step < len(commands):
                worst = max(worst, float(np.abs(batch.poses[lane] - poses[step]).max()))
    return worst, result


def _check_ends(batch, result, runs):
    for lane, (commands, _, single) in enumerate(runs):
        assert result.outcome(lane) is single.outcome, lane
        assert batch.steps[lane] == len(commands)
        assert result.contact_area[lane] == pytest.approx(single.contact_area, abs=1e-12)
        assert batch.clipped_commands[lane] == single.info["clipped_commands"]
        assert batch.contact_steps[lane] == single.info["contact_steps"]


def test_lanes_driven_by_the_expert_are_the_single_simulator_over_whole_runs(backend):
    situations = [*KNOWN[::10], *UNKNOWN_BOTH[::6]]
    seeds = list(range(3, 3 + len(situations)))
    experts = [MPCExpert(style_seed=0) for _ in situations]
    for expert in experts:
        expert.reset()
    runs = _drive_singles(situations, seeds, lambda lane, _, obs: experts[lane].act(obs))
    assert sum(single.outcome is Outcome.SUCCESS for *_, single in runs) >= len(runs) - 1
    batch = BatchKinematicSim(len(situations), backend=backend)
    batch.reset(situations, seeds)
    worst, result = _replay(batch, runs)
    assert worst <= 1e-9
    _check_ends(batch, result, runs)


def test_lanes_under_random_swings_end_as_the_single_simulator_does(backend):
    """Commands drawn at random and held for a few steps, past the limits: the swivel
    swings from lock to lock, through the velocity limit's brink, and runs end every way."""
    rng = np.random.default_rng(5)
    lanes = 24
    situations = [KNOWN[i] for i in rng.integers(0, len(KNOWN), lanes)]
    held = rng.uniform(-1.2, 1.2, (lanes, 100, 2))

    def choose(lane, step, _observation):
        return Command(*held[lane, min(step // 6, 99)])

    runs = _drive_singles(situations, range(lanes), choose)
    batch = BatchKinematicSim(lanes, backend=backend)
    batch.reset(situations, range(lanes))
    worst, result = _replay(batch, runs)
    # ruckig's profile is ill-conditioned near some targets (1e-15 in the state moves a
    # set-point by 1e-9): under such driving the lanes stay within 1e-7 m.
    assert worst <= 1e-7
    _check_ends(batch, result, runs)
    assert len({single.outcome for *_, single in runs}) >= 2


def test_lanes_seeded_beyond_32_bits_draw_the_single_simulators_noise(backend):
    situations, seeds = [KNOWN[3], KNOWN[30]], [2**40 + 7, 12]
    runs = _drive_singles(situations, seeds, lambda lane, step, _: Command(0.6, 0.3 - 0.1 * lane))
    batch = BatchKinematicSim(2, backend=backend)
    batch.reset(situations, seeds)
    worst, result = _replay(batch, runs)
    assert worst <= 1e-9 and max(len(commands) for commands, *_ in runs) > 70
    _check_ends(batch, result, runs)


def test_a_lane_reset_alone_starts_afresh_and_ended_lanes_stay_put(backend):
    batch = BatchKinematicSim(3, noise=False, backend=backend)
    batch.reset([KNOWN[0]] * 3, [0, 1, 2])
    for _ in range(30):
        batch.step(np.array([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]]))
    batch.outcomes[1] = OUTCOMES.index(Outcome.COLLISION)  # as if lane 1 had ended
    frozen = batch.poses[1].copy()
    batch.step(np.ones((3, 2)))
    np.testing.assert_array_equal(batch.poses[1], frozen)
    observation = batch.reset([KNOWN[5]], [9], lanes=[1])
    assert batch.running.all() and batch.steps.tolist() == [31, 0, 31]
    np.testing.assert_array_equal(observation.twists[1], [0.0, 0.0])
    single = KinematicSim(noise=False, render=False)
    single.reset(KNOWN[5], 9)
    for _ in range(10):
        batch.step(np.array([[0.5, 0.2]] * 3))
        single.step(Command(0.5, 0.2))
    np.testing.assert_allclose(batch.poses[1], single.truck_pose.as_array(), atol=1e-12)
    assert batch.lanes == 3 and observation.lane(1).privileged.pallet == KNOWN[5].pallet_pose


def test_bad_input_is_refused_before_anything_changes(backend):
    batch = BatchKinematicSim(2, backend=backend)
    batch.reset([KNOWN[0], KNOWN[1]], [0, 1])
    before = batch.poses.copy()
    with pytest.raises(ValueError, match="non-finite"):
        batch.step(np.array([[0.5, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        batch.step(np.zeros((3, 2)))
    with pytest.raises(PlacementError):
        batch.reset([KNOWN[0], Situation(0.0, -1.0, 0.0)], [0, 1])
    with pytest.raises(ValueError, match="as many"):
        batch.reset([KNOWN[0]], [0, 1])
    np.testing.assert_array_equal(batch.poses, before)
    with pytest.raises(ValueError, match="lanes"):
        BatchKinematicSim(0)


def test_rendered_lanes_show_the_single_simulators_view(backend):
    batch = BatchKinematicSim(2, render=True, resolution=64, noise=False, backend=backend)
    observation = batch.reset([KNOWN[3], KNOWN[40]], [0, 0])
    assert observation.images.shape == (2, 64, 64, 3)
    single = KinematicSim(noise=False, resolution=64)
    np.testing.assert_array_equal(observation.images[1], single.reset(KNOWN[40], 0).image)


def test_the_compiled_step_is_the_numpy_step_lane_for_lane():
    """Both backends from the same resets under the same staggered, swinging commands
    (past the limits, runs ending every way and lanes reset as they end): the same
    outcomes and counters, the same poses to round-off."""
    if not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(11)
    lanes = 96
    situations = [KNOWN[i] for i in rng.integers(0, len(KNOWN), lanes)]
    batches = [BatchKinematicSim(lanes, backend=name) for name in ("numpy", "numba")]
    for batch in batches:
        batch.reset(situations, range(lanes))
    held = rng.uniform(-1.3, 1.3, (400, lanes, 2))
    kinds, ended_runs, worst = set(), 0, 0.0
    for step in range(400):
        results = [batch.step(held[step // 5]) for batch in batches]
        numpy_result, numba_result = results
        np.testing.assert_array_equal(numpy_result.outcomes, numba_result.outcomes)
        worst = max(worst, float(np.abs(batches[0].poses - batches[1].poses).max()))
        ended = np.flatnonzero(numpy_result.ended)
        ended_runs += len(ended)
        kinds |= {numpy_result.outcome(lane) for lane in ended}
        for batch in batches:
            batch.reset([situations[i] for i in ended], (ended + 1000 * step).tolist(), ended)
    assert worst <= 1e-9
    for name in ("steps", "contact_steps", "clipped_commands"):
        np.testing.assert_array_equal(getattr(batches[0], name), getattr(batches[1], name))
    np.testing.assert_allclose(
        batches[0].max_contact_area_seen, batches[1].max_contact_area_seen, atol=1e-12
    )
    # The hand-over to ruckig was taken (the numpy step also shapes the ended lanes).
    assert 0 < batches[1].shaper.handed_to_ruckig <= batches[0].shaper.handed_to_ruckig
    assert ended_runs >= 10 and len(kinds) >= 2, kinds


def test_a_backend_is_chosen_or_refused_in_one_line(monkeypatch):
    from forkctl.cli import build_parser

    parser = build_parser()
    for name in BACKENDS:  # the CLI's choices, written out there, are the batch's
        assert parser.parse_args(["rl", "train", "--out", "x", "--backend", name]).backend == name
    with pytest.raises(SystemExit):
        parser.parse_args(["rl", "train", "--out", "x", "--backend", "cuda"])
    assert BatchKinematicSim(2, backend="numpy").backend == "numpy"
    automatic = BatchKinematicSim(2).backend
    assert automatic == ("numba" if batch_module.NUMBA_AVAILABLE else "numpy")
    assert BatchKinematicSim(2, backend="auto", jerk_limited=False).backend == "numpy"
    with pytest.raises(ValueError, match="backend must be one of auto, numpy, numba"):
        BatchKinematicSim(2, backend="cuda")
    monkeypatch.setattr(batch_module, "NUMBA_AVAILABLE", False)
    with pytest.raises(ImportError, match=r"pip install 'forkctl\[fast\]'"):
        BatchKinematicSim(2, backend="numba")
    assert BatchKinematicSim(2).backend == "numpy"


def test_the_compiled_step_is_built_ahead_and_its_failures_reach_the_caller(monkeypatch):
    if not batch_module.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    from forkctl.sim import kernel

    assert batch_module.compile_step(progress=False) >= 0.0
    assert kernel.shape_and_step.signatures and kernel.step_given.signatures  # both built

    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(batch_module.BatchKinematicSim, "step", broken)
    with pytest.raises(RuntimeError, match="no compiler here"):
        batch_module.compile_step(progress=False)
    monkeypatch.setattr(batch_module, "NUMBA_AVAILABLE", False)
    assert batch_module.compile_step(progress=False) == 0.0
