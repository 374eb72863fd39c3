"""Channel representations (SOLAR, section II-A/B): soft quantization with cos² kernels.

A value is encoded by ``N`` shifted copies of the kernel (eq. 1)::

    b(ξ) = 2/3 · cos²(πξ/3)   for |ξ| < 3/2, else 0

with unit spacing and channel centres ``1 … N``. The value range ``[low, high]`` maps
to ``ξ = α·x + β`` with ``α = (N − 2)/(high − low)`` and ``β = 1.5 − α·low``, so that
one channel lies outside each end of the range. Every value activates at most three
neighbouring channels; averaging encodings approximates the value density, and several
modes survive side by side.

Decoding of the strongest mode (eq. after 2, [16]): for each window of three channels
starting at ``l``::

    r1·exp(i·2π(ξ̂ − l)/3) = (w1 + i·w2)ᵀ y,   r2 = w3ᵀ y,
    w1 = [1, −½, −½], w2 = [0, √3/2, −√3/2], w3 = [1, 1, 1]

a window is valid when ``ξ̂ − l ∈ [½, 3/2]`` (the mode lies in it), and the valid window
with the largest ``r2`` wins. For a single encoded value this is exact to round-off
everywhere in the range (``r1 = ½``, ``r2 = 1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_W = np.array([1.0, -0.5, -0.5]) + 1j * np.array([0.0, math.sqrt(3) / 2, -math.sqrt(3) / 2])
_W_FLOATS = tuple(complex(w) for w in _W)
_TWO_PI = 2 * math.pi


@dataclass(frozen=True)
class ChannelBasis:
    """``n_channels`` cos² channels over ``[low, high]``.

    >>> basis = ChannelBasis(7, -1.0, 1.0)
    >>> values, confidence = basis.decode(basis.encode([0.3, -0.9]))
    >>> np.round(values, 12).tolist()
    [0.3, -0.9]
    """

    n_channels: int
    low: float
    high: float

    def __post_init__(self) -> None:
        if self.n_channels < 3:
            raise ValueError("ChannelBasis needs at least 3 channels")
        if not self.high > self.low:
            raise ValueError(f"ChannelBasis: high ({self.high}) must exceed low ({self.low})")

    @property
    def alpha(self) -> float:
        return (self.n_channels - 2) / (self.high - self.low)

    @property
    def beta(self) -> float:
        return 1.5 - self.alpha * self.low

    def to_xi(self, values: np.ndarray) -> np.ndarray:
        """Channel coordinates ``ξ = α·x + β`` (channel centres at 1 … N)."""
        return self.alpha * np.asarray(values, dtype=float) + self.beta

    def from_xi(self, xi: np.ndarray) -> np.ndarray:
        return (np.asarray(xi, dtype=float) - self.beta) / self.alpha

    def encode(self, values: np.ndarray) -> np.ndarray:
        """``(..., n_channels)`` channel vectors; values are clipped to ``[low, high]``."""
        xi = self.to_xi(np.clip(np.asarray(values, dtype=float), self.low, self.high))
        offsets = xi[..., None] - np.arange(1, self.n_channels + 1)
        return np.where(
            np.abs(offsets) < 1.5, (2.0 / 3.0) * np.cos(np.pi * offsets / 3.0) ** 2, 0.0
        )

    def encode_sparse(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The three possibly non-zero channels of each value: ``(indices, weights)``, ``(..., 3)``.

        ``indices`` are 0-based channel indices; weights of channels outside the basis
        never occur, because the range keeps every value one channel from each end.
        """
        if np.ndim(values) == 0 and math.isfinite(values):  # one value per step: in floats
            return self._encode_one(float(values))
        xi = self.to_xi(np.clip(np.asarray(values, dtype=float), self.low, self.high))
        first = np.clip(
            np.floor(xi - 0.5).astype(np.intp), 1, self.n_channels - 2
        )  # 1-based centre−1
        centres = first[..., None] + np.arange(3)  # 1-based channel numbers
        offsets = xi[..., None] - centres
        weights = np.where(
            np.abs(offsets) < 1.5, (2.0 / 3.0) * np.cos(np.pi * offsets / 3.0) ** 2, 0.0
        )
        return centres - 1, weights

    def _encode_one(self, value: float) -> tuple[np.ndarray, np.ndarray]:
        """``encode_sparse`` of one finite value as arrays (``encode_floats``)."""
        first, weights = self.encode_floats(value)
        return np.arange(first, first + 3), np.array(weights)

    def encode_floats(self, value: float) -> tuple[int, list[float]]:
        """``encode_sparse`` of one finite value with Python floats: the first channel's
        0-based index and the three weights, from the same operations in the same order
        (the same numbers, bit for bit), without numpy's per-call cost."""
        alpha = (self.n_channels - 2) / (self.high - self.low)
        xi = alpha * min(max(value, self.low), self.high) + (1.5 - alpha * self.low)
        first = min(max(math.floor(xi - 0.5), 1), self.n_channels - 2)
        weights = []
        for centre in (first, first + 1, first + 2):
            offset = xi - centre
            cosine = math.cos(math.pi * offset / 3.0)
            weights.append((2.0 / 3.0) * (cosine * cosine) if abs(offset) < 1.5 else 0.0)
        return first - 1, weights

    def decode(self, coefficients: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strongest mode of each ``(..., n_channels)`` vector: ``(values, confidence)``.

        ``confidence`` is ``(..., 2)``: ``[r1, r2]`` of the chosen window; where no window
        is valid (an all-zero vector) the value is ``nan`` with confidence ``[0, 0]``.
        """
        y = np.asarray(coefficients, dtype=float)
        if y.ndim == 1 and len(y) == self.n_channels:  # one vector per step: in floats
            values = y.tolist()
            if all(map(math.isfinite, values)):
                value, r1, r2 = self._decode_one(values)
                return np.array(value), np.array([r1, r2])
        windows = np.lib.stride_tricks.sliding_window_view(y, 3, axis=-1)  # (..., N-2, 3)
        z = windows @ _W
        r1, r2 = np.abs(z), windows.sum(axis=-1)
        phase = np.mod(np.angle(z), 2 * np.pi)
        local = 3.0 * phase / (2 * np.pi)  # ξ̂ − l
        valid = (local >= 0.5 - 1e-12) & (local <= 1.5 + 1e-12) & (r2 > 0)
        score = np.where(valid, r2, -np.inf)
        best = np.argmax(score, axis=-1)
        take = lambda a: np.take_along_axis(a, best[..., None], axis=-1)[..., 0]  # noqa: E731
        xi = best + 1 + take(local)
        ok = take(valid)
        values = np.where(ok, self.from_xi(xi), np.nan)
        confidence = np.stack([np.where(ok, take(r1), 0.0), np.where(ok, take(r2), 0.0)], axis=-1)
        return values, confidence

    def _decode_one(self, y: list[float]) -> tuple[float, float, float]:
        """``decode`` of one vector with Python floats: ``(value, r1, r2)``. The same
        operations in the same order as numpy's path (the window's complex sum term by
        term, numpy's ``arctan2`` and ``abs``, the floored modulo, the first of equal
        scores), so the same numbers bit for bit, at a fraction of the cost. The angles and
        the modulus come from numpy, not from ``math``: where numpy has SIMD kernels for
        them (AVX-512 CPUs) they differ from the C library's in the last bit."""
        w0, w1, w2 = _W_FLOATS
        zs = [a * w0 + b * w1 + c * w2 for a, b, c in zip(y, y[1:], y[2:])]
        angles = np.arctan2([z.imag for z in zs], [z.real for z in zs]).tolist()
        best, best_score, best_local, best_z, best_r2 = 0, -math.inf, math.nan, 0j, 0.0
        best_valid = False
        for start, (z, angle) in enumerate(zip(zs, angles)):
            r2 = y[start] + y[start + 1] + y[start + 2]
            local = 3.0 * (angle % _TWO_PI) / _TWO_PI
            valid = local >= 0.5 - 1e-12 and local <= 1.5 + 1e-12 and r2 > 0
            score = r2 if valid else -math.inf
            if score > best_score or (start == 0 and score == best_score):
                best, best_score, best_local, best_valid = start, score, local, valid
                best_z, best_r2 = z, r2
        if not best_valid:
            return math.nan, 0.0, 0.0
        xi = best + 1 + best_local
        r1 = float(np.abs(np.complex128(best_z)))  # numpy's |z|, not Python's: they differ
        return (xi - self.beta) / self.alpha, r1, best_r2

    def decode_full(self, coefficients: np.ndarray) -> np.ndarray:
        """The decode that sums over all non-zero channels (exact for shifted vectors, eq. 4).

        ``(3/2π)·arg(Σ_k e^{i2πk/3} y_k)`` gives ξ modulo 3; the branch nearest the
        strongest-mode decode is taken. For one mode this is the mean of its density;
        with several modes it mixes them, so use ``decode`` for multi-modal vectors.
        """
        y = np.asarray(coefficients, dtype=float)
        k = np.arange(1, self.n_channels + 1)
        xi_mod = np.mod(3.0 * np.angle(y @ np.exp(2j * np.pi * k / 3)) / (2 * np.pi), 3.0)
        coarse = self.to_xi(self.decode(y)[0])
        xi = coarse + np.mod(xi_mod - coarse + 1.5, 3.0) - 1.5
        return self.from_xi(xi)

    def shift(self, coefficients: np.ndarray, delta: float) -> np.ndarray:
        """Move the represented value(s) by ``delta`` (value units): SOLAR's relative prior, eq. 4.

        A three-tap convolution ``d_k = h1·c_{k−1} + h2·c_k + h3·c_{k+1}`` with
        ``α = 2π·Δη/3`` (``Δη`` in channel units): a rotation in the ``w1, w2`` plane. It is
        exact for ``decode_full``. The window decoder sees the shifted mode spread over
        four channels and is biased away from the shift's target, more for larger shifts;
        so it is applied in steps of at most half a channel.
        """
        y = np.asarray(coefficients, dtype=float)
        total = self.alpha * delta
        steps = max(1, math.ceil(abs(total) / 0.5))
        for _ in range(steps):
            a = 2 * math.pi * (total / steps) / 3
            h1 = (math.sqrt(3) * math.sin(a) - math.cos(a) + 1) / 3
            h2 = (2 * math.cos(a) + 1) / 3
            h3 = (1 - math.sqrt(3) * math.sin(a) - math.cos(a)) / 3
            padded = np.pad(y, [(0, 0)] * (y.ndim - 1) + [(1, 1)])
            y = h1 * padded[..., :-2] + h2 * padded[..., 1:-1] + h3 * padded[..., 2:]
        return y


def outer_encode(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Joint encoding of two dimensions: the vectorized outer (Kronecker) product."""
    return (np.asarray(first)[..., :, None] * np.asarray(second)[..., None, :]).reshape(
        *np.shape(first)[:-1], -1
    )
