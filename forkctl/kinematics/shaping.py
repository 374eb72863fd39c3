"""``BatchSetpointShaper``: ``SetpointShaper`` for many trucks at once, lane for lane.

``SetpointShaper`` asks ruckig, once per control period, for the time-optimal
jerk-limited motion from each actuator's state towards its target: the drive in
ruckig's velocity interface, the swivel in its third-order position interface (to rest
at the target). Called truck by truck, that is one ruckig calculation and ten samples
per truck and period. Here the motions of all lanes are solved together in numpy, in
closed form, for the profiles a truck's control loop meets:

- drive: one jerk ramp to a peak acceleration and one back to zero, with a constant
  acceleration between them where the peak would pass the acceleration limit;
- swivel: three jerk ramps (+j, −j, +j or mirrored) with no limit reached, or with the
  acceleration limit held on the way down (each a quartic in one duration, derived from
  the end conditions; its roots by Ferrari's method, polished by Newton steps); the
  acceleration limit held both ways (a quadratic in the peak velocity); the velocity
  limit reached (two changes of velocity as the drive's around a cruise). The valid
  profile of least duration is kept, as ruckig keeps it.

A lane whose motion is none of these (the acceleration held on the way up alone, a
state beyond the limits that needs braking first), or whose closed form does not end
exactly at its target, is handed to ruckig itself. Every lane is then what
``SetpointShaper`` gives from the same state: to about 1e-15 where the closed forms
apply, bit for bit where ruckig solved it (``tests/test_shaping.py``).

One edge is handled the other way round. A swivel whose acceleration, ramped to zero,
just reaches its velocity limit (``on_velocity_brink``: a swivel ramping into the limit,
or cruising at it) is a state where ruckig's profile jumps with the last bit (0.55 s or
0.71 s for the same move in one case), so two shapers whose states differ by round-off
would part there. On that brink, where the motion cruises at the limit, ``SetpointShaper``
itself takes the cruise's closed form, which is continuous there, and the two agree.

``python benchmarks/shaping.py`` (4,096 lanes on the targets of the MPC experts' runs,
staggered so that many lanes start a run mid-way): 10.0 ms a period, 408,000
lane-periods/s on one core against 165,000 for ruckig one lane at a time (2.5×); 0.65 %
of the lane-periods went to ruckig. Most of a call is the four quartics and the
sampling at the internal steps. The profiles are held segment first, ``(segments,
lanes)``, so that every operation and every sum runs along the lanes, and a call is a
fixed number of numpy operations (both signs of the first jerk in one pass, the four
quartics in one call), so that small batches pay little for the calls.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from forkctl.kinematics.actuators import SetpointShaper, advance
from forkctl.kinematics.params import ForkliftParams

_TOLERANCE = 1e-12
"""Slack of the validity checks (durations ≥ 0, limits), s and SI units."""


class BatchSetpointShaper:
    """The set-point shaping of ``lanes`` trucks, each as its own ``SetpointShaper``.

    Attributes:
        state: ``(5, lanes)`` the rows below, in this order (one array, for the compiled
            batch step).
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
        self.state = np.zeros((5, lanes))
        (
            self.speed,
            self.swivel,
            self.drive_acceleration,
            self.swivel_rate,
            self.swivel_acceleration,
        ) = self.state

    def reset(self, lanes: np.ndarray | slice = slice(None)) -> None:
        """Put ``lanes`` (all by default) at rest, wheel straight."""
        self.state[:, lanes] = 0.0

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
        _, speeds, drive_accelerations, (_, drive_end, drive_rate) = _sample(drive, times)
        swivels, swivel_rates, swivel_accelerations, swivel_end = _sample(swivel, times)
        # Each profile must end where it was asked to: else ruckig solves the lane.
        drive_ok &= (np.abs(drive_end - speed_targets) <= 1e-12) & (np.abs(drive_rate) <= 1e-9)
        end_swivel, end_rate, end_acceleration = swivel_end
        swivel_ok &= np.abs(end_swivel - swivel_targets) <= 1e-12
        swivel_ok &= (np.abs(end_rate) <= 1e-9) & (np.abs(end_acceleration) <= 1e-7)
        handed = np.flatnonzero(~(drive_ok & swivel_ok))
        handed_states = np.empty((5, len(handed)))
        for k, lane in enumerate(handed.tolist()):  # from the states before this period
            speeds[:, lane], swivels[:, lane] = self.by_ruckig(
                lane, speed_targets[lane], swivel_targets[lane], steps, handed_states[:, k]
            )
        self.speed[:], self.swivel[:] = speeds[-1], swivels[-1]
        self.drive_acceleration[:] = drive_accelerations[-1]
        self.swivel_rate[:], self.swivel_acceleration[:] = (
            swivel_rates[-1],
            swivel_accelerations[-1],
        )
        self.state[:, handed] = handed_states
        return speeds, swivels

    def single_at(self, lane: int, shaper: SetpointShaper | None = None) -> SetpointShaper:
        """``shaper`` (by default this batch's own ruckig one) put in ``lane``'s state."""
        shaper = shaper or self._single
        shaper.reset(
            float(self.speed[lane]),
            float(self.swivel[lane]),
            float(self.swivel_rate[lane]),
            float(self.drive_acceleration[lane]),
            float(self.swivel_acceleration[lane]),
        )
        return shaper

    def by_ruckig(
        self, lane: int, speed_target: float, swivel_target: float, steps: int, state=None
    ) -> tuple[list[float], list[float]]:
        """``lane``'s next ``steps`` set-points shaped by ruckig from its state, and the state
        they end in, written to the lane's own (or to ``state``, a ``(5,)`` array, where
        given)."""
        single = self.single_at(lane)
        speeds, swivels = single.profile(float(speed_target), float(swivel_target), steps)
        state = self.state[:, lane] if state is None else state
        state[:] = (
            speeds[-1],
            swivels[-1],
            single.drive_acceleration,
            single.swivel_rate,
            single.swivel_acceleration,
        )
        self.handed_to_ruckig += 1
        return speeds, swivels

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
    """Piecewise-constant jerk from a start state: ``(segments, lanes)`` durations and jerks
    (segment first, so that every operation runs along the lanes)."""

    def __init__(self, position, velocity, acceleration, segments: int) -> None:
        lanes = len(velocity)
        self.start = (position, velocity, acceleration)
        self.durations = np.zeros((segments, lanes))
        self.jerks = np.zeros((segments, lanes))
        self.total = np.full(lanes, np.inf)

    def keep(self, valid, columns, jerks, v0=None, a0=None, v_max=None) -> None:
        """Take a candidate where it is valid, keeps within ``±v_max`` (when given) and is
        shorter than what each lane has. ``columns``: its segments' durations, one
        ``(lanes,)`` array or number each; ``jerks``: ``(segments, lanes)``, or
        ``(segments, 1)`` for every lane alike. Only the lanes where it is valid are looked
        at further."""
        index = np.flatnonzero(valid)
        if not index.size:
            return
        lanes = len(valid)
        durations = np.zeros((len(columns), index.size))
        for row, column in zip(durations, columns):
            if np.ndim(column):
                np.maximum(column[index], 0.0, out=row)
            elif column:
                row[:] = max(column, 0.0)
        jerks = (
            jerks[:, index] if jerks.shape[1] == lanes else np.broadcast_to(jerks, durations.shape)
        )
        if v_max is not None:
            # A segment of no duration changes nothing: only the others are looked at.
            moving = [i for i, column in enumerate(columns) if np.ndim(column) or column]
            ok = _within_velocity(v0[index], a0[index], durations[moving], jerks[moving], v_max)
            index, durations, jerks = index[ok], durations[:, ok], jerks[:, ok]
        total = durations.sum(axis=0)
        better = total < self.total[index]
        index = index[better]
        self.total[index] = total[better]
        self.durations[:, index] = durations[:, better]
        self.jerks[:, index] = jerks[:, better]


