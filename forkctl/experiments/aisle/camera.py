"""``FloorCamera``: the aisle study's forward-looking camera, rendered as a ground-plane
projection.

Road following needs to see the road ahead, which the pallet task's top view (15 m
square, truck-centred) does only in part. ``FloorCamera`` is a pinhole camera on the mast
looking ahead and down: every pixel below the horizon shows the floor point its ray
meets (racks drawn as their footprints with their beam fronts and uprights, the aisle's
yellow edge lines), above it the hall. Since the camera is fixed to the truck, each
pixel's floor point in the truck frame is computed once; a frame is one affine map of
those points into the world and a texture lookup, in the mip level that matches the
pixel's footprint on the floor (no aliasing far ahead). The perspective (the aisle's
lines converging ahead, racks sweeping past at the sides) is what the paper's GIST input
was made for; heights are not modelled (racks look painted on the floor), which keeps it
exact and fast. It needs only the truck's pose, so it serves every truck alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from forkctl.experiments.aisle.warehouse import AisleLayout
from forkctl.sim.camera import RGB
from forkctl.types import IMAGE_RESOLUTION, Pose2D


@dataclass(frozen=True)
class FloorColours:
    floor: RGB = (150, 150, 146)
    rack: RGB = (58, 62, 76)
    beam: RGB = (235, 110, 20)
    upright: RGB = (40, 80, 170)
    edge_line: RGB = (225, 195, 40)
    wall: RGB = (95, 95, 100)
    hall_above: RGB = (200, 205, 210)


class FloorCamera:
    """A forward-looking pinhole camera on the truck, rendered as a ground-plane projection.

    Args:
        layout: the floor it sees.
        resolution: image side, px (square image; 160 for GIST).
        height: camera height above the floor, m.
        ahead: camera position ahead of the front axle, m.
        pitch_deg: downward tilt of the optical axis, degrees.
        fov_deg: horizontal and vertical field of view, degrees.
        max_range: floor beyond this distance shows the hall's far colour, m.
        texel: finest texture cell, m.
        levels: mip levels (each halves the texture).

    >>> from forkctl.experiments.aisle.warehouse import default_warehouse
    >>> camera = FloorCamera(default_warehouse())
    >>> camera.render(Pose2D(-5.0, -5.0, 0.0)).shape
    (160, 160, 3)
    """

    def __init__(
        self,
        layout: AisleLayout,
        resolution: int = IMAGE_RESOLUTION,
        height: float = 2.0,
        ahead: float = 0.35,
        pitch_deg: float = 35.0,
        fov_deg: float = 90.0,
        max_range: float = 30.0,
        texel: float = 0.025,
        levels: int = 6,
        colours: FloorColours = FloorColours(),
    ) -> None:
        if resolution < 8:
            raise ValueError(f"FloorCamera.resolution must be at least 8, got {resolution}")
        self.layout, self.resolution, self.colours = layout, resolution, colours
        self.texel = texel
        # Rays of the pixel centres, truck frame (x ahead, y left, z up).
        half = math.tan(math.radians(fov_deg) / 2)
        centres = (np.arange(resolution) + 0.5) / resolution * 2 - 1
        pitch = math.radians(pitch_deg)
        forward = np.array([math.cos(pitch), 0.0, -math.sin(pitch)])
        right = np.array([0.0, -1.0, 0.0])
        up = np.array([math.sin(pitch), 0.0, math.cos(pitch)])
        u = centres[None, :] * half  # columns: left to right
        v = -centres[:, None] * half  # rows: top to bottom
        rays = forward + u[..., None] * right + v[..., None] * up
        down = -rays[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            distance = np.where(down > 1e-9, height / down, np.inf)
        ground = np.array([ahead, 0.0])[None, None, :] + distance[..., None] * rays[..., :2]
        reach = np.hypot(ground[..., 0] - ahead, ground[..., 1])
        self._floor_mask = np.isfinite(distance) & (reach <= max_range)
        # Each floor pixel's footprint, from its neighbours' floor points → mip level.
        safe = np.where(self._floor_mask[..., None], ground, 0.0)
        step_row = np.linalg.norm(
            np.diff(safe, axis=0, append=safe[-1:] * 2 - safe[-2:-1]), axis=-1
        )
        step_col = np.linalg.norm(
            np.diff(safe, axis=1, append=safe[:, -1:] * 2 - safe[:, -2:-1]), axis=-1
        )
        footprint = np.maximum(step_row, step_col)
        level = np.clip(np.floor(np.log2(np.maximum(footprint / texel, 1.0))), 0, levels - 1)
        self._textures, self._origin = self._build_textures(levels)
        self._groups = []
        for lv in range(levels):
            mask = self._floor_mask & (level == lv)
            if mask.any():
                self._groups.append((lv, np.flatnonzero(mask), ground[mask].astype(np.float64)))
        self._background = np.empty((resolution, resolution, 3), np.uint8)
        self._background[...] = colours.hall_above
        self._background[np.isfinite(distance) & ~self._floor_mask] = colours.wall

    def _build_textures(self, levels: int) -> tuple[list[np.ndarray], np.ndarray]:
        """The floor's RGB texture at ``levels`` resolutions (each a 2× box filter of the last)."""
        x0, y0, x1, y1 = self.layout.hall
        margin = 2.0
        block = 2 ** (levels - 1)
        nx = int(math.ceil((x1 - x0 + 2 * margin) / self.texel / block)) * block
        ny = int(math.ceil((y1 - y0 + 2 * margin) / self.texel / block)) * block
        origin = np.array([x0 - margin, y0 - margin])
        xs = origin[0] + (np.arange(nx) + 0.5) * self.texel
        ys = origin[1] + (np.arange(ny) + 0.5) * self.texel
        X, Y = np.meshgrid(xs, ys, indexing="ij")  # texture[ix, iy]
        aisle = np.zeros(X.shape, bool)
        half = self.layout.width / 2
        for u, v in self.layout.aisles:
            a, b = np.asarray(self.layout.nodes[u]), np.asarray(self.layout.nodes[v])
            length = float(np.linalg.norm(b - a))
            d = (b - a) / length
            along = (X - a[0]) * d[0] + (Y - a[1]) * d[1]
            across = -(X - a[0]) * d[1] + (Y - a[1]) * d[0]
            aisle |= (np.abs(across) <= half) & (along >= -half) & (along <= length + half)
        hall = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
        rack = hall & ~aisle
        c = self.colours
        image = np.empty((*X.shape, 3), np.float32)
        image[...] = c.wall
        image[hall] = c.floor
        image[rack] = c.rack
        cells = lambda metres: max(1, int(round(metres / self.texel)))  # noqa: E731
        front = rack & binary_dilation(aisle, iterations=cells(0.10))
        image[front] = c.beam
        upright = front & ((np.mod(X, 2.7) < 0.12) | (np.mod(Y, 2.7) < 0.12))
        image[upright] = c.upright
        near_rack = binary_dilation(rack, iterations=cells(0.25))
        nearer = binary_dilation(rack, iterations=cells(0.15))
        image[aisle & near_rack & ~nearer] = c.edge_line
        textures = [image]
        for _ in range(levels - 1):
            last = textures[-1]
            textures.append(
                0.25 * (last[0::2, 0::2] + last[1::2, 0::2] + last[0::2, 1::2] + last[1::2, 1::2])
            )
        flat = [np.ascontiguousarray((t + 0.5).astype(np.uint8)).reshape(-1, 3) for t in textures]
        self._shapes = [t.shape[:2] for t in textures]
        return flat, origin

    def render(self, truck: Pose2D) -> np.ndarray:
        """The ``(resolution, resolution, 3) uint8`` view from the truck at ``truck``."""
        image = self._background.copy()
        flat = image.reshape(-1, 3)
        for level, pixels, ground in self._groups:
            cell = self.texel * 2**level
            nx, ny = self._shapes[level]
            wx, wy = truck.to_world(ground[:, 0], ground[:, 1])
            wx, wy = wx - self._origin[0], wy - self._origin[1]
            ix = np.clip((wx / cell).astype(np.intp), 0, nx - 1)
            iy = np.clip((wy / cell).astype(np.intp), 0, ny - 1)
            flat[pixels] = self._textures[level][ix * ny + iy]
        return image
