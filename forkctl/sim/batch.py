"""``BatchKinematicSim``: many ``KinematicSim`` trucks stepped together in numpy.

Lane ``i`` of a batch is ``KinematicSim`` with the same situation and seed: the same
controller layer, the same set-point shaping (``BatchSetpointShaper``, which equals
ruckig lane by lane), the same actuator lags, the same exact arc, the same noise
(each lane's generator seeded as the single simulator seeds it; numpy's draws taken
``NOISE_CHUNK`` steps at a time, the compiled step's drawn in it from the generator's
words, numpy's stream to the bit) and the same success, contact, workspace and timeout rules,
judged by the same functions. It is a batch of the one truck model, not a second
physics: ``tests/test_batch.py`` drives lanes and single simulators side by side and
holds them to 1e-9 m over whole runs.

A lane whose run has ended keeps its pose and outcome until it is reset; stepping the
batch moves only the running lanes.

Two backends step the lanes: ``"numpy"``, a fixed number of array operations a step on
all lanes, and ``"numba"`` (``forkctl.sim.kernel``, where numba is installed: ``pip
install 'forkctl[fast]'``), the same step compiled lane by lane, which settles each lane
as soon as its answer is known. ``"auto"``, the default, takes numba where it can. Both
are held to the single simulator by the same tests; they differ from each other in
round-off only (a few 1e-15 m over the experts' runs). Resets draw their lanes' start
perturbations and noise generators together (``forkctl.seeding``: numpy's own streams).

>>> import numpy as np
>>> from forkctl import KNOWN
>>> batch = BatchKinematicSim(3, noise=False)
>>> observation = batch.reset([KNOWN[0], KNOWN[9], KNOWN[20]], seeds=[0, 1, 2])
>>> for _ in range(20):
...     result = batch.step(np.array([[0.5, 0.0]] * 3))
>>> np.round(result.observation.twists[:, 0], 2).tolist()
[0.8, 0.8, 0.8]
"""

from __future__ import annotations

import importlib.util
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from forkctl.kinematics.integration import exact_arc_lanes
from forkctl.kinematics.model import body_rates
from forkctl.kinematics.params import ForkliftParams
from forkctl.kinematics.shaping import BatchSetpointShaper, braking_profiles
from forkctl.seeding import HASHING, generator_words, seeded_generators
from forkctl.sim.camera import TopViewCamera
from forkctl.sim.kinematic import NOISE_KEY, KinematicSim, NoiseConfig, Workspace
from forkctl.types import (
    CONTROL_RATE_HZ,
    IMAGE_RESOLUTION,
    TIMEOUT,
    Observation,
    Outcome,
    Pose2D,
    Privileged,
    Twist,
)
from forkctl.world.pallet import EuroPallet
from forkctl.world.situations import (
    KNOWN,
    START_KEY,
    START_POSE,
    Situation,
    StartPerturbation,
    pallet_poses,
)
from forkctl.world.success import (
    AREA_TOLERANCE,
    MIN_INSERTION_DEPTH,
    STOP_SPEED,
    check_lanes,
    check_placement,
    relative_poses,
)

NOISE_CHUNK = 64
"""Control steps of noise drawn at a time from each lane's generator (the same stream as
the single simulator's, which draws four numbers a step)."""
BACKENDS = ("auto", "numpy", "numba")
"""The ways a batch can be stepped (``BatchKinematicSim``'s ``backend``)."""
NUMBA_AVAILABLE = importlib.util.find_spec("numba") is not None
"""Whether numba is installed, and with it the compiled backend (``forkctl.sim.kernel``,
imported, and compiled on its first use, only when a batch takes it)."""
OUTCOMES: tuple[Outcome, ...] = tuple(Outcome)
"""The outcome codes of a batch: ``OUTCOMES[code]``; code 0 is ``RUNNING``."""
_RUNNING, _SUCCESS, _TIMEOUT, _OUT, _COLLISION = (
    OUTCOMES.index(o)
    for o in (
        Outcome.RUNNING,
        Outcome.SUCCESS,
        Outcome.TIMEOUT,
        Outcome.OUT_OF_WORKSPACE,
        Outcome.COLLISION,
    )
)


