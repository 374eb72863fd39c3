"""Integrators for the rear-steer model: RK4 and midpoint (any backend) and the exact arc.

``exact_arc`` is the closed-form solution of ``pose_derivative`` for a wheel speed
and swivel held constant over the step (a circular arc, or a straight line, or a turn
in place); the simulator uses it between actuator updates. ``rk4`` integrates any
right-hand side and is what the MPC discretizes its model with.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from forkctl.kinematics.model import body_rates

# Below this half yaw change per step, sin(h)/h is taken from its Taylor series.
_SMALL_TURN = 1e-4


def rk4(rhs: Callable[[Any, Any], Any], state: Any, control: Any, dt: float) -> Any:
    """One classic Runge–Kutta step of ``d state/dt = rhs(state, control)``, control held."""
    k1 = rhs(state, control)
    k2 = rhs(state + 0.5 * dt * k1, control)
    k3 = rhs(state + 0.5 * dt * k2, control)
    k4 = rhs(state + dt * k3, control)
    return state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def midpoint(rhs: Callable[[Any, Any], Any], state: Any, control: Any, dt: float) -> Any:
    """One explicit midpoint (RK2) step: half the work of ``rk4``, second order."""
    return state + dt * rhs(state + 0.5 * dt * rhs(state, control), control)


def exact_arc(
    x: float,
    y: float,
    yaw: float,
    v: float | Sequence[float],
    delta: float | Sequence[float],
    dt: float,
    wheelbase: float,
) -> tuple[float, float, float]:
    """Pose after driving with wheel speed ``v`` and swivel ``delta`` held over steps of ``dt``.

    ``v`` and ``delta`` are floats (one step) or equal-length sequences (one step each,
    piecewise constant); the result is exact for such inputs. Over each step the
    front-axle point runs on a circular arc (a line when the yaw rate is zero, a point
    when its speed is zero): it moves by the chord ``speed·dt·sin(h)/h`` along the mean
    heading, ``h`` being half the step's yaw change. Unlike the radius form
    ``R·(sin ψ₁ − sin ψ₀)`` this loses no precision as the yaw rate goes to zero.
    Plain floats on purpose: the simulator calls this every control step.
    """
    if not isinstance(v, Sequence):
        v, delta = (float(v),), (float(delta),)
    for v_k, delta_k in zip(v, delta):
        speed, yaw_rate = body_rates(v_k, delta_k, wheelbase)
        half = 0.5 * yaw_rate * dt
        # sin(h)/h, by its Taylor series where the quotient would lose digits (error < h⁴/120).
        ratio = math.sin(half) / half if abs(half) > _SMALL_TURN else 1.0 - half * half / 6.0
        chord = speed * dt * ratio
        heading = yaw + half
        x += chord * math.cos(heading)
        y += chord * math.sin(heading)
        yaw += 2.0 * half
    return x, y, yaw


def exact_arc_lanes(x, y, yaw, v, delta, dt: float, wheelbase: float):
    """``exact_arc`` for many trucks at once: ``x, y, yaw`` are ``(lanes,)`` arrays, ``v``
    and ``delta`` ``(steps, lanes)`` (one row per step). The same arithmetic as
    ``exact_arc``, in numpy; the batch simulator's lanes follow it."""
    x, y, yaw = np.array(x, dtype=float), np.array(y, dtype=float), np.array(yaw, dtype=float)
    speeds, yaw_rates = body_rates(
        np.asarray(v, dtype=float), np.asarray(delta, dtype=float), wheelbase
    )
    for speed, yaw_rate in zip(speeds, yaw_rates):
        half = 0.5 * yaw_rate * dt
        small = np.abs(half) <= _SMALL_TURN
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(small, 1.0 - half * half / 6.0, np.sin(half) / half)
        chord = speed * dt * ratio
        heading = yaw + half
        x += chord * np.cos(heading)
        y += chord * np.sin(heading)
        yaw += 2.0 * half
    return x, y, yaw