def _sample(profile: _Profile, times: np.ndarray):
    """Position, velocity and acceleration of each lane at ``times`` (``(len(times), lanes)``
    each), as ruckig evaluates its profiles: from the state at the start of the segment
    each time falls in, and after the last one at the final velocity; and the final
    state ``(position, velocity, acceleration)``, ``(lanes,)`` each."""
    durations, jerks = profile.durations, profile.jerks
    segments, lanes = durations.shape
    p, v, a = (np.asarray(x, dtype=float) for x in profile.start)
    # The state at each segment's start, and after the last (held: jerk and acceleration 0).
    states = np.empty((4, segments + 1, lanes))  # position, velocity, acceleration, jerk
    starts = np.zeros((segments + 1, lanes))
    for i in range(segments):
        states[0, i], states[1, i], states[2, i], states[3, i] = p, v, a, jerks[i]
        p, v, a = advance(p, v, a, durations[i], jerks[i])
        starts[i + 1] = starts[i] + durations[i]
    states[0, segments], states[1, segments], states[2:, segments] = p, v, 0.0
    index = (times[:, None, None] >= starts[None, 1:]).sum(axis=1)  # (times, lanes)
    at = [np.take_along_axis(state, index, axis=0) for state in states]
    tau = times[:, None] - np.take_along_axis(starts, index, axis=0)
    positions, velocities, accelerations = advance(*at[:3], tau, at[3])
    return positions, velocities, accelerations, (p, v, a)


