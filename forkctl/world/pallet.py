"""The DIN EN 13698-1 Euro pallet in plan view.

Pallet frame: origin at the pallet centre, +x the direction the forks travel when
entering through the entry face (so the entry face is the 0.8 m face at
``x = −length/2``), +y to the left of a truck entering. Three solid block strips
(outer 0.100 m, centre 0.145 m) run the full 1.2 m along x with two 0.2275 m pockets
between them. For the camera the pallet also has its top deck (five boards along x:
145, 100, 145, 100, 145 mm, as on an EPAL pallet) and three cross boards under it
(145 mm wide, at both faces and the middle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from forkctl.kinematics.footprint import rectangle


@dataclass(frozen=True)
class EuroPallet:
    """Euro pallet geometry, m: the standard's defaults; rectangles in the pallet frame."""

    length: float = 1.200
    """Along the fork travel direction (x), m."""
    width: float = 0.800
    """Across it (y); the entry face is this wide, m."""
    height: float = 0.144
    """Overall height, m (for 3-D backends)."""
    outer_strip_width: float = 0.100
    centre_strip_width: float = 0.145
    top_board_widths: tuple[float, ...] = (0.145, 0.100, 0.145, 0.100, 0.145)
    cross_board_width: float = 0.145

    def __post_init__(self) -> None:
        if self.pocket_width <= 0:
            raise ValueError("EuroPallet: the block strips leave no room for pockets")

    @property
    def pocket_width(self) -> float:
        """Clear width of each pocket, m (0.2275 for the Euro pallet)."""
        return (self.width - 2 * self.outer_strip_width - self.centre_strip_width) / 2

    @property
    def pocket_centre(self) -> float:
        """Lateral distance of each pocket's centreline from the pallet axis, m."""
        return self.centre_strip_width / 2 + self.pocket_width / 2

    @property
    def radius(self) -> float:
        """Half the plan diagonal: the pallet's bounding circle, m."""
        return math.hypot(self.length, self.width) / 2

    @property
    def entry_face_x(self) -> float:
        """x of the entry face in the pallet frame, m."""
        return -self.length / 2

    def _x_span(self) -> tuple[float, float]:
        return -self.length / 2, self.length / 2

    @cached_property
    def block_strips(self) -> tuple[np.ndarray, ...]:
        """``(3, 4, 2)``: the solid strips, left outer, centre, right outer."""
        x0, x1 = self._x_span()
        half, outer = self.width / 2, self.outer_strip_width
        centre = self.centre_strip_width / 2
        return (
            rectangle(x0, x1, half - outer, half),
            rectangle(x0, x1, -centre, centre),
            rectangle(x0, x1, -half, -half + outer),
        )

    @cached_property
    def pockets(self) -> tuple[np.ndarray, np.ndarray]:
        """``(left, right)`` pocket rectangles, each ``(4, 2)``."""
        x0, x1 = self._x_span()
        c, h = self.pocket_centre, self.pocket_width / 2
        return rectangle(x0, x1, c - h, c + h), rectangle(x0, x1, -c - h, -c + h)

    @cached_property
    def outline(self) -> np.ndarray:
        """``(4, 2)`` the plan outline."""
        x0, x1 = self._x_span()
        return rectangle(x0, x1, -self.width / 2, self.width / 2)

    @cached_property
    def top_boards(self) -> tuple[np.ndarray, ...]:
        """The top deck boards (along x), evenly gapped across the width, left to right."""
        widths = self.top_board_widths
        gap = (self.width - sum(widths)) / (len(widths) - 1)
        x0, x1 = self._x_span()
        boards, y = [], self.width / 2
        for w in widths:
            boards.append(rectangle(x0, x1, y - w, y))
            y -= w + gap
        return tuple(boards)

    @cached_property
    def cross_boards(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(entry, middle, back)`` cross boards (along y) under the top deck."""
        x0, x1 = self._x_span()
        w, half = self.cross_board_width, self.width / 2
        return (
            rectangle(x0, x0 + w, -half, half),
            rectangle(-w / 2, w / 2, -half, half),
            rectangle(x1 - w, x1, -half, half),
        )

    # Shapely forms, built once per instance: the success and contact tests use them.
    @cached_property
    def strip_geometry(self) -> MultiPolygon:
        return shapely.MultiPolygon([Polygon(r) for r in self.block_strips])

    @cached_property
    def outline_geometry(self) -> Polygon:
        return Polygon(self.outline)

    @cached_property
    def pocket_geometry(self) -> tuple[Polygon, Polygon]:
        return Polygon(self.pockets[0]), Polygon(self.pockets[1])
