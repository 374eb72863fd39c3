"""Named policies for ``forkctl eval``: the one place that knows every policy.

A policy is named either by a registered name (``stop``) or as ``module:factory``
(any importable callable that returns a ``Policy``). Registered names resolve lazily,
so a policy whose dependencies are not installed costs nothing until it is asked for.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

POLICIES: dict[str, str] = {
    "stop": "forkctl.bench.baselines:StopPolicy",
    "mpc": "forkctl.planning.expert:MPCExpert",
    "mpc-feedback": "forkctl.planning.expert:state_feedback_expert",
    "qhebb": "forkctl.learning.hebbian_policy:qhebb_policy",
    "solar": "forkctl.learning.hebbian_policy:solar_policy",
    "cnn-lstm": "forkctl.learning.cnn_lstm:cnn_lstm_policy",
    "onnx": "forkctl.learning.onnx_export:onnx_policy",
}
"""Registered policy names → ``module:factory``."""


class UnknownPolicyError(LookupError):
    """The policy name is neither registered nor an importable ``module:factory``."""


def resolve_factory(spec: str) -> Callable[..., object]:
    """The callable that ``spec`` (a registered name or ``module:factory``) names."""
    target = POLICIES.get(spec, spec)
    if ":" not in target:
        known = ", ".join(sorted(POLICIES))
        raise UnknownPolicyError(
            f"unknown policy {spec!r}; registered: {known}; or give module:factory"
        )
    module_name, _, attribute = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise UnknownPolicyError(
            f"cannot import {module_name!r} for policy {spec!r}: {error}"
        ) from error
    try:
        factory = getattr(module, attribute)
    except AttributeError as error:
        raise UnknownPolicyError(
            f"{module_name!r} has no {attribute!r} (policy {spec!r})"
        ) from error
    if not callable(factory):
        raise UnknownPolicyError(f"{target!r} is not callable")
    return factory
