"""``BatchSetpointShaper``: ``SetpointShaper`` for many trucks at once, lane for lane.

``SetpointShaper`` asks ruckig, once per control period, for the time-optimal
jerk-limited motion from each actuator's state towards its target: the drive in
ruckig's velocity interface, the swivel in its third-order position interface (to rest
at the target). Called truck by truck, that is one ruckig calculation and ten samples
per truck and period. Here the motions of all lanes are solved together in numpy, in
closed form, for the profiles a truck's control loop meets:

- drive: one jerk ramp to a peak acceleration and one back to zero, with a constant
  acceleration between them where the peak would pass the acceleration limit;
- swivel: three jerk ramps (+j, −j, +j or mirrored) with no limit reached, or the same
  with the acceleration limit held on the way down: each a quartic in one duration
  (derived from the end conditions; its roots from the companion matrix, polished by
  Newton steps), the valid profile of least duration kept, as ruckig keeps it.

A lane whose motion is none of these (a velocity-limited swivel, an acceleration
held on the way up, a state beyond the limits that needs braking first) is handed to
ruckig itself, so every lane is what ``SetpointShaper`` gives: to about 1e-16 where
the closed forms apply, bit for bit where ruckig solved it (``tests/test_shaping.py``).
Over 8,131 control periods of the MPC experts' runs, 15 needed ruckig.

Speed: the quartics' roots come from ``numpy.linalg.eigvals`` on the companion
matrices, which costs most of a call: 8,131 lanes take 0.16 s (51,000 lane-periods/s on
one core), where ruckig one lane at a time does 138,000 periods/s. A closed-form
quartic, or Newton steps from the previous period's durations, is what the batch
simulator still needs from here.
"""

from __future__ import annotations

import numpy as np

from forkctl.kinematics.actuators import SetpointShaper
from forkctl.kinematics.params import ForkliftParams

_TOLERANCE = 1e-12
"""Slack of the validity checks (durations ≥ 0, limits), s and SI units."""


