"""The controller layer of the paper and the truck's actuator dynamics.

The paper's "controller node" turns a normalized ``Command`` into a rear wheel speed
and a swivel set-point and enforces the truck's limits. Here that is three stages,
each a small class:

1. ``ControllerLayer``: command → set-points. ``speed × max_speed``; the swivel goes
   *against* the steer (``δ = −steer × max_swivel``), because a rear-steered truck
   turns left when its rear wheel swivels clockwise (``ω = −v·sin δ / L``). Out-of-range
   commands are clipped and counted; a non-finite component raises ``ValueError``
   whatever object carries it (``Command`` itself rejects them on construction).
2. ``SetpointShaper``: jerk-limited shaping of the set-points with ruckig (drive in
   ruckig's velocity interface, swivel in its position interface; one trajectory
   calculation per control period, sampled at the internal steps), or, with
   ``jerk_limited=False``, plain acceleration and swivel-rate limiting.
3. ``ActuatorLags``: traction drive and swivel servo as first-order LTI lags, built and
   discretized (zero-order hold) with python-control.

``DriveTrain`` chains the three at the simulator's internal rate.
"""

from __future__ import annotations

import bisect
import math

import control
import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from forkctl.kinematics.params import ForkliftParams
from forkctl.types import Command


class ControllerLayer:
    """Normalized command → (wheel speed set-point m/s, swivel set-point rad), with limits.

    Attributes:
        clipped_commands: how many commands had a component outside [-1, 1].
    """

    def __init__(self, params: ForkliftParams) -> None:
        self.params = params
        self.clipped_commands = 0

    def setpoints(self, command: Command) -> tuple[float, float]:
        """The wheel-speed (m/s) and swivel (rad) set-points of ``command``, clipped and counted."""
        setpoints = command_setpoints(command, self.params)  # refuses non-finite ones
        if not (-1.0 <= command.speed <= 1.0 and -1.0 <= command.steer <= 1.0):
            self.clipped_commands += 1
        return setpoints

    def command_for(self, speed: float, swivel: float) -> Command:
        """The normalized command whose set-points are ``speed`` m/s and ``swivel`` rad
        (clipped to [−1, 1]): the inverse of ``setpoints``."""
        return setpoint_command(speed, swivel, self.params)


def command_setpoints(command: Command, params: ForkliftParams) -> tuple[float, float]:
    """The one mapping of a normalized ``command`` to set-points: wheel speed
    ``speed × max_speed`` m/s and swivel ``δ = −steer × max_swivel`` rad, each component
    clipped to [−1, 1] first (a positive steer turns the truck left, which on a
    rear-steered truck swivels the rear wheel clockwise). A non-finite component (from
    any object with ``speed`` and ``steer``) raises ``ValueError``: clipping NaN would
    give full reverse."""
    speed, steer = float(command.speed), float(command.steer)
    if not (math.isfinite(speed) and math.isfinite(steer)):
        raise ValueError(f"non-finite command (speed={speed!r}, steer={steer!r}) refused")
    speed = min(1.0, max(-1.0, speed))
    steer = min(1.0, max(-1.0, steer))
    return speed * params.max_speed, -steer * params.max_swivel


def setpoint_command(speed: float, swivel: float, params: ForkliftParams) -> Command:
    """The inverse of ``command_setpoints``: the normalized command of ``speed`` m/s and
    ``swivel`` rad, each clipped to [−1, 1]."""
    return Command(
        max(-1.0, min(1.0, speed / params.max_speed)),
        max(-1.0, min(1.0, -swivel / params.max_swivel)),
    )


