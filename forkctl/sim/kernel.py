"""The batch simulator's step compiled, lane by lane: ``BatchKinematicSim(backend="numba")``.

``BatchKinematicSim`` steps its lanes in numpy, a fixed number of array operations a
step; its cost is the work of every closed form on every lane. Compiled, a lane is
settled as soon as its answer is known: the first valid profile is the profile, a truck
out of the pallet's reach is not clipped against it. This module holds that step, one
loop over the lanes, compiled by numba where it is installed (``pip install
'forkctl[fast]'``):

- the commands' clipping, scaling and counting of ``BatchKinematicSim.step``;
- the set-point shaping of ``BatchSetpointShaper``: its closed forms in the same order
  of operations, and the same hand-over to ruckig for the lanes they do not solve (the
  caller's, between ``shape_and_step`` and ``step_given``). Four things differ, none in
  what a lane does: the swivel profile with the acceleration held on the way up alone
  is solved here too (the numpy shaper hands it to ruckig; its last ramp solves
  ``(s·(s + a_max/j_max))² = c``, two square roots); only the profiles whose first jerk
  points from where braking now would stop towards the target are solved (the other
  sign is not shorter: the same choice as trying both on four million random states;
  both are tried within 1e-9 rad of that point, or where the first fails); the kinds of
  profile of a sign are tried one at a time, the lane's last kind first, and the first
  valid one is taken (``_position_one_sign``: of one sign, only two kinds were ever
  valid together, and there both are asked); and roots below ``_NEGATIVE`` are refused
  without polishing;
- the noise: four draws a step of each lane's generator (``forkctl.sim.draws``:
  numpy's PCG64 and ziggurat on the generator's words), as the single simulator draws
  them: numpy's stream to the bit, with no generator object a lane and no refill
  between steps;
- the actuator lags, the exact arc and the measured twist of ``BatchKinematicSim.step``,
  the sines and cosines of each substep turned on from the last ones by the Taylor
  series of the small angle (exact to the last bit below ``_TAYLOR``);
- the judging of ``BatchKinematicSim._judge``: the pallet's contact and success tests
  (``check_lanes``, ``box_areas``), the workspace and the time limit, the heading in the
  pallet's frame from the turned-on cosine and sine and the pallet's (kept at reset);
  the tines' pockets are clipped only where the rest of success (face, depth,
  standstill) holds.

numba counts references to its arrays with atomic adds, in every call that passes one,
every tuple that holds one and every view; in this step they cost as much as the
arithmetic. The two entry points take their arrays unmanaged (``compiled.unmanaged``:
no reference counted inside, the caller holds them), and the per-lane code reads its
arrays by index and keeps its scratch in place. Without numba the functions are plain
Python and are not used.

The two backends' lanes agree to a few 1e-15 m over the experts' runs, and each is the
single simulator to 1e-9 m (``tests/test_batch.py``); the compiled shaping is ruckig's on
random states, more of which it solves than the numpy shaper (``tests/test_shaping.py``);
the compiled draws and seeding are numpy's (``tests/test_seeding.py``).
"""

from __future__ import annotations

import math

import numpy as np

from forkctl.kinematics.actuators import advance
from forkctl.kinematics.shaping import _TOLERANCE  # the shaper's slack of its checks
from forkctl.sim.compiled import compiled, inlined, unmanaged
from forkctl.sim.draws import standard_normal
from forkctl.types import Outcome

_INF = math.inf
_BESIDE_STOP = 1e-9  # rad: this near the braking point, both signs of the first jerk are tried
_TAYLOR = 0.01  # rad: below this, a small angle's sine and cosine by their Taylor series
# The Taylor coefficients of sine and cosine, 1/3!, 1/5!, 1/7! and 1/2!, 1/4!, 1/6!, 1/8!.
_S3, _S5, _S7 = 1.0 / 6.0, 1.0 / 120.0, 1.0 / 5040.0
_C2, _C4, _C6, _C8 = 0.5, 1.0 / 24.0, 1.0 / 720.0, 1.0 / 40320.0
# The rows of ``_shape``'s scratch (8, 7): each profile's durations, then its jerks.
_DRIVE, _FIRST, _SECOND, _CANDIDATE = 0, 2, 4, 6
_SEGMENTS = 7  # of a swivel profile
_NEGATIVE = -1e-6  # a root below this is no duration, polished or not (Ferrari errs far less)
# The kinds of swivel profile of one sign (``_position_one_sign``): the one that reaches
# no limit, the acceleration held on the way down, on the way up, the cruise at the
# velocity limit, the acceleration held both ways. After a lane's last kind the others
# are tried cheap first; ``_OVERLAP``: the one pair seen valid at once (the first shorter).
_NO_LIMIT, _HELD_DOWN, _HELD_UP, _CRUISE, _HELD_BOTH = range(5)
_KINDS = (_HELD_UP, _CRUISE, _HELD_BOTH, _NO_LIMIT, _HELD_DOWN)
_OVERLAP = (_NO_LIMIT, _HELD_UP)
_RUNNING, _SUCCESS, _TIMEOUT, _OUT, _COLLISION = (  # the batch's outcome codes
    tuple(Outcome).index(o)
    for o in (
        Outcome.RUNNING,
        Outcome.SUCCESS,
        Outcome.TIMEOUT,
        Outcome.OUT_OF_WORKSPACE,
        Outcome.COLLISION,
    )
)


# -- the set-point shaping ---------------------------------------------------------------------
@compiled
def _floor0(x):
    """``np.maximum(x, 0.0)``: NaN stays NaN."""
    return 0.0 if x < 0.0 else x


_advance = compiled(advance)  # the one integrator of ruckig's profiles, compiled


