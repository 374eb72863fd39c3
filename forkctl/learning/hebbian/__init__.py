"""Channel-representation associative learning (qHebb, SOLAR) as a forklift policy.

``channels`` (the channel representation), ``qhebb`` (the qHebb update, priors,
predictive coding), ``features`` (GIST, the pallet-pose front end, channel codings),
``policy`` (``HebbianPolicy``) and ``online`` (``learn_online``). numpy and scipy only.
"""

from forkctl.learning.hebbian.channels import ChannelBasis, outer_encode
from forkctl.learning.hebbian.features import (
    ChannelEncodedFeatures,
    FeatureExtractor,
    GistFeatures,
    JointChannelFeatures,
    PalletPoseFeatures,
)
from forkctl.learning.hebbian.online import learn_online
from forkctl.learning.hebbian.policy import (
    FEATURES,
    CommandChannels,
    HebbianConfig,
    HebbianPolicy,
    map_steer,
    qhebb_policy,
    solar_policy,
    unmap_steer,
)
from forkctl.learning.hebbian.qhebb import PredictiveCoding, QHebb, absolute_prior

__all__ = [
    "FEATURES",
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
