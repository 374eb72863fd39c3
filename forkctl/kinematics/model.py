"""The rear-steer kinematics, written once for numpy, plain floats and CasADi symbols.

With rear wheel speed ``v`` and swivel angle ``delta`` (counter-clockwise positive,
REP 103), the front-axle point moves along the heading with ``v·cos δ`` and the
truck yaws at ``−v·sin δ / L``. ``δ = ±90°`` turns the truck in place about the front
axle. The tan form (``ω = v·tan δ / L`` with the speed measured at the axle) is never
used: it is singular exactly there.

Both the simulator (``forkctl.sim``) and the MPC (``forkctl.planning``) call these
functions; a second copy of the equations anywhere else is a bug.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any

import numpy as np

try:  # CasADi is a hard dependency, but keep the numpy path importable without it.
    import casadi as ca
except ImportError:  # pragma: no cover
    ca = None

_CASADI_TYPES: tuple[type, ...] = (ca.SX, ca.MX, ca.DM) if ca is not None else ()


def math_backend(*values: Any) -> ModuleType:
    """The module whose ``sin``/``cos`` suit ``values``: casadi, math (floats) or numpy."""
    if any(isinstance(v, _CASADI_TYPES) for v in values):
        return ca
    if all(isinstance(v, (float, int)) for v in values):
        return math
    return np


def body_rates(v: Any, delta: Any, wheelbase: float) -> tuple[Any, Any]:
    """Forward speed of the front-axle point and yaw rate of the truck.

    Args:
        v: rear wheel speed, m/s (float, array or CasADi expression).
        delta: swivel angle, rad, counter-clockwise positive.
        wheelbase: front axle to rear wheel, m.

    Returns:
        ``(forward_speed m/s, yaw_rate rad/s)``, of the same kind as the inputs.
    """
    lib = math if type(v) is float and type(delta) is float else math_backend(v, delta)
    return v * lib.cos(delta), -v * lib.sin(delta) / wheelbase


def wheel_from_body_rates(forward: float, yaw_rate: float, wheelbase: float) -> tuple[float, float]:
    """Inverse of ``body_rates``: the wheel speed and swivel angle that give a measured twist.

    The swivel is kept in [−90°, 90°]; the wheel speed takes the sign of the forward
    speed (reversing), and turning in place (``forward = 0``) comes out as ``δ = ±90°``.

    >>> v, delta = wheel_from_body_rates(*body_rates(1.2, -0.4, 1.6), 1.6)
    >>> round(v, 12), round(delta, 12)
    (1.2, -0.4)
    """
    lateral = -yaw_rate * wheelbase  # v·sin δ
    speed = math.hypot(forward, lateral)
    if speed == 0.0:
        return 0.0, 0.0
    if forward == 0.0:
        return speed, math.copysign(math.pi / 2, lateral)
    if forward < 0.0:
        speed = -speed
    return speed, math.asin(max(-1.0, min(1.0, lateral / speed)))


def pose_derivative(pose: Any, v: Any, delta: Any, wheelbase: float) -> Any:
    """``d/dt [x, y, yaw]`` of the front-axle reference point.

    ``pose`` is a ``(3,)`` numpy array (or ``(..., 3)`` batch) or a CasADi column;
    the result has the same kind.
    """
    yaw = pose[2] if _is_casadi(pose) else pose[..., 2]
    lib = math_backend(yaw, v, delta)
    speed, yaw_rate = body_rates(v, delta, wheelbase)
    rates = (speed * lib.cos(yaw), speed * lib.sin(yaw), yaw_rate)
    if lib is ca:
        return ca.vertcat(*rates)
    return np.stack(np.broadcast_arrays(*rates), axis=-1)


def state_derivative(state: Any, control: Any, wheelbase: float) -> Any:
    """``d/dt`` of the extended state ``[x, y, yaw, v, δ]`` under ``[acceleration, swivel_rate]``.

    This is the model an MPC plans on: the wheel speed and swivel are states, their
    rates the inputs. Works on numpy arrays and CasADi columns alike.
    """
    if _is_casadi(state) or _is_casadi(control):
        pose_rate = pose_derivative(state[0:3], state[3], state[4], wheelbase)
        return ca.vertcat(pose_rate, control[0], control[1])
    state, control = np.asarray(state, dtype=float), np.asarray(control, dtype=float)
    pose_rate = pose_derivative(state[..., 0:3], state[..., 3], state[..., 4], wheelbase)
    return np.concatenate([pose_rate, control[..., 0:1], control[..., 1:2]], axis=-1)


def _is_casadi(value: Any) -> bool:
    return isinstance(value, _CASADI_TYPES)
