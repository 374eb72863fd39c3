"""The reference path of a pallet approach: a G2 curve to a staging pose, then straight in.

Like Nav2's docking server, the approach has two parts. From the truck's pose a
quintic Hermite curve (zero curvature at both ends, so the path is G2 and starts with
the wheel straight) leads to a *staging pose* on the pallet's axis, ``staging_distance``
before the final pose; from there a straight segment along the axis ends at the
*final pose*, where the tine tips are ``target_depth`` past the entry face. A speed
profile along the path (cruise speed, lateral-acceleration limit in curves, creep
speed for the insertion, braking to zero at the end) turns it into a reference the
MPC tracks.

Everything here is plain geometry on samples ``ds`` apart; nothing knows about time
steps or solvers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forkctl.kinematics.params import ForkliftParams
from forkctl.types import Pose2D
from forkctl.world.pallet import EuroPallet

MIN_PROGRESS_SPEED = 0.02
"""The reference never moves slower than this (m/s) until it has reached the end."""

HERMITE_OVERSAMPLE = 2
"""Chords per path sample ``ds`` that measure the curve's arc length."""


@dataclass(frozen=True)
class ApproachShape:
    """The free choices of an approach (the expert's "style").

    Attributes:
        target_depth: tine tips past the entry face at the end of the path, m (success
            needs ≥ 1.05, the carriage face touches the pallet at 1.15; the truck comes
            to rest about 2 cm further than the path ends, so 1.085 centres the window).
        staging_distance: length of the straight insertion run, front axle travel, m.
        tangent_scale: Hermite tangent length as a fraction of the start–staging distance.
        cruise_speed: top speed on the curve, m/s.
        approach_speed: top speed on the straight run before the tines near the pallet, m/s.
        creep_speed: speed once the tine tips are within ``creep_margin`` of the entry face, m/s.
        creep_margin: where the creep starts: tine tips this far before the entry face, m.
        lateral_acceleration: curve speed limit ``v² · |κ| ≤ this``, m/s².
        deceleration: braking used by the profile, m/s².
        stop_deceleration: the gentler braking into the final pose, m/s²; the truck's
            jerk-limited drive cannot stop a creeping truck on a point any harder.
        acceleration: acceleration used by the profile, m/s².
    """

    target_depth: float = 1.085
    staging_distance: float = 2.4
    tangent_scale: float = 0.6
    cruise_speed: float = 1.45
    approach_speed: float = 0.9
    creep_speed: float = 0.45
    creep_margin: float = 0.25
    lateral_acceleration: float = 0.5
    deceleration: float = 0.45
    stop_deceleration: float = 0.25
    acceleration: float = 0.7


def final_pose(
    pallet_pose: Pose2D, shape: ApproachShape, params: ForkliftParams, pallet: EuroPallet
) -> Pose2D:
    """Front-axle pose with the tine tips ``target_depth`` past the entry face, on the axis."""
    x_local = pallet.entry_face_x + shape.target_depth - params.tine_tip
    x, y = pallet_pose.to_world(x_local, 0.0)
    return Pose2D(x, y, pallet_pose.yaw)


_HERMITE = np.array(  # columns h0, h1, h2, h4, h5; rows the coefficients of t⁰ … t⁵
    [
        [1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.5, 0.0, 0.0],
        [-10.0, -6.0, -1.5, -4.0, 10.0],
        [15.0, 8.0, 1.5, 7.0, -15.0],
        [-6.0, -3.0, -0.5, -3.0, 6.0],
    ]
)
"""The quintic Hermite basis: ``h0`` (start point), ``h1`` (start tangent), ``h2`` (start
second derivative), ``h4`` (end tangent), ``h5`` (end point); the end's second derivative
is zero."""
_POWERS = np.arange(6)
_HERMITE_FIRST = _HERMITE[1:] * _POWERS[1:, None]  # d/dt: coefficients of t⁰ … t⁴
_HERMITE_SECOND = _HERMITE_FIRST[1:] * _POWERS[1:5, None]  # d²/dt²: of t⁰ … t³


def _powers(t: np.ndarray) -> np.ndarray:
    """``(len(t), 6)``: ``t⁰ … t⁵`` (``np.vander(t, 6, increasing=True)``, column by column:
    its accumulate costs several times as much)."""
    powers = np.empty((len(t), 6))
    powers[:, 0] = 1.0
    powers[:, 1] = t
    for power in range(2, 6):
        np.multiply(powers[:, power - 1], t, out=powers[:, power])
    return powers


