"""The task's world: the Euro pallet, the paper's situations and grids, success and contact."""

from forkctl.world.pallet import EuroPallet
from forkctl.world.situations import (
    DOMAIN,
    GRIDS,
    KNOWN,
    START_POSE,
    UNKNOWN_BOTH,
    UNKNOWN_POSITION,
    Domain,
    Situation,
    StartPerturbation,
)
from forkctl.world.success import (
    MIN_INSERTION_DEPTH,
    STOP_SPEED,
    ContactCheck,
    SuccessCheck,
    check_contact,
    check_success,
    overlaps_pallet,
    relative_pose,
    wrap_angle,
)

__all__ = [
    "DOMAIN",
    "GRIDS",
    "KNOWN",
    "MIN_INSERTION_DEPTH",
    "START_POSE",
    "STOP_SPEED",
    "UNKNOWN_BOTH",
    "UNKNOWN_POSITION",
    "ContactCheck",
    "Domain",
    "EuroPallet",
    "Situation",
    "StartPerturbation",
    "SuccessCheck",
    "check_contact",
    "check_success",
    "overlaps_pallet",
    "relative_pose",
    "wrap_angle",
]