class SetpointShaper:
    """Shapes the raw set-points so the actuators see bounded rates, accelerations and jerks.

    With ``jerk_limited=True`` (the default) ruckig computes, once per control period,
    the time-optimal jerk-limited motion from the current state towards the latched
    targets: the drive speed under ``acceleration_limit`` and ``jerk_limit``, the swivel
    angle under ``swivel_rate_limit``, ``swivel_acceleration_limit`` and
    ``swivel_jerk_limit``; the set-points are that motion sampled at the internal
    steps. With ``jerk_limited=False`` only the rate limits apply (a trapezoidal ramp).

    A swivel on the brink of its velocity limit (``on_velocity_brink``) that cruises at the
    limit on its way is shaped by that cruise's closed form, not by ruckig, whose profile
    there jumps with the last bit of the state.

    Attributes:
        shaper_errors: ruckig calculations that failed and fell back to the rate
            limiter (zero unless the limits are inconsistent).
    """

    def __init__(self, params: ForkliftParams, dt: float, jerk_limited: bool = True) -> None:
        self.params = params
        self.dt = dt
        self.jerk_limited = jerk_limited
        self.shaper_errors = 0
        if jerk_limited:
            self._otg = Ruckig(2)
            self._trajectory = Trajectory(2)
            self._input = InputParameter(2)
            self._input.per_dof_control_interface = [
                ControlInterface.Velocity,
                ControlInterface.Position,
            ]
            self._input.synchronization = Synchronization.No
            self._input.max_velocity = [params.max_speed, params.swivel_rate_limit]
            self._input.max_acceleration = [
                params.acceleration_limit,
                params.swivel_acceleration_limit,
            ]
            self._input.max_jerk = [params.jerk_limit, params.swivel_jerk_limit]
        self.reset()

    def reset(
        self,
        speed: float = 0.0,
        swivel: float = 0.0,
        swivel_rate: float = 0.0,
        drive_acceleration: float = 0.0,
        swivel_acceleration: float = 0.0,
    ) -> None:
        """Start at the given speed and swivel angle (not accelerating, unless told the
        set-points' rates)."""
        self.speed, self.swivel = speed, swivel
        self._rates = [speed, swivel_rate]  # (speed, swivel rate) for the shaper's next start
        self._accelerations = [drive_acceleration, swivel_acceleration]

    @property
    def swivel_rate(self) -> float:
        """The swivel set-point's rate now, rad/s."""
        return self._rates[1]

    @property
    def drive_acceleration(self) -> float:
        """The speed set-point's rate now, m/s²."""
        return self._accelerations[0]

    @property
    def swivel_acceleration(self) -> float:
        """The swivel set-point's second derivative now, rad/s²."""
        return self._accelerations[1]

    def profile(
        self, speed_target: float, swivel_target: float, steps: int
    ) -> tuple[list[float], list[float]]:
        """Set-points ``(speeds, swivels)``, ``steps`` each, at the next internal steps."""
        if self.jerk_limited:
            swivel, rate, swivel_acceleration = self.swivel, self._rates[1], self._accelerations[1]
            cruise = None
            if on_velocity_brink(rate, swivel_acceleration, self.params):
                cruise = _cruise_profile(
                    swivel, rate, swivel_acceleration, swivel_target, self.params
                )
            inp = self._input
            # DoF 0 (drive) runs in ruckig's velocity interface: its "position" is unused.
            inp.current_position = [0.0, self.swivel]
            inp.current_velocity = [self.speed, self._rates[1]]
            inp.current_acceleration = self._accelerations
            inp.target_velocity = [speed_target, 0.0]
            inp.target_position = [0.0, swivel_target]
            result = self._otg.calculate(inp, self._trajectory)
            if result == Result.Working or result == Result.Finished:
                at_time, dt = self._trajectory.at_time, self.dt
                speeds, swivels = [], []
                for k in range(1, steps + 1):
                    position, velocity, acceleration = at_time(k * dt)
                    speeds.append(velocity[0])
                    swivels.append(position[1])
                self.speed, self.swivel = velocity[0], position[1]
                self._rates, self._accelerations = velocity, acceleration
                if cruise is not None:  # the swivel on its brink: the cruise's closed form
                    swivels, (self.swivel, rate, swivel_acceleration) = _sample_segments(
                        (swivel, rate, swivel_acceleration), cruise, dt, steps
                    )
                    self._rates = [velocity[0], rate]
                    self._accelerations = [acceleration[0], swivel_acceleration]
                return speeds, swivels
            self.shaper_errors += 1
        speeds, swivels = [], []
        speed_step = self.params.acceleration_limit * self.dt
        swivel_step = self.params.swivel_rate_limit * self.dt
        for _ in range(steps):
            self.speed += _clamp(speed_target - self.speed, speed_step)
            self.swivel += _clamp(swivel_target - self.swivel, swivel_step)
            speeds.append(self.speed)
            swivels.append(self.swivel)
        self._rates, self._accelerations = [0.0, 0.0], [0.0, 0.0]
        return speeds, swivels