@dataclass
class ReferencePath:
    """A sampled path with a speed profile.

    Attributes:
        s: ``(M,)`` arc length from the start, m.
        x, y: ``(M,)`` front-axle positions, m.
        yaw: ``(M,)`` heading along the path (unwrapped), rad.
        curvature: ``(M,)`` signed curvature, 1/m.
        speed: ``(M,)`` reference speed, m/s (zero at the end).
        staging_s: arc length of the staging pose (start of the straight run), m.
        time: ``(M,)`` time to reach each sample at the reference speed (floored at
            ``MIN_PROGRESS_SPEED`` so that the end is reached in finite time), s.
    """

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    curvature: np.ndarray
    speed: np.ndarray
    staging_s: float
    time: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.time is None:
            pace = 1.0 / np.maximum(0.5 * (self.speed[1:] + self.speed[:-1]), MIN_PROGRESS_SPEED)
            self.time = _running_sum((self.s[1:] - self.s[:-1]) * pace)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @staticmethod
    def plan(
        start: Pose2D,
        pallet_pose: Pose2D,
        shape: ApproachShape = ApproachShape(),
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        ds: float = 0.02,
        start_speed: float = 0.15,
        staging_lead: float | None = None,
        start_curvature: float = 0.0,
    ) -> ReferencePath:
        """The approach from ``start`` into the pallet at ``pallet_pose``.

        Args:
            start_speed: the reference speed at the start (never zero: the truck must get
                going); a replanning caller passes the truck's current speed.
            staging_lead: ``None`` keeps the staging pose where the shape puts it. A
                distance makes the path a function of the start pose for a truck already
                near or on the straight run: the staging pose then stays at least this
                far ahead of the truck's projection onto the pallet's axis, so that a
                truck on the axis gets the straight remainder and one beside it a short
                lane change, continuous with the full approach further out.
            start_curvature: the path's curvature at the start, 1/m (left positive); a
                replanning caller passes the truck's, so that the new path continues
                the turn the truck is in instead of asking for a straight wheel first.
        """
        goal = final_pose(pallet_pose, shape, params, pallet)
        ax, ay = math.cos(goal.yaw), math.sin(goal.yaw)  # the pallet's axis, inwards
        staging_distance = shape.staging_distance
        if staging_lead is not None:
            to_goal = (goal.x - start.x) * ax + (goal.y - start.y) * ay
            staging_distance = min(staging_distance, max(0.0, to_goal - staging_lead))
        staging = (goal.x - staging_distance * ax, goal.y - staging_distance * ay)
        distance = math.hypot(staging[0] - start.x, staging[1] - start.y)
        curve_length = 0.0
        if distance > 1e-3:
            scale = shape.tangent_scale * distance
            c0, s0 = math.cos(start.yaw), math.sin(start.yaw)
            bend = start_curvature * scale**2
            ends = np.array(  # (5, 2): start, its tangent and second derivative, end tangent, end
                [
                    (start.x, start.y),
                    (scale * c0, scale * s0),
                    (-bend * s0, bend * c0),
                    (scale * ax, scale * ay),
                    staging,
                ]
            )
            # Arc length along the curve from chords HERMITE_OVERSAMPLE times finer than ds
            # (the Hermite parameter is not arc length) ...
            t_raw = _grid(1.0, max(50, int(HERMITE_OVERSAMPLE * distance / ds)))
            points = _powers(t_raw) @ (_HERMITE @ ends)
            chords = np.hypot(*(points[1:] - points[:-1]).T)
            s_curve = _running_sum(chords)
            if not (chords > 1e-12).all():  # a standstill of the parameter: np.interp
                keep = np.concatenate([[True], chords > 1e-12])  # needs rising samples
                s_curve, t_raw = s_curve[keep], t_raw[keep]
            curve_length = float(s_curve[-1])
        length = curve_length + staging_distance
        s = _grid(length, max(2, int(math.ceil(length / ds)) + 1))
        n_curve = int(s.searchsorted(curve_length)) if curve_length else 0
        x, y, yaw, kappa = np.empty((4, len(s)))
        if n_curve:
            # ... and the samples on the curve itself, where the parameter reaches their
            # arc length: position, heading and curvature from the exact derivatives.
            powers = _powers(np.interp(s[:n_curve], s_curve, t_raw))
            x[:n_curve], y[:n_curve] = (powers @ (_HERMITE @ ends)).T
            dx, dy = (powers[:, :5] @ (_HERMITE_FIRST @ ends)).T
            ddx, ddy = (powers[:, :4] @ (_HERMITE_SECOND @ ends)).T
            yaw[:n_curve] = np.arctan2(dy, dx)
            kappa[:n_curve] = (dx * ddy - dy * ddx) / np.maximum(np.hypot(dx, dy), 1e-9) ** 3
        along = s[n_curve:] - curve_length  # the straight run: from the staging pose on
        x[n_curve:] = staging[0] + along * ax
        y[n_curve:] = staging[1] + along * ay
        yaw[n_curve:] = goal.yaw
        kappa[n_curve:] = 0.0
        yaw = _unwrap(yaw)
        yaw += 2 * math.pi * round((start.yaw - yaw[0]) / (2 * math.pi))
        staging_s = float(s[-1] - staging_distance)
        speed = _speed_profile(s, kappa, staging_s, shape, start_speed)
        return ReferencePath(s, x, y, yaw, kappa, speed, staging_s)

    def project(self, x: float, y: float, hint: int = 0, window: int = 400) -> int:
        """Index of the path sample nearest to ``(x, y)``, searched from ``hint`` onwards."""
        lo = max(0, hint - 25)
        hi = min(len(self.s), hint + window)
        d2 = (self.x[lo:hi] - x) ** 2 + (self.y[lo:hi] - y) ** 2
        return lo + int(d2.argmin())

    def sample(self, s: np.ndarray) -> np.ndarray:
        """``(len(s), 4)`` rows ``[x, y, yaw, speed]`` at arc lengths ``s`` (clamped to the
        path's ends): ``np.interp`` of each column, which for the horizon's few points
        costs less than any one-pass formula."""
        rows = np.empty((len(s), 4))
        for column, values in enumerate((self.x, self.y, self.yaw, self.speed)):
            rows[:, column] = np.interp(s, self.s, values)
        return rows

    def walk(self, index: int, dt: float, steps: int) -> np.ndarray:
        """``(steps + 1, 4)`` references from sample ``index`` on, ``dt`` apart in time."""
        times = self.time[index] + dt * np.arange(steps + 1)
        return self.sample(np.interp(times, self.time, self.s))

    def errors(self, pose: Pose2D, index: int) -> tuple[float, float]:
        """Lateral (m, left positive) and heading (rad) error of ``pose`` at sample ``index``."""
        c, s = math.cos(self.yaw[index]), math.sin(self.yaw[index])
        dx, dy = pose.x - self.x[index], pose.y - self.y[index]
        heading = math.remainder(pose.yaw - self.yaw[index], 2 * math.pi)
        return -s * dx + c * dy, heading


