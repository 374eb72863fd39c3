"""Classical control: the reference path, the CasADi tracking MPC and the MPC expert policy."""

from forkctl.lazy import lazy_exports

_EXPORTS = {
    "ApproachShape": "forkctl.planning.path",
    "ExpertStats": "forkctl.planning.expert",
    "ExpertStyle": "forkctl.planning.expert",
    "MPCConfig": "forkctl.planning.mpc",
    "MPCExpert": "forkctl.planning.expert",
    "MPCSolution": "forkctl.planning.mpc",
    "PathTrackingMPC": "forkctl.planning.mpc",
    "ReferencePath": "forkctl.planning.path",
    "SolveStatus": "forkctl.planning.mpc",
    "TrackingWeights": "forkctl.planning.mpc",
    "final_pose": "forkctl.planning.path",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
