"""The task's world: the Euro pallet, the paper's situations and grids, success and contact."""

from forkctl.lazy import lazy_exports

_EXPORTS = {
    "DOMAIN": "forkctl.world.situations",
    "GRIDS": "forkctl.world.situations",
    "KNOWN": "forkctl.world.situations",
    "MIN_INSERTION_DEPTH": "forkctl.world.success",
    "START_POSE": "forkctl.world.situations",
    "STOP_SPEED": "forkctl.world.success",
    "UNKNOWN_BOTH": "forkctl.world.situations",
    "UNKNOWN_POSITION": "forkctl.world.situations",
    "ContactCheck": "forkctl.world.success",
    "Domain": "forkctl.world.situations",
    "EuroPallet": "forkctl.world.pallet",
    "Situation": "forkctl.world.situations",
    "StartPerturbation": "forkctl.world.situations",
    "SuccessCheck": "forkctl.world.success",
    "check_contact": "forkctl.world.success",
    "check_success": "forkctl.world.success",
    "overlaps_pallet": "forkctl.world.success",
    "relative_pose": "forkctl.world.success",
    "wrap_angle": "forkctl.world.success",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