@compiled
def _velocity_profile(v0, a0, vf, a_max, j_max):
    """``shaping._velocity_profile`` for one lane: ``(total, solved, d0, d1, d2, j)``, the
    shortest valid profile's durations (zeros where none), its jerks ``j, 0, −j``."""
    best, d0, d1, d2, jerk = _INF, 0.0, 0.0, 0.0, 0.0
    for k in range(2):
        sign = 1.0 if k == 0 else -1.0
        j = sign * j_max
        # No plateau: the peak acceleration j·T2 is reached at T1 = T2 − a0/j.
        t2 = np.sqrt((vf - v0) / j + a0 * a0 / (2 * j_max * j_max))
        t1 = t2 - a0 / j
        if np.isfinite(t2) and t1 >= -_TOLERANCE and j_max * t2 <= a_max + _TOLERANCE:
            e0, e2 = _floor0(t1), _floor0(t2)
            total = e0 + 0.0 + e2
            if total < best:
                best, d0, d1, d2, jerk = total, e0, 0.0, e2, j
        # A plateau at ±a_max between the ramps.
        up, hold, down, _ = _held_phase(v0, a0, vf, sign, a_max, j_max)
        if up >= -_TOLERANCE and hold >= -_TOLERANCE:
            e0, e1 = _floor0(up), _floor0(hold)
            total = e0 + e1 + down
            if total < best:
                best, d0, d1, d2, jerk = total, e0, e1, down, j
    solved = np.isfinite(best) and abs(a0) <= a_max + _TOLERANCE
    return best, solved, d0, d1, d2, jerk


@compiled
def _held_phase(v0, a0, vf, sign, a_max, j_max):
    """``shaping._held_phase`` for one lane: its raw durations and first jerk (the others
    are 0 and minus it)."""
    j = sign * j_max
    up = (sign * a_max - a0) / j
    gained = a0 * up + 0.5 * j * up * up + sign * a_max * a_max / (2 * j_max)
    return up, (vf - v0 - gained) / (sign * a_max), a_max / j_max, j


@compiled
def _travel(d0, d1, d2, j, v0, a0):
    """The distance of the three segments of jerk ``j, 0, −j`` from ``(v0, a0)``."""
    p, v, a = _advance(0.0, v0, a0, d0, j)
    p, v, a = _advance(p, v, a, d1, 0.0)
    return _advance(p, v, a, d2, -j)[0]


@compiled
def _within_velocity(v0, a0, scratch, row, v_max):
    """``shaping._within_velocity`` for one lane's profile ``scratch[row]`` (its jerks in
    the next row)."""
    v, a = v0, a0
    if not abs(v) <= v_max + _TOLERANCE:
        return False
    for i in range(_SEGMENTS):
        t, j = scratch[row, i], scratch[row + 1, i]
        end = a + t * j
        if a * end < 0 and j != 0:
            if not abs(v - a * a / (2 * j)) <= v_max + _TOLERANCE:
                return False
        v, a = v + t * (a + t * j / 2), end
        if not abs(v) <= v_max + _TOLERANCE:
            return False
    return True


@compiled
def _keep(best, scratch, into, v0, a0, v_max):
    """``_Profile.keep`` for one lane whose candidate (``scratch``'s row ``_CANDIDATE``) is
    valid: its durations floored at zero; copied to row ``into`` where it is shorter than
    ``best`` and keeps within ``±v_max``. Returns the best total."""
    total = 0.0
    for i in range(_SEGMENTS):
        duration = _floor0(scratch[_CANDIDATE, i])
        scratch[_CANDIDATE, i] = duration
        total = duration if i == 0 else total + duration
    if total < best and _within_velocity(v0, a0, scratch, _CANDIDATE, v_max):
        for i in range(_SEGMENTS):
            scratch[into, i] = scratch[_CANDIDATE, i]
            scratch[into + 1, i] = scratch[_CANDIDATE + 1, i]
        return total
    return best


@compiled
def _clear(scratch, row):
    """A profile's durations and jerks, ``scratch``'s rows ``row`` and ``row + 1``, zeroed."""
    for i in range(_SEGMENTS):
        scratch[row, i] = 0.0
        scratch[row + 1, i] = 0.0


@compiled
def _polish(x, c3, c2, c1, c0):
    """Four Newton steps on ``x⁴ + c3·x³ + c2·x² + c1·x + c0`` (NaN, a complex root, stays
    NaN without them)."""
    if not x >= _NEGATIVE:  # NaN, or a negative duration, refused whatever the polish
        return x
    for _ in range(4):
        value = (((x + c3) * x + c2) * x + c1) * x + c0
        slope = ((4 * x + 3 * c3) * x + 2 * c2) * x + c1
        x = x - (value / slope if slope != 0 else 0.0)
    return x


@compiled
def _quartic_roots(c3, c2, c1, c0):
    """``shaping._quartic_roots`` for one quartic: its four roots, NaN where complex."""
    shift, square = c3 / 4, c3 * c3
    p = c2 - 3 * square / 8
    q = c1 - c3 * c2 / 2 + square * c3 / 8
    r = c0 - c3 * c1 / 4 + square * c2 / 16 - 3 * square * square / 256
    P, Q = -p * p / 12 - r, -(p * p * p) / 108 + p * r / 3 - q * q / 8
    third = P / 3
    discriminant = (Q / 2) * (Q / 2) + third * third * third
    if discriminant >= 0:
        root = np.sqrt(discriminant)
        m = np.cbrt(-Q / 2 + root) + np.cbrt(-Q / 2 - root)
    else:
        cosine = 1.5 * Q / P * np.sqrt(_floor0(-3 / P))
        cosine = -1.0 if cosine < -1.0 else (1.0 if cosine > 1.0 else cosine)
        m = 2 * np.sqrt(_floor0(-P / 3)) * np.cos(np.arccos(cosine) / 3)
    m = _floor0(m - p / 3)
    if m < 1e-300:  # the biquadratic case
        spread = np.sqrt(p * p - 4 * r)
        high, low = np.sqrt((-p + spread) / 2), np.sqrt((-p - spread) / 2)
        roots = (high, low, -high, -low)
    else:
        w = np.sqrt(2 * m)
        plus = np.sqrt(-2 * p - 2 * m - q * w / m)
        minus = np.sqrt(-2 * p - 2 * m + q * w / m)
        roots = ((w + plus) / 2, (w - plus) / 2, (-w + minus) / 2, (-w - minus) / 2)
    return (
        _polish(roots[0] - shift, c3, c2, c1, c0),
        _polish(roots[1] - shift, c3, c2, c1, c0),
        _polish(roots[2] - shift, c3, c2, c1, c0),
        _polish(roots[3] - shift, c3, c2, c1, c0),
    )