@dataclass(frozen=True)
class BatchObservation:
    """What every lane observes, as arrays with the lanes first.

    Attributes:
        images: ``(lanes, R, R, 3) uint8`` top views, ``(lanes, 0, 0, 3)`` without rendering.
        twists: ``(lanes, 2)`` measured ``(forward m/s, yaw rate rad/s)``, with sensor noise.
        time: ``(lanes,)`` simulated time since each lane's reset, s.
        trucks, pallets: ``(lanes, 3)`` true ``(x, y, yaw)`` of truck and pallet (privileged).
    """

    images: np.ndarray
    twists: np.ndarray
    time: np.ndarray
    trucks: np.ndarray
    pallets: np.ndarray

    def lane(self, index: int) -> Observation:
        """Lane ``index`` as the ``Observation`` ``KinematicSim`` gives."""
        truck, pallet = self.trucks[index].tolist(), self.pallets[index].tolist()
        return Observation(
            self.images[index],
            Twist(*self.twists[index].tolist()),
            float(self.time[index]),
            Privileged(Pose2D(*truck), Pose2D(*pallet)),
        )


@dataclass(frozen=True)
class BatchStepResult:
    """One step of every lane.

    Attributes:
        observation: after the step.
        outcomes: ``(lanes,)`` codes into ``OUTCOMES`` (0: running).
        ended: ``(lanes,)`` the lanes whose run ended at this step.
        contact_area: ``(lanes,)`` the largest overlap with the pallet's solid parts so far
            in each run, m² (0.0: never touched; the clean success's test).
    """

    observation: BatchObservation
    outcomes: np.ndarray
    ended: np.ndarray
    contact_area: np.ndarray

    def outcome(self, index: int) -> Outcome:
        return OUTCOMES[int(self.outcomes[index])]

    @property
    def success(self) -> np.ndarray:
        return self.outcomes == _SUCCESS


