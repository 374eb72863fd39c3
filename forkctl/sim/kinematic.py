"""``KinematicSim``: the fast kinematic forklift simulator, a ``Vehicle``.

Per 10 Hz control step the command is latched by the controller layer, then the
drive train (ruckig set-point shaping, then the drive and swivel lags) and the exact
arc of the rear-steer model are advanced ``substeps`` times (default 10, i.e. 100 Hz).
Within a substep the pose follows the exact arc at the mean of the actuator outputs
at its two ends (second-order accurate in the substep).

Noise, all seeded and all switched off by ``noise=False`` (together with the start
perturbation):

- actuator: per control step, a multiplicative wheel-slip error on the speed and an
  additive swivel offset (``NoiseConfig.slip_sigma``, ``swivel_sigma``);
- sensor: Gaussian noise on the measured twist (``twist_sigma``).

A run ends with ``Outcome.SUCCESS`` (the success test holds: tines in the pockets
through the entry face, ≥ 1.05 m deep, stopped), ``TIMEOUT`` (60 s), ``OUT_OF_WORKSPACE``
or ``COLLISION`` (the truck overlaps the pallet's solid parts by more than
``max_contact_area``: a real truck would have shoved the pallet away, which a
kinematic simulator cannot show). Lighter contact is recorded, not fatal; it costs the
run its "clean" success.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forkctl.kinematics.actuators import DriveTrain
from forkctl.kinematics.footprint import TruckFootprint
from forkctl.kinematics.integration import exact_arc
from forkctl.kinematics.model import body_rates
from forkctl.kinematics.params import ForkliftParams
from forkctl.sim.camera import TopViewCamera
from forkctl.types import (
    CONTROL_RATE_HZ,
    IMAGE_RESOLUTION,
    MAX_STEP_RATE_HZ,
    MAX_TIMEOUT,
    TIMEOUT,
    Command,
    Observation,
    Outcome,
    Pose2D,
    Privileged,
    StepResult,
    Twist,
)
from forkctl.world.pallet import EuroPallet
from forkctl.world.situations import START_POSE, Situation, StartPerturbation
from forkctl.world.success import (
    STOP_SPEED,
    ContactCheck,
    SuccessCheck,
    check_contact,
    check_placement,
    check_success,
    overlaps_pallet,
)

_NO_IMAGE = np.zeros((0, 0, 3), dtype=np.uint8)
NOISE_KEY = 0xA11CE
"""The sensor and actuator noise's draws: a run's generator is ``SeedSequence([seed,
NOISE_KEY])``'s."""
_NO_CONTACT = ContactCheck(False, 0.0, 0.0, 0.0)


class RunEndedError(RuntimeError):
    """``step`` was called after the run ended (or before the first ``reset``)."""


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of the simulator's noise (all zero with ``noise=False``)."""

    slip_sigma: float = 0.02
    """Relative wheel-speed error per control step (slip, tyre wear), 1."""
    swivel_sigma: float = math.radians(0.3)
    """Swivel angle error per control step (backlash, encoder), rad."""
    twist_linear_sigma: float = 0.01
    """Measured forward speed noise, m/s."""
    twist_angular_sigma: float = 0.005
    """Measured yaw rate noise, rad/s."""

    def draw(self, rng: np.random.Generator) -> tuple[float, float, float, float]:
        """One control step's ``(slip, swivel error, twist linear, twist angular)`` noise,
        from four standard normal draws of ``rng``."""
        noise = rng.standard_normal(4).tolist()
        return (
            self.slip_sigma * noise[0],
            self.swivel_sigma * noise[1],
            self.twist_linear_sigma * noise[2],
            self.twist_angular_sigma * noise[3],
        )


NO_NOISE = (0.0, 0.0, 0.0, 0.0)
"""``NoiseConfig.draw``'s result with the noise switched off."""


@dataclass(frozen=True)
class Workspace:
    """The box the truck's front axle must stay in, world frame, m."""

    x: tuple[float, float] = (-12.0, 12.0)
    y: tuple[float, float] = (-18.0, 5.0)

    def contains(self, x: float, y: float) -> bool:
        return self.x[0] <= x <= self.x[1] and self.y[0] <= y <= self.y[1]