@compiled
def _set(scratch, segment, duration, jerk):
    """The candidate's ``segment``: its duration and jerk."""
    scratch[_CANDIDATE, segment] = duration
    scratch[_CANDIDATE + 1, segment] = jerk


@compiled
def _position_one_sign(sign, v0, a0, distance, limits, powers, braking, scratch, into, hint):
    """The best profile of ``_position_profile`` whose first jerk is ``j = sign·j_max``,
    into ``scratch``'s rows ``into`` (durations) and ``into + 1`` (jerks): ``(total,
    kind)``, total inf where none. ``limits``: ``_shape``'s; ``powers``: j², j³, j⁴,
    a_max² of each sign, ``braking``: ``braking_profiles``, the row of ``sign`` read.

    The kinds are tried ``hint`` first (the lane's last one), then in ``_KINDS``' order,
    and the first that gives a valid profile gives the profile: of one sign, no two kinds
    were valid at once on 48 million random and edge states but the two of ``_OVERLAP``
    (on about one in 300,000 edge states; the one without a limit is then the shorter),
    and there both are asked."""
    best, kind = _INF, hint
    for k in range(len(_KINDS) + 1):  # the hint, then the others in order
        kind = hint if k == 0 else _KINDS[k - 1]
        if k > 0 and kind == hint:
            continue
        best = _kind(kind, sign, v0, a0, distance, limits, powers, braking, scratch, into)
        if best < _INF:
            break
    if kind == _OVERLAP[1] and best < _INF:
        shorter = _no_limit(sign, v0, a0, distance, limits, powers, scratch, into, best)
        if shorter < best:
            best, kind = shorter, _OVERLAP[0]
    return best, kind


@inlined
def _kind(kind, sign, v0, a0, distance, limits, powers, braking, scratch, into):
    """The profile of ``kind`` (``_KINDS``) and ``sign`` into row ``into``: its total (inf:
    none valid)."""
    if kind == _NO_LIMIT:
        return _no_limit(sign, v0, a0, distance, limits, powers, scratch, into, _INF)
    if kind == _HELD_DOWN:
        return _held_on_the_way_down(sign, v0, a0, distance, limits, powers, scratch, into)
    if kind == _HELD_UP:
        return _held_on_the_way_up(sign, v0, a0, distance, limits, powers, scratch, into, _INF)
    if kind == _CRUISE:
        return _at_the_velocity_limit(sign, v0, a0, distance, limits, braking, scratch, into)
    return _held_both_ways(sign, v0, a0, distance, limits, scratch, into)


@compiled
def _no_limit(sign, v0, a0, distance, limits, powers, scratch, into, best):
    """``_position_one_sign``'s profile that reaches no limit, kept into row ``into``
    where shorter than ``best``; returns the best total."""
    k = 0 if sign > 0 else 1
    j2, j3, j4 = powers[k, 0], powers[k, 1], powers[k, 2]
    v_max, a_max, j_max = limits[2], limits[3], limits[4]
    j = sign * j_max
    # Jerk j for T0, −j for t, j for T6, no limit reached: a quartic in t.
    w = 2 * j * v0 - a0 * a0
    a03 = a0 * a0 * a0
    roots = _quartic_roots(
        0.0,
        2 * w / j2,
        4 * (a03 - 3 * a0 * j * v0 - 3 * j * j * distance) / (3 * j3),
        -w * w / (4 * j4),
    )
    c = a0 * a0 / (2 * j) - v0
    for t in roots:
        first = (j * t * t - 2 * a0 * t + c) / (2 * j * t)
        last = (j * t * t - c) / (2 * j * t)
        peak, trough = (j * t * t + c) / (2 * t), (c - j * t * t) / (2 * t)
        if (
            t > 0
            and first >= -_TOLERANCE
            and last >= -_TOLERANCE
            and abs(peak) <= a_max + _TOLERANCE
            and abs(trough) <= a_max + _TOLERANCE
        ):
            _clear(scratch, _CANDIDATE)
            _set(scratch, 0, first, j)
            _set(scratch, 1, t, -j)
            _set(scratch, 2, last, j)
            best = _keep(best, scratch, into, v0, a0, v_max)
    return best


@compiled
def _held_on_the_way_down(sign, v0, a0, distance, limits, powers, scratch, into):
    """``_position_one_sign``'s profile with the acceleration held on the way down alone,
    into row ``into``; returns its total (inf: none valid)."""
    k = 0 if sign > 0 else 1
    j2, j3, j4, a_max2 = powers[k, 0], powers[k, 1], powers[k, 2], powers[k, 3]
    v_max, a_max, j_max = limits[2], limits[3], limits[4]
    j = sign * j_max
    best = _INF
    a03 = a0 * a0 * a0
    # Jerk j for u, −j down to −sign·a_max, held, j back to zero: a quartic in u.
    c3 = 2 * (sign * a_max + 2 * a0) / j
    c2 = (a_max2 + 6 * a_max * a0 * sign + 5 * a0 * a0 + 2 * j * v0) / j2
    c1 = (
        2
        * (
            a_max2 * a0
            + 2 * a_max * a0 * a0 * sign
            + 2 * a_max * j * sign * v0
            + a03
            + 2 * a0 * j * v0
        )
        / j3
    )
    c0 = (
        6 * a_max2 * a0 * a0
        + 12 * a_max2 * j * v0
        + 8 * a_max * a03 * sign
        + 24 * a_max * a0 * j * sign * v0
        - 24 * a_max * j * j * sign * distance
        + 3 * (a03 * a0)
        + 12 * a0 * a0 * j * v0
        + 12 * j * j * v0 * v0
    ) / (12 * j4)
    ramp = a_max / j_max
    for u in _quartic_roots(c3, c2, c1, c0):
        down = u + (a0 + sign * a_max) / j
        hold = (2 * j * j * u * u + 4 * a0 * j * u + a0 * a0 + 2 * j * v0 - 2 * a_max2) / (
            2 * a_max * j * sign
        )
        if (
            u >= -_TOLERANCE
            and down >= -_TOLERANCE
            and hold >= -_TOLERANCE
            and abs(a0 + j * u) <= a_max + _TOLERANCE
        ):
            _clear(scratch, _CANDIDATE)
            _set(scratch, 0, u, j)
            _set(scratch, 1, down, -j)
            _set(scratch, 2, hold, 0.0)
            _set(scratch, 3, ramp, j)
            best = _keep(best, scratch, into, v0, a0, v_max)
    return best


