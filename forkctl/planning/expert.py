"""``MPCExpert``: the MPC planner as a ``Policy``, the tireless replacement of the paper's driver.

It plays the human expert who sees the scene: it reads the privileged truck and
pallet poses (``uses_privileged = True``), plans a ``ReferencePath`` into the pallet,
tracks it with ``PathTrackingMPC`` and sends normalized ``Command``s, like the paper's
gamepad node. It knows its truck the way a driver does: the MPC's wheel-speed and
swivel states come from an observer, the truck's own ``ActuatorLags`` fed with the
set-points sent, and each set-point leads the planned motion by the lag
(``u = v + (dt/2 + τ)·a``, the inverse of a first-order lag), so the truck stops where
the plan stops instead of a lag's worth further.

Diversity, as in the paper ("no trajectory occurs more than once", "slight
dispersion"): with ``style_seed`` set, every episode draws its own ``ExpertStyle``
(staging distance, curve shape, speeds, weights) from ``(style_seed, episode)``, so
the attempts of a situation take visibly different but successful paths, reproducibly.

With ``state_feedback`` the expert plans anew from the truck's pose at every step, so
its command depends on the current state alone, the expert that DAgger assumes.

Failures never raise: a solve that does not succeed is counted, the rest of the last
good plan is played out, and when that is used up the expert stops.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from forkctl.kinematics.actuators import ActuatorLags, command_setpoints, setpoint_command
from forkctl.kinematics.params import ForkliftParams
from forkctl.planning.mpc import (
    MPCConfig,
    MPCSolution,
    PathTrackingMPC,
    TrackingWeights,
)
from forkctl.planning.path import ApproachShape, ReferencePath, final_pose
from forkctl.types import Command, Observation, Pose2D, UserError
from forkctl.world.pallet import EuroPallet


@dataclass(frozen=True)
class ExpertStyle:
    """One driving style: the approach's shape and the tracking weights."""

    shape: ApproachShape = ApproachShape()
    weights: TrackingWeights = TrackingWeights()

    @staticmethod
    def draw(rng: np.random.Generator) -> ExpertStyle:
        """A random style within the ranges a careful driver would use."""
        shape = ApproachShape(
            target_depth=float(rng.uniform(1.06, 1.09)),
            staging_distance=float(rng.uniform(2.0, 3.0)),
            tangent_scale=float(rng.uniform(0.45, 0.8)),
            cruise_speed=float(rng.uniform(1.2, 1.6)),
            approach_speed=float(rng.uniform(0.75, 1.0)),
            creep_speed=float(rng.uniform(0.35, 0.5)),
            lateral_acceleration=float(rng.uniform(0.35, 0.6)),
        )
        weights = replace(
            TrackingWeights(),
            speed=float(rng.uniform(2.0, 4.0)),
            swivel_rate=float(rng.uniform(0.2, 0.5)),
        )
        return ExpertStyle(shape, weights)


@dataclass
class ExpertStats:
    """What the expert did: counts over its lifetime (across episodes)."""

    steps: int = 0
    solves: int = 0
    statuses: Counter = field(default_factory=Counter)
    fallback_steps: int = 0
    """Steps driven on the remainder of an earlier plan after a failed solve."""
    stops: int = 0
    """Steps where no plan was left and the expert commanded a stop."""
    replans: int = 0
    solve_times: list[float] = field(default_factory=list)


class NoGroundTruthError(UserError, ValueError):
    """The expert was asked to drive a vehicle that does not report the true poses."""


