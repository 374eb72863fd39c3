"""The aisle-following scenario as a ``Vehicle``: any registered truck on a warehouse floor,
seen by a forward-looking camera.

``AisleSim`` drives a registered vehicle (``kinematic`` or ``pybullet``: the truck's own
dynamics, unchanged) on the floor of an ``AisleLayout`` and replaces its observation's
image with the view of ``FloorCamera``. Its "situation" is the truck's start pose
(``Navigator.start_pose`` gives one on the ideal line). A run lasts ``duration`` s;
nothing ends it earlier: touching a rack is counted (``departures`` in the last step's
info, ``on_aisle`` per step), not fatal, because the scenario's supervisor is meant to
take over before it happens and a kinematic truck could not show the crash anyway.

The camera, and why this one: road following needs to see the road ahead, which the
pallet task's top view (15 m square, truck-centred) does only in part. ``FloorCamera`` is
a pinhole camera on the mast looking ahead and down, rendered as a ground-plane
projection: every pixel below the horizon shows the floor point its ray meets (racks
drawn as their footprints with their beam fronts and uprights, the aisle's yellow edge
lines), above it the hall. Since the camera is fixed to the truck, each pixel's floor
point in the truck frame is computed once; a frame is one affine map of those points
into the world and a texture lookup, in the mip level that matches the pixel's
footprint on the floor (no aliasing far ahead), about a millisecond at 160². The
perspective (the aisle's lines converging ahead, racks sweeping past at the sides) is
what the paper's GIST input was made for; heights are not modelled (racks look painted
on the floor), which keeps it exact and fast. It serves every truck alike, because it
needs only the truck's pose: with ``pybullet`` the dynamics are pybullet's and the view
is this one (the pybullet scene holds no racks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.ndimage import binary_dilation

from forkctl.kinematics.footprint import TruckFootprint, transform_points
from forkctl.kinematics.params import ForkliftParams
from forkctl.sim.camera import RGB
from forkctl.types import Command, Observation, Outcome, Pose2D, Privileged, StepResult
from forkctl.world.aisles import AisleLayout, default_warehouse
from forkctl.world.situations import Situation

_FAR_AWAY = Situation(1000.0, 1000.0, 0.0)
"""Where the inner vehicle's pallet is put: out of the way."""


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

    >>> camera = FloorCamera(default_warehouse())
    >>> camera.render(Pose2D(-5.0, -5.0, 0.0)).shape
    (160, 160, 3)
    """

    def __init__(
        self,
        layout: AisleLayout,
        resolution: int = 160,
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


class AisleSim:
    """A registered truck on a warehouse floor with a forward-looking camera (a ``Vehicle``).

    Args:
        vehicle: the registered truck (``kinematic``, ``pybullet``) or ``module:factory``;
            it is built with ``noise``, ``render=False``, a timeout past ``duration`` and
            a workspace around the hall.
        layout: the floor (``default_warehouse()``).
        noise: the truck's actuator and sensor noise.
        render: whether observations carry the camera's image.
        resolution: the camera's image side, px.
        duration: run length, s of simulated time (the protocol's whole drive).
        camera: a ``FloorCamera`` to use instead of the default one.

    ``reset(start, seed)`` takes the start pose (a ``Pose2D``) as its situation.
    """

    def __init__(
        self,
        vehicle: str = "kinematic",
        layout: AisleLayout | None = None,
        noise: bool = True,
        render: bool = True,
        resolution: int = 160,
        duration: float = 600.0,
        camera: FloorCamera | None = None,
        params: ForkliftParams = ForkliftParams(),
    ) -> None:
        from forkctl.sim.kinematic import Workspace
        from forkctl.sim.registry import VEHICLES

        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"AisleSim: duration must be positive and finite, got {duration!r}")
        self.layout = layout or default_warehouse()
        x0, y0, x1, y1 = self.layout.hall
        self.vehicle_name = vehicle
        self.inner = VEHICLES.resolve(vehicle)(
            params=params,
            noise=noise,
            render=False,
            timeout=duration,
            workspace=Workspace((x0 - 5.0, x1 + 5.0), (y0 - 5.0, y1 + 5.0)),
        )
        self.params = params
        self.duration = duration
        self.camera = (camera or FloorCamera(self.layout, resolution)) if render else None
        self.footprint = TruckFootprint.from_params(params)
        self._parts = (self.footprint.body, self.footprint.left_tine, self.footprint.right_tine)
        self.departures = 0
        self.on_aisle = True

    def reset(self, situation: Pose2D, seed: int = 0) -> Observation:
        """Put the truck at ``situation`` (its start pose) at rest; ``seed`` fixes the noise."""
        if not isinstance(situation, Pose2D):
            raise TypeError(
                "AisleSim.reset takes the start pose (a Pose2D) as its situation, e.g. "
                "Navigator.start_pose"
            )
        observation = self.inner.reset(_FAR_AWAY, seed=seed, start=situation)
        self.departures = 0
        self.on_aisle = True
        return self._observe(observation)

    def step(self, command: Command) -> StepResult:
        result = self.inner.step(command)
        truck = result.observation.privileged.truck
        on_aisle = all(
            self.layout.on_aisle(shapely.Polygon(transform_points(part, truck)))
            for part in self._parts
        )
        if self.on_aisle and not on_aisle:
            self.departures += 1
        self.on_aisle = on_aisle
        observation = self._observe(result.observation)
        if result.outcome is Outcome.RUNNING:
            return StepResult(observation, Outcome.RUNNING)
        return StepResult(observation, result.outcome, {"departures": self.departures}, None, None)

    @property
    def truck_pose(self) -> Pose2D:
        return self.inner.truck_pose

    def random_views(
        self, count: int = 300, seed: int = 0, lateral: float = 0.5, heading_deg: float = 15.0
    ) -> list[np.ndarray]:
        """``count`` camera images from random poses near the ideal lines (uniform along all
        pieces, within ``lateral`` m and ``heading_deg`` of the line): unlabelled views for
        calibrating an input coding beforehand."""
        if self.camera is None:
            raise ValueError("AisleSim.random_views needs render=True")
        rng = np.random.default_rng(seed)
        layout = self.layout
        pieces = [
            layout.piece(u, v, w)
            for u in layout.nodes
            for v in layout.neighbours(u)
            for w in layout.continuations(u, v)
        ]
        views = []
        for _ in range(count):
            piece = pieces[int(rng.integers(len(pieces)))]
            k = int(rng.integers(len(piece.points)))
            heading = float(piece.headings[k])
            offset = rng.uniform(-lateral, lateral)
            x = piece.points[k, 0] - math.sin(heading) * offset
            y = piece.points[k, 1] + math.cos(heading) * offset
            yaw = heading + math.radians(rng.uniform(-heading_deg, heading_deg))
            views.append(self.camera.render(Pose2D(float(x), float(y), yaw)))
        return views

    def _observe(self, observation: Observation) -> Observation:
        truck = observation.privileged.truck
        image = (
            self.camera.render(truck) if self.camera is not None else np.zeros((0, 0, 3), np.uint8)
        )
        return Observation(
            image,
            observation.twist,
            observation.time,
            Privileged(truck, observation.privileged.pallet),
        )

    def close(self) -> None:
        close = getattr(self.inner, "close", None)
        if close is not None:
            close()