@compiled
def _held_on_the_way_up(sign, v0, a0, distance, limits, powers, scratch, into, best):
    """``_position_one_sign``'s profile with the acceleration held on the way up alone
    (the numpy shaper leaves it to ruckig), kept into row ``into`` where it is shorter
    than ``best``; returns the best total."""
    k = 0 if sign > 0 else 1
    j2, j4, a_max2 = powers[k, 0], powers[k, 2], powers[k, 3]
    v_max, a_max, j_max = limits[2], limits[3], limits[4]
    j, ramp, a03 = sign * j_max, a_max / j_max, a0 * a0 * a0
    # Jerk j up to sign·a_max, held, −j down to a peak short of the limit, j back to zero.
    # With r = a_max/j_max the last ramp's duration s solves (s·(s + r))² = −c0: two
    # square roots, no quartic (r is ``ramp``).
    held = sign * a_max
    up = (held - a0) / j
    c0 = -(
        6 * a_max2 * a0 * a0
        - 12 * a_max2 * j * v0
        + 24 * held * distance * j2
        - 8 * held * a03
        + 24 * held * a0 * j * v0
        + 3 * (a03 * a0)
        - 12 * a0 * a0 * j * v0
        + 12 * j2 * v0 * v0
    ) / (12 * j4)
    product = np.sqrt(-c0)  # NaN where no real root
    last = 2 * product / (ramp + np.sqrt(ramp * ramp + 4 * product))  # without cancellation
    reached = v0 + a0 * up + 0.5 * j * up * up
    hold = (j * last * last - 0.5 * held * ramp - reached) / held
    if up >= -_TOLERANCE and hold >= -_TOLERANCE and last <= ramp + _TOLERANCE:
        _clear(scratch, _CANDIDATE)
        _set(scratch, 0, up, j)
        _set(scratch, 1, hold, 0.0)
        _set(scratch, 2, last + ramp, -j)
        _set(scratch, 6, last, j)
        best = _keep(best, scratch, into, v0, a0, v_max)
    return best


@compiled
def _at_the_velocity_limit(sign, v0, a0, distance, limits, braking, scratch, into):
    """``_position_one_sign``'s profile at the velocity limit on the way: to it, a cruise,
    the braking from it; into row ``into``, its total returned (inf: none valid)."""
    k = 0 if sign > 0 else 1
    v_max, a_max, j_max = limits[2], limits[3], limits[4]
    best = _INF
    cruise_speed = sign * v_max
    _, up_ok, d0, d1, d2, j_up = _velocity_profile(v0, a0, cruise_speed, a_max, j_max)
    cruise = (distance - (_travel(d0, d1, d2, j_up, v0, a0) + braking[k, 7])) / cruise_speed
    if up_ok and braking[k, 6] != 0 and cruise >= -_TOLERANCE:
        _set(scratch, 0, d0, j_up)
        _set(scratch, 1, d1, 0.0)
        _set(scratch, 2, d2, -j_up)
        _set(scratch, 3, cruise, 0.0)
        for i in range(3):
            _set(scratch, 4 + i, braking[k, i], braking[k, 3 + i])
        best = _keep(best, scratch, into, v0, a0, v_max)
    return best


@compiled
def _held_both_ways(sign, v0, a0, distance, limits, scratch, into):
    """``_position_one_sign``'s profiles with the acceleration limit held both ways (the
    distance a quadratic in the peak velocity), the shorter into row ``into``; returns
    its total (inf: none valid)."""
    v_max, a_max, j_max = limits[2], limits[3], limits[4]
    best = _INF
    at_low = _both_held(v0, a0, -v_max, sign, a_max, j_max)
    at_zero = _both_held(v0, a0, 0.0, sign, a_max, j_max)
    at_high = _both_held(v0, a0, v_max, sign, a_max, j_max)
    curvature, slope = (at_low + at_high) / 2 - at_zero, (at_high - at_low) / 2
    offset = at_zero - distance
    root = np.sqrt(slope * slope - 4 * curvature * offset)
    for branch in (1.0, -1.0):
        peak = v_max * (-slope + branch * root) / (2 * curvature)
        up0, up1, up2, j_up = _held_phase(v0, a0, peak, sign, a_max, j_max)
        down0, down1, down2, j_down = _held_phase(peak, 0.0, 0.0, -sign, a_max, j_max)
        if (
            abs(peak) <= v_max
            and up0 >= -_TOLERANCE
            and up1 >= -_TOLERANCE
            and up2 >= -_TOLERANCE
            and down0 >= -_TOLERANCE
            and down1 >= -_TOLERANCE
            and down2 >= -_TOLERANCE
        ):
            _set(scratch, 0, up0, j_up)
            _set(scratch, 1, up1, 0.0)
            _set(scratch, 2, up2, -j_up)
            _set(scratch, 3, 0.0, 0.0)
            _set(scratch, 4, down0, j_down)
            _set(scratch, 5, down1, 0.0)
            _set(scratch, 6, down2, -j_down)
            best = _keep(best, scratch, into, v0, a0, v_max)
    return best