def _velocity_profile(v0, a0, vf, a_max, j_max) -> tuple[_Profile, np.ndarray]:
    """The time-optimal jerk-limited change of velocity from ``(v0, a0)`` to ``(vf, 0)``:
    a ramp of jerk ``±j_max``, a constant acceleration where the peak would pass
    ``a_max``, a ramp back to zero. Also which lanes it solved."""
    lanes = len(v0)
    profile = _Profile(np.zeros(lanes), v0, a0, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        for sign in (1.0, -1.0):
            j = sign * j_max
            jerks = np.array([[j], [0.0], [-j]])
            # No plateau: the peak acceleration j·T2 is reached at T1 = T2 − a0/j.
            t2 = np.sqrt((vf - v0) / j + a0 * a0 / (2 * j_max * j_max))
            t1 = t2 - a0 / j
            valid = np.isfinite(t2) & (t1 >= -_TOLERANCE) & (j_max * t2 <= a_max + _TOLERANCE)
            profile.keep(valid, [t1, 0.0, t2], jerks)
            # A plateau at ±a_max between the ramps.
            held = _held_phase(v0, a0, vf, sign, a_max, j_max)
            up, hold, down = held.durations
            valid = (up >= -_TOLERANCE) & (hold >= -_TOLERANCE)
            profile.keep(valid, [up, hold, down], jerks)
    solved = np.isfinite(profile.total) & (np.abs(a0) <= a_max + _TOLERANCE)
    return profile, solved


def _position_profile(p0, v0, a0, pf, v_max, a_max, j_max) -> tuple[_Profile, np.ndarray]:
    """The time-optimal jerk-limited motion from ``(p0, v0, a0)`` to rest at ``pf``, where
    it is one of two kinds (module docstring). Also which lanes it solved.

    Both signs of the first jerk are solved at once, each lane twice (first ``+j_max``,
    then ``−j_max``); the shorter wins, the first on a tie, as if one after the other."""
    lanes = len(p0)
    signs = (1.0, -1.0)

    def per_sign(value):  # (2·lanes,): value(sign) for the first lanes, then the others
        return np.repeat([value(sign) for sign in signs], lanes)

    sign, j = per_sign(lambda s: s), per_sign(lambda s: s * j_max)
    powers = [per_sign(lambda s, k=k: (s * j_max) ** k) for k in (2, 3, 4)]
    v0, a0, distance = np.tile(v0, 2), np.tile(a0, 2), np.tile(pf - p0, 2)
    zeros = np.zeros(2 * lanes)
    both = _Profile(None, v0, a0, 7)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # The two quartics (two kinds of profile), solved in one call.
        quartics = _quartics(j, sign, powers, v0, a0, distance, a_max)
        roots = np.split(_quartic_roots(*map(np.concatenate, zip(*quartics))), 2, axis=1)
        # Jerk j for T0, −j for t, j for T6, no limit reached. The end conditions leave
        # T0 = (j·t² − 2·a0·t + c) / (2·j·t) and T6 = (j·t² − c) / (2·j·t), c = a0²/2j − v0,
        # and the distance a quartic in t.
        c = a0 * a0 / (2 * j) - v0
        jerks = np.stack([j, -j, j, zeros, zeros, zeros, zeros])
        for t in roots[0]:
            first = (j * t * t - 2 * a0 * t + c) / (2 * j * t)
            last = (j * t * t - c) / (2 * j * t)
            peak, trough = (j * t * t + c) / (2 * t), (c - j * t * t) / (2 * t)
            valid = (t > 0) & (first >= -_TOLERANCE) & (last >= -_TOLERANCE)
            valid &= (np.abs(peak) <= a_max + _TOLERANCE) & (np.abs(trough) <= a_max + _TOLERANCE)
            both.keep(valid, [first, t, last, 0, 0, 0, 0], jerks, v0, a0, v_max)
        # Jerk j for u, −j down to −sign·a_max, held for T5, j back to zero in a_max/j_max.
        jerks = np.stack([j, -j, zeros, j, zeros, zeros, zeros])
        for u in roots[1]:
            down = u + (a0 + sign * a_max) / j
            hold = (2 * j * j * u * u + 4 * a0 * j * u + a0 * a0 + 2 * j * v0 - 2 * a_max**2) / (
                2 * a_max * j * sign
            )
            valid = (u >= -_TOLERANCE) & (down >= -_TOLERANCE) & (hold >= -_TOLERANCE)
            valid &= np.abs(a0 + j * u) <= a_max + _TOLERANCE
            both.keep(valid, [u, down, hold, a_max / j_max, 0, 0, 0], jerks, v0, a0, v_max)
        # At the velocity limit on the way: to ±v_max and back to rest, each a change of
        # velocity as the drive's, with a cruise between them for the rest of the way.
        # The way back to rest from the cruise is every lane's (one lane's, repeated).
        cruise_speed = sign * v_max
        speed_up, up_ok = _velocity_profile(v0, a0, cruise_speed, a_max, j_max)
        down_durations, down_jerks, down_ok, braked = (
            np.repeat(np.hstack(parts), lanes, axis=-1)
            for parts in zip(*(_braking(s * v_max, a_max, j_max) for s in signs))
        )
        covered = _travel(speed_up, v0, a0) + braked
        cruise = (distance - covered) / cruise_speed
        columns = [*speed_up.durations, cruise, *down_durations]
        jerks = np.concatenate([speed_up.jerks, zeros[None], down_jerks])
        both.keep(up_ok & down_ok & (cruise >= -_TOLERANCE), columns, jerks, v0, a0, v_max)

        # The acceleration limit held both ways, the peak velocity v below the limit:
        # the distance is a quadratic in v, known from three of its values.
        def both_held(v0, a0, peak, sign):
            up = _held_phase(v0, a0, peak, sign, a_max, j_max)
            rest = np.zeros(len(peak))
            down = _held_phase(peak, rest, rest, -sign, a_max, j_max)
            return up, down, _travel(up, v0, a0) + _travel(down, peak, rest)

        # At the peaks −v_max, 0 and v_max, for all lanes in one call.
        peaks = np.repeat(np.array([-1.0, 0.0, 1.0]) * v_max, 2 * lanes)
        at = np.split(both_held(np.tile(v0, 3), np.tile(a0, 3), peaks, np.tile(sign, 3))[2], 3)
        curvature, slope = (at[0] + at[2]) / 2 - at[1], (at[2] - at[0]) / 2
        offset = at[1] - distance
        root = np.sqrt(slope * slope - 4 * curvature * offset)
        for branch in (1.0, -1.0):
            peak = v_max * (-slope + branch * root) / (2 * curvature)
            up, down, _ = both_held(v0, a0, peak, sign)
            durations = np.concatenate([up.durations, zeros[None], down.durations])
            jerks = np.concatenate([up.jerks, zeros[None], down.jerks])
            valid = (durations >= -_TOLERANCE).all(axis=0) & (np.abs(peak) <= v_max)
            both.keep(valid, list(durations), jerks, v0, a0, v_max)
    # Each lane's shorter of its two solutions, the first sign's on a tie.
    first, second = slice(None, lanes), slice(lanes, None)
    shorter = both.total[second] < both.total[first]
    v0, a0, distance = v0[first], a0[first], distance[first]
    profile = _Profile(p0, v0, a0, 7)
    profile.total = np.where(shorter, both.total[second], both.total[first])
    profile.durations = np.where(shorter, both.durations[:, second], both.durations[:, first])
    profile.jerks = np.where(shorter, both.jerks[:, second], both.jerks[:, first])
    # At rest on the target (to round-off): nothing to do, and no quartic to trust.
    at_rest = (np.abs(distance) < 1e-13) & (np.abs(v0) < 1e-13) & (np.abs(a0) < 1e-12)
    profile.total[at_rest] = 0.0
    profile.durations[:, at_rest] = 0.0
    solved = np.isfinite(profile.total) & (np.abs(a0) <= a_max + _TOLERANCE)
    return profile, solved


def _quartics(j, sign, powers, v0, a0, distance, a_max):
    """The coefficients ``(c3, c2, c1, c0)`` of the two quartics of ``_position_profile``
    for the first jerk ``j = sign·j_max`` (``powers``: j², j³, j⁴): in the duration ``t`` of
    the −j ramp (no limit reached), and in the duration ``u`` of the first ramp (the
    acceleration limit held on the way down)."""
    j2, j3, j4 = powers
    w = 2 * j * v0 - a0 * a0
    unlimited = (
        np.zeros(len(v0)),
        2 * w / j2,
        4 * (a0**3 - 3 * a0 * j * v0 - 3 * j * j * distance) / (3 * j3),
        -w * w / (4 * j4),
    )
    c3 = 2 * (sign * a_max + 2 * a0) / j
    c2 = (a_max**2 + 6 * a_max * a0 * sign + 5 * a0 * a0 + 2 * j * v0) / j2
    c1 = (
        2
        * (
            a_max**2 * a0
            + 2 * a_max * a0 * a0 * sign
            + 2 * a_max * j * sign * v0
            + a0**3
            + 2 * a0 * j * v0
        )
        / j3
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
    ) / (12 * j4)
    return unlimited, (c3, c2, c1, c0)


@functools.lru_cache(maxsize=16)
def _braking(cruise_speed: float, a_max: float, j_max: float):
    """The change of velocity from ``cruise_speed`` to rest, the same for every lane, as one
    lane: its ``(3, 1)`` durations and jerks, whether it solved and the distance it covers
    (``(1,)`` each); computed once for each speed and limits, never written to."""
    speed, rest = np.full(1, cruise_speed), np.zeros(1)
    profile, solved = _velocity_profile(speed, rest, rest, a_max, j_max)
    parts = (profile.durations, profile.jerks, solved, _travel(profile, speed, rest))
    for part in parts:
        part.flags.writeable = False
    return parts


def braking_profiles(v_max: float, a_max: float, j_max: float) -> np.ndarray:
    """``(2, 8)`` the braking from ``+v_max`` and from ``−v_max`` to rest, as the compiled
    batch step takes it: each row three durations, three jerks, whether it solved (1.0)
    and the distance it covers."""
    rows = []
    for sign in (1.0, -1.0):
        durations, jerks, solved, braked = _braking(sign * v_max, a_max, j_max)
        rows.append([*durations[:, 0], *jerks[:, 0], float(solved[0]), braked[0]])
    return np.array(rows)


class _Phase(NamedTuple):
    """A change of velocity through a held acceleration: ``(3, lanes)`` durations and the
    ``(3, 1)`` jerks of every lane."""

    durations: np.ndarray
    jerks: np.ndarray


def _held_phase(v0, a0, vf, sign, a_max, j_max) -> _Phase:
    """From ``(v0, a0)`` to ``(vf, 0)`` through the acceleration ``sign·a_max`` held: a ramp,
    the hold, a ramp back (durations as the formulas give them, negative where the phase
    does not exist)."""
    j = sign * j_max
    up = (sign * a_max - a0) / j
    gained = a0 * up + 0.5 * j * up * up + sign * a_max * a_max / (2 * j_max)
    hold = (vf - v0 - gained) / (sign * a_max)
    durations = np.stack([up, hold, np.full(len(hold), a_max / j_max)])
    return _Phase(durations, np.reshape(np.stack(np.broadcast_arrays(j, 0.0, -j)), (3, -1)))


def _travel(profile: _Profile | _Phase, v0: np.ndarray, a0: np.ndarray) -> np.ndarray:
    """The distance a velocity profile covers from ``(v0, a0)``."""
    p, v, a = np.zeros(len(v0)), v0, a0
    for d, j in zip(profile.durations, profile.jerks):
        p, v, a = advance(p, v, a, d, j)
    return p


def _within_velocity(v0, a0, durations, jerks, v_max) -> np.ndarray:
    """Whether each lane's velocity stays within ``±v_max``: at the segment ends and where
    the acceleration passes zero inside a segment."""
    v, a = v0.copy(), a0.copy()
    ok = np.abs(v) <= v_max + _TOLERANCE
    with np.errstate(invalid="ignore", divide="ignore"):
        for t, j in zip(durations, jerks):
            end = a + t * j
            crossing = (a * end < 0) & (j != 0)
            turning = v - a * a / (2 * np.where(j != 0, j, 1.0))
            ok &= ~crossing | (np.abs(turning) <= v_max + _TOLERANCE)
            v, a = v + t * (a + t * j / 2), end
            ok &= np.abs(v) <= v_max + _TOLERANCE
    return ok


def _quartic_roots(c3, c2, c1, c0) -> np.ndarray:
    """``(4, lanes)`` real roots of ``x⁴ + c3·x³ + c2·x² + c1·x + c0`` (NaN where a root is
    complex), by Ferrari's method in real arithmetic, each polished by four Newton steps.

    With ``x = y − c3/4`` the quartic is ``y⁴ + p·y² + q·y + r``; its resolvent cubic
    ``m³ + p·m² + (p²/4 − r)·m − q²/8`` always has a root ``m ≥ 0`` (negative at zero,
    rising for large ``m``), and with it the quartic splits into the two quadratics
    ``y² ∓ √(2m)·y + p/2 + m ± √(2m)·q/(4m)``. ``q = 0`` is the biquadratic case."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        shift, square = c3 / 4, c3 * c3
        p = c2 - 3 * square / 8
        q = c1 - c3 * c2 / 2 + square * c3 / 8
        r = c0 - c3 * c1 / 4 + square * c2 / 16 - 3 * square * square / 256
        # The resolvent's largest real root, from its depressed form z³ + P·z + Q.
        P, Q = -p * p / 12 - r, -(p**3) / 108 + p * r / 3 - q * q / 8
        discriminant = (Q / 2) ** 2 + (P / 3) ** 3
        root = np.sqrt(np.maximum(discriminant, 0.0))
        one_real = np.cbrt(-Q / 2 + root) + np.cbrt(-Q / 2 - root)
        cosine = np.clip(1.5 * Q / P * np.sqrt(np.maximum(-3 / P, 0.0)), -1.0, 1.0)
        three_real = 2 * np.sqrt(np.maximum(-P / 3, 0.0)) * np.cos(np.arccos(cosine) / 3)
        m = np.maximum(np.where(discriminant >= 0, one_real, three_real) - p / 3, 0.0)
        w = np.sqrt(2 * m)
        roots = np.empty((4, len(c0)))
        for k, sign in enumerate((1.0, -1.0)):
            spread = np.sqrt(-2 * p - 2 * m - sign * q * w / m)
            roots[2 * k], roots[2 * k + 1] = (sign * w + spread) / 2, (sign * w - spread) / 2
        biquadratic = m < 1e-300
        if biquadratic.any():
            spread = np.sqrt(p * p - 4 * r)
            halves = np.sqrt(np.stack([(-p + spread) / 2, (-p - spread) / 2]))
            roots[:, biquadratic] = np.concatenate([halves, -halves])[:, biquadratic]
        roots -= shift
        for _ in range(4):
            value = (((roots + c3) * roots + c2) * roots + c1) * roots + c0
            slope = ((4 * roots + 3 * c3) * roots + 2 * c2) * roots + c1
            roots = roots - np.where(slope != 0, value / slope, 0.0)
    return roots