def advance(p, v, a, duration, jerk):
    """The state ``(p, v, a)`` after ``duration`` at constant ``jerk``, as ruckig integrates
    (floats or numpy arrays alike)."""
    return (
        p + duration * (v + duration * (a / 2 + duration * jerk / 6)),
        v + duration * (a + duration * jerk / 2),
        a + duration * jerk,
    )


def _cruise_profile(p0, v0, a0, target, params: ForkliftParams):
    """The time-optimal swivel motion from a state on the velocity brink to rest at
    ``target``, where it is a cruise at the limit: the acceleration ramped to zero, the
    cruise, the braking at the limits. ``[(duration, jerk), …]``, or ``None`` where the
    target is too near (or behind) for a cruise."""
    v_max, a_max = params.swivel_rate_limit, params.swivel_acceleration_limit
    j_max = params.swivel_jerk_limit
    sign = 1.0 if v0 + a0 * abs(a0) / (2 * j_max) > 0 else -1.0
    segments = [(abs(a0) / j_max, -math.copysign(j_max, a0))]
    if v_max > a_max * a_max / j_max:  # braking holds the acceleration limit
        ramp = a_max / j_max
        hold = (v_max - a_max * ramp) / a_max
        brake = [(ramp, -sign * j_max), (hold, 0.0), (ramp, sign * j_max)]
    else:
        ramp = math.sqrt(v_max / j_max)
        brake = [(ramp, -sign * j_max), (ramp, sign * j_max)]
    ramped = advance(p0, v0, a0, *segments[0])[0] - p0
    braked, v, a = 0.0, sign * v_max, 0.0
    for duration, jerk in brake:
        braked, v, a = advance(braked, v, a, duration, jerk)
    cruise = (target - p0 - ramped - braked) / (sign * v_max)
    if cruise < -1e-12:
        return None
    return [*segments, (max(cruise, 0.0), 0.0), *brake]


def _sample_segments(start, segments, dt: float, steps: int):
    """Positions at ``k·dt`` (k = 1…steps) of a piecewise-constant-jerk motion from
    ``start = (p, v, a)``, evaluated from each segment's start as ruckig does (held at rest
    after the last), and the state at the last sample."""
    begins, states, t = [], [], 0.0
    p, v, a = start
    for duration, jerk in segments:
        begins.append(t)
        states.append((p, v, a, jerk))
        p, v, a = advance(p, v, a, duration, jerk)
        t += duration
    begins.append(t)
    states.append((p, v, 0.0, 0.0))  # after the last segment: held
    positions = []
    for k in range(1, steps + 1):
        time = k * dt
        i = bisect.bisect_right(begins, time) - 1  # the last segment begun by then
        p, v, a = advance(*states[i][:3], time - begins[i], states[i][3])
        positions.append(p)
    return positions, (p, v, a)


BRINK = 1e-9
"""How near the velocity limit a swivel's acceleration, ramped to zero, must take it for
the state to be on the brink (rad/s)."""


def on_velocity_brink(rate, acceleration, params: ForkliftParams):
    """Whether a swivel state ``(rate, acceleration)`` (floats or arrays) is on the brink of
    its velocity limit: its acceleration, ramped to zero at the jerk limit, takes the rate
    to the limit within ``BRINK``. A swivel ramping into its velocity limit passes such
    states every period; there ruckig's profile jumps with the last bit of the state
    (0.55 s or 0.71 s for the same move), so where the motion cruises at the limit
    ``SetpointShaper`` takes the cruise's closed form there, as ``BatchSetpointShaper`` does."""
    reached = rate + acceleration * abs(acceleration) / (2 * params.swivel_jerk_limit)
    return abs(abs(reached) - params.swivel_rate_limit) < BRINK