@compiled
def _both_held(v0, a0, peak, sign, a_max, j_max):
    """The distance of the two held phases through ``peak`` (``both_held``'s third part)."""
    up0, up1, up2, j_up = _held_phase(v0, a0, peak, sign, a_max, j_max)
    down0, down1, down2, j_down = _held_phase(peak, 0.0, 0.0, -sign, a_max, j_max)
    return _travel(up0, up1, up2, j_up, v0, a0) + _travel(down0, down1, down2, j_down, peak, 0.0)


@compiled
def _sample(scratch, row, segments, p0, v0, a0, times, out, column):
    """``shaping._sample`` for one lane's profile of ``segments``, its durations and jerks
    ``scratch``'s rows ``row`` and ``row + 1``: its position (``column`` 0) or velocity
    (1) at ``times`` into ``out``; returns the state at the last time and at the profile's
    end, ``(p, v, a)`` each. The segments are walked once, in order, as the times rise."""
    p, v, a = p0, v0, a0  # at the start of segment ``at``
    at, start = 0, 0.0
    end = scratch[row, 0]
    last = (p0, v0, a0)
    for k in range(len(times)):
        time = times[k]
        while at < segments and time >= end:
            p, v, a = _advance(p, v, a, scratch[row, at], scratch[row + 1, at])
            start = end
            at += 1
            if at < segments:
                end = start + scratch[row, at]
        if at < segments:
            last = _advance(p, v, a, time - start, scratch[row + 1, at])
        else:  # after the last segment: held, at the final velocity
            last = _advance(p, v, 0.0, time - start, 0.0)
        out[k] = last[column]
    while at < segments:
        p, v, a = _advance(p, v, a, scratch[row, at], scratch[row + 1, at])
        at += 1
    return last, (p, v, a)


@inlined
def _shape(
    lane,
    speed_target,
    swivel_target,
    shaper,
    hints,
    times,
    limits,
    powers,
    braking,
    speeds_out,
    swivels_out,
    scratch,
):
    """``BatchSetpointShaper.profile`` for one lane: its set-points at ``times`` into
    ``speeds_out, swivels_out`` and its state (``shaper``: ``(5, lanes)``) moved on;
    ``False`` where its closed forms do not apply (the state untouched: ruckig's lane).
    ``hints``: ``(lanes,)`` each lane's last kind of swivel profile, tried first and
    updated (a guess only: any kinds give the same profiles). ``limits``: the drive's
    a_max, j_max, the swivel's v_max, a_max, j_max."""
    _, drive_ok, d0, d1, d2, j = _velocity_profile(
        shaper[0, lane], shaper[2, lane], speed_target, limits[0], limits[1]
    )
    if not drive_ok:
        return False
    scratch[_DRIVE, 0], scratch[_DRIVE, 1], scratch[_DRIVE, 2] = d0, d1, d2
    scratch[_DRIVE + 1, 0], scratch[_DRIVE + 1, 1], scratch[_DRIVE + 1, 2] = j, 0.0, -j
    drive_last, drive_end = _sample(
        scratch, _DRIVE, 3, 0.0, shaper[0, lane], shaper[2, lane], times, speeds_out, 1
    )
    if not (abs(drive_end[1] - speed_target) <= 1e-12 and abs(drive_end[2]) <= 1e-9):
        return False
    p0, v0, a0 = shaper[1, lane], shaper[3, lane], shaper[4, lane]
    distance = swivel_target - p0
    _clear(scratch, _FIRST)
    _clear(scratch, _SECOND)
    # The shortest profile's first move is towards the target from where braking now
    # would stop: the other sign is tried only near that point, or where this one fails.
    _, braking_ok, b0, b1, b2, braking_jerk = _velocity_profile(v0, a0, 0.0, limits[3], limits[4])
    ahead = distance - _travel(b0, b1, b2, braking_jerk, v0, a0) if braking_ok else math.nan
    first = second = _INF
    hint = hints[lane]
    first_kind = second_kind = hint
    if not ahead < -_BESIDE_STOP:  # NaN tries both
        first, first_kind = _position_one_sign(
            1.0, v0, a0, distance, limits, powers, braking, scratch, _FIRST, hint
        )
    if not ahead > _BESIDE_STOP or first == _INF:
        second, second_kind = _position_one_sign(
            -1.0, v0, a0, distance, limits, powers, braking, scratch, _SECOND, hint
        )
    if second == _INF and ahead < -_BESIDE_STOP:
        first, first_kind = _position_one_sign(
            1.0, v0, a0, distance, limits, powers, braking, scratch, _FIRST, hint
        )
    total, chosen, kind = first, _FIRST, first_kind
    if second < first:
        total, chosen, kind = second, _SECOND, second_kind
    if abs(distance) < 1e-13 and abs(v0) < 1e-13 and abs(a0) < 1e-12:  # at rest on it
        total = 0.0
        _clear(scratch, chosen)
    if not (np.isfinite(total) and abs(a0) <= limits[3] + _TOLERANCE):
        return False
    swivel_last, swivel_end = _sample(scratch, chosen, _SEGMENTS, p0, v0, a0, times, swivels_out, 0)
    if not (
        abs(swivel_end[0] - swivel_target) <= 1e-12
        and abs(swivel_end[1]) <= 1e-9
        and abs(swivel_end[2]) <= 1e-7
    ):
        return False
    shaper[0, lane], shaper[1, lane] = drive_last[1], swivel_last[0]
    shaper[2, lane] = drive_last[2]
    shaper[3, lane], shaper[4, lane] = swivel_last[1], swivel_last[2]
    hints[lane] = kind
    return True


# -- the truck ---------------------------------------------------------------------------------
@compiled
def _sine_ratio(square):
    """``sin(h)/h`` for ``h² = square``, ``h`` under ``_TAYLOR``: its Taylor series to h⁶
    (products by the coefficients, not quotients: a division costs several products)."""
    return 1.0 - square * (_S3 - square * (_S5 - square * _S7))


