"""forkctl: forklift pallet pick-up with classical and learned controllers behind one interface.

>>> import forkctl
>>> sim = forkctl.KinematicSim(noise=False)
>>> observation = sim.reset(forkctl.KNOWN[0], seed=0)
>>> observation.image.shape
(160, 160, 3)
"""

from forkctl.interface import Policy, Vehicle
from forkctl.kinematics import ForkliftParams
from forkctl.sim import KinematicSim, TopViewCamera
from forkctl.types import Command, Observation, Outcome, Pose2D, Privileged, StepResult, Twist
from forkctl.world import (
    DOMAIN,
    GRIDS,
    KNOWN,
    UNKNOWN_BOTH,
    UNKNOWN_POSITION,
    EuroPallet,
    Situation,
    check_contact,
    check_success,
)

__version__ = "0.1.0"

__all__ = [
    "DOMAIN",
    "GRIDS",
    "KNOWN",
    "UNKNOWN_BOTH",
    "UNKNOWN_POSITION",
    "Command",
    "EuroPallet",
    "ForkliftParams",
    "KinematicSim",
    "Observation",
    "Outcome",
    "Policy",
    "Pose2D",
    "Privileged",
    "Situation",
    "StepResult",
    "TopViewCamera",
    "Twist",
    "Vehicle",
    "__version__",
    "check_contact",
    "check_success",
]
