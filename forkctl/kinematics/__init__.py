"""Rear-steered forklift: parameters, the one model, integrators, actuators, footprints."""

from forkctl.lazy import lazy_exports

_EXPORTS = {
    "ActuatorLags": "forkctl.kinematics.actuators",
    "BatchSetpointShaper": "forkctl.kinematics.shaping",
    "ControllerLayer": "forkctl.kinematics.actuators",
    "DriveTrain": "forkctl.kinematics.actuators",
    "ForkliftParams": "forkctl.kinematics.params",
    "SetpointShaper": "forkctl.kinematics.actuators",
    "TruckFootprint": "forkctl.kinematics.footprint",
    "body_rates": "forkctl.kinematics.model",
    "exact_arc": "forkctl.kinematics.integration",
    "pose_derivative": "forkctl.kinematics.model",
    "midpoint": "forkctl.kinematics.integration",
    "rectangle": "forkctl.kinematics.footprint",
    "rk4": "forkctl.kinematics.integration",
    "state_derivative": "forkctl.kinematics.model",
    "transform_points": "forkctl.kinematics.footprint",
    "wheel_from_body_rates": "forkctl.kinematics.model",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