@compiled
def _cos_sin(angle):
    """``(cos, sin)`` of ``angle``: a substep's small angles by their Taylor series, exact
    to the last bit below ``_TAYLOR`` (the first term left out is under 1e-22 of the sum),
    others by the library."""
    if abs(angle) <= _TAYLOR:
        square = angle * angle
        sine = angle * _sine_ratio(square)
        return 1.0 - square * (_C2 - square * (_C4 - square * (_C6 - square * _C8))), sine
    return np.cos(angle), np.sin(angle)


@compiled
def _turned(cos_a, sin_a, angle):
    """``(cos, sin)`` of ``a + angle`` from those of ``a`` (``_cos_sin``'s of ``angle``)."""
    cosine, sine = _cos_sin(angle)
    return cos_a * cosine - sin_a * sine, sin_a * cosine + cos_a * sine


@inlined
def _drive(
    lane, speed_setpoints, swivel_setpoints, poses, actuators, twists, noise, lags, truck, dt
):
    """``BatchKinematicSim.step`` after the shaping, for one lane: the actuator lags, the
    exact arc at the mean outputs of each substep, the measured twist. ``actuators``:
    ``(2, lanes)`` speed and swivel outputs; ``noise``: slip, swivel error and the twist's
    two noises; ``lags``: ``a_v, b_v, a_d, b_d``; ``truck``: max swivel, wheelbase.

    The numpy step's sines and cosines of each substep are turned on from the last ones
    here (``_turned``): the heading by half a substep's turn at a time, the swivel by its
    change (the twist's too), so that a step takes four of the library's, not fifty-two;
    the pose differs in round-off only (about 1e-16 m a substep). Returns the cosine and
    sine of the new heading, so turned on (``_judge``'s)."""
    a_v, b_v, a_d, b_d = lags[0], lags[1], lags[2], lags[3]
    limit, wheelbase = truck[0], truck[1]
    per_wheelbase = 1.0 / wheelbase
    slip, swivel_error = noise[0], noise[1]
    speed, swivel = actuators[0, lane], actuators[1, lane]
    x, y, yaw = poses[lane, 0], poses[lane, 1], poses[lane, 2]
    cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
    delta_before = 0.0
    cos_delta = sin_delta = 0.0
    for k in range(len(speed_setpoints)):
        next_speed = a_v * speed + b_v * speed_setpoints[k]
        next_swivel = a_d * swivel + b_d * swivel_setpoints[k]
        next_swivel = -limit if next_swivel < -limit else min(next_swivel, limit)
        v = 0.5 * (1.0 + slip) * (speed + next_speed)
        delta = 0.5 * (swivel + next_swivel) + swivel_error
        if k == 0:
            cos_delta, sin_delta = np.cos(delta), np.sin(delta)
        else:
            cos_delta, sin_delta = _turned(cos_delta, sin_delta, delta - delta_before)
        delta_before = delta
        forward, yaw_rate = v * cos_delta, -v * sin_delta * per_wheelbase
        half = 0.5 * yaw_rate * dt
        if abs(half) <= _TAYLOR:  # sin(h)/h, as sine/h would lose digits near 0
            ratio = _sine_ratio(half * half)
        else:
            ratio = np.sin(half) / half
        chord = forward * dt * ratio
        cos_half, sin_half = _cos_sin(half)  # the heading turned twice by half the turn
        cos_heading = cos_yaw * cos_half - sin_yaw * sin_half
        sin_heading = sin_yaw * cos_half + cos_yaw * sin_half
        x += chord * cos_heading
        y += chord * sin_heading
        yaw += 2.0 * half
        cos_yaw = cos_heading * cos_half - sin_heading * sin_half
        sin_yaw = sin_heading * cos_half + cos_heading * sin_half
        speed, swivel = next_speed, next_swivel
    poses[lane, 0], poses[lane, 1], poses[lane, 2] = x, y, yaw
    actuators[0, lane], actuators[1, lane] = speed, swivel
    # The twist at the swivel now: turned on from the last substep's mean (half its change).
    v, delta = speed * (1.0 + slip), swivel + swivel_error
    cos_delta, sin_delta = _turned(cos_delta, sin_delta, delta - delta_before)
    twists[lane, 0] = v * cos_delta + noise[2]
    twists[lane, 1] = -v * sin_delta / wheelbase + noise[3]
    return cos_yaw, sin_yaw


# -- the pallet's tests ------------------------------------------------------------------------
@compiled
def _clip(x, y, dx, dy, nx, ny, offset, lower, upper, outside):
    """One half-plane ``n · p ≤ offset`` of ``success._clipped_sum`` on the segment from
    ``(x, y)`` along ``(dx, dy)``: the bounds of the part inside, narrowed."""
    along = nx * dx + ny * dy
    room = offset - (nx * x + ny * y)
    if along < 0:
        lower = max(lower, room / along)
    elif along > 0:
        upper = min(upper, room / along)
    elif room < 0:
        outside = True
    return lower, upper, outside


@compiled
def _piece(x, y, dx, dy, lower, upper, outside):
    """A segment's ``x dy − y dx`` along its part ``[lower, upper]`` (0 where none)."""
    lower = min(max(lower, 0.0), 1.0)
    upper = min(max(upper, 0.0), 1.0)
    if upper > lower and not outside:
        ax, ay = x + lower * dx, y + lower * dy
        bx, by = x + upper * dx, y + upper * dy
        return ax * by - bx * ay
    return 0.0


