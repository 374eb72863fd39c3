"""Named policies for ``forkctl eval``: the one place that knows every policy.

A policy is named either by a registered name (``stop``) or as ``module:factory``
(any callable that returns a ``Policy``, imported with the working directory on the
path). A factory may take ``checkpoint=FILE`` (``--checkpoint``) and ``camera=`` (the
driven vehicle's top-view renderer, for perception that compares what it sees with
what the vehicle would render), and may declare ``uses_image = False`` (the evaluation
then skips the camera). The learned policies ship pretrained (``forkctl.zoo``): named
without a checkpoint, they load the shipped one (``policy_factory``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from functools import partial
from pathlib import Path

from forkctl.interface import NoRendererError, top_view_camera
from forkctl.registry import Registry, UnknownNameError
from forkctl.types import UserError
from forkctl.zoo import SHIPPED, shipped

POLICIES = Registry(
    "policy",
    {
        "stop": "forkctl.bench.baselines:StopPolicy",
        "mpc": "forkctl.planning.expert:MPCExpert",
        "mpc-feedback": "forkctl.planning.expert:state_feedback_expert",
        "qhebb": "forkctl.learning.hebbian.policy:qhebb_policy",
        "solar": "forkctl.learning.hebbian.policy:solar_policy",
        "cnn-lstm": "forkctl.learning.cnn_lstm.policy:cnn_lstm_policy",
        "cnn-mlp": "forkctl.learning.cnn_lstm.policy:cnn_lstm_policy",
        "onnx": "forkctl.learning.cnn_lstm.onnx:onnx_policy",
    },
)
"""Registered policy names → ``module:factory``."""

AISLE_LEARNERS = Registry(
    "aisle learner",
    {
        "solar": "forkctl.learning.hebbian.policy:solar_aisle_policy",
        "qhebb": "forkctl.learning.hebbian.policy:qhebb_aisle_policy",
        "cnn-lstm": "forkctl.learning.cnn_lstm.offline:aisle_cnn_learner",
    },
)
"""Learners of the aisle protocol (``forkctl aisle``): fresh, untrained; they learn while
the protocol runs."""

AISLE_TEACHERS = Registry("aisle teacher", {"pursuit": "forkctl.planning.pursuit:PurePursuit"})
"""Teachers of the aisle protocol: ``factory(navigator, speed=…)`` → a ``Policy``."""

UnknownPolicyError = UnknownNameError
"""The policy name is neither registered nor an importable ``module:factory``."""


def resolve_factory(spec: str) -> Callable[..., object]:
    """The policy factory that ``spec`` (a registered name or ``module:factory``) names."""
    return POLICIES.resolve(spec)


def policy_factory(
    spec: str, checkpoint: str | None = None, announce: Callable[[str], None] = print
) -> tuple[Callable[..., object], str | None]:
    """The factory ``spec`` names with its checkpoint bound, and that checkpoint.

    Without ``checkpoint``, a registered learned policy loads its shipped file and says so
    through ``announce``. Raises ``UserError`` (one line, saying what to pass) for a
    policy that needs a checkpoint when none is given or shipped, ``FileNotFoundError``
    for a checkpoint that does not exist, ``UnknownNameError`` for an unknown name.
    """
    factory = resolve_factory(spec)
    if checkpoint is None and spec in SHIPPED:
        found = shipped(spec)
        if found is None:
            raise UserError(
                f"{spec}: no shipped checkpoint in this installation "
                f"({SHIPPED[spec].path} is missing); pass --checkpoint FILE or run "
                "forkctl zoo rebuild"
            )
        checkpoint = str(found.path)
        announce(f"{spec}: the shipped {found.file} ({found.summary}); see forkctl zoo show {spec}")
    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"{spec}: no checkpoint file {checkpoint}")
        factory = partial(factory, checkpoint=checkpoint)
    return factory, checkpoint


def with_vehicle_camera(
    factory: Callable[..., object], vehicle_factory: Callable[[], object], resolution: int = 160
) -> Callable[..., object]:
    """``factory`` with ``camera=`` the vehicle's top view at ``resolution`` bound, where the
    factory takes a ``camera`` and the vehicle offers one; ``factory`` unchanged otherwise."""
    try:
        takes_camera = "camera" in inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return factory
    if not takes_camera:
        return factory
    try:
        camera = top_view_camera(vehicle_factory(), resolution)
    except NoRendererError:
        return factory
    return partial(factory, camera=camera)
