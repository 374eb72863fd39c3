"""Learned controllers: channel representations, qHebb/SOLAR, GIST features, Hebbian policy.

``learning`` never imports ``planning``: a teacher (the MPC expert) is handed in as a ``Policy``.
"""

from forkctl.learning.channels import ChannelBasis, outer_encode
from forkctl.learning.features import (
    ChannelEncodedFeatures,
    FeatureExtractor,
    GistFeatures,
    JointChannelFeatures,
    PalletPoseFeatures,
)
from forkctl.learning.hebbian import PredictiveCoding, QHebb, absolute_prior
from forkctl.learning.hebbian_policy import (
    CommandChannels,
    HebbianConfig,
    HebbianPolicy,
    learn_online,
    map_steer,
    qhebb_policy,
    solar_policy,
    unmap_steer,
)

__all__ = [
    "ChannelBasis",
    "ChannelEncodedFeatures",
    "CommandChannels",
    "FeatureExtractor",
    "GistFeatures",
    "HebbianConfig",
    "HebbianPolicy",
    "JointChannelFeatures",
    "PalletPoseFeatures",
    "PredictiveCoding",
    "QHebb",
    "absolute_prior",
    "learn_online",
    "map_steer",
    "outer_encode",
    "qhebb_policy",
    "solar_policy",
    "unmap_steer",
]
