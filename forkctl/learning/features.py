"""Image features for the Hebbian learners: the GIST descriptor, channel-encoded (SOLAR II).

``GistFeatures`` computes Gabor energy at 4 scales × 8 orientations, averaged on an 8 × 8
spatial grid: 2048 values, as in the paper (Oliva & Torralba's GIST). The filters are
defined in the frequency domain (Gaussian in log-frequency and in orientation, one-sided
so that the response is analytic and its squared magnitude is the local energy) and
applied with scipy's FFT (single precision) on a two-level pyramid: the two fine scales on the image
halved to ``resolution / 2``, the two coarse ones on it halved again.

``ChannelEncodedFeatures`` turns any extractor's values (and the twist) into the sparse
channel vector the associative learner takes: 7 channels per value (14,336 for GIST).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.fft

from forkctl.learning.channels import ChannelBasis
from forkctl.types import Twist


class FeatureExtractor(Protocol):
    """Anything that maps an ``(H, W, 3) uint8`` image to ``size`` non-negative values in [0, 1]."""

    size: int

    def __call__(self, image: np.ndarray) -> np.ndarray: ...


def pooling_matrix(size: int, factor: int) -> np.ndarray:
    """``(size // factor, size)`` averaging matrix: ``P @ X @ P.T`` is X's block mean.

    Block means as two small matrix products: BLAS beats strided reductions by 10×.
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

    resolution: int = 160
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

    def encode(self, image: np.ndarray, twist: Twist) -> tuple[np.ndarray, np.ndarray]:
        """``(indices, values)`` of the non-zero entries of ``x`` (sorted)."""
        values = self.extractor(image)
        basis = ChannelBasis(self.channels, 0.0, 1.0)
        idx, w = basis.encode_sparse(values)
        idx = idx + self.channels * np.arange(len(values))[:, None]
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
