"""Rear-steered forklift: parameters, the one model, integrators, actuators, footprints."""

from forkctl.kinematics.actuators import ActuatorLags, ControllerLayer, DriveTrain, SetpointShaper
from forkctl.kinematics.footprint import TruckFootprint, rectangle, transform_points
from forkctl.kinematics.integration import exact_arc, midpoint, rk4
from forkctl.kinematics.model import (
    body_rates,
    pose_derivative,
    state_derivative,
    wheel_from_body_rates,
)
from forkctl.kinematics.params import ForkliftParams

__all__ = [
    "ActuatorLags",
    "ControllerLayer",
    "DriveTrain",
    "ForkliftParams",
    "SetpointShaper",
    "TruckFootprint",
    "body_rates",
    "exact_arc",
    "pose_derivative",
    "midpoint",
    "rectangle",
    "rk4",
    "state_derivative",
    "transform_points",
    "wheel_from_body_rates",
]