class ActuatorLags:
    """Traction drive and swivel servo as first-order lags ``1 / (τ s + 1)``, ZOH-discretized.

    Attributes:
        system: the continuous two-input two-output ``control.StateSpace``.
        discrete: its zero-order-hold discretization at ``dt``.
        speed, swivel: the actuators' current outputs (m/s, rad).
    """

    def __init__(self, params: ForkliftParams, dt: float) -> None:
        taus = np.array([params.drive_time_constant, params.swivel_time_constant])
        self.system = control.ss(
            np.diag(-1.0 / taus), np.diag(1.0 / taus), np.eye(2), np.zeros((2, 2))
        )
        self.discrete = control.c2d(self.system, dt, method="zoh")
        # The discretized system is diagonal: y[k+1] = a·y[k] + b·u[k] per actuator.
        a, b = np.diag(np.asarray(self.discrete.A)), np.diag(np.asarray(self.discrete.B))
        self._a_speed, self._a_swivel = float(a[0]), float(a[1])
        self._b_speed, self._b_swivel = float(b[0]), float(b[1])
        self._max_swivel = params.max_swivel
        self.reset()

    def reset(self, speed: float = 0.0, swivel: float = 0.0) -> None:
        self.speed, self.swivel = speed, swivel

    def respond(
        self, speed_setpoints: list[float], swivel_setpoints: list[float]
    ) -> tuple[list[float], list[float]]:
        """Outputs after each step under set-points held over it; the state advances."""
        a_v, b_v, a_d, b_d = self._a_speed, self._b_speed, self._a_swivel, self._b_swivel
        limit = self._max_swivel
        speed, swivel = self.speed, self.swivel
        speeds, swivels = [], []
        for speed_setpoint, swivel_setpoint in zip(speed_setpoints, swivel_setpoints):
            speed = a_v * speed + b_v * speed_setpoint
            swivel = min(limit, max(-limit, a_d * swivel + b_d * swivel_setpoint))
            speeds.append(speed)
            swivels.append(swivel)
        self.speed, self.swivel = speed, swivel
        return speeds, swivels


class DriveTrain:
    """Controller layer, set-point shaper and actuator lags chained at an internal rate.

    >>> train = DriveTrain(ForkliftParams(), dt=0.01)
    >>> train.set_command(Command(1.0, 0.0))
    >>> for _ in range(50):
    ...     speeds, swivels = train.advance(10)
    >>> round(train.speed, 6)
    1.6
    """

    def __init__(self, params: ForkliftParams, dt: float, jerk_limited: bool = True) -> None:
        self.params = params
        self.dt = dt
        self.controller = ControllerLayer(params)
        self.shaper = SetpointShaper(params, dt, jerk_limited)
        self.lags = ActuatorLags(params, dt)
        self._targets = (0.0, 0.0)

    def reset(self) -> None:
        """Truck at rest, wheel straight, no pending command; clip counters kept per instance."""
        self.shaper.reset()
        self.lags.reset()
        self._targets = (0.0, 0.0)

    def set_command(self, command: Command) -> None:
        """Latch a new command (the controller node receiving a message)."""
        self._targets = self.controller.setpoints(command)

    def advance(self, steps: int) -> tuple[list[float], list[float]]:
        """Run ``steps`` internal steps; actual wheel speeds (m/s) and swivels (rad) after each."""
        return self.lags.respond(*self.shaper.profile(*self._targets, steps))

    @property
    def speed(self) -> float:
        return self.lags.speed

    @property
    def swivel(self) -> float:
        return self.lags.swivel


def _clamp(value: float, limit: float) -> float:
    return min(limit, max(-limit, value))