class MPCExpert:
    """MPC pallet-approach expert.

    Args:
        style_seed: ``None`` drives the nominal style every episode; an integer draws a
            style per episode from ``(style_seed, episode index)``.
        params, pallet: the truck and pallet it plans for.
        config: the MPC's horizon, limits and solver (``MPCConfig(solver="ipopt")``).
        nominal_style: the style used when ``style_seed`` is ``None``.
        replan_distance, replan_heading_deg: off-path errors that trigger a new path
            from wherever the truck is (e.g. after a learner drove it, in DAgger).
        state_feedback: plan a new path from the truck's pose at every step (with
            ``staging_lead``, see ``ReferencePath.plan``), so that the command is a
            function of the current state (relative pose, speed, swivel, style) alone,
            not of where the episode started. This is the expert DAgger assumes: two
            alike scenes get alike labels, whatever path led to them.
        staging_lead: with ``state_feedback``, the staging pose lies at least this far
            ahead of the truck's projection onto the pallet's axis, m.
        arrival_distance: with ``state_feedback``, the expert stops once the truck is
            this close to the final pose along the pallet's axis (or past it), m.
        hold_lateral_within: with ``state_feedback``, closer than this to the final pose
            along the pallet's axis (the tines about to enter or in the pockets) the
            expert no longer corrects its lateral offset, only its heading: a lane change
            with the tines in the pockets swings them into the blocks. ``0`` corrects to
            the end, m.
        odometry_gain: weight of the measured speed against the observer's prediction.

    >>> from forkctl import KinematicSim, Situation
    >>> from forkctl.rollout import run_episode
    >>> record = run_episode(MPCExpert(), KinematicSim(render=False), Situation(0, -10, 20), seed=0)
    >>> record.outcome.value, record.clean_success
    ('success', True)
    """

    uses_privileged = True
    uses_image = False

    def __init__(
        self,
        style_seed: int | None = 0,
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        config: MPCConfig = MPCConfig(),
        nominal_style: ExpertStyle = ExpertStyle(),
        replan_distance: float = 0.5,
        replan_heading_deg: float = 35.0,
        odometry_gain: float = 0.5,
        state_feedback: bool = False,
        staging_lead: float = 0.25,
        arrival_distance: float = 0.01,
        hold_lateral_within: float = 1.8,
    ) -> None:
        self.style_seed = style_seed
        self.params, self.pallet, self.config = params, pallet, config
        self.nominal_style = nominal_style
        self.replan_distance = replan_distance
        self.replan_heading = math.radians(replan_heading_deg)
        self.odometry_gain = odometry_gain
        self.state_feedback = state_feedback
        self.staging_lead = staging_lead
        self.arrival_distance = arrival_distance
        self.hold_lateral_within = hold_lateral_within
        self.mpc = PathTrackingMPC(params, config, nominal_style.weights)
        self.actuators = ActuatorLags(params, config.dt)
        self._lead_speed = config.dt / 2 + params.drive_time_constant
        self._lead_swivel = config.dt / 2 + params.swivel_time_constant
        self.stats = ExpertStats()
        self.episode = -1
        self.reset()

    # -- Policy protocol --------------------------------------------------------------------
    def reset(self) -> None:
        """Start a new episode: new style (if seeded), no path, set-points at rest."""
        self.episode += 1
        if self.style_seed is None:
            self.style = self.nominal_style
        else:
            rng = np.random.default_rng(np.random.SeedSequence([self.style_seed, self.episode]))
            self.style = ExpertStyle.draw(rng)
        self.path: ReferencePath | None = None
        self._index = 0
        self.actuators.reset()
        self._plan: MPCSolution | None = None
        self._plan_step = 0
        self._before_send: tuple[float, float] | None = None
        self.mpc.reset()

    def act(self, observation: Observation) -> Command:
        if observation.privileged is None:
            raise NoGroundTruthError(
                "the MPC expert needs the true truck and pallet poses, and this vehicle "
                "gives none (observation.privileged is None); drive it on a vehicle that "
                "knows them, or drive a learned policy"
            )
        truck, pallet_pose = observation.privileged.truck, observation.privileged.pallet
        self.stats.steps += 1
        speed = self._observed_speed(observation)
        if self.state_feedback:
            goal = final_pose(pallet_pose, self.style.shape, self.params, self.pallet)
            to_goal = (goal.x - truck.x) * math.cos(goal.yaw) + (goal.y - truck.y) * math.sin(
                goal.yaw
            )
            if to_goal < self.arrival_distance:  # at (or past) the final pose: hold still
                self._plan = None
                return self._send(0.0, self.actuators.swivel)
            if to_goal < self.hold_lateral_within:  # the axis through the truck, not the pallet's
                normal = (-math.sin(goal.yaw), math.cos(goal.yaw))
                offset = (truck.x - goal.x) * normal[0] + (truck.y - goal.y) * normal[1]
                pallet_pose = Pose2D(
                    pallet_pose.x + offset * normal[0],
                    pallet_pose.y + offset * normal[1],
                    pallet_pose.yaw,
                )
            self.path = ReferencePath.plan(
                truck,
                pallet_pose,
                self.style.shape,
                self.params,
                self.pallet,
                start_speed=max(0.15, speed),
                staging_lead=self.staging_lead,
                start_curvature=self._curvature(),
            )
            self._index = 0
        else:
            if self.path is None:
                self._replan(truck, pallet_pose)
            self._index = self.path.project(truck.x, truck.y, self._index)
            lateral, heading = self.path.errors(truck, self._index)
            if abs(lateral) > self.replan_distance or abs(heading) > self.replan_heading:
                self._replan(truck, pallet_pose)
        reference = self.path.walk(self._index, self.config.dt, self.config.horizon)
        yaw = reference[0, 2] + math.remainder(truck.yaw - reference[0, 2], 2 * math.pi)
        state = np.array([truck.x, truck.y, yaw, speed, self.actuators.swivel])
        solution = self.mpc.solve(state, reference, self.style.weights)
        self.stats.solves += 1
        self.stats.statuses[solution.status.value] += 1
        self.stats.solve_times.append(solution.solve_time)
        if solution.ok:
            self._plan, self._plan_step = solution, 1
        elif self._plan is not None and self._plan_step < self.config.horizon:
            self._plan_step += 1  # play out the last good plan
            self.stats.fallback_steps += 1
        else:
            self._plan = None
            self.stats.stops += 1
            return self._send(0.0, self.actuators.swivel)
        k = self._plan_step - 1
        speed, swivel = self._plan.states[k, 3:5]
        acceleration, swivel_rate = self._plan.controls[k]
        return self._send(
            speed + self._lead_speed * acceleration, swivel + self._lead_swivel * swivel_rate
        )

    def executed(self, command: Command) -> None:
        """Tell the expert that ``command``, not its own last one, drove the last step.

        In DAgger the learner drives while the expert only labels; the expert's actuator
        observer must then follow the executed command to predict the truck's wheel
        speed and swivel from wherever the learner took it.
        """
        if self._before_send is None:
            return
        self.actuators.reset(*self._before_send)
        speed, swivel = command_setpoints(command, self.params)
        self.actuators.respond([speed], [swivel])
        self._before_send = None

    # -- internals ------------------------------------------------------------------------------
    def _observed_speed(self, observation: Observation) -> float:
        """Wheel speed: the observer's prediction, corrected by the measured forward speed.

        The observer models the lags but not the drive's jerk limit, so it runs ahead of
        the truck when braking; the odometry (forward speed = v·cos δ) pulls it back.
        """
        predicted, swivel = self.actuators.speed, self.actuators.swivel
        if abs(math.cos(swivel)) < 0.5:  # turning on the spot: odometry says little about v
            return predicted
        measured = observation.twist.linear / math.cos(swivel)
        speed = (1.0 - self.odometry_gain) * predicted + self.odometry_gain * measured
        self.actuators.speed = speed
        return speed

    def _curvature(self) -> float:
        """The front-axle path's curvature at the observer's swivel, ``−tan δ / L`` (clipped)."""
        swivel = max(-1.2, min(1.2, self.actuators.swivel))  # |δ| ≤ 69°: |κ| ≤ 2.6 / L
        return -math.tan(swivel) / self.params.wheelbase

    def _send(self, speed: float, swivel: float) -> Command:
        """Clip the set-points to the truck's limits, advance the observer, make the command."""
        speed = _clipped(speed, self.params.max_speed)
        swivel = _clipped(swivel, self.params.max_swivel)
        self._before_send = (self.actuators.speed, self.actuators.swivel)
        self.actuators.respond([speed], [swivel])
        return setpoint_command(speed, swivel, self.params)

    def _replan(self, truck: Pose2D, pallet_pose: Pose2D) -> None:
        if self.path is not None:
            self.stats.replans += 1
        self.path = ReferencePath.plan(
            truck, pallet_pose, self.style.shape, self.params, self.pallet
        )
        self._index = 0
        self.mpc.reset()


def _clipped(value: float, limit: float) -> float:
    """``value`` within ``±limit`` (NaN stays NaN): ``np.clip`` without its cost per scalar."""
    return min(max(float(value), -limit), limit)


def state_feedback_expert(**kwargs) -> MPCExpert:
    """``MPCExpert(state_feedback=True)``: replans from the truck's pose every step."""
    return MPCExpert(state_feedback=True, **kwargs)


state_feedback_expert.uses_image = False  # type: ignore[attr-defined]


def rti_expert(**kwargs) -> MPCExpert:
    """``MPCExpert`` whose MPC takes one real-time iteration a step
    (``MPCConfig(solver="rti")``) instead of a converged FATROP solve."""
    config = replace(kwargs.pop("config", MPCConfig()), solver="rti")
    return MPCExpert(config=config, **kwargs)


rti_expert.uses_image = False  # type: ignore[attr-defined]
