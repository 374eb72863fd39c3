"""Named policies for ``forkctl eval``: the one place that knows every policy.

A policy is named either by a registered name (``stop``) or as ``module:factory``
(any callable that returns a ``Policy``, imported with the working directory on the
path). A factory may take ``checkpoint=FILE`` (``--checkpoint``), and it may declare
two capabilities (``forkctl.interface.CAPABILITIES``): ``uses_image = False`` (the
vehicle then renders no camera image) and ``takes_camera = True`` (it is given
``camera=``, the driven vehicle's top-view renderer, for perception that compares what
it sees with what the vehicle would render). The learned policies ship pretrained
(``forkctl.zoo``): named without a checkpoint, they load the shipped one.
``policy_for`` does all of it: the policy and vehicle factories, ready to drive.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from forkctl.interface import NoRendererError, capability, top_view_camera
from forkctl.lazy import installed
from forkctl.registry import Registry, UnknownNameError
from forkctl.types import IMAGE_RESOLUTION, UserError
from forkctl.zoo import SHIPPED, ZOO_DIR, shipped

POLICIES = Registry(
    "policy",
    {
        "stop": "forkctl.bench.baselines:StopPolicy",
        "mpc": "forkctl.planning.expert:MPCExpert",
        "mpc-rti": "forkctl.planning.expert:rti_expert",
        "mpc-feedback": "forkctl.planning.expert:state_feedback_expert",
        "qhebb": "forkctl.learning.hebbian.policy:qhebb_policy",
        "solar": "forkctl.learning.hebbian.policy:solar_policy",
        "cnn-lstm": "forkctl.learning.cnn_lstm.drive:cnn_lstm_policy",
        "cnn-mlp": "forkctl.learning.cnn_lstm.drive:cnn_lstm_policy",
        "onnx": "forkctl.learning.cnn_lstm.onnx:onnx_policy",
        "ppo": "forkctl.learning.rl.policy:ppo_policy",
        "ppo-cnn": "forkctl.learning.rl.estimated:ppo_cnn_policy",
    },
)
"""Registered policy names → ``module:factory``."""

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
    through ``announce``; where that file ships with its ONNX export, the export is bound
    too (``export=``: it drives where torch is not installed). Raises ``UserError`` (one
    line, saying what to pass) for a policy that needs a checkpoint when none is given or
    shipped, ``FileNotFoundError`` for a checkpoint that does not exist,
    ``UnknownNameError`` for an unknown name.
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
        found.verify()
        checkpoint = str(found.path)
        announce(f"{spec}: the shipped {found.file} ({found.summary}); see forkctl zoo show {spec}")
        if found.export_path is not None and found.export_path.is_file():
            found.verify(found.export)
            factory = partial(factory, export=str(found.export_path))
            if not installed("torch"):
                announce(f"{spec}: torch is not installed: it drives {found.export} on onnxruntime")
    for keyword, file in SHIPPED[spec].uses if spec in SHIPPED else ():
        SHIPPED[spec].verify(file)  # the shipped parts it reads beside its checkpoint
        factory = partial(factory, **{keyword: str(ZOO_DIR / file)})
    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"{spec}: no checkpoint file {checkpoint}")
        factory = partial(factory, checkpoint=checkpoint)
    return factory, checkpoint


def with_vehicle_camera(
    factory: Callable[..., object],
    vehicle_factory: Callable[[], object],
    resolution: int = IMAGE_RESOLUTION,
) -> Callable[..., object]:
    """``factory`` with ``camera=`` the vehicle's top view at ``resolution`` bound, where the
    factory declares ``takes_camera`` and the vehicle offers one; ``factory`` unchanged
    otherwise."""
    if not capability(factory, "takes_camera"):
        return factory
    try:
        camera = top_view_camera(vehicle_factory(), resolution)
    except NoRendererError:
        return factory
    return partial(factory, camera=camera)


@dataclass(frozen=True)
class ReadyPolicy:
    """A policy ready to drive: its ``factory`` (checkpoint and camera bound), the
    ``vehicle`` factory it drives (rendering only if the policy reads images) and the
    ``checkpoint`` it loads (``None`` for a policy without one)."""

    factory: Callable[..., object]
    vehicle: Callable[[], object]
    checkpoint: str | None


def policy_for(
    spec: str,
    checkpoint: str | None = None,
    vehicle: str = "kinematic",
    noise: bool = True,
    render: bool = True,
    check: bool = False,
    announce: Callable[[str], None] = print,
) -> ReadyPolicy:
    """The policy ``spec`` names (its shipped checkpoint unless ``checkpoint`` is given) and
    the ``vehicle`` (a registered name or ``module:factory``) it drives, with ``noise``;
    images are rendered where ``render`` and the policy reads them, and the policy gets
    the vehicle's camera where it takes one. With ``check`` the policy is built once
    here, so that a damaged or foreign checkpoint is refused before any run. Raises
    ``UserError`` for an unknown name, a missing checkpoint or a vehicle option the
    vehicle cannot take.

    >>> ready = policy_for("mpc", vehicle="kinematic", noise=False)
    >>> ready.checkpoint is None, type(ready.vehicle()).__name__
    (True, 'KinematicSim')
    """
    factory, checkpoint = policy_factory(spec, checkpoint, announce=announce)
    if check and checkpoint is not None:
        factory()
    return ready_to_drive(factory, checkpoint, vehicle, noise, render)


def ready_to_drive(
    factory: Callable[..., object],
    checkpoint: str | None,
    vehicle: str = "kinematic",
    noise: bool = True,
    render: bool = True,
) -> ReadyPolicy:
    """The second half of ``policy_for``, for a ``factory`` that ``policy_factory`` gave:
    the ``vehicle`` factory (rendering only where ``render`` and the policy reads images)
    and the policy's camera bound where it takes one."""
    from forkctl.sim.registry import vehicle_factory

    if not render and capability(factory, "uses_image"):
        raise UserError(
            "this policy reads the camera image; it cannot drive with --no-render (that "
            "is for policies that read none, such as mpc)"
        )
    render = render and bool(capability(factory, "uses_image"))
    vehicles = vehicle_factory(vehicle, noise=noise, render=render)
    if render:
        factory = with_vehicle_camera(factory, vehicles)
    return ReadyPolicy(factory, vehicles, checkpoint)