class KinematicSim:
    """Fast kinematic simulator of the rear-steered forklift and a Euro pallet.

    Args:
        params: the truck.
        pallet: the pallet geometry.
        noise: seeded actuator and sensor noise and the start perturbation; ``False``
            makes every run exactly the nominal one.
        camera: the top-view camera, ``None`` for the default 160² camera; pass
            ``render=False`` to skip images (``Observation.image`` is then ``(0, 0, 3)``).
        render: whether observations carry an image.
        control_rate: command rate, Hz (the paper's 10 Hz).
        substeps: internal integration steps per control step.
        jerk_limited: ruckig set-point shaping (else plain rate limits).
        timeout: run length limit, s of simulated time (the paper's 60 s).
        noise_config, perturbation, workspace: the details of the above.
        max_contact_area: overlap with the pallet's solid parts that ends a run, m².
        resolution: the default camera's image side, px (when ``camera`` is not given).

    >>> from forkctl import KNOWN, Command
    >>> sim = KinematicSim(noise=False, render=False)
    >>> observation = sim.reset(KNOWN[9], seed=0)
    >>> for _ in range(20):
    ...     result = sim.step(Command(0.5, 0.0))
    >>> round(result.observation.twist.linear, 2)
    0.8
    """

    def __init__(
        self,
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        noise: bool = True,
        camera: TopViewCamera | None = None,
        render: bool = True,
        control_rate: float = CONTROL_RATE_HZ,
        substeps: int = 10,
        jerk_limited: bool = True,
        timeout: float = TIMEOUT,
        noise_config: NoiseConfig = NoiseConfig(),
        perturbation: StartPerturbation = StartPerturbation(),
        workspace: Workspace = Workspace(),
        max_contact_area: float = 0.02,
        resolution: int = IMAGE_RESOLUTION,
    ) -> None:
        for name, value in (
            ("control_rate", control_rate),
            ("timeout", timeout),
            ("max_contact_area", max_contact_area),
        ):
            if not (math.isfinite(value) and value > 0):  # NaN would disable the check
                raise ValueError(f"KinematicSim: {name} must be positive and finite, got {value!r}")
        if substeps < 1:
            raise ValueError(f"KinematicSim: substeps must be ≥ 1, got {substeps!r}")
        if control_rate * substeps > MAX_STEP_RATE_HZ:
            raise ValueError(
                f"KinematicSim: control_rate × substeps must be ≤ {MAX_STEP_RATE_HZ:g} Hz, "
                f"got {control_rate:g} × {substeps}"
            )
        if timeout > MAX_TIMEOUT:
            raise ValueError(f"KinematicSim: timeout must be ≤ {MAX_TIMEOUT:g} s, got {timeout!r}")
        self.params = params
        self.pallet = pallet
        self.noise = noise
        self.render = render
        if camera is None and render:
            camera = TopViewCamera(params=params, pallet=pallet, resolution=resolution)
        self.camera = camera if render else None
        self.control_period = 1.0 / control_rate
        self.substeps = substeps
        self.substep = self.control_period / substeps
        self.timeout = timeout
        self.noise_config = noise_config
        self.perturbation = perturbation
        self.workspace = workspace
        self.max_contact_area = max_contact_area
        self.footprint = TruckFootprint.from_params(params)
        self.drive = DriveTrain(params, self.substep, jerk_limited)
        self._max_steps = int(round(timeout * control_rate))
        self._situation: Situation | None = None
        self._outcome = Outcome.TIMEOUT  # no run yet: stepping is an error

    # -- Vehicle protocol --------------------------------------------------------------------
    def reset(
        self, situation: Situation, seed: int = 0, start: Pose2D | None = None
    ) -> Observation:
        """Place truck and pallet for ``situation``; ``seed`` fixes perturbation and noise.

        ``start`` overrides the truck's start pose (e.g. to begin where a learner left
        the truck); by default it is the situation's start, perturbed by the seed.
        """
        # Everything that can fail on a bad seed or start comes first: a failed reset
        # leaves the vehicle as it was.
        rng = np.random.default_rng(np.random.SeedSequence([seed, NOISE_KEY]))
        if start is None:  # the situation's own start: its pallet must lie clear of it
            start = self.perturbation.start_pose(seed) if self.noise else START_POSE
            check_placement(situation, start, self.footprint, self.pallet)
        x, y, yaw = float(start.x), float(start.y), float(start.yaw)
        pallet_pose = situation.pallet_pose
        self._situation = situation
        self.seed = seed
        self.pallet_pose = pallet_pose
        self._x, self._y, self._yaw = x, y, yaw
        self._rng = rng
        self.drive.reset()
        self.time = 0.0
        self.steps = 0
        self.max_contact_area_seen = 0.0
        self.contact_steps = 0
        self._outcome = Outcome.RUNNING
        return self._observe(0.0, 0.0)  # at rest: the first measurement is exact

    def step(self, command: Command) -> StepResult:
        """Apply ``command`` for one control period."""
        if self._outcome is not Outcome.RUNNING:
            raise RunEndedError("KinematicSim.step: the run has ended; call reset(situation, seed)")
        slip, swivel_error, twist_noise_linear, twist_noise_angular = (
            self.noise_config.draw(self._rng) if self.noise else NO_NOISE
        )
        drive, dt, wheelbase = self.drive, self.substep, self.params.wheelbase
        drive.set_command(command)
        speed, swivel = drive.speed, drive.swivel
        speeds, swivels = drive.advance(self.substeps)
        # Over each substep the pose sees the mean of the actuator outputs at its ends.
        gain = 0.5 * (1.0 + slip)
        mean_speeds = [gain * (a + b) for a, b in zip([speed, *speeds], speeds)]
        mean_swivels = [0.5 * (a + b) + swivel_error for a, b in zip([swivel, *swivels], swivels)]
        self._x, self._y, self._yaw = exact_arc(
            self._x, self._y, self._yaw, mean_speeds, mean_swivels, dt, wheelbase
        )
        speed, swivel = drive.speed, drive.swivel
        self.steps += 1
        self.time = self.steps * self.control_period
        forward, yaw_rate = body_rates(speed * (1.0 + slip), swivel + swivel_error, wheelbase)
        forward += twist_noise_linear
        yaw_rate += twist_noise_angular
        outcome = self._judge()
        self._outcome = outcome
        observation = self._observe(forward, yaw_rate)
        if not outcome.done:
            return StepResult(observation, outcome)
        info = {
            "contact_steps": self.contact_steps,
            "clipped_commands": self.drive.controller.clipped_commands,
        }
        return StepResult(
            observation, outcome, info, self.success_check(), self.max_contact_area_seen
        )

    # -- optional capability: rendering any relative pose ------------------------------------
    def top_view_camera(self, resolution: int = IMAGE_RESOLUTION) -> TopViewCamera:
        """This vehicle's top-view camera at ``resolution`` (``forkctl.interface.TopViewRenderer``):
        learning parts render views of poses the demonstrations never visited with it."""
        return TopViewCamera(params=self.params, pallet=self.pallet, resolution=resolution)

    # -- state and checks --------------------------------------------------------------------
    @property
    def truck_pose(self) -> Pose2D:
        """The true pose of the truck's front-axle centre."""
        return Pose2D(self._x, self._y, self._yaw)

    @property
    def outcome(self) -> Outcome:
        return self._outcome

    def success_check(self) -> SuccessCheck:
        """The success test on the current state."""
        return check_success(
            self.truck_pose,
            self.drive.speed,
            self.pallet_pose,
            self.params,
            self.pallet,
            self.footprint,
        )

    def contact_check(self) -> ContactCheck:
        """Overlap of the truck with the pallet's solid parts now."""
        truck = self.truck_pose
        if not overlaps_pallet(truck, self.pallet_pose, self.footprint, self.pallet):
            return _NO_CONTACT
        return check_contact(truck, self.pallet_pose, self.params, self.pallet, self.footprint)

    def _judge(self) -> Outcome:
        contact = self.contact_check()
        if contact is not _NO_CONTACT:  # a part overlaps the outline: tines may be in
            if contact.in_contact:
                self.contact_steps += 1
                self.max_contact_area_seen = max(self.max_contact_area_seen, contact.area)
                if contact.area > self.max_contact_area:
                    return Outcome.COLLISION
            if abs(self.drive.speed) < STOP_SPEED and self.success_check().success:
                return Outcome.SUCCESS
        if not self.workspace.contains(self._x, self._y):
            return Outcome.OUT_OF_WORKSPACE
        if self.steps >= self._max_steps:
            return Outcome.TIMEOUT
        return Outcome.RUNNING

    def _observe(self, forward: float, yaw_rate: float) -> Observation:
        truck = self.truck_pose
        image = (
            self.camera.render(truck, self.pallet_pose) if self.camera is not None else _NO_IMAGE
        )
        return Observation(
            image, Twist(forward, yaw_rate), self.time, Privileged(truck, self.pallet_pose)
        )
