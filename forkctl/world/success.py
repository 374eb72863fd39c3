"""The success test of the paper, made exact, and contact detection.

Both work in the pallet frame (see ``forkctl.world.pallet``) and return frozen
records with the numbers behind the verdict, so a failed run says why it failed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from forkctl.kinematics.footprint import TruckFootprint
from forkctl.kinematics.params import ForkliftParams
from forkctl.types import Pose2D, SuccessCheck, UserError
from forkctl.world.pallet import EuroPallet

MIN_INSERTION_DEPTH = 1.05
"""Tine tips at least this far past the entry face for a success, m."""
STOP_SPEED = 0.02
"""Below this |wheel speed| the truck counts as stopped, m/s."""
AREA_TOLERANCE = 1e-6
"""Overlaps below this (1 mm²) are round-off, not contact, m²."""


def full_insertion_x(
    params: ForkliftParams = ForkliftParams(),
    pallet: EuroPallet = EuroPallet(),
    margin: float = 0.05,
) -> float:
    """The front axle's x in the pallet frame with the tine tips ``margin`` past
    ``MIN_INSERTION_DEPTH`` (the goal of a pick-up), m; −1.0 m for the defaults."""
    return MIN_INSERTION_DEPTH + margin - pallet.length / 2 - params.tine_tip


def relative_poses(trucks: np.ndarray, pallets: np.ndarray) -> np.ndarray:
    """``relative_pose`` for arrays: ``(..., 3)`` trucks ``(x, y, yaw)`` in the frames of
    ``(..., 3)`` pallets, yaw wrapped to [−π, π)."""
    dx, dy = trucks[..., 0] - pallets[..., 0], trucks[..., 1] - pallets[..., 1]
    c, s = np.cos(pallets[..., 2]), np.sin(pallets[..., 2])
    heading = np.remainder(trucks[..., 2] - pallets[..., 2] + np.pi, 2 * np.pi) - np.pi
    return np.stack([c * dx + s * dy, -s * dx + c * dy, heading], axis=-1)


def relative_pose(pose: Pose2D, frame: Pose2D) -> Pose2D:
    """``pose`` expressed in the frame of ``frame``; yaw wrapped to (−π, π]."""
    x, y = frame.to_local(pose.x, pose.y)
    return Pose2D(x, y, wrap_angle(pose.yaw - frame.yaw))


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to (−π, π]."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class ContactCheck:
    """Overlap of the truck with the pallet's solid parts, m².

    Attributes:
        in_contact: ``area > AREA_TOLERANCE``.
        area: ``tine_area + body_area``.
        tine_area: tines over the block strips (the pockets are free).
        body_area: body over the pallet's outline (the body clears nothing).
    """

    in_contact: bool
    area: float
    tine_area: float
    body_area: float


def _local_polygons(truck: Pose2D, pallet: Pose2D, footprint: TruckFootprint):
    rel = relative_pose(truck, pallet)
    c, s = math.cos(rel.yaw), math.sin(rel.yaw)
    rotation = np.array([[c, -s], [s, c]])
    offset = np.array([rel.x, rel.y])
    shapes = (footprint.left_tine, footprint.right_tine, footprint.body)
    return rel, [shapely.Polygon(corners @ rotation.T + offset) for corners in shapes]


def check_success(
    truck: Pose2D,
    wheel_speed: float,
    pallet_pose: Pose2D,
    params: ForkliftParams = ForkliftParams(),
    pallet: EuroPallet = EuroPallet(),
    footprint: TruckFootprint | None = None,
) -> SuccessCheck:
    """Are both tines in the pockets, through the entry face, ≥ 1.05 m deep, truck stopped?"""
    footprint = footprint or TruckFootprint.from_params(params)
    rel, (left, right, _body) = _local_polygons(truck, pallet_pose, footprint)
    heading_error = rel.yaw
    c, s = math.cos(rel.yaw), math.sin(rel.yaw)
    correct_face = c > 0.0
    # Tine tips in the pallet frame; depth counted from the face the forks point into.
    tip_xs = [rel.x + c * params.tine_tip - s * side * params.tine_offset for side in (1, -1)]
    face_sign = 1.0 if correct_face else -1.0
    insertion_depth = min(face_sign * x + pallet.length / 2 for x in tip_xs)
    lateral_error = rel.y + s * params.fork_heel

    outline = pallet.outline_geometry
    # Left tine into the left pocket when entering through the entry face; mirrored otherwise.
    pockets = pallet.pocket_geometry if correct_face else pallet.pocket_geometry[::-1]
    tines_in_pockets = True
    for tine, pocket in zip((left, right), pockets):
        under = shapely.area(shapely.intersection(tine, outline))
        inside = shapely.area(shapely.intersection(tine, pocket))
        if under <= AREA_TOLERANCE or under - inside > AREA_TOLERANCE:
            tines_in_pockets = False
    stopped = abs(wheel_speed) < STOP_SPEED
    success = (
        correct_face and insertion_depth >= MIN_INSERTION_DEPTH and tines_in_pockets and stopped
    )
    return SuccessCheck(
        success=bool(success),
        correct_face=bool(correct_face),
        insertion_depth=float(insertion_depth),
        lateral_error=float(lateral_error),
        heading_error=float(heading_error),
        tines_in_pockets=bool(tines_in_pockets),
        stopped=bool(stopped),
    )


def check_contact(
    truck: Pose2D,
    pallet_pose: Pose2D,
    params: ForkliftParams = ForkliftParams(),
    pallet: EuroPallet = EuroPallet(),
    footprint: TruckFootprint | None = None,
) -> ContactCheck:
    """Overlap of tines with the block strips and of the body with the pallet, m²."""
    footprint = footprint or TruckFootprint.from_params(params)
    _rel, (left, right, body) = _local_polygons(truck, pallet_pose, footprint)
    strips = pallet.strip_geometry
    tine_area = float(
        shapely.area(shapely.intersection(left, strips))
        + shapely.area(shapely.intersection(right, strips))
    )
    body_area = float(shapely.area(shapely.intersection(body, pallet.outline_geometry)))
    area = tine_area + body_area
    return ContactCheck(area > AREA_TOLERANCE, area, tine_area, body_area)


def overlaps_pallet(
    truck: Pose2D, pallet_pose: Pose2D, footprint: TruckFootprint, pallet: EuroPallet
) -> bool:
    """Whether any part of the truck (body or a tine) overlaps the pallet's outline.

    Exact for rectangles (separating-axis test on the four axes of the two frames),
    after a bounding-circle rejection; plain floats, because the simulator asks every
    step and shapely costs a hundred times more. ``False`` means no contact is possible
    and the tines are not under the pallet.
    """
    dx, dy = truck.x - pallet_pose.x, truck.y - pallet_pose.y
    if dx * dx + dy * dy > (footprint.radius + pallet.radius) ** 2:
        return False
    cp, sp = math.cos(pallet_pose.yaw), math.sin(pallet_pose.yaw)
    tx, ty = cp * dx + sp * dy, -sp * dx + cp * dy  # truck origin in the pallet frame
    yaw = truck.yaw - pallet_pose.yaw
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = pallet.length / 2, pallet.width / 2
    # Pallet corners in the truck frame (inverse transform), for the truck-frame axes.
    pallet_corners = [
        (c * (u - tx) + s * (v - ty), -s * (u - tx) + c * (v - ty))
        for u in (-hl, hl)
        for v in (-hw, hw)
    ]
    for x0, x1, y0, y1 in footprint.part_bounds:
        xs = [p[0] for p in pallet_corners]
        ys = [p[1] for p in pallet_corners]
        if max(xs) <= x0 or min(xs) >= x1 or max(ys) <= y0 or min(ys) >= y1:
            continue
        part_corners = [
            (tx + c * x - s * y, ty + s * x + c * y) for x in (x0, x1) for y in (y0, y1)
        ]
        us = [p[0] for p in part_corners]
        vs = [p[1] for p in part_corners]
        if max(us) <= -hl or min(us) >= hl or max(vs) <= -hw or min(vs) >= hw:
            continue
        return True
    return False


class PlacementError(UserError, ValueError):
    """A pallet placed where the truck starts: no run there means anything (one simulator
    would score it a collision, another a success)."""


def check_placement(
    situation, start: Pose2D, footprint: TruckFootprint, pallet: EuroPallet
) -> None:
    """A ``PlacementError`` where the pallet of ``situation`` overlaps the truck at
    ``start`` (its body or a tine); every vehicle checks it on reset for the situation's
    own start, before anything changes (a start given explicitly, such as a truck placed
    at full insertion, is the caller's)."""
    if overlaps_pallet(start, situation.pallet_pose, footprint, pallet):
        raise PlacementError(
            f"{situation}: the pallet overlaps the truck at its start (x {start.x + 0.0:.2f} "
            f"m, y {start.y + 0.0:.2f} m); place it clear of the truck, as in the documented "
            "domain (|x| ≤ 6 m, −12 ≤ y ≤ −8 m, |θ| ≤ 45°)"
        )


def box_areas(xs: np.ndarray, ys: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``(N,)`` areas of N convex quadrilaterals inside N axis-aligned rectangles, pair by
    pair, in numpy; the same areas as shapely's intersections, to round-off.

    ``xs, ys``: ``(4, N)`` the quadrilaterals' corners, counter-clockwise, corner first
    (so that every operation runs along the N pairs); ``low, high``: ``(2, N)`` the
    rectangles' corners, ``(x, y)`` first.

    A quadrilateral clear of its box's span has none; one wholly inside has its own
    (the shoelace formula). For the others, by Green's theorem the area is
    ½∮(x dy − y dx) over the intersection's boundary, which is the part of each shape's
    edges inside the other: every edge of either is clipped to the other (Liang–Barsky
    against its four half-planes) and the clipped pieces' contributions summed."""
    spans = [(v.min(axis=0), v.max(axis=0)) for v in (xs, ys)]
    apart = np.zeros(xs.shape[1], dtype=bool)
    inside = np.ones(xs.shape[1], dtype=bool)
    for (lowest, highest), lo, hi in zip(spans, low, high):
        apart |= (highest <= lo) | (lowest >= hi)
        inside &= (lowest >= lo) & (highest <= hi)
    x_ends, y_ends = np.roll(xs, -1, axis=0), np.roll(ys, -1, axis=0)
    area = np.where(inside, 0.5 * (xs * y_ends - x_ends * ys).sum(axis=0), 0.0)
    cut = np.flatnonzero(~apart & ~inside)
    if not cut.size:
        return area
    xs, ys, x_ends, y_ends = xs[:, cut], ys[:, cut], x_ends[:, cut], y_ends[:, cut]
    (x0, y0), (x1, y1) = low[:, cut], high[:, cut]
    # The quads' edges clipped to their boxes' half-planes ``normal · p ≤ offset``.
    one, zero = np.ones_like(x0), np.zeros_like(x0)
    box_normals = (np.stack([-one, one, zero, zero]), np.stack([zero, zero, -one, one]))
    total = _clipped_sum(xs, ys, x_ends, y_ends, box_normals, np.stack([-x0, x1, -y0, y1]))
    # The boxes' edges clipped to their quads' half-planes (outward normals for CCW).
    nx, ny = y_ends - ys, xs - x_ends
    corners_x, corners_y = np.stack([x0, x1, x1, x0]), np.stack([y0, y0, y1, y1])
    total += _clipped_sum(
        corners_x,
        corners_y,
        np.roll(corners_x, -1, axis=0),
        np.roll(corners_y, -1, axis=0),
        (nx, ny),
        nx * xs + ny * ys,
    )
    area[cut] = np.maximum(0.5 * total, 0.0)
    return area


def _clipped_sum(xs, ys, x_ends, y_ends, normals, offsets) -> np.ndarray:
    """Σ over the segments ``(xs, ys) → (x_ends, y_ends)`` (``(E, N)`` each) of ``x dy − y dx``
    along the part of each inside every half-plane ``normal · p ≤ offset`` (``normals``:
    ``(nx, ny)``, ``(H, N)`` each; ``offsets`` ``(H, N)``), N pairs at once."""
    dx, dy = (x_ends - xs)[:, None], (y_ends - ys)[:, None]  # (E, 1, N)
    nx, ny = normals
    along = nx * dx + ny * dy  # (E, H, N)
    room = offsets - (nx * xs[:, None] + ny * ys[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = room / along
    lower = np.where(along < 0, t, -np.inf).max(axis=1).clip(0.0, 1.0)
    upper = np.where(along > 0, t, np.inf).min(axis=1).clip(0.0, 1.0)
    outside = ((along == 0) & (room < 0)).any(axis=1)
    keep = (upper > lower) & ~outside
    dx, dy = dx[:, 0], dy[:, 0]
    ax, ay = xs + lower * dx, ys + lower * dy
    bx, by = xs + upper * dx, ys + upper * dy
    return np.where(keep, ax * by - bx * ay, 0.0).sum(axis=0)


@dataclass(frozen=True)
class LaneChecks:
    """``check_contact`` and ``check_success`` of many trucks at once, ``(N,)`` arrays."""

    overlaps: np.ndarray
    """Any part of the truck over the pallet's outline (``overlaps_pallet``)."""
    area: np.ndarray
    """``ContactCheck.area``: tines over the block strips and body over the outline, m²."""
    success: np.ndarray
    """``SuccessCheck.success`` at the given wheel speeds."""


def check_lanes(
    relative: np.ndarray,
    wheel_speeds: np.ndarray,
    params: ForkliftParams,
    pallet: EuroPallet,
    footprint: TruckFootprint,
) -> LaneChecks:
    """The contact and success tests of trucks at poses ``relative`` ``(N, 3)`` in their
    pallets' frames, in numpy (``box_areas``): what ``overlaps_pallet``, ``check_contact``
    and ``check_success`` give one truck at a time, to round-off in the areas."""
    n = len(relative)
    x, y, yaw = relative.T
    c, s = np.cos(yaw), np.sin(yaw)
    # Each part's corners in the pallet frame, (4, N) per axis.
    parts = []
    for shape in (footprint.body, footprint.left_tine, footprint.right_tine):
        u, v = shape[:, :1], shape[:, 1:]
        parts.append((x + c * u - s * v, y + s * u + c * v))
    # The separating-axis test of ``overlaps_pallet`` on every part (the pallet's corners
    # in the truck frame against the part's span, the part's against the pallet's), then
    # areas only for the lanes where a part overlaps the outline.
    hl, hw = pallet.length / 2, pallet.width / 2
    u = np.array([[-hl], [-hl], [hl], [hl]]) - x
    v = np.array([[-hw], [hw], [-hw], [hw]]) - y
    px, py = c * u + s * v, -s * u + c * v
    (px_min, px_max), (py_min, py_max) = ((w.min(axis=0), w.max(axis=0)) for w in (px, py))
    overlaps = np.zeros(n, dtype=bool)
    for (us, vs), (x0, x1, y0, y1) in zip(parts, footprint.part_bounds):
        apart = (px_max <= x0) | (px_min >= x1) | (py_max <= y0) | (py_min >= y1)
        apart |= (us.max(axis=0) <= -hl) | (us.min(axis=0) >= hl)
        apart |= (vs.max(axis=0) <= -hw) | (vs.min(axis=0) >= hw)
        overlaps |= ~apart
    index = np.flatnonzero(overlaps)
    m = len(index)
    c, s, relative = c[index], s[index], relative[index]
    correct_face = c > 0.0
    # The pairs asked about: the body over the outline; each tine over the outline, the
    # three block strips and the pocket it belongs in (the left one's is the right pocket
    # when the forks point out through the back face).
    body, left, right = ((us[:, index], vs[:, index]) for us, vs in parts)

    def bounds(box):  # (2, 2): the box's low and high corner, (x, y) each
        return np.stack([box.min(axis=0), box.max(axis=0)])

    outline, strips = bounds(pallet.outline), [bounds(strip) for strip in pallet.block_strips]
    pockets = [bounds(pocket) for pocket in pallet.pockets]
    pairs = [(body, outline)]
    for k, tine in enumerate((left, right)):
        own = np.where(correct_face, pockets[k][..., None], pockets[1 - k][..., None])
        pairs += [(tine, box) for box in (outline, *strips)]
        pairs.append((tine, own))
    xs = np.concatenate([quad[0] for quad, _ in pairs], axis=1)
    ys = np.concatenate([quad[1] for quad, _ in pairs], axis=1)
    boxes = np.concatenate(
        [np.broadcast_to(np.reshape(box, (2, 2, -1)), (2, 2, m)) for _, box in pairs], axis=2
    )
    low, high = boxes
    areas = box_areas(xs, ys, low, high).reshape(len(pairs), m)
    area = np.zeros(n)
    area[index] = areas[0] + areas[2:5].sum(axis=0) + areas[7:10].sum(axis=0)
    face = np.where(correct_face, 1.0, -1.0)
    tips = [
        relative[:, 0] + c * params.tine_tip - s * side * params.tine_offset for side in (1, -1)
    ]
    depth = np.minimum(face * tips[0], face * tips[1]) + pallet.length / 2
    in_pockets = np.ones(m, dtype=bool)
    for over, pocket in ((areas[1], areas[5]), (areas[6], areas[10])):  # each tine, its pocket
        in_pockets &= (over > AREA_TOLERANCE) & (over - pocket <= AREA_TOLERANCE)
    stopped = np.abs(wheel_speeds[index]) < STOP_SPEED
    success = np.zeros(n, dtype=bool)
    success[index] = correct_face & (depth >= MIN_INSERTION_DEPTH) & in_pockets & stopped
    return LaneChecks(overlaps, area, success)