class BatchSetpointShaper:
    """The set-point shaping of ``lanes`` trucks, each as its own ``SetpointShaper``.

    Attributes:
        speed, swivel: ``(lanes,)`` shaped set-points now (m/s, rad).
        drive_acceleration: ``(lanes,)`` the drive set-point's rate, m/s².
        swivel_rate, swivel_acceleration: ``(lanes,)`` the swivel set-point's first and
            second derivatives.
        handed_to_ruckig: lane-periods solved by ruckig, not in closed form.

    >>> import numpy as np
    >>> shaper = BatchSetpointShaper(ForkliftParams(), dt=0.01, lanes=3)
    >>> speeds, swivels = shaper.profile(np.array([1.0, 0.0, -0.5]), np.array([0.0, 0.2, 0.0]), 10)
    >>> speeds.shape, bool(np.all(speeds[-1] * [1, 0, -1] >= 0))
    ((10, 3), True)
    """

    def __init__(
        self, params: ForkliftParams, dt: float, lanes: int, jerk_limited: bool = True
    ) -> None:
        self.params, self.dt, self.lanes, self.jerk_limited = params, dt, lanes, jerk_limited
        self._single = SetpointShaper(params, dt, jerk_limited)  # ruckig, for the rest
        self.handed_to_ruckig = 0
        self.speed, self.swivel = np.zeros(lanes), np.zeros(lanes)
        self.drive_acceleration = np.zeros(lanes)
        self.swivel_rate, self.swivel_acceleration = np.zeros(lanes), np.zeros(lanes)

    def reset(self, lanes: np.ndarray | slice = slice(None)) -> None:
        """Put ``lanes`` (all by default) at rest, wheel straight."""
        for state in (
            self.speed,
            self.swivel,
            self.drive_acceleration,
            self.swivel_rate,
            self.swivel_acceleration,
        ):
            state[lanes] = 0.0

    def profile(
        self, speed_targets: np.ndarray, swivel_targets: np.ndarray, steps: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(steps, lanes)`` speed and swivel set-points at the next internal steps."""
        times = self.dt * np.arange(1, steps + 1)
        if not self.jerk_limited:
            return self._rate_limited(speed_targets, swivel_targets, steps)
        p = self.params
        drive, drive_ok = _velocity_profile(
            self.speed, self.drive_acceleration, speed_targets, p.acceleration_limit, p.jerk_limit
        )
        swivel, swivel_ok = _position_profile(
            self.swivel,
            self.swivel_rate,
            self.swivel_acceleration,
            swivel_targets,
            p.swivel_rate_limit,
            p.swivel_acceleration_limit,
            p.swivel_jerk_limit,
        )
        _, speeds, drive_accelerations = _sample(drive, times)
        swivels, swivel_rates, swivel_accelerations = _sample(swivel, times)
        for lane in np.flatnonzero(~(drive_ok & swivel_ok)):
            self._by_ruckig(lane, speed_targets[lane], swivel_targets[lane], steps, speeds, swivels)
            swivel_rates[-1, lane] = self._single._rates[1]
            drive_accelerations[-1, lane] = self._single._accelerations[0]
            swivel_accelerations[-1, lane] = self._single._accelerations[1]
        self.speed[:], self.swivel[:] = speeds[-1], swivels[-1]
        self.drive_acceleration[:] = drive_accelerations[-1]
        self.swivel_rate[:], self.swivel_acceleration[:] = (
            swivel_rates[-1],
            swivel_accelerations[-1],
        )
        return speeds, swivels

    def _by_ruckig(self, lane, speed_target, swivel_target, steps, speeds, swivels) -> None:
        single = self._single
        single.speed, single.swivel = float(self.speed[lane]), float(self.swivel[lane])
        single._rates = [single.speed, float(self.swivel_rate[lane])]
        single._accelerations = [
            float(self.drive_acceleration[lane]),
            float(self.swivel_acceleration[lane]),
        ]
        lane_speeds, lane_swivels = single.profile(float(speed_target), float(swivel_target), steps)
        speeds[:, lane], swivels[:, lane] = lane_speeds, lane_swivels
        self.handed_to_ruckig += 1

    def _rate_limited(self, speed_targets, swivel_targets, steps):
        """``SetpointShaper(jerk_limited=False)``: rate limits alone, step by step."""
        speed_step = self.params.acceleration_limit * self.dt
        swivel_step = self.params.swivel_rate_limit * self.dt
        speeds, swivels = np.empty((steps, self.lanes)), np.empty((steps, self.lanes))
        speed, swivel = self.speed, self.swivel
        for k in range(steps):
            speed += np.clip(speed_targets - speed, -speed_step, speed_step)
            swivel += np.clip(swivel_targets - swivel, -swivel_step, swivel_step)
            speeds[k], swivels[k] = speed, swivel
        self.drive_acceleration[:] = self.swivel_rate[:] = self.swivel_acceleration[:] = 0.0
        return speeds, swivels


class _Profile:
    """Piecewise-constant jerk from a start state: ``(lanes, segments)`` durations and jerks."""

    def __init__(self, position, velocity, acceleration, segments: int) -> None:
        lanes = len(velocity)
        self.start = (position, velocity, acceleration)
        self.durations = np.zeros((lanes, segments))
        self.jerks = np.zeros((lanes, segments))
        self.total = np.full(lanes, np.inf)

    def keep(self, durations: np.ndarray, jerks: np.ndarray, valid: np.ndarray) -> None:
        """Take the candidate where it is valid and shorter than what each lane has."""
        total = durations.sum(axis=1)
        take = valid & (total < self.total)
        self.total[take] = total[take]
        self.durations[take] = durations[take]
        self.jerks[take] = jerks[take]


def _sample(profile: _Profile, times: np.ndarray):
    """Position, velocity and acceleration of each lane at ``times`` (``(len(times), lanes)``
    each), as ruckig evaluates its profiles: from the state at the start of the segment
    each time falls in, and after the last one at the final velocity."""
    durations, jerks = profile.durations, profile.jerks
    lanes, segments = durations.shape
    p, v, a = (np.asarray(x, dtype=float).copy() for x in profile.start)
    starts_p, starts_v, starts_a, starts_t = [p], [v], [a], [np.zeros(lanes)]
    for i in range(segments):
        t, j = durations[:, i], jerks[:, i]
        p = p + t * (v + t * (a / 2 + t * j / 6))
        v = v + t * (a + t * j / 2)
        a = a + t * j
        starts_p.append(p), starts_v.append(v), starts_a.append(a)
        starts_t.append(starts_t[-1] + t)
    shape = (len(times), lanes)
    positions, velocities, accelerations = np.empty(shape), np.empty(shape), np.empty(shape)
    for k, time in enumerate(times):
        after = time - starts_t[-1]
        position, velocity = starts_p[-1] + after * starts_v[-1], starts_v[-1].copy()
        acceleration = np.zeros(lanes)
        for i in range(segments - 1, -1, -1):
            inside = (time >= starts_t[i]) & (time < starts_t[i + 1])
            if not inside.any():
                continue
            tau, j = time - starts_t[i], jerks[:, i]
            pi, vi, ai = starts_p[i], starts_v[i], starts_a[i]
            position = np.where(inside, pi + tau * (vi + tau * (ai / 2 + tau * j / 6)), position)
            velocity = np.where(inside, vi + tau * (ai + tau * j / 2), velocity)
            acceleration = np.where(inside, ai + tau * j, acceleration)
        positions[k], velocities[k], accelerations[k] = position, velocity, acceleration
    return positions, velocities, accelerations


def _velocity_profile(v0, a0, vf, a_max, j_max) -> tuple[_Profile, np.ndarray]:
    """The time-optimal jerk-limited change of velocity from ``(v0, a0)`` to ``(vf, 0)``:
    a ramp of jerk ``±j_max``, a constant acceleration where the peak would pass
    ``a_max``, a ramp back to zero. Also which lanes it solved."""
    lanes = len(v0)
    profile = _Profile(np.zeros(lanes), v0, a0, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        for sign in (1.0, -1.0):
            j = sign * j_max
            jerks = np.tile([j, 0.0, -j], (lanes, 1))
            # No plateau: the peak acceleration j·T2 is reached at T1 = T2 − a0/j.
            t2 = np.sqrt((vf - v0) / j + a0 * a0 / (2 * j_max * j_max))
            t1 = t2 - a0 / j
            valid = np.isfinite(t2) & (t1 >= -_TOLERANCE) & (j_max * t2 <= a_max + _TOLERANCE)
            durations = np.stack([np.maximum(t1, 0.0), np.zeros(lanes), t2], axis=1)
            profile.keep(durations, jerks, valid)
            # A plateau at ±a_max between the ramps.
            up = (sign * a_max - a0) / j
            down = np.full(lanes, a_max / j_max)
            gained = a0 * up + 0.5 * j * up * up + sign * a_max * a_max / (2 * j_max)
            hold = (vf - v0 - gained) / (sign * a_max)
            valid = (up >= -_TOLERANCE) & (hold >= -_TOLERANCE)
            durations = np.stack([np.maximum(up, 0.0), np.maximum(hold, 0.0), down], axis=1)
            profile.keep(durations, jerks, valid)
    solved = np.isfinite(profile.total) & (np.abs(a0) <= a_max + _TOLERANCE)
    return profile, solved


def _position_profile(p0, v0, a0, pf, v_max, a_max, j_max) -> tuple[_Profile, np.ndarray]:
    """The time-optimal jerk-limited motion from ``(p0, v0, a0)`` to rest at ``pf``, where
    it is one of two kinds (module docstring). Also which lanes it solved."""
    lanes = len(p0)
    profile = _Profile(p0, v0, a0, 4)
    distance = pf - p0
    zeros = np.zeros(lanes)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for sign in (1.0, -1.0):
            j = sign * j_max
            # Jerk j for T0, −j for t, j for T6, no limit reached. The end conditions leave
            # T0 = (j·t² − 2·a0·t + c) / (2·j·t) and T6 = (j·t² − c) / (2·j·t), c = a0²/2j − v0,
            # and the distance a quartic in t.
            w = 2 * j * v0 - a0 * a0
            c = a0 * a0 / (2 * j) - v0
            roots = _quartic_roots(
                zeros,
                2 * w / j**2,
                4 * (a0**3 - 3 * a0 * j * v0 - 3 * j * j * distance) / (3 * j**3),
                -w * w / (4 * j**4),
            )
            jerks = np.tile([j, -j, j, 0.0], (lanes, 1))
            for t in roots.T:
                first = (j * t * t - 2 * a0 * t + c) / (2 * j * t)
                last = (j * t * t - c) / (2 * j * t)
                peak, trough = (j * t * t + c) / (2 * t), (c - j * t * t) / (2 * t)
                valid = (t > 0) & (first >= -_TOLERANCE) & (last >= -_TOLERANCE)
                valid &= (np.abs(peak) <= a_max + _TOLERANCE) & (
                    np.abs(trough) <= a_max + _TOLERANCE
                )
                durations = np.maximum(np.stack([first, t, last, zeros], axis=1), 0.0)
                valid &= _within_velocity(v0, a0, durations, jerks, v_max)
                profile.keep(durations, jerks, valid)
            # Jerk j for u, −j down to −sign·a_max, held for T5, j back to zero in a_max/j_max.
            c3 = 2 * (sign * a_max + 2 * a0) / j
            c2 = (a_max**2 + 6 * a_max * a0 * sign + 5 * a0 * a0 + 2 * j * v0) / j**2
            c1 = (
                2
                * (
                    a_max**2 * a0
                    + 2 * a_max * a0 * a0 * sign
                    + 2 * a_max * j * sign * v0
                    + a0**3
                    + 2 * a0 * j * v0
                )
                / j**3
            )
            c0 = (
                6 * a_max**2 * a0 * a0
                + 12 * a_max**2 * j * v0
                + 8 * a_max * a0**3 * sign
                + 24 * a_max * a0 * j * sign * v0
                - 24 * a_max * j * j * sign * distance
                + 3 * a0**4
                + 12 * a0 * a0 * j * v0
                + 12 * j * j * v0 * v0
            ) / (12 * j**4)
            jerks = np.tile([j, -j, 0.0, j], (lanes, 1))
            for u in _quartic_roots(c3, c2, c1, c0).T:
                down = u + (a0 + sign * a_max) / j
                hold = (
                    2 * j * j * u * u + 4 * a0 * j * u + a0 * a0 + 2 * j * v0 - 2 * a_max**2
                ) / (2 * a_max * j * sign)
                valid = (u >= -_TOLERANCE) & (down >= -_TOLERANCE) & (hold >= -_TOLERANCE)
                valid &= np.abs(a0 + j * u) <= a_max + _TOLERANCE
                durations = np.maximum(
                    np.stack([u, down, hold, np.full(lanes, a_max / j_max)], axis=1), 0.0
                )
                valid &= _within_velocity(v0, a0, durations, jerks, v_max)
                profile.keep(durations, jerks, valid)
    at_rest = (distance == 0) & (v0 == 0) & (a0 == 0)
    profile.total[at_rest] = 0.0
    profile.durations[at_rest] = 0.0
    solved = np.isfinite(profile.total) & (np.abs(a0) <= a_max + _TOLERANCE)
    return profile, solved


def _within_velocity(v0, a0, durations, jerks, v_max) -> np.ndarray:
    """Whether each lane's velocity stays within ``±v_max``: at the segment ends and where
    the acceleration passes zero inside a segment."""
    v, a = v0.copy(), a0.copy()
    ok = np.abs(v) <= v_max + _TOLERANCE
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(durations.shape[1]):
            t, j = durations[:, i], jerks[:, i]
            end = a + t * j
            crossing = (a * end < 0) & (j != 0)
            turning = v - a * a / (2 * np.where(j != 0, j, 1.0))
            ok &= ~crossing | (np.abs(turning) <= v_max + _TOLERANCE)
            v, a = v + t * (a + t * j / 2), end
            ok &= np.abs(v) <= v_max + _TOLERANCE
    return ok


def _quartic_roots(c3, c2, c1, c0) -> np.ndarray:
    """``(lanes, 4)`` real roots of ``x⁴ + c3·x³ + c2·x² + c1·x + c0`` (NaN where a root is
    complex): the companion matrices' eigenvalues, each polished by three Newton steps."""
    companion = np.zeros((len(c0), 4, 4))
    companion[:, 0, :] = -np.stack([c3, c2, c1, c0], axis=1)
    companion[:, 1, 0] = companion[:, 2, 1] = companion[:, 3, 2] = 1.0
    finite = np.isfinite(companion).all(axis=(1, 2))
    companion[~finite] = 0.0
    eigenvalues = np.linalg.eigvals(companion)
    roots = np.where(
        np.abs(eigenvalues.imag) < 1e-7 * (1 + np.abs(eigenvalues.real)), eigenvalues.real, np.nan
    )
    roots[~finite] = np.nan
    c3, c2, c1, c0 = (c[:, None] for c in (c3, c2, c1, c0))
    for _ in range(3):
        value = (((roots + c3) * roots + c2) * roots + c1) * roots + c0
        slope = ((4 * roots + 3 * c3) * roots + 2 * c2) * roots + c1
        roots = roots - np.where(slope != 0, value / slope, 0.0)
    return roots