def _unwrap(angles: np.ndarray) -> np.ndarray:
    """``np.unwrap(angles)``, without its modulo where no step jumps by π or more (a
    densely sampled heading, almost always)."""
    if not (np.abs(angles[1:] - angles[:-1]) < math.pi).all():
        return np.unwrap(angles)
    return angles


def _speed_profile(
    s: np.ndarray,
    kappa: np.ndarray,
    staging_s: float,
    shape: ApproachShape,
    start_speed: float = 0.15,
) -> np.ndarray:
    """Cruise, slow in curves, creep on the insertion run, stop at the end; accel/decel
    bounded. ``s`` rises, so each zone is a suffix of the samples."""
    limit = np.sqrt(shape.lateral_acceleration / np.maximum(np.abs(kappa), 1e-9))
    np.minimum(limit, shape.cruise_speed, out=limit)
    for zone_start, zone_speed in (
        (staging_s, shape.approach_speed),
        (s[-1] - (shape.target_depth + shape.creep_margin), shape.creep_speed),
    ):
        zone = limit[s.searchsorted(zone_start) :]
        np.minimum(zone, zone_speed, out=zone)
    limit[-1] = 0.0
    ds = s[1:] - s[:-1]
    braking = np.full(len(ds), shape.deceleration)
    braking[s[:-1].searchsorted(s[-1] - shape.target_depth) :] = shape.stop_deceleration
    # Braking, v_i² ≤ v_{i+1}² + 2·a_i·ds_i from the end back, and then acceleration from
    # the start, v_i² ≤ v_{i−1}² + 2·a·ds_{i−1}, each a min-plus recurrence in v²: with
    # the budget's running sum B_i = Σ_{k<i} 2·a_k·ds_k, the first is
    # v_i² = min_{j ≥ i}(L_j² + B_j) − B_i and the second v_i² = min_{j ≤ i}(L_j² − B_j)
    # + B_i: a running minimum each, not a loop over the samples.
    budget = _running_sum(2 * braking * ds)
    squared = np.minimum.accumulate((limit**2 + budget)[::-1])[::-1] - budget
    squared[0] = min(squared[0], start_speed**2)
    budget = _running_sum(2 * shape.acceleration * ds)
    squared = np.minimum.accumulate(squared - budget) + budget
    return np.sqrt(np.maximum(squared, 0.0))


def _running_sum(steps: np.ndarray) -> np.ndarray:
    """``[0, steps₀, steps₀ + steps₁, …]``: one longer than ``steps``."""
    total = np.empty(len(steps) + 1)
    total[0] = 0.0
    steps.cumsum(out=total[1:])
    return total


def _grid(stop: float, n: int) -> np.ndarray:
    """``np.linspace(0.0, stop, n)``, bit for bit, without its argument handling."""
    grid = np.arange(n) * (stop / (n - 1))
    grid[-1] = stop
    return grid