class BatchKinematicSim:
    """``lanes`` kinematic forklift simulators stepped together; lane ``i`` is a ``KinematicSim``.

    Args:
        lanes: how many trucks.
        params, pallet, noise, control_rate, substeps, jerk_limited, timeout,
        noise_config, perturbation, workspace, max_contact_area: as ``KinematicSim``'s,
            the same for every lane.
        render: whether observations carry top views (the same camera model, drawn
            lane by lane).
        resolution: the default camera's side, px (``camera`` overrides it).
        backend: ``"numpy"`` (array operations on all lanes), ``"numba"`` (the step
            compiled lane by lane, ``forkctl.sim.kernel``; needs numba) or ``"auto"``
            (numba where it is installed). Both give every lane the single simulator's
            run; without jerk limits the batch is numpy's.

    Attributes:
        outcomes: ``(lanes,)`` each lane's outcome code now (``OUTCOMES``).
        backend: ``"numpy"`` or ``"numba"``, the one that steps the lanes.
        max_steps: the time limit of a run, in control steps.
        steps, contact_steps, clipped_commands: ``(lanes,)`` per-run counters.
    """

    def __init__(
        self,
        lanes: int,
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        noise: bool = True,
        render: bool = False,
        resolution: int = IMAGE_RESOLUTION,
        camera: TopViewCamera | None = None,
        control_rate: float = CONTROL_RATE_HZ,
        substeps: int = 10,
        jerk_limited: bool = True,
        timeout: float = TIMEOUT,
        noise_config: NoiseConfig = NoiseConfig(),
        perturbation: StartPerturbation = StartPerturbation(),
        workspace: Workspace = Workspace(),
        max_contact_area: float = 0.02,
        backend: str = "auto",
    ) -> None:
        if not isinstance(lanes, (int, np.integer)) or isinstance(lanes, bool) or lanes < 1:
            raise ValueError(f"BatchKinematicSim: lanes must be an integer ≥ 1, got {lanes!r}")
        if backend not in BACKENDS:
            raise ValueError(
                f"BatchKinematicSim: backend must be one of {', '.join(BACKENDS)}, got {backend!r}"
            )
        if backend == "numba" and not NUMBA_AVAILABLE:
            raise ImportError(
                "BatchKinematicSim: the numba backend needs numba: pip install 'forkctl[fast]'"
            )
        # One KinematicSim checks the options and holds the truck's parts: its lags'
        # coefficients, footprint and limits are the batch's.
        self.single = KinematicSim(
            params,
            pallet,
            noise,
            camera,
            render,
            control_rate,
            substeps,
            jerk_limited,
            timeout,
            noise_config,
            perturbation,
            workspace,
            max_contact_area,
            resolution,
        )
        single = self.single
        self.lanes = int(lanes)
        self.params, self.pallet, self.noise, self.render = params, pallet, noise, render
        self.camera = single.camera
        self.control_period, self.substeps, self.substep = (
            single.control_period,
            single.substeps,
            single.substep,
        )
        self.timeout = timeout
        self.noise_config, self.perturbation, self.workspace = noise_config, perturbation, workspace
        self.max_contact_area = max_contact_area
        self.footprint = single.footprint
        self.shaper = BatchSetpointShaper(params, single.substep, self.lanes, jerk_limited)
        lags = single.drive.lags
        self._lag = (lags._a_speed, lags._b_speed, lags._a_swivel, lags._b_swivel)
        self.max_steps = single._max_steps  # the run's time limit in steps
        self._sigmas = np.array(
            [
                noise_config.slip_sigma,
                noise_config.swivel_sigma,
                noise_config.twist_linear_sigma,
                noise_config.twist_angular_sigma,
            ]
        )
        n = self.lanes
        self.poses = np.zeros((n, 3))
        self.pallets = np.zeros((n, 3))
        self._actuators = np.zeros((2, n))
        self.speed, self.swivel = self._actuators  # the actuators' outputs
        self.twists = np.zeros((n, 2))
        self.steps = np.zeros(n, dtype=np.int64)
        self.contact_steps = np.zeros(n, dtype=np.int64)
        self.clipped_commands = np.zeros(n, dtype=np.int64)
        self.max_contact_area_seen = np.zeros(n)
        self.outcomes = np.full(n, _TIMEOUT, dtype=np.int8)  # no run yet: nothing moves
        use_numba = backend == "numba" or (backend == "auto" and NUMBA_AVAILABLE)
        self.backend = "numba" if use_numba and jerk_limited else "numpy"
        if self.backend == "numpy":  # each lane's generator and its next NOISE_CHUNK steps' draws
            self._noise = np.zeros((n, NOISE_CHUNK, 4))
            self._generators: list[np.random.Generator | None] = [None] * n
        else:  # each lane's generator as its words, drawn from in the compiled step
            self._noise_words = np.zeros((n, 4), np.uint64)
            self._hints = np.zeros(n, np.int64)  # each lane's last kind of swivel profile
            self._pallet_axes = np.zeros((n, 2))  # the cosine and sine of each pallet's yaw
        self._reach = (self.footprint.radius + pallet.radius) ** 2
        self.situations: list[Situation | None] = [None] * n
        side = self.camera.resolution if self.camera is not None else 0
        self._images = np.zeros((n, side, side, 3), dtype=np.uint8)
        self.seeds = np.zeros(n, dtype=np.int64)
        if self.backend == "numba":
            from forkctl.sim import draws, kernel

            self._step_lanes, self._step_given = kernel.shape_and_step, kernel.step_given
            self._standard_normals, self._seed_words = draws.standard_normals, draws.seed_words
            self._kernel = self._kernel_arguments()
            self._scales = np.array([params.max_speed, params.max_swivel])  # of the commands
            self._targets = np.zeros((2, n))  # the commands' speed and swivel, scaled
            # The compiled step's scratch: set-points, profiles, a part's corners, noise.
            self._work = (
                np.empty(self.substeps),
                np.empty(self.substeps),
                np.empty((8, 7)),
                np.empty((3, 2, 6)),
                np.zeros(4),
            )

    # -- runs --------------------------------------------------------------------------------
    def reset(
        self,
        situations: Sequence[Situation],
        seeds: Sequence[int],
        lanes: Sequence[int] | np.ndarray | None = None,
        starts: Sequence[Pose2D | None] | None = None,
    ) -> BatchObservation:
        """Start a run in each of ``lanes`` (all by default): pallet at ``situations[k]``,
        start perturbation and noise from ``seeds[k]``, as ``KinematicSim.reset``; a
        ``starts[k]`` that is not ``None`` places the truck there instead (as
        ``KinematicSim.reset``'s ``start``: the caller's, unchecked)."""
        index = np.arange(self.lanes) if lanes is None else np.asarray(lanes, dtype=np.int64)
        if not (len(situations) == len(seeds) == len(index)):
            raise ValueError(
                f"reset: {len(index)} lanes need as many situations and seeds, got "
                f"{len(situations)} and {len(seeds)}"
            )
        seeds = [int(seed) for seed in seeds]
        starts = [None] * len(index) if starts is None else list(starts)
        drawn = [k for k, start in enumerate(starts) if start is None]
        poses = np.empty((len(index), 3))
        for k, start in enumerate(starts):
            if start is not None:
                poses[k] = (float(start.x), float(start.y), float(start.yaw))
        compiled = self.backend == "numba" and self.noise
        if compiled:  # the generators' words: the noise's, then the drawn starts'
            words = self._generator_words(
                seeds + [seeds[k] for k in drawn],
                [NOISE_KEY] * len(seeds) + [START_KEY] * len(drawn),
            )
            noise_words = words[: len(seeds)]
            if drawn:
                normals = self._standard_normals(words[len(seeds) :], 3)
                poses[drawn] = self.perturbation.offset_poses(normals)
        elif drawn and self.noise:  # the single simulator's start poses, drawn together
            poses[drawn] = self.perturbation.start_poses([seeds[k] for k in drawn])
        elif drawn:
            poses[drawn] = START_POSE.as_array()
        pallets = pallet_poses(situations)
        # What can fail, first: ``check_placement`` on the drawn starts within reach of
        # their pallet (beyond it, its first test clears them, as it would here).
        dx, dy = poses[drawn, 0] - pallets[drawn, 0], poses[drawn, 1] - pallets[drawn, 1]
        for k in np.asarray(drawn, dtype=np.int64)[dx * dx + dy * dy <= self._reach].tolist():
            check_placement(situations[k], Pose2D(*poses[k].tolist()), self.footprint, self.pallet)
        lanes = index.tolist()
        for lane, situation in zip(lanes, situations):
            self.situations[lane] = situation
        self.seeds[index] = seeds
        self.pallets[index] = pallets
        if self.backend == "numba":
            self._pallet_axes[index, 0] = np.cos(pallets[:, 2])
            self._pallet_axes[index, 1] = np.sin(pallets[:, 2])
        self.poses[index] = poses
        if compiled:  # the single simulator's generators, drawn from four times a step
            self._noise_words[index] = noise_words
        elif self.noise:  # the single simulator's draws, four a step, taken in chunks
            kept = [self._generators[lane] for lane in lanes]
            for lane, rng in zip(lanes, seeded_generators(seeds, NOISE_KEY, kept)):
                rng.standard_normal(out=self._noise[lane])
                self._generators[lane] = rng
        self.shaper.reset(index)
        for state in (self.speed, self.swivel, self.twists, self.max_contact_area_seen):
            state[index] = 0.0
        self.steps[index] = self.contact_steps[index] = self.clipped_commands[index] = 0
        self.outcomes[index] = _RUNNING
        return self.observe(index)

    def step(self, actions: np.ndarray) -> BatchStepResult:
        """Apply ``actions`` ``(lanes, 2)``, the normalized ``(speed, steer)`` commands, for
        one control period; lanes whose run has ended stay where they are."""
        actions = np.asarray(actions, dtype=float)
        if actions.shape != (self.lanes, 2):
            raise ValueError(f"step: actions must be ({self.lanes}, 2), got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("step: non-finite command refused (clipping NaN gives full reverse)")
        if self.backend == "numba":  # the clipping, the counting and the stepping compiled
            ended = self._step_compiled(np.ascontiguousarray(actions))
            moved = () if self.camera is None else np.flatnonzero(ended | self.running)
            return BatchStepResult(
                self.observe(moved), self.outcomes.copy(), ended, self.max_contact_area_seen.copy()
            )
        p = self.params
        running = self.outcomes == _RUNNING
        run = np.flatnonzero(running)
        self.clipped_commands[run] += (np.abs(actions[run]) > 1.0).any(axis=1)
        clipped = np.clip(actions, -1.0, 1.0)
        speed_targets = np.where(running, clipped[:, 0] * p.max_speed, self.shaper.speed)
        swivel_targets = np.where(running, -clipped[:, 1] * p.max_swivel, self.shaper.swivel)
        if self.noise:
            steps = self.steps[run]
            for lane in run[(steps % NOISE_CHUNK == 0) & (steps > 0)].tolist():
                self._noise[lane] = self._generators[lane].standard_normal((NOISE_CHUNK, 4))
            drawn = self._noise[run, steps % NOISE_CHUNK] * self._sigmas
            noise = np.zeros((self.lanes, 4))
            noise[run] = drawn
            slip, swivel_error = noise[:, 0], noise[:, 1]
        else:
            noise, slip, swivel_error = None, np.zeros(self.lanes), np.zeros(self.lanes)
        speed_setpoints, swivel_setpoints = self.shaper.profile(
            speed_targets, swivel_targets, self.substeps
        )
        a_v, b_v, a_d, b_d = self._lag
        limit = p.max_swivel
        speeds = np.empty((self.substeps + 1, self.lanes))
        swivels = np.empty((self.substeps + 1, self.lanes))
        speeds[0], swivels[0] = self.speed, self.swivel
        for k in range(self.substeps):
            speeds[k + 1] = a_v * speeds[k] + b_v * speed_setpoints[k]
            swivels[k + 1] = np.clip(a_d * swivels[k] + b_d * swivel_setpoints[k], -limit, limit)
        # Over each substep the pose sees the mean of the actuator outputs at its ends.
        mean_speeds = 0.5 * (1.0 + slip) * (speeds[:-1] + speeds[1:])
        mean_swivels = 0.5 * (swivels[:-1] + swivels[1:]) + swivel_error
        x, y, yaw = exact_arc_lanes(
            self.poses[run, 0],
            self.poses[run, 1],
            self.poses[run, 2],
            mean_speeds[:, run],
            mean_swivels[:, run],
            self.substep,
            p.wheelbase,
        )
        self.poses[run, 0], self.poses[run, 1], self.poses[run, 2] = x, y, yaw
        self.speed[run], self.swivel[run] = speeds[-1, run], swivels[-1, run]
        self.steps[run] += 1
        forward, yaw_rate = body_rates(
            self.speed[run] * (1.0 + slip[run]), self.swivel[run] + swivel_error[run], p.wheelbase
        )
        if noise is not None:
            forward = forward + noise[run, 2]
            yaw_rate = yaw_rate + noise[run, 3]
        self.twists[run, 0], self.twists[run, 1] = forward, yaw_rate
        self._judge(run)
        ended = running & (self.outcomes != _RUNNING)
        return BatchStepResult(
            self.observe(run), self.outcomes.copy(), ended, self.max_contact_area_seen.copy()
        )

    @property
    def running(self) -> np.ndarray:
        """``(lanes,)`` whether each lane's run goes on."""
        return self.outcomes == _RUNNING

    @property
    def time(self) -> np.ndarray:
        return self.steps * self.control_period

    # -- internals -----------------------------------------------------------------------------
    def _kernel_arguments(self) -> dict:
        """The constants of ``kernel.shape_and_step``, as it takes them."""
        p, pallet, footprint = self.params, self.pallet, self.footprint
        j_max, a_max = p.swivel_jerk_limit, p.swivel_acceleration_limit
        boxes = [pallet.outline, *pallet.block_strips, *pallet.pockets]
        (x0, x1), (y0, y1) = self.workspace.x, self.workspace.y
        return dict(
            shaping=(
                self.substep * np.arange(1, self.substeps + 1),
                np.array([p.acceleration_limit, p.jerk_limit, p.swivel_rate_limit, a_max, j_max]),
                # The powers as the numpy shaper takes them: Python's, of each first jerk.
                np.array([[(s * j_max) ** k for k in (2, 3, 4)] + [a_max**2] for s in (1, -1)]),
                braking_profiles(p.swivel_rate_limit, a_max, j_max),
            ),
            sigmas=self._sigmas if self.noise else np.zeros(0),
            dynamics=(np.array(self._lag), np.array([p.max_swivel, p.wheelbase]), self.substep),
            geometry=(
                np.stack([footprint.body, footprint.left_tine, footprint.right_tine]),
                np.array(footprint.part_bounds),
                np.array([[*box.min(axis=0), *box.max(axis=0)] for box in boxes]),
                np.array(
                    [
                        pallet.length / 2,
                        pallet.width / 2,
                        p.tine_tip,
                        p.tine_offset,
                        AREA_TOLERANCE,
                        STOP_SPEED,
                        MIN_INSERTION_DEPTH,
                    ]
                ),
            ),
            rules=np.array([self._reach, self.max_contact_area, x0, x1, y0, y1, self.max_steps]),
        )

    def _kernel_state(self) -> tuple:
        """The arguments the compiled steps share: the batch's arrays and constants."""
        k = self._kernel
        state = (
            self.poses,
            self.pallets,
            self._actuators,
            self.twists,
            self.steps,
            self.outcomes,
            self.contact_steps,
            self.max_contact_area_seen,
            self._pallet_axes,
        )
        constants = (k["sigmas"], k["dynamics"], k["geometry"], k["rules"])
        return (state, self._noise_words, *constants)

    def _step_compiled(self, actions: np.ndarray) -> np.ndarray:
        """``step`` in ``kernel``, the lanes whose shaping is ruckig's (the closed forms'
        exceptions) shaped here and stepped after; returns which lanes' runs ended."""
        k, common = self._kernel, self._kernel_state()
        pending, ended, targets = (
            np.empty(self.lanes, np.int64),
            np.empty(self.lanes, bool),
            self._targets,
        )
        commands = (actions, self._scales, targets, self.clipped_commands, ended)
        waiting = self._step_lanes(
            commands, self.shaper.state, self._hints, k["shaping"], *common, pending, self._work
        )
        if waiting:
            lanes = pending[:waiting]
            speeds, swivels = np.empty((self.substeps, waiting)), np.empty((self.substeps, waiting))
            for i, lane in enumerate(lanes.tolist()):
                speeds[:, i], swivels[:, i] = self.shaper.by_ruckig(
                    lane, targets[0, lane], targets[1, lane], self.substeps
                )
            self._step_given(lanes, speeds, swivels, *common, self._work, ended)
        return ended

    def _generator_words(self, seeds: list[int], keys: list[int]) -> np.ndarray:
        """``seeding.generator_words``, compiled (``draws.seed_words``) for seeds within
        ``[0, 2³²)``, the common case."""
        if seeds and 0 <= min(seeds) and max(seeds) <= 0xFFFFFFFF:
            return self._seed_words(np.array(seeds, np.int64), np.array(keys, np.int64), HASHING)
        return generator_words(seeds, keys)

    def _judge(self, run: np.ndarray) -> None:
        """``KinematicSim._judge`` for the running lanes ``run``: the pallet's checks for the
        lanes within reach of it, all at once (``check_lanes``)."""
        offsets = self.poses[run, :2] - self.pallets[run, :2]
        near = run[(offsets * offsets).sum(axis=1) <= self._reach]
        outcomes = self.outcomes
        if near.size:
            relative = relative_poses(self.poses[near], self.pallets[near])
            checks = check_lanes(
                relative, self.speed[near], self.params, self.pallet, self.footprint
            )
            touching = checks.overlaps & (checks.area > AREA_TOLERANCE)
            self.contact_steps[near[touching]] += 1
            seen = self.max_contact_area_seen
            seen[near] = np.where(touching, np.maximum(seen[near], checks.area), seen[near])
            collided = touching & (checks.area > self.max_contact_area)
            outcomes[near[collided]] = _COLLISION
            outcomes[near[checks.overlaps & ~collided & checks.success]] = _SUCCESS
        pending = run[outcomes[run] == _RUNNING]
        x, y = self.poses[pending, 0], self.poses[pending, 1]
        (x0, x1), (y0, y1) = self.workspace.x, self.workspace.y
        outside = ~((x0 <= x) & (x <= x1) & (y0 <= y) & (y <= y1))
        outcomes[pending[outside]] = _OUT
        pending = pending[~outside]
        outcomes[pending[self.steps[pending] >= self.max_steps]] = _TIMEOUT

    def observe(self, lanes: np.ndarray | None = None) -> BatchObservation:
        """Every lane's observation now, drawing the top views of ``lanes`` (all by default;
        the others' views are the last ones drawn)."""
        if self.camera is not None:
            for lane in range(self.lanes) if lanes is None else np.asarray(lanes).tolist():
                truck, pallet = Pose2D(*self.poses[lane].tolist()), Pose2D(*self.pallets[lane])
                self._images[lane] = self.camera.render(truck, pallet)
        return BatchObservation(
            self._images.copy(),
            self.twists.copy(),
            self.time,
            self.poses.copy(),
            self.pallets.copy(),
        )


def compile_step(progress: bool = True) -> float:
    """Compile the numba backend's step now, not in a batch's first step, and return the
    seconds it took (0 without numba). numba compiles it once after an install, about twenty
    seconds, and then reads it from its cache on disk in well under a second; while it
    takes more than a second, a line on stderr says what is going on (``progress``)."""
    if not NUMBA_AVAILABLE:
        return 0.0
    started = time.perf_counter()
    failed: list[BaseException] = []

    def compile_both() -> None:
        try:
            batch = BatchKinematicSim(1, backend="numba")
            batch.reset([KNOWN[0]], [0])
            batch.step(np.zeros((1, 2)))  # shape_and_step
            substeps = np.empty((batch.substeps, 0))
            batch._step_given(
                np.empty(0, np.int64),
                substeps,
                substeps,
                *batch._kernel_state(),
                batch._work,
                np.zeros(1, bool),
            )
        except BaseException as error:  # raised again in the caller's thread
            failed.append(error)

    worker = threading.Thread(target=compile_both, name="forkctl-compile", daemon=True)
    worker.start()
    worker.join(1.0)
    if worker.is_alive():
        with tqdm(
            desc="compiling the batch step (numba; cached for the runs after)",
            bar_format="{desc}: {elapsed}",
            disable=not progress,
        ) as line:
            while worker.is_alive():
                worker.join(0.25)
                line.refresh()
    if failed:
        raise failed[0]
    return time.perf_counter() - started
