"""The two protocols that carry everything: a ``Vehicle`` and a ``Policy``.

Any policy drives any vehicle through these, and the benchmark knows nothing else::

    >>> from forkctl import KNOWN, KinematicSim
    >>> from forkctl.bench.baselines import StopPolicy
    >>> vehicle, policy = KinematicSim(noise=False), StopPolicy()
    >>> observation = vehicle.reset(KNOWN[0], seed=0)
    >>> policy.reset()
    >>> result = vehicle.step(policy.act(observation))
    >>> result.done
    False
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

from forkctl.types import Command, Observation, StepResult

if TYPE_CHECKING:
    from forkctl.world.situations import Situation


@runtime_checkable
class Vehicle(Protocol):
    """Something that drives: a simulator, an adapter to another simulator, a real truck.

    ``reset(situation, seed)`` places truck and pallet for a situation (the seed picks
    the start perturbation and the noise, so a run is reproducible from it) and
    returns the first observation. ``step(command)`` applies one normalized command
    for one control period and returns a ``StepResult`` whose ``done`` and
    ``outcome`` say whether and how the run ended.
    """

    def reset(self, situation: Situation, seed: int = 0) -> Observation: ...

    def step(self, command: Command) -> StepResult: ...


@runtime_checkable
class Policy(Protocol):
    """Something that drives a vehicle: an MPC expert, a learned network, a human.

    ``reset()`` is called at the start of every run (clear recurrent state);
    ``act(observation)`` returns the command for the next control period.

    A policy that needs the ground truth (an expert that "sees the scene") declares
    ``uses_privileged = True``; the benchmark hands every other policy observations
    with ``privileged = None``.
    """

    def reset(self) -> None: ...

    def act(self, observation: Observation) -> Command: ...


def uses_privileged(policy: Policy) -> bool:
    """Whether ``policy`` declared that it reads the privileged ground truth."""
    return bool(getattr(policy, "uses_privileged", False))