@compiled
def _box_area(corners, part, boxes, box):
    """``success.box_areas`` for one quadrilateral, ``corners[part]`` (counter-clockwise,
    its extents after the corners: ``_check``'s layout), and the box ``boxes[box]``."""
    x0, y0, x1, y1 = boxes[box, 0], boxes[box, 1], boxes[box, 2], boxes[box, 3]
    x_low, x_high = corners[part, 0, 4], corners[part, 0, 5]
    y_low, y_high = corners[part, 1, 4], corners[part, 1, 5]
    if x_high <= x0 or x_low >= x1 or y_high <= y0 or y_low >= y1:  # clear of it
        return 0.0
    xs, ys = corners[part, 0], corners[part, 1]
    if x_low >= x0 and x_high <= x1 and y_low >= y0 and y_high <= y1:  # wholly inside
        total = 0.0
        for k in range(4):
            total += xs[k] * ys[(k + 1) % 4] - xs[(k + 1) % 4] * ys[k]
        return 0.5 * total
    total = 0.0
    for k in range(4):  # the quadrilateral's edges inside the box
        x, y = xs[k], ys[k]
        dx, dy = xs[(k + 1) % 4] - x, ys[(k + 1) % 4] - y
        bounds = (-_INF, _INF, False)
        bounds = _clip(x, y, dx, dy, -1.0, 0.0, -x0, *bounds)
        bounds = _clip(x, y, dx, dy, 1.0, 0.0, x1, *bounds)
        bounds = _clip(x, y, dx, dy, 0.0, -1.0, -y0, *bounds)
        bounds = _clip(x, y, dx, dy, 0.0, 1.0, y1, *bounds)
        total += _piece(x, y, dx, dy, *bounds)
    corners_x, corners_y = (x0, x1, x1, x0), (y0, y0, y1, y1)
    for k in range(4):  # the box's edges inside the quadrilateral
        x, y = corners_x[k], corners_y[k]
        dx, dy = corners_x[(k + 1) % 4] - x, corners_y[(k + 1) % 4] - y
        bounds = (-_INF, _INF, False)
        for h in range(4):  # the quadrilateral's outward normals
            nx, ny = ys[(h + 1) % 4] - ys[h], xs[h] - xs[(h + 1) % 4]
            bounds = _clip(x, y, dx, dy, nx, ny, nx * xs[h] + ny * ys[h], *bounds)
        total += _piece(x, y, dx, dy, *bounds)
    return _floor0(0.5 * total)


@compiled
def _check(x, y, c, s, wheel_speed, geometry, corners):
    """``success.check_lanes`` for one truck at ``(x, y)`` in its pallet's frame, heading
    at the angle of cosine ``c`` and sine ``s`` there: ``(overlaps, area, success)``.
    ``geometry``: ``BatchKinematicSim``'s ``(parts (3, 4, 2), part bounds (3, 4), boxes
    (6, 4), numbers)``; ``corners``: ``(3, 2, 6)`` scratch, each part's four corners' x
    then y, each followed by their least and greatest."""
    parts, part_bounds, boxes, numbers = geometry
    hl, hw, tip, offset = numbers[0], numbers[1], numbers[2], numbers[3]
    tolerance, stop_speed, least_depth = numbers[4], numbers[5], numbers[6]
    # The pallet's corners in the truck frame.
    px_min = py_min = _INF
    px_max = py_max = -_INF
    for k in range(4):
        u = (-hl if k < 2 else hl) - x
        v = (-hw if k % 2 == 0 else hw) - y
        px, py = c * u + s * v, -s * u + c * v
        px_min, px_max = min(px_min, px), max(px_max, px)
        py_min, py_max = min(py_min, py), max(py_max, py)
    overlaps = False
    for part in range(3):
        x_low = y_low = _INF
        x_high = y_high = -_INF
        for k in range(4):
            u, v = parts[part, k, 0], parts[part, k, 1]
            corner_x, corner_y = x + c * u - s * v, y + s * u + c * v
            corners[part, 0, k], corners[part, 1, k] = corner_x, corner_y
            x_low, x_high = min(x_low, corner_x), max(x_high, corner_x)
            y_low, y_high = min(y_low, corner_y), max(y_high, corner_y)
        corners[part, 0, 4], corners[part, 0, 5] = x_low, x_high
        corners[part, 1, 4], corners[part, 1, 5] = y_low, y_high
        x0, x1 = part_bounds[part, 0], part_bounds[part, 1]
        y0, y1 = part_bounds[part, 2], part_bounds[part, 3]
        apart = px_max <= x0 or px_min >= x1 or py_max <= y0 or py_min >= y1
        apart = apart or x_high <= -hl or x_low >= hl or y_high <= -hw or y_low >= hw
        overlaps = overlaps or not apart
    if not overlaps:
        return False, 0.0, False
    correct_face = c > 0.0
    face = 1.0 if correct_face else -1.0
    left_tip = x + c * tip - s * offset
    right_tip = x + c * tip - -s * offset
    depth = min(face * left_tip, face * right_tip) + hl
    stopped = abs(wheel_speed) < stop_speed
    # The tines' pockets decide success alone: asked only where the rest of it holds.
    placed = correct_face and depth >= least_depth and stopped
    area = _box_area(corners, 0, boxes, 0)  # the body over the outline
    in_pockets = placed
    for k in range(2):  # each tine: over the strips, and over the outline and its own pocket
        strips = 0.0
        for b in range(1, 4):
            strip = _box_area(corners, 1 + k, boxes, b)
            strips = strip if b == 1 else strips + strip
        area = area + strips
        if in_pockets:
            over = _box_area(corners, 1 + k, boxes, 0)
            pocket = _box_area(corners, 1 + k, boxes, 4 + k if correct_face else 5 - k)
            in_pockets = over > tolerance and over - pocket <= tolerance
    return True, area, in_pockets


