"""Things that step time: the kinematic simulator and its top-view camera."""

from forkctl.lazy import lazy_exports

_EXPORTS = {
    "BatchKinematicSim": "forkctl.sim.batch",
    "CameraColours": "forkctl.sim.camera",
    "KinematicSim": "forkctl.sim.kinematic",
    "NoiseConfig": "forkctl.sim.kinematic",
    "RunEndedError": "forkctl.sim.kinematic",
    "TopViewCamera": "forkctl.sim.camera",
    "Workspace": "forkctl.sim.kinematic",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
