"""Situations in the paper's coordinates, its three grids, and the seeded start perturbation.

The truck's front axle starts at (0, 0) facing −y (yaw −90°). A situation puts the
pallet centre at ``(x, y)`` with orientation ``yaw_deg`` (counter-clockwise), giving
pallet yaw ``−90° + yaw_deg``: at 0° the entry face squarely faces the truck, and
+x is the truck's left.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from forkctl.seeding import standard_normals
from forkctl.types import Pose2D

START_POSE = Pose2D(0.0, 0.0, -math.pi / 2)
"""The truck's nominal start: front axle at the origin, facing −y."""
_FORK_TRAVEL_DEG = -90.0  # a pallet's yaw at yaw_deg 0: its forks travel along −y


@dataclass(frozen=True, order=True)
class Situation:
    """A pallet placement: centre ``(x, y)`` in m, orientation ``yaw_deg`` in degrees."""

    x: float
    y: float
    yaw_deg: float

    def __post_init__(self) -> None:
        for name, value in (("x", self.x), ("y", self.y), ("yaw_deg", self.yaw_deg)):
            if not math.isfinite(value):
                raise ValueError(f"Situation.{name} must be finite")

    @property
    def pallet_pose(self) -> Pose2D:
        """The pallet's pose in the world frame (yaw = direction of fork travel)."""
        return Pose2D(self.x, self.y, math.radians(_FORK_TRAVEL_DEG + self.yaw_deg))

    @property
    def position(self) -> tuple[float, float]:
        return self.x, self.y

    def __str__(self) -> str:
        return f"({self.x:g}, {self.y:g}, {self.yaw_deg:g}°)"


def pallet_poses(situations: Sequence[Situation]) -> np.ndarray:
    """``(len(situations), 3)``: each situation's ``pallet_pose`` as ``(x, y, yaw)``, the
    same arithmetic on all of them at once (a batch's resets), equal to the bit."""
    poses = np.array([(s.x, s.y, s.yaw_deg) for s in situations], dtype=float).reshape(-1, 3)
    poses[:, 2] = np.radians(_FORK_TRAVEL_DEG + poses[:, 2])
    return poses


def _grid(xs: tuple[float, ...], y: float, yaws: np.ndarray) -> tuple[Situation, ...]:
    return tuple(Situation(float(x), y, float(round(t, 6))) for x in xs for t in yaws)


KNOWN_ORIENTATIONS = np.arange(-45.0, 45.0 + 1e-9, 5.0)
UNKNOWN_ORIENTATIONS = np.arange(-42.5, 42.5 + 1e-9, 5.0)

KNOWN: tuple[Situation, ...] = _grid((0.0, -5.0, 5.0), -10.0, KNOWN_ORIENTATIONS)
"""The paper's 57 known situations: x ∈ {0, −5, +5}, y = −10, θ ∈ {−45, −40, …, 45}."""
UNKNOWN_POSITION: tuple[Situation, ...] = _grid((-2.5,), -10.0, KNOWN_ORIENTATIONS)
"""The paper's 19 situations at an unknown position: x = −2.5, y = −10, known θ."""
UNKNOWN_BOTH: tuple[Situation, ...] = _grid((-2.5,), -10.0, UNKNOWN_ORIENTATIONS)
"""The paper's 18 situations at unknown position and orientation: θ ∈ {−42.5, …, 42.5}."""

GRIDS: dict[str, tuple[Situation, ...]] = {
    "known": KNOWN,
    "unknown-position": UNKNOWN_POSITION,
    "unknown-both": UNKNOWN_BOTH,
}


