"""Image features for the Hebbian learners: the GIST descriptor, channel-encoded (SOLAR II).

``GistFeatures`` computes Gabor energy at 4 scales × 8 orientations, averaged on an 8 × 8
spatial grid: 2048 values, as in the paper (Oliva & Torralba's GIST). The filters are
defined in the frequency domain (Gaussian in log-frequency and in orientation, one-sided
so that the response is analytic and its squared magnitude is the local energy) and
applied with scipy's FFT (single precision) on a two-level pyramid: the two fine scales on the image
halved to ``resolution / 2``, the two coarse ones on it halved again.

``ChannelEncodedFeatures`` turns any extractor's values (and the twist) into the sparse
channel vector the associative learner takes: 7 channels per value (14,336 for GIST).

``PalletPoseFeatures`` is forkctl's alternative front end: the truck's pose in the
pallet's frame, read off the image, which ``JointChannelFeatures`` codes jointly with the
forward speed (an outer-product channel vector, 81 non-zero entries).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import scipy.fft

from forkctl.interface import TopViewRenderer
from forkctl.learning.hebbian.channels import ChannelBasis
from forkctl.types import IMAGE_RESOLUTION, Pose2D, Twist


class FeatureExtractor(Protocol):
    """Anything that maps an ``(H, W, 3) uint8`` image to ``size`` non-negative values in [0, 1]."""

    size: int

    def __call__(self, image: np.ndarray) -> np.ndarray: ...


def pooling_matrix(size: int, factor: int) -> np.ndarray:
    """``(size // factor, size)`` averaging matrix: ``P @ X @ P.T`` is X's block mean.

    Block means as two small matrix products: BLAS beats strided reductions by far.
    """
    pooled = size // factor
    matrix = np.zeros((pooled, size), dtype=np.float32)
    for i in range(pooled):
        matrix[i, i * factor : (i + 1) * factor] = 1.0 / factor
    return matrix


@dataclass(frozen=True)
class GistFeatures:
    """Gabor-energy GIST: ``scales × orientations × grid²`` values (4 × 8 × 8² = 2048).

    Args:
        resolution: the image side it expects (160); other sizes are block-averaged or
            rejected when not a multiple of ``4·grid``.
        scales, orientations, grid: the descriptor's layout (the paper's 4, 8, 8).
        peak_frequency: centre frequency of the finest scale, cycles/pixel of the half-
            resolution image; each scale an octave lower.
        bandwidth: standard deviation of the radial Gaussian, octaves.
    """

    resolution: int = IMAGE_RESOLUTION
    scales: int = 4
    orientations: int = 8
    grid: int = 8
    peak_frequency: float = 0.25
    bandwidth: float = 0.55

    @property
    def size(self) -> int:
        return self.scales * self.orientations * self.grid * self.grid

    def __post_init__(self) -> None:
        if self.resolution % (4 * self.grid):
            raise ValueError(f"GistFeatures.resolution must be a multiple of {4 * self.grid}")
        object.__setattr__(self, "_banks", self._filter_banks())
        object.__setattr__(
            self,
            "_pools",
            [
                (
                    pooling_matrix(self.resolution, factor),
                    pooling_matrix(
                        self.resolution // factor, self.resolution // factor // self.grid
                    ),
                )
                for factor, _ in self._banks
            ],
        )

    def _filter_banks(self) -> list[tuple[int, np.ndarray]]:
        """Per pyramid level: (block-mean factor, filters (n, h, w) complex64)."""
        banks = []
        per_level = math.ceil(self.scales / 2)
        for level in range(2):
            side = self.resolution // (2 * 2**level)
            fy = np.fft.fftfreq(side)[:, None]
            fx = np.fft.fftfreq(side)[None, :]
            radius = np.hypot(fx, fy)
            angle = np.arctan2(fy, fx)
            filters = []
            for scale in range(level * per_level, min(self.scales, (level + 1) * per_level)):
                # Scales 0, 1 at level 0 and 2, 3 at level 1: relative to its level's grid
                # the frequency is an octave lower per scale, two octaves per level.
                f0 = self.peak_frequency / 2 ** (scale - 2 * level)
                with np.errstate(divide="ignore"):
                    radial = np.exp(
                        -(np.log2(np.maximum(radius, 1e-9) / f0) ** 2) / (2 * self.bandwidth**2)
                    )
                radial[0, 0] = 0.0
                for k in range(self.orientations):
                    theta = math.pi * k / self.orientations
                    diff = np.angle(np.exp(1j * (angle - theta)))  # one lobe only: analytic
                    angular = np.exp(-(diff**2) / (2 * (math.pi / self.orientations) ** 2))
                    filters.append(radial * angular)
            banks.append((2 * 2**level, np.array(filters, dtype=np.complex64)))
        return banks

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """``(size,)`` GIST of an ``(H, W, 3)`` or ``(H, W)`` image, in [0, 1)."""
        image = np.asarray(image)
        if image.ndim == 3:
            gray = image.reshape(-1, image.shape[-1]) @ np.full(
                image.shape[-1], 1 / image.shape[-1], np.float32
            )
            gray = gray.reshape(image.shape[:2])
        else:
            gray = image.astype(np.float32)
        if gray.shape != (self.resolution, self.resolution):
            if gray.shape[0] % self.resolution or gray.shape[0] != gray.shape[1]:
                raise ValueError(
                    f"GistFeatures expects {self.resolution}² images, got {gray.shape}"
                )
            pool = pooling_matrix(gray.shape[0], gray.shape[0] // self.resolution)
            gray = pool @ gray @ pool.T
        gray = (gray - gray.mean()) / (gray.std() + 1e-6)
        energies = []
        for (_, filters), (to_level, to_grid) in zip(self._banks, self._pools):
            level_image = to_level @ gray @ to_level.T
            spectrum = scipy.fft.fft2(level_image, workers=1)  # float32 in: complex64 throughout
            response = scipy.fft.ifft2(filters * spectrum, workers=1, overwrite_x=True)
            energy = response.real**2 + response.imag**2
            energies.append(to_grid @ energy @ to_grid.T)
        descriptor = np.concatenate(energies).ravel().astype(np.float64)
        # Scale-free and bounded for channel coding: RMS 1, then v/(v + 1) into [0, 1).
        descriptor /= math.sqrt(np.mean(descriptor**2)) + 1e-12
        return descriptor / (descriptor + 1.0)


@dataclass(frozen=True)
class ChannelEncodedFeatures:
    """Image features and twist as one sparse channel vector (the learner's input ``x``).

    Every feature value is encoded with ``channels`` channels over [0, 1] and the
    vectors concatenated (SOLAR: 7 per GIST value, 14,336 in all); the twist is encoded
    the same way, linear speed over ``speed_range`` m/s and yaw rate over
    ``yaw_rate_range`` rad/s, and appended.
    """

    extractor: FeatureExtractor
    channels: int = 7
    twist_channels: int = 7
    speed_range: tuple[float, float] = (-0.6, 1.6)
    yaw_rate_range: tuple[float, float] = (-1.2, 1.2)
    twist_weight: float = 1.0

    @property
    def size(self) -> int:
        return self.extractor.size * self.channels + 2 * self.twist_channels

    @property
    def visual_size(self) -> int:
        """Length of ``x``'s leading part that codes the image (SOLAR's self-feedback)."""
        return self.extractor.size * self.channels

    def calibrated(self, images, quantiles: tuple[float, float] = (0.02, 0.98)):
        """A copy whose per-feature value ranges (SOLAR II-A's ``α``, ``β``, "determined
        beforehand") are the ``quantiles`` of each feature over ``images`` (unlabelled
        views, e.g. rendered at random poses), instead of [0, 1] for all. Features whose
        range is under 1 % of the median range (they never change, e.g. the sky) are
        left out of the input: they would vote for the commands' marginal on every frame.
        """
        values = np.stack([self.extractor(image) for image in images])
        low, high = np.quantile(values, quantiles, axis=0)
        span = high - low
        keep = span > 0.01 * np.median(span)
        calibrated = replace(self)  # the same fields, without an earlier calibration
        object.__setattr__(calibrated, "_range", (low, np.where(keep, span, 1.0), keep))
        return calibrated

    def encode(self, image: np.ndarray, twist: Twist) -> tuple[np.ndarray, np.ndarray]:
        """``(indices, values)`` of the non-zero entries of ``x`` (sorted)."""
        values = self.extractor(image)
        calibration = self.__dict__.get("_range")
        if calibration is not None:
            low, span, keep = calibration
            values = np.clip((values - low) / span, 0.0, 1.0)
        basis = ChannelBasis(self.channels, 0.0, 1.0)
        idx, w = basis.encode_sparse(values)
        idx = idx + self.channels * np.arange(len(values))[:, None]
        if calibration is not None:
            idx, w = idx[keep], w[keep]
        offset = self.extractor.size * self.channels
        parts_i, parts_w = [idx.ravel()], [w.ravel()]
        for k, (value, (low, high)) in enumerate(
            ((twist.linear, self.speed_range), (twist.angular, self.yaw_rate_range))
        ):
            t_idx, t_w = ChannelBasis(self.twist_channels, low, high).encode_sparse(value)
            parts_i.append(offset + k * self.twist_channels + t_idx.ravel())
            parts_w.append(self.twist_weight * t_w.ravel())
        indices, weights = np.concatenate(parts_i), np.concatenate(parts_w)
        keep = weights > 0
        return indices[keep], weights[keep]


@dataclass(frozen=True)
class PalletPoseFeatures:
    """Where the pallet lies, read off the image: the truck's pose in the pallet's frame.

    A classical perception front end for the associative learners, which GIST serves
    badly here: the pallet covers about 13 × 9 of the 160² pixels, so nearly all of the
    2048 GIST values describe the constant floor and vote for the commands' marginal.
    Instead, the egocentric view without a pallet (floor, truck body, forks) is rendered
    once; pallet pixels are those that differ from it, weighted by how much (which
    gives the anti-aliased edges their coverage). Their centroid and second moments
    give the pallet's centre and long axis, and the red entry mark's centroid the sign
    of the axis. From these come the truck's distance along the pallet's axis (front
    axle to pallet centre), its lateral offset and its heading relative to the axis,
    the quantities the expert's path is a function of.

    Values are warped before they are scaled into [0, 1], so that the fixed channel
    spacing is fine where precision matters: ``log(along − along_offset)`` (the stop in
    front of the carriage face), ``asinh(lateral / lateral_scale)`` and
    ``asinh(heading / heading_scale)`` (alignment on the axis).

    Args:
        resolution: the image side it expects.
        along_range, lateral_range, heading_range_deg: the warped ranges' ends, in metres
            and degrees before warping; values outside are clipped.
        along_offset: where the distance's log warp is singular, m (just before the
            final pose's 1.0 m).
        lateral_scale, heading_scale_deg: the asinh warps' scales (m, degrees): channels
            are about this fine next to the axis and coarser away from it.
        camera: the vehicle's top-view camera (``vehicle.top_view_camera(resolution)``),
            which renders the empty scene and maps pixels to the truck frame; default the
            kinematic vehicle's.
    """

    resolution: int = IMAGE_RESOLUTION
    along_range: tuple[float, float] = (0.85, 13.0)
    along_offset: float = 0.8
    lateral_range: tuple[float, float] = (-10.0, 10.0)
    lateral_scale: float = 0.05
    heading_range_deg: tuple[float, float] = (-110.0, 110.0)
    heading_scale_deg: float = 1.5
    camera: TopViewRenderer | None = field(default=None, compare=False, repr=False)

    @property
    def size(self) -> int:
        return 3

    def __post_init__(self) -> None:
        camera = self.camera
        if camera is None:  # the default vehicle's camera
            from forkctl.sim.kinematic import KinematicSim

            camera = KinematicSim(render=False).top_view_camera(self.resolution)
        if camera.resolution != self.resolution:
            raise ValueError(
                f"PalletPoseFeatures: the camera renders {camera.resolution}², "
                f"the features expect {self.resolution}²"
            )
        empty = camera.render(Pose2D(0.0, 0.0, 0.0), Pose2D(1e4, 1e4, 0.0))
        rows = camera.pixel_to_truck(np.arange(self.resolution) + 0.5, 0.0)[0]
        cols = camera.pixel_to_truck(0.0, np.arange(self.resolution) + 0.5)[1]
        object.__setattr__(self, "_empty", empty.astype(np.int16))
        object.__setattr__(self, "_empty_bytes", empty.reshape(-1))
        if empty.size % 8 == 0:
            object.__setattr__(
                self, "_empty_words", np.ascontiguousarray(empty).reshape(-1).view(np.uint64)
            )
        object.__setattr__(self, "_empty_pixels", self._empty.reshape(-1, 3))
        object.__setattr__(self, "_x_of_row", np.asarray(rows, dtype=np.float64))
        object.__setattr__(self, "_y_of_col", np.asarray(cols, dtype=np.float64))
        low = (
            math.log(self.along_range[0] - self.along_offset),
            math.asinh(self.lateral_range[0] / self.lateral_scale),
            math.asinh(self.heading_range_deg[0] / self.heading_scale_deg),
        )
        high = (
            math.log(self.along_range[1] - self.along_offset),
            math.asinh(self.lateral_range[1] / self.lateral_scale),
            math.asinh(self.heading_range_deg[1] / self.heading_scale_deg),
        )
        object.__setattr__(self, "_low", np.array(low))
        object.__setattr__(self, "_span", np.array(high) - np.array(low))
        object.__setattr__(self, "_low_floats", self._low.tolist())
        object.__setattr__(self, "_span_floats", self._span.tolist())

    def pose(self, image: np.ndarray) -> tuple[float, float, float] | None:
        """``(along m, lateral m, heading rad)`` of the truck in the pallet's frame, or
        ``None`` when no pallet (or no entry mark) is in view."""
        if image.shape != self._empty.shape:
            raise ValueError(
                f"PalletPoseFeatures expects {self._empty.shape} images, got {image.shape}"
            )
        # Only the pixels that differ from the empty view are computed (about 1 % of
        # them), and the row and column sums only over their rows; everywhere else both
        # maps are 0, as the whole-image arithmetic gives them, so the maps and their sums
        # are the same numbers bit for bit.
        height, width = image.shape[:2]
        candidates = self._changed_pixels(image)
        pixels = image.reshape(-1, 3)[candidates].astype(np.int16)
        difference = np.abs(pixels - self._empty_pixels[candidates])
        change = difference[:, 0] + difference[:, 1] + difference[:, 2]
        weight, mark = np.zeros(height * width), np.zeros(height * width)
        weight[candidates] = np.clip(change / 90.0, 0.0, 1.0)
        red = pixels[:, 0] - pixels[:, 1]
        mark[candidates] = np.clip((red - 40) / 70.0, 0.0, 1.0) * (change > 20)
        weight, mark = weight.reshape(height, width), mark.reshape(height, width)
        rows = np.zeros(height, dtype=bool)
        rows[candidates // width] = True
        weight_sums = self._sums(weight, rows)
        centre, entry = self._centroid(weight_sums), self._centroid(self._sums(mark, rows))
        if centre is None or entry is None:
            return None
        # The long (x) axis from the second moments, its sign from the entry mark. A
        # pixel's x depends on its row only and its y on its column only, so the moments
        # are sums over the row and column sums (and one bilinear form for xy).
        dx = self._x_of_row - centre[0]
        dy = self._y_of_col - centre[1]
        total, per_row, per_column = weight_sums
        xx = float(per_row @ dx**2) / total
        yy = float(per_column @ dy**2) / total
        xy = float(dx @ weight @ dy) / total
        yaw = 0.5 * math.atan2(2.0 * xy, xx - yy)
        c, s = math.cos(yaw), math.sin(yaw)
        if (centre[0] - entry[0]) * c + (centre[1] - entry[1]) * s < 0:  # face the mark away
            yaw = math.remainder(yaw + math.pi, 2 * math.pi)
            c, s = -c, -s
        along = centre[0] * c + centre[1] * s  # truck origin before the centre: > 0
        lateral = centre[0] * s - centre[1] * c
        return along, lateral, -yaw

    def _changed_pixels(self, image: np.ndarray) -> np.ndarray:
        """Indices of the pixels (row-major) that may differ from the empty view: every
        one that does, and a few neighbours that do not (compared 8 bytes at a time)."""
        flat = image.reshape(-1)
        if flat.dtype == np.uint8 and len(flat) % 8 == 0 and flat.flags.c_contiguous:
            words = np.flatnonzero(flat.view(np.uint64) != self._empty_words)
            return ((8 * words[:, None] + np.arange(8)) // 3).ravel()
        return np.flatnonzero(flat != self._empty_bytes) // 3

    @staticmethod
    def _sums(weight: np.ndarray, rows: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """A map's total, its row sums and its column sums; ``rows``: where it is not 0
        (each row sums on its own, and the columns sum row after row, so the rows of
        zeros change nothing)."""
        per_row = np.zeros(len(weight))
        per_row[rows] = weight[rows].sum(axis=1)
        per_column = weight[rows].sum(axis=0) if rows.any() else np.zeros(weight.shape[1])
        return float(weight.sum()), per_row, per_column

    def _centroid(self, sums: tuple[float, np.ndarray, np.ndarray]) -> tuple[float, float] | None:
        total, per_row, per_column = sums
        if total < 1.0:
            return None
        x = float(per_row @ self._x_of_row) / total
        y = float(per_column @ self._y_of_col) / total
        return x, y

    def __call__(self, image: np.ndarray) -> np.ndarray:
        pose = self.pose(image)
        if pose is None:  # nothing in view: the far end of the range
            return np.array([1.0, 0.5, 0.5])
        along, lateral, heading = pose
        warped = (
            math.log(max(along - self.along_offset, 1e-6)),
            math.asinh(lateral / self.lateral_scale),
            math.asinh(math.degrees(heading) / self.heading_scale_deg),
        )
        return np.array(
            [
                min(max((value - low) / span, 0.0), 1.0)  # np.clip((w − low)/span, 0, 1)
                for value, low, span in zip(warped, self._low_floats, self._span_floats)
            ]
        )


@dataclass(frozen=True)
class JointChannelFeatures:
    """A few feature values and the forward speed coded jointly, as the outer (Kronecker)
    product of their channel vectors (SOLAR II: "if independence cannot be assumed"),
    sparse: ``3^(d+1)`` non-zero entries out of ``∏ channels · speed_channels``. The yaw
    rate is appended, channel-coded on its own and weighted by ``yaw_rate_weight`` (0 by
    default, so it is left out).

    The commands depend on where the truck is relative to the pallet as a whole (a turn
    at 6 m means something else at 2 m) and on how fast it already goes (the speed
    command leads the speed by the acceleration), so pose and speed are coded jointly.
    Coded apart, each value would vote on its own for the commands it has seen with it:
    the speed channels, shared by every state, for the commands' marginal.
    """

    extractor: FeatureExtractor
    channels: tuple[int, ...] = (32, 40, 32)
    speed_channels: int = 8
    speed_range: tuple[float, float] = (-0.6, 1.6)
    yaw_rate_channels: int = 7
    yaw_rate_range: tuple[float, float] = (-1.2, 1.2)
    yaw_rate_weight: float = 0.0

    def __post_init__(self) -> None:
        if len(self.channels) != self.extractor.size:
            raise ValueError(
                f"JointChannelFeatures: {len(self.channels)} channel counts for an extractor "
                f"of {self.extractor.size} values"
            )
        object.__setattr__(self, "_visual_size", int(np.prod(self.channels)) * self.speed_channels)

    @property
    def size(self) -> int:
        return self._visual_size + self.yaw_rate_channels

    @property
    def visual_size(self) -> int:
        """Length of ``x``'s leading part that codes the image (here jointly with the speed)."""
        return self._visual_size

    def encode(self, image: np.ndarray, twist: Twist) -> tuple[np.ndarray, np.ndarray]:
        """``(indices, values)`` of the non-zero entries of ``x`` (sorted)."""
        low, high = self.speed_range
        speed = (min(max(twist.linear, low), high) - low) / (high - low)
        values = [*self.extractor(image), speed]
        if all(map(math.isfinite, values)) and math.isfinite(twist.angular):
            return self._encode_floats([float(v) for v in values], twist.angular)
        return self._encode_arrays(values, twist.angular)

    def _encode_arrays(self, values: list[float], yaw_rate: float) -> tuple[np.ndarray, np.ndarray]:
        """``encode`` of the feature values and the scaled speed, in numpy."""
        indices, weights = np.zeros(1, dtype=np.intp), np.ones(1)
        for value, n in zip(values, (*self.channels, self.speed_channels), strict=True):
            idx, w = ChannelBasis(n, 0.0, 1.0).encode_sparse(value)
            indices = (indices[:, None] * n + idx[None, :]).ravel()
            weights = (weights[:, None] * w[None, :]).ravel()
        yaw_basis = ChannelBasis(self.yaw_rate_channels, *self.yaw_rate_range)
        y_idx, y_w = yaw_basis.encode_sparse(yaw_rate)
        indices = np.concatenate([indices, self.size - self.yaw_rate_channels + y_idx.ravel()])
        weights = np.concatenate([weights, self.yaw_rate_weight * y_w.ravel()])
        keep = weights > 0
        order = np.argsort(indices[keep], kind="stable")
        return indices[keep][order], weights[keep][order]

    def _encode_floats(self, values: list[float], yaw_rate: float) -> tuple[np.ndarray, np.ndarray]:
        """``encode`` of finite values with Python floats: the outer product's terms in
        numpy's order (each weight times the next value's, left to right), the same
        numbers bit for bit, at a fifth of the cost. Each value's three channels are
        consecutive and the product is row-major, so the indices come out sorted."""
        indices, weights = [0], [1.0]
        for value, n in zip(values, (*self.channels, self.speed_channels), strict=True):
            first, (w0, w1, w2) = ChannelBasis(n, 0.0, 1.0).encode_floats(value)
            indices = [
                j for i in indices for j in (i * n + first, i * n + first + 1, i * n + first + 2)
            ]
            weights = [w for a in weights for w in (a * w0, a * w1, a * w2)]
        first, w = ChannelBasis(self.yaw_rate_channels, *self.yaw_rate_range).encode_floats(
            yaw_rate
        )
        offset = self._visual_size
        indices += [offset + first, offset + first + 1, offset + first + 2]
        weights += [self.yaw_rate_weight * b for b in w]
        kept = [k for k, w in enumerate(weights) if w > 0]
        return (
            np.array([indices[k] for k in kept], dtype=np.intp),
            np.array([weights[k] for k in kept], dtype=np.float64),
        )
