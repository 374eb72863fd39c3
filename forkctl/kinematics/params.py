"""``ForkliftParams``: every number of the truck in one frozen dataclass.

The defaults are the paper's where it gives one (max speed 1.6 m/s, swivel ±90°,
DESIGN.md's wheelbase, forks and body); the actuator numbers (rates, accelerations,
jerks, lags) are engineering choices for a small electric counterbalance truck,
documented on each field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ForkliftParams:
    """Geometry, limits and actuator dynamics of the rear-steered forklift.

    The reference point is the centre of the fixed front (load) axle; the truck's
    x axis points towards the forks. All lengths in m, angles in rad, times in s.
    """

    wheelbase: float = 1.60
    """Front axle to the single rear (drive and swivel) wheel, m."""
    max_speed: float = 1.6
    """Rear wheel speed limit, m/s (the paper's 1.6 m/s); ``Command.speed = 1`` maps here."""
    max_swivel: float = math.radians(90.0)
    """Swivel limit, rad (the paper's ±90°); ``|Command.steer| = 1`` maps here."""

    swivel_rate_limit: float = math.radians(90.0)
    """Fastest swivel motion, rad/s: full lock to full lock takes 2 s."""
    swivel_acceleration_limit: float = math.radians(360.0)
    """Swivel angular acceleration limit, rad/s², of the set-point shaper."""
    swivel_jerk_limit: float = math.radians(3600.0)
    """Swivel jerk limit, rad/s³, of the set-point shaper."""
    acceleration_limit: float = 1.0
    """Drive acceleration and braking limit, m/s²."""
    jerk_limit: float = 4.0
    """Drive jerk limit, m/s³, of the set-point shaper (load stability)."""
    drive_time_constant: float = 0.15
    """First-order lag of the traction drive's speed loop, s."""
    swivel_time_constant: float = 0.08
    """First-order lag of the swivel servo's position loop, s."""

    tine_length: float = 1.15
    """Fork tine length from the heel (carriage face) to the tip, m."""
    tine_width: float = 0.10
    """Fork tine width, m."""
    tine_offset: float = 0.186
    """Lateral distance of each tine's centreline from the truck axis, m."""
    fork_heel: float = 0.35
    """Carriage face (fork heel) ahead of the front axle, m."""
    body_length: float = 2.45
    """Truck body length behind the carriage face, m."""
    body_width: float = 1.10
    """Truck body width, m."""

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(
                    f"ForkliftParams.{name} must be positive and finite, got {value!r}"
                )
        if self.max_swivel > math.pi / 2 + 1e-12:
            raise ValueError("ForkliftParams.max_swivel must not exceed 90° (pi/2 rad)")

    @property
    def tine_tip(self) -> float:
        """x of the tine tips ahead of the front axle, m."""
        return self.fork_heel + self.tine_length
