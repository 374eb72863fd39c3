"""The egocentric top-view camera: attached to the truck's front, looking straight down.

The image is a square window of ``extent`` m fixed to the truck: row 0 lies farthest
ahead, column 0 on the truck's left, and the window reaches ``behind`` m behind the
front axle so the truck's own tines and the front of its body are in view.

How it renders fast and anti-aliased, by hand rather than with a 2-D library: the floor,
the tines and the body never move in this frame, so they are drawn once (per
configuration, shared by the process's cameras) with exact pixel coverage. The only
moving thing is the pallet. It is drawn once, the same way, into an RGBA texture in the
pallet frame with exact texel coverage, 7 texels per pixel side, and box-filtered to the
footprint of one image pixel; each frame then looks up, for every pixel centre within
the pallet's bounding box (about 150 pixels at 160²), the texel it falls in, and
composites it over the static layer. That is the pallet's exact pixel coverage up to a
position error of at most 1/14 pixel and the small difference between a rotated and an
axis-aligned pixel footprint, at a cost independent of the scene's detail. (OpenCV's
``fillPoly`` would be about as fast but would add a dependency for a dozen rectangles.)
The pallet occludes the tines, as its top deck does when the forks are inserted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter

from forkctl.kinematics.footprint import TruckFootprint
from forkctl.kinematics.params import ForkliftParams
from forkctl.types import IMAGE_RESOLUTION, Pose2D
from forkctl.world.pallet import EuroPallet
from forkctl.world.success import relative_pose

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class CameraColours:
    """Scene colours, RGB."""

    floor: RGB = (118, 120, 124)
    tine: RGB = (32, 32, 36)
    body: RGB = (222, 170, 30)
    top_board: RGB = (214, 178, 126)
    cross_board: RGB = (150, 112, 70)
    entry_mark: RGB = (150, 40, 30)
    """Painted ends of the top boards at the entry face (the deck alone is symmetric)."""
    entry_mark_length: float = 0.12
    """How far the entry marking reaches into the deck, m."""


def _coverage_1d(edges: np.ndarray, low: float, high: float) -> np.ndarray:
    """Fraction of each cell ``[edges[i], edges[i+1]]`` covered by ``[low, high]``."""
    lo, hi = np.minimum(edges[:-1], edges[1:]), np.maximum(edges[:-1], edges[1:])
    return np.clip(np.minimum(hi, high) - np.maximum(lo, low), 0.0, None) / (hi - lo)


def _paint(layer: np.ndarray, coverage: np.ndarray, colour: RGB) -> None:
    """Paint ``colour`` over a premultiplied RGBA float layer with per-cell ``coverage``."""
    a = coverage[..., None]
    layer[..., :3] = layer[..., :3] * (1 - a) + np.asarray(colour, float) * a
    layer[..., 3:] = layer[..., 3:] * (1 - a) + a


_LAYERS: dict[tuple, tuple] = {}


def _layers(camera: TopViewCamera) -> tuple:
    """The camera's static layer and pallet texture, drawn once per process for each
    configuration (a vehicle per run builds its camera often) and shared read-only."""
    key = (camera.resolution, camera.extent, camera.behind, camera.params, camera.pallet)
    key += (camera.colours, camera._oversample)
    if key not in _LAYERS:
        background = camera._render_static()
        texture = camera._render_pallet_texture(camera._oversample)
        for array in (background, texture[0]):
            array.setflags(write=False)
        _LAYERS.clear()  # one configuration at a time is what runs use
        _LAYERS[key] = background, texture
    return _LAYERS[key]


class TopViewCamera:
    """Renders the egocentric bird's-eye view of the truck's surroundings.

    Args:
        resolution: image side in pixels (160 for training, 960 for the paper's recording).
        extent: side of the square ground window, m.
        behind: how far the window reaches behind the front axle, m.
        params, pallet, colours: the scene.
        oversample: texels per pixel side of the pallet texture (odd); a lookup's
            position is exact to ``1 / (2·oversample)`` pixel.

    >>> camera = TopViewCamera(resolution=160)
    >>> image = camera.render(Pose2D(0, 0, 0), Pose2D(10, 0, 0))
    >>> image.shape, image.dtype
    ((160, 160, 3), dtype('uint8'))
    """

    def __init__(
        self,
        resolution: int = IMAGE_RESOLUTION,
        extent: float = 15.0,
        behind: float = 0.75,
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        colours: CameraColours = CameraColours(),
        oversample: int = 7,
    ) -> None:
        if resolution < 8:
            raise ValueError(f"TopViewCamera.resolution must be at least 8, got {resolution}")
        if oversample % 2 == 0 or oversample < 1:
            raise ValueError("TopViewCamera.oversample must be a positive odd number")
        self.resolution = resolution
        self.extent = extent
        self.behind = behind
        self.params = params
        self.pallet = pallet
        self.colours = colours
        self.pixel_size = extent / resolution
        self._oversample = oversample
        self.forward_max = extent - behind
        self._background, (self._texture, self._texel, self._texture_origin) = _layers(self)
        self._texture_side = math.isqrt(self._texture.shape[0])
        self._pixel_index = (np.arange(resolution) + 0.5).astype(np.float32)

    # -- geometry ---------------------------------------------------------------------------
    def truck_to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """Continuous ``(row, col)`` of the truck-frame point ``(x, y)`` (pixel centres at .5)."""
        return (self.forward_max - x) / self.pixel_size, (self.extent / 2 - y) / self.pixel_size

    def pixel_to_truck(self, row: float, col: float) -> tuple[float, float]:
        """Truck-frame point of the continuous pixel position ``(row, col)``."""
        return self.forward_max - row * self.pixel_size, self.extent / 2 - col * self.pixel_size

    def in_view(self, x: float, y: float) -> bool:
        """Whether the truck-frame point ``(x, y)`` lies inside the image."""
        row, col = self.truck_to_pixel(x, y)
        return 0.0 <= row <= self.resolution and 0.0 <= col <= self.resolution

    def pallet_fully_visible(self, truck: Pose2D, pallet_pose: Pose2D) -> bool:
        """Whether all four corners of the pallet lie inside the image."""
        rel = relative_pose(pallet_pose, truck)
        c, s = math.cos(rel.yaw), math.sin(rel.yaw)
        return all(
            self.in_view(rel.x + c * u - s * v, rel.y + s * u + c * v)
            for u, v in self.pallet.outline
        )

    # -- construction-time layers -------------------------------------------------------------
    def _render_static(self) -> np.ndarray:
        n, m = self.resolution, self.pixel_size
        row_edges = self.forward_max - np.arange(n + 1) * m  # x of row boundaries
        col_edges = self.extent / 2 - np.arange(n + 1) * m  # y of column boundaries
        layer = np.zeros((n, n, 4))
        _paint(layer, np.ones((n, n)), self.colours.floor)
        footprint = TruckFootprint.from_params(self.params)
        for corners, colour in (
            (footprint.body, self.colours.body),
            (footprint.left_tine, self.colours.tine),
            (footprint.right_tine, self.colours.tine),
        ):
            (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
            coverage = np.outer(_coverage_1d(row_edges, x0, x1), _coverage_1d(col_edges, y0, y1))
            _paint(layer, coverage, colour)
        return np.floor(layer[..., :3] + 0.5).astype(np.uint8)

    def _render_pallet_texture(self, oversample: int) -> tuple[np.ndarray, float, float]:
        texel = self.pixel_size / oversample
        # Square, and large enough that every pixel of a frame's bounding box (see
        # ``render``) falls inside: no index clipping in the hot path.
        half = math.sqrt(2.0) * (self.pallet.radius + self.pixel_size) + 2 * texel
        size = int(math.ceil(2 * half / texel))
        origin = -size * texel / 2
        edges = origin + np.arange(size + 1) * texel
        layer = np.zeros((size, size, 4))
        boards = [(b, self.colours.cross_board) for b in self.pallet.cross_boards]
        boards += [(b, self.colours.top_board) for b in self.pallet.top_boards]
        for board in self.pallet.top_boards:
            mark = board.copy()
            mark[:, 0] = np.minimum(
                mark[:, 0], self.pallet.entry_face_x + self.colours.entry_mark_length
            )
            boards.append((mark, self.colours.entry_mark))
        for corners, colour in boards:
            (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
            coverage = np.outer(_coverage_1d(edges, x0, x1), _coverage_1d(edges, y0, y1))
            _paint(layer, coverage, colour)
        # Box filter to one pixel's footprint: a lookup then integrates over a pixel.
        layer = uniform_filter(layer, size=(oversample, oversample, 1), mode="constant")
        # Stored as (premultiplied RGB + 0.5 for rounding, 1 − alpha): composite is a*b + c.
        packed = np.concatenate([layer[..., :3] + 0.5, 1.0 - layer[..., 3:]], axis=-1)
        return packed.reshape(-1, 4).astype(np.float32), texel, origin

    # -- per frame ------------------------------------------------------------------------------
    def render(self, truck: Pose2D, pallet_pose: Pose2D) -> np.ndarray:
        """The ``(resolution, resolution, 3) uint8`` top view from ``truck`` of the pallet."""
        image = self._background.copy()
        # The pallet in the truck frame (inlined: this runs at 10 kHz).
        ct, st = math.cos(truck.yaw), math.sin(truck.yaw)
        dx, dy = pallet_pose.x - truck.x, pallet_pose.y - truck.y
        px, py = ct * dx + st * dy, -st * dx + ct * dy
        yaw = pallet_pose.yaw - truck.yaw
        c, s = math.cos(yaw), math.sin(yaw)
        m = self.pixel_size
        half_l, half_w = self.pallet.length / 2, self.pallet.width / 2
        # Tight bounding box of the rotated pallet, one pixel of margin.
        reach_rows = (abs(c) * half_l + abs(s) * half_w) / m + 1.0
        reach_cols = (abs(s) * half_l + abs(c) * half_w) / m + 1.0
        centre_row, centre_col = (self.forward_max - px) / m, (self.extent / 2 - py) / m
        n = self.resolution
        r0, r1 = max(0, int(centre_row - reach_rows)), min(n, int(centre_row + reach_rows) + 1)
        c0, c1 = max(0, int(centre_col - reach_cols)), min(n, int(centre_col + reach_cols) + 1)
        if r0 >= r1 or c0 >= c1:
            return image
        # Pixel centre (row, col) → truck frame x = F − row·m, y = E/2 − col·m → pallet frame
        # u = c(x − px) + s(y − py), v = −s(x − px) + c(y − py) → texel (u − origin)/texel.
        # Each is affine in (row, col): one broadcast add per axis.
        k = m / self._texel
        ax, ay = (self.forward_max - px), (self.extent / 2 - py)
        base_u = (c * ax + s * ay - self._texture_origin) / self._texel
        base_v = (-s * ax + c * ay - self._texture_origin) / self._texel
        rows, cols = self._pixel_index[r0:r1, None], self._pixel_index[None, c0:c1]
        iu = (base_u - c * k * rows) + (-s * k * cols)
        iv = (base_v + s * k * rows) + (-c * k * cols)
        index = iu.astype(np.intp) * self._texture_side + iv.astype(np.intp)
        texels = np.take(self._texture, index, axis=0, mode="clip")
        region = image[r0:r1, c0:c1]
        region[...] = region * texels[..., 3:] + texels[..., :3]
        return image
