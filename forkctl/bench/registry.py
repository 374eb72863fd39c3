"""Named policies for ``forkctl eval``: the one place that knows every policy.

A policy is named either by a registered name (``stop``) or as ``module:factory``
(any callable that returns a ``Policy``, imported with the working directory on the
path). A factory may take ``checkpoint=FILE`` (``--checkpoint``) and may declare
``uses_image = False`` (the evaluation then skips the camera).
"""

from __future__ import annotations

from collections.abc import Callable

from forkctl.registry import Registry, UnknownNameError

POLICIES = Registry(
    "policy",
    {
        "stop": "forkctl.bench.baselines:StopPolicy",
        "mpc": "forkctl.planning.expert:MPCExpert",
        "mpc-feedback": "forkctl.planning.expert:state_feedback_expert",
        "qhebb": "forkctl.learning.hebbian.policy:qhebb_policy",
        "solar": "forkctl.learning.hebbian.policy:solar_policy",
        "cnn-lstm": "forkctl.learning.cnn_lstm.policy:cnn_lstm_policy",
        "onnx": "forkctl.learning.cnn_lstm.onnx:onnx_policy",
    },
)
"""Registered policy names → ``module:factory``."""

UnknownPolicyError = UnknownNameError
"""The policy name is neither registered nor an importable ``module:factory``."""


def resolve_factory(spec: str) -> Callable[..., object]:
    """The policy factory that ``spec`` (a registered name or ``module:factory``) names."""
    return POLICIES.resolve(spec)
