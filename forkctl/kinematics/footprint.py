"""Plan-view footprints of the truck's body and fork tines as shapely polygons.

The truck frame has its origin at the front-axle centre and x towards the forks. The
body spans ``[fork_heel − body_length, fork_heel] × [±body_width/2]`` behind the
carriage face; each tine spans ``[fork_heel, fork_heel + tine_length]`` along x,
``tine_width`` wide, centred ``±tine_offset`` from the axis (left tine first).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import Polygon

from forkctl.kinematics.params import ForkliftParams
from forkctl.types import Pose2D


def rectangle(x_min: float, x_max: float, y_min: float, y_max: float) -> np.ndarray:
    """``(4, 2)`` corners of an axis-aligned rectangle, counter-clockwise."""
    return np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]])


def transform_points(points: np.ndarray, pose: Pose2D) -> np.ndarray:
    """Map ``(N, 2)`` points from the frame of ``pose`` into the world frame."""
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    rotation = np.array([[c, -s], [s, c]])
    return points @ rotation.T + np.array([pose.x, pose.y])


@dataclass(frozen=True)
class TruckFootprint:
    """The truck's plan-view outline in its own frame: ``(4, 2)`` corner arrays, m."""

    body: np.ndarray
    left_tine: np.ndarray
    right_tine: np.ndarray

    @staticmethod
    def from_params(params: ForkliftParams) -> TruckFootprint:
        heel, tip, half = params.fork_heel, params.tine_tip, params.tine_width / 2
        return TruckFootprint(
            body=rectangle(
                heel - params.body_length, heel, -params.body_width / 2, params.body_width / 2
            ),
            left_tine=rectangle(heel, tip, params.tine_offset - half, params.tine_offset + half),
            right_tine=rectangle(heel, tip, -params.tine_offset - half, -params.tine_offset + half),
        )

    @cached_property
    def radius(self) -> float:
        """Largest distance of any footprint corner from the front axle, m (a bounding circle)."""
        corners = np.vstack([self.body, self.left_tine, self.right_tine])
        return float(np.max(np.hypot(corners[:, 0], corners[:, 1])))

    @cached_property
    def part_bounds(self) -> tuple[tuple[float, float, float, float], ...]:
        """``(x_min, x_max, y_min, y_max)`` of body, left and right tine, truck frame, m."""
        return tuple(
            (float(r[:, 0].min()), float(r[:, 0].max()), float(r[:, 1].min()), float(r[:, 1].max()))
            for r in (self.body, self.left_tine, self.right_tine)
        )

    def body_polygon(self, pose: Pose2D) -> Polygon:
        """The body at ``pose`` as a shapely polygon in the world frame."""
        return shapely.Polygon(transform_points(self.body, pose))

    def tine_polygons(self, pose: Pose2D) -> tuple[Polygon, Polygon]:
        """``(left, right)`` tines at ``pose`` as shapely polygons in the world frame."""
        return (
            shapely.Polygon(transform_points(self.left_tine, pose)),
            shapely.Polygon(transform_points(self.right_tine, pose)),
        )