@dataclass(frozen=True)
class Domain:
    """The documented domain of pallet placements (all grids lie inside it)."""

    x: tuple[float, float] = (-6.0, 6.0)
    y: tuple[float, float] = (-12.0, -8.0)
    yaw_deg: tuple[float, float] = (-45.0, 45.0)

    def sample(self, n: int, seed: int = 0) -> tuple[Situation, ...]:
        """``n`` situations drawn uniformly from the domain, reproducible from ``seed``."""
        rng = np.random.default_rng(seed)
        lows = [self.x[0], self.y[0], self.yaw_deg[0]]
        highs = [self.x[1], self.y[1], self.yaw_deg[1]]
        values = rng.uniform(lows, highs, size=(n, 3))
        return tuple(Situation(*map(float, row)) for row in values)

    def stratified(self, n: int, seed: int = 0) -> tuple[Situation, ...]:
        """``n`` situations on a Latin hypercube over the domain, reproducible from ``seed``.

        Each of ``n`` equal slices of every axis holds exactly one situation, so a few
        dozen of them reach the domain's edges and corners, which ``sample``'s
        independent draws leave to chance. A zero-width axis keeps its one value.
        """
        from scipy.stats import qmc

        if n < 1:
            raise ValueError(f"Domain.stratified: n must be ≥ 1, got {n}")
        unit = qmc.LatinHypercube(d=3, seed=np.random.default_rng(seed)).random(n)
        lows = np.array([self.x[0], self.y[0], self.yaw_deg[0]])
        highs = np.array([self.x[1], self.y[1], self.yaw_deg[1]])
        values = lows + unit * (highs - lows)
        return tuple(Situation(*map(float, row)) for row in values)

    @classmethod
    def around(cls, situations: Sequence[Situation]) -> Domain:
        """The smallest domain holding ``situations`` (e.g. a dataset's placements)."""
        if not situations:
            raise ValueError("Domain.around: no situations")
        xs, ys, yaws = zip(*((s.x, s.y, s.yaw_deg) for s in situations))
        return cls((min(xs), max(xs)), (min(ys), max(ys)), (min(yaws), max(yaws)))

    def __str__(self) -> str:
        """The domain as the docs write it.

        >>> str(DOMAIN)
        '|x| ≤ 6, −12 ≤ y ≤ −8, |θ| ≤ 45°'
        """

        def bound(name: str, low: float, high: float, unit: str = "") -> str:
            if low == -high:
                return f"|{name}| ≤ {high:g}{unit}"
            return f"{low:g} ≤ {name} ≤ {high:g}{unit}".replace("-", "−")

        return ", ".join(
            (bound("x", *self.x), bound("y", *self.y), bound("θ", *self.yaw_deg, unit="°"))
        )

    def corners(self) -> tuple[Situation, ...]:
        """The 8 extreme placements of the domain."""
        return tuple(Situation(x, y, t) for x in self.x for y in self.y for t in self.yaw_deg)


DOMAIN = Domain()


START_KEY = 0x5EED
"""The start perturbation's draws: a seed's generator is ``SeedSequence([seed, START_KEY])``'s."""


@dataclass(frozen=True)
class StartPerturbation:
    """Seeded perturbation of the truck's start pose, so attempts differ reproducibly.

    Position offsets are normal with ``position_sigma`` (m) per axis, the yaw offset
    normal with ``yaw_sigma_deg``; both truncated at ``truncate`` sigmas. The defaults
    give "a few cm, about a degree" (DESIGN.md).
    """

    position_sigma: float = 0.02
    yaw_sigma_deg: float = 0.5
    truncate: float = 3.0

    def start_pose(self, seed: int, nominal: Pose2D = START_POSE) -> Pose2D:
        """The perturbed start pose for ``seed`` (a pure function of the seed)."""
        return Pose2D(*self.start_poses([seed], nominal)[0].tolist())

    def start_poses(self, seeds: Sequence[int], nominal: Pose2D = START_POSE) -> np.ndarray:
        """``(len(seeds), 3)`` the start poses ``(x, y, yaw)`` of ``seeds``, drawn together
        (a batch's resets): each seed's generator is ``SeedSequence([seed, START_KEY])``'s."""
        return self.offset_poses(standard_normals(seeds, START_KEY, 3), nominal)

    def offset_poses(self, normals: np.ndarray, nominal: Pose2D = START_POSE) -> np.ndarray:
        """``(len(normals), 3)`` the start poses of ``normals`` ``(n, 3)``, each row the
        first three standard normals of a seed's generator (``start_poses``' draws)."""
        offsets = np.clip(normals, -self.truncate, self.truncate)
        scales = (self.position_sigma, self.position_sigma, math.radians(self.yaw_sigma_deg))
        return np.stack(
            [
                origin + scale * column
                for origin, scale, column in zip(
                    (nominal.x, nominal.y, nominal.yaw), scales, offsets.T
                )
            ],
            axis=1,
        )

    @property
    def max_offset(self) -> tuple[float, float]:
        """The largest position offset per axis (m) and yaw offset (rad) it can produce."""
        return self.truncate * self.position_sigma, math.radians(self.truncate * self.yaw_sigma_deg)
