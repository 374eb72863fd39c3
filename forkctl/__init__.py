"""forkctl: forklift pallet pick-up with classical and learned controllers behind one interface.

>>> import forkctl
>>> sim = forkctl.KinematicSim(noise=False)
>>> observation = sim.reset(forkctl.KNOWN[0], seed=0)
>>> observation.image.shape
(160, 160, 3)

The names below are imported when first used, so that ``import forkctl`` (and the
``forkctl`` command's start) loads no simulator, solver or network it does not need.
"""

from forkctl.lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "Policy": "forkctl.interface",
    "Vehicle": "forkctl.interface",
    "ForkliftParams": "forkctl.kinematics.params",
    "KinematicSim": "forkctl.sim.kinematic",
    "TopViewCamera": "forkctl.sim.camera",
    **dict.fromkeys(
        ("Command", "Observation", "Outcome", "Pose2D", "Privileged", "StepResult", "Twist"),
        "forkctl.types",
    ),
    **dict.fromkeys(
        ("DOMAIN", "GRIDS", "KNOWN", "UNKNOWN_BOTH", "UNKNOWN_POSITION", "Situation"),
        "forkctl.world.situations",
    ),
    "EuroPallet": "forkctl.world.pallet",
    "check_contact": "forkctl.world.success",
    "check_success": "forkctl.world.success",
}

__all__ = sorted([*_EXPORTS, "__version__"])
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
