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


def box_areas(quads: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(N, B)`` areas of the convex quadrilaterals ``quads`` ``(N, 4, 2)`` (counter-clockwise)
    inside each axis-aligned rectangle of ``boxes`` ``(B, 4, 2)``, in numpy for many trucks
    at once; the same areas as shapely's intersections, to round-off.

    By Green's theorem the area is ½∮(x dy − y dx) over the intersection's boundary, which
    is the part of each shape's edges inside the other: every edge of either is clipped
    to the other (Liang–Barsky against its four half-planes) and the clipped pieces'
    contributions summed."""
    low, high = boxes.min(axis=1), boxes.max(axis=1)  # (B, 2)
    n, b = len(quads), len(boxes)
    # The quads' edges (N, 1, 4) clipped to each box's half-planes (1, B, 1, 4).
    normals = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    offsets = np.stack([-low[:, 0], high[:, 0], -low[:, 1], high[:, 1]], axis=-1)
    ends = np.roll(quads, -1, axis=1)
    total = _clipped_sum(quads[:, None], ends[:, None], normals, offsets[None, :, None, :])
    # Each box's edges (1, B, 4) clipped to each quad's half-planes (N, 1, 1, 4).
    corners = np.stack(
        [low, np.stack([high[:, 0], low[:, 1]], -1), high, np.stack([low[:, 0], high[:, 1]], -1)],
        axis=1,
    )  # (B, 4, 2), counter-clockwise
    edge = ends - quads
    quad_normals = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)  # outward for CCW
    quad_offsets = (quad_normals * quads).sum(axis=-1)  # (N, 4)
    total += _clipped_sum(
        corners[None],
        np.roll(corners, -1, axis=1)[None],
        quad_normals[:, None, None],
        quad_offsets[:, None, None],
    )
    return np.maximum(0.5 * total, 0.0).reshape(n, b)


def _clipped_sum(starts, ends, normals, offsets) -> np.ndarray:
    """Σ over segments ``starts → ends`` ``(…, E, 2)`` of ``x dy − y dx`` along the part of
    each inside every half-plane ``normal · p ≤ offset`` (normals ``(…, H, 2)``, offsets
    ``(…, H)``, broadcast against the segments' ``(…, E)``)."""
    d = ends - starts
    nx, ny = normals[..., 0], normals[..., 1]
    along = nx * d[..., None, 0] + ny * d[..., None, 1]
    room = offsets - (nx * starts[..., None, 0] + ny * starts[..., None, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = room / along
    lower = np.where(along < 0, t, -np.inf).max(axis=-1).clip(0.0, 1.0)
    upper = np.where(along > 0, t, np.inf).min(axis=-1).clip(0.0, 1.0)
    outside = ((along == 0) & (room < 0)).any(axis=-1)
    keep = (upper > lower) & ~outside
    ax, ay = starts[..., 0] + lower * d[..., 0], starts[..., 1] + lower * d[..., 1]
    bx, by = starts[..., 0] + upper * d[..., 0], starts[..., 1] + upper * d[..., 1]
    return np.where(keep, ax * by - bx * ay, 0.0).sum(axis=-1)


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
    c, s = np.cos(relative[:, 2]), np.sin(relative[:, 2])
    rotation = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
    shapes = (footprint.body, footprint.left_tine, footprint.right_tine)
    parts = np.concatenate(
        [np.einsum("nij,kj->nki", rotation, p) + relative[:, None, :2] for p in shapes]
    )
    # The separating-axis test of ``overlaps_pallet`` on every part, then areas only for
    # the lanes where a part overlaps the outline.
    hl, hw = pallet.length / 2, pallet.width / 2
    u = np.array([-hl, -hl, hl, hl])[None] - relative[:, None, 0]
    v = np.array([-hw, hw, -hw, hw])[None] - relative[:, None, 1]
    px, py = c[:, None] * u + s[:, None] * v, -s[:, None] * u + c[:, None] * v
    overlaps = np.zeros(n, dtype=bool)
    for k, (x0, x1, y0, y1) in enumerate(footprint.part_bounds):  # body, left, right
        us, vs = parts[k * n : (k + 1) * n, :, 0], parts[k * n : (k + 1) * n, :, 1]
        apart = (px.max(1) <= x0) | (px.min(1) >= x1) | (py.max(1) <= y0) | (py.min(1) >= y1)
        apart |= (us.max(1) <= -hl) | (us.min(1) >= hl) | (vs.max(1) <= -hw) | (vs.min(1) >= hw)
        overlaps |= ~apart
    index = np.flatnonzero(overlaps)
    m = len(index)
    boxes = np.stack([pallet.outline, *pallet.block_strips, *pallet.pockets])
    chosen = np.concatenate([index + k * n for k in range(3)])
    areas = box_areas(parts[chosen], boxes).reshape(3, m, len(boxes))  # part, lane, box
    under = areas[:, :, 0]
    area = np.zeros(n)
    area[index] = areas[1:, :, 1:4].sum(axis=(0, 2)) + under[0]
    c, s, relative = c[index], s[index], relative[index]
    correct_face = c > 0.0
    face = np.where(correct_face, 1.0, -1.0)
    tips = [
        relative[:, 0] + c * params.tine_tip - s * side * params.tine_offset for side in (1, -1)
    ]
    depth = np.minimum(face * tips[0], face * tips[1]) + pallet.length / 2
    in_pockets = np.ones(m, dtype=bool)
    for k in range(2):  # the left tine in the left pocket (mirrored through the back face)
        tine = areas[1 + k]
        pocket = np.where(correct_face, tine[:, 4 + k], tine[:, 5 - k])
        in_pockets &= (tine[:, 0] > AREA_TOLERANCE) & (tine[:, 0] - pocket <= AREA_TOLERANCE)
    stopped = np.abs(wheel_speeds[index]) < STOP_SPEED
    success = np.zeros(n, dtype=bool)
    success[index] = correct_face & (depth >= MIN_INSERTION_DEPTH) & in_pockets & stopped
    return LaneChecks(overlaps, area, success)
