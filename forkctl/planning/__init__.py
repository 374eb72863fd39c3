"""Classical control: the reference path, the CasADi tracking MPC and the MPC expert policy."""

from forkctl.planning.expert import ExpertStats, ExpertStyle, MPCExpert
from forkctl.planning.mpc import (
    MPCConfig,
    MPCSolution,
    PathTrackingMPC,
    SolveStatus,
    TrackingWeights,
)
from forkctl.planning.path import ApproachShape, ReferencePath, final_pose

__all__ = [
    "ApproachShape",
    "ExpertStats",
    "ExpertStyle",
    "MPCConfig",
    "MPCExpert",
    "MPCSolution",
    "PathTrackingMPC",
    "ReferencePath",
    "SolveStatus",
    "TrackingWeights",
    "final_pose",
]
