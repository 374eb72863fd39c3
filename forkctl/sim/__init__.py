"""Things that step time: the kinematic simulator and its top-view camera."""

from forkctl.sim.camera import CameraColours, TopViewCamera
from forkctl.sim.kinematic import KinematicSim, NoiseConfig, RunEndedError, Workspace

__all__ = [
    "CameraColours",
    "KinematicSim",
    "NoiseConfig",
    "RunEndedError",
    "TopViewCamera",
    "Workspace",
]