@inlined
def _judge(lane, state, geometry, rules, corners, cos_yaw, sin_yaw):
    """``BatchKinematicSim._judge`` for one lane that has just moved, its heading's cosine
    and sine ``cos_yaw, sin_yaw``. ``rules``: reach², the largest contact area, the
    workspace's x0, x1, y0, y1, the time limit in steps."""
    poses, pallets, actuators, _, steps, outcomes, contact_steps, seen, pallet_axes = state
    tx, ty = poses[lane, 0], poses[lane, 1]
    dx, dy = tx - pallets[lane, 0], ty - pallets[lane, 1]
    if dx * dx + dy * dy <= rules[0]:
        c, s = pallet_axes[lane, 0], pallet_axes[lane, 1]
        # The heading in the pallet's frame, by its cosine and sine (the angles' difference).
        overlaps, area, success = _check(
            c * dx + s * dy,
            -s * dx + c * dy,
            cos_yaw * c + sin_yaw * s,
            sin_yaw * c - cos_yaw * s,
            actuators[0, lane],
            geometry,
            corners,
        )
        touching = overlaps and area > geometry[3][4]
        if touching:
            contact_steps[lane] += 1
            seen[lane] = max(seen[lane], area)
            if area > rules[1]:
                outcomes[lane] = _COLLISION
                return
        if overlaps and success:
            outcomes[lane] = _SUCCESS
            return
    if not (rules[2] <= tx <= rules[3] and rules[4] <= ty <= rules[5]):
        outcomes[lane] = _OUT
    elif steps[lane] >= rules[6]:
        outcomes[lane] = _TIMEOUT


# -- the step ----------------------------------------------------------------------------------
@inlined
def _finish(
    lane,
    speed_setpoints,
    swivel_setpoints,
    state,
    generators,
    sigmas,
    dynamics,
    geometry,
    rules,
    noise,
    corners,
):
    """A lane's step after its shaping: its noise (four draws of its generator, in the
    single simulator's order), the drive, its counters, the judging."""
    poses, _, actuators, twists, steps = state[0], state[1], state[2], state[3], state[4]
    lags, truck, dt = dynamics
    if len(sigmas):
        for i in range(4):
            noise[i] = standard_normal(generators, lane) * sigmas[i]
    cos_yaw, sin_yaw = _drive(
        lane, speed_setpoints, swivel_setpoints, poses, actuators, twists, noise, lags, truck, dt
    )
    steps[lane] += 1
    _judge(lane, state, geometry, rules, corners, cos_yaw, sin_yaw)


@compiled
def shape_and_step(
    commands,
    shaper,
    hints,
    shaping,
    state,
    generators,
    sigmas,
    dynamics,
    geometry,
    rules,
    pending,
    work,
):
    """One control period of the running lanes. ``commands``: ``(actions (lanes, 2),
    scales, targets, clipped, ended)``: the normalized commands; the largest speed and
    swivel; the targets ``(2, lanes)`` (speed, swivel), written (``BatchKinematicSim.step``'s
    clipping and scaling); each run's count of commands beyond ±1, counted on; whether
    each lane's run ended in this step, written. ``hints``, ``shaping``: ``_shape``'s, the
    latter ``(times, limits, powers, braking)``; ``state``: the batch's arrays, in
    ``BatchKinematicSim._kernel_state``'s order; ``work``: scratch, ``(speed set-points,
    swivel set-points (substeps,), profiles (8, 7), corners (3, 2, 6), noise (4,))``.
    The lanes whose shaping is ruckig's are not moved but written to ``pending``, their
    count returned, for ``step_given``. Every array is taken unmanaged (``compiled.unmanaged``)."""
    actions, scales, targets, clipped, ended = unmanaged(commands)
    shaper, hints, times, limits, powers, braking = unmanaged((shaper, hints, *shaping))
    state, generators, sigmas, dynamics = unmanaged((state, generators, sigmas, dynamics))
    geometry, rules, pending = unmanaged((geometry, rules, pending))
    speed_setpoints, swivel_setpoints, scratch, corners, noise = unmanaged(work)
    outcomes = state[5]
    waiting = 0
    for lane in range(len(outcomes)):
        ended[lane] = False
        if outcomes[lane] != _RUNNING:
            continue
        speed, steer = actions[lane, 0], actions[lane, 1]
        if abs(speed) > 1.0 or abs(steer) > 1.0:
            clipped[lane] += 1
        speed = -1.0 if speed < -1.0 else min(speed, 1.0)
        steer = -1.0 if steer < -1.0 else min(steer, 1.0)
        targets[0, lane], targets[1, lane] = speed * scales[0], -steer * scales[1]
        if _shape(
            lane,
            targets[0, lane],
            targets[1, lane],
            shaper,
            hints,
            times,
            limits,
            powers,
            braking,
            speed_setpoints,
            swivel_setpoints,
            scratch,
        ):
            _finish(
                lane,
                speed_setpoints,
                swivel_setpoints,
                state,
                generators,
                sigmas,
                dynamics,
                geometry,
                rules,
                noise,
                corners,
            )
            ended[lane] = outcomes[lane] != _RUNNING
        else:
            pending[waiting] = lane
            waiting += 1
    return waiting


@compiled
def step_given(
    lanes,
    speed_setpoints,
    swivel_setpoints,
    state,
    generators,
    sigmas,
    dynamics,
    geometry,
    rules,
    work,
    ended,
):
    """``shape_and_step`` for ``lanes`` whose set-points ``(steps, len(lanes))`` are given;
    ``ended``: whether each lane's run ended, written for them."""
    lanes, speed_setpoints, swivel_setpoints = unmanaged((lanes, speed_setpoints, swivel_setpoints))
    state, generators, sigmas, dynamics = unmanaged((state, generators, sigmas, dynamics))
    geometry, rules, ended = unmanaged((geometry, rules, ended))
    speeds, swivels, _, corners, noise = unmanaged(work)
    outcomes = state[5]
    for k in range(len(lanes)):
        for i in range(len(speeds)):
            speeds[i], swivels[i] = speed_setpoints[i, k], swivel_setpoints[i, k]
        _finish(
            lanes[k],
            speeds,
            swivels,
            state,
            generators,
            sigmas,
            dynamics,
            geometry,
            rules,
            noise,
            corners,
        )
        ended[lanes[k]] = outcomes[lanes[k]] != _RUNNING
