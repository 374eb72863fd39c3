"""Demonstrations: a teacher policy's runs recorded into a dataset, in parallel.

With ``command_noise`` > 0 the demonstrations are noise-injected (DART, Laskey et al.
2017): the truck executes the teacher's command plus seeded, temporally correlated noise
(AR(1), correlation 0.9 per step, standard deviation ``command_noise`` on steer and half
of it on speed), the bag records the teacher's own command as the label. The runs then show how the
teacher recovers from small deviations, which plain demonstrations never contain. The
noise fades out within 4.5 m of the pallet (none within 2.5 m): during the final
insertion any deviation pushes a tine into a block. The MPC expert is not told the
executed command (``MPCExpert.executed``): an observer that followed the noisy commands
would steer against noise it cannot see coming.

Workers drive and record each run into the dataset's ``.partial/`` folder; the calling
process adopts each batch's runs into the dataset as the batch finishes (a rename and an
atomic index write per run), so an interrupt of any kind loses only the runs in
flight. Run numbers are reserved up front in the order of the requested episodes, so
the dataset is the same whatever the executor and the finishing order (a run that is
not saved leaves its number unused). Unsaved runs (failures, unless asked for) are
deleted.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

from forkctl.data.recorder import DatasetRecorder
from forkctl.interface import Policy, Vehicle
from forkctl.pool import run_batches
from forkctl.rollout import NoisyPolicy, episode_rng, run_episode
from forkctl.types import Outcome
from forkctl.world.situations import Situation

_NOISE_STREAM = 7919


@dataclass(frozen=True)
class _Recorded:
    partial: str
    steps: int
    outcome: str


def _record_batch(
    policy_factory,
    vehicle_factory,
    root: str,
    storage: str,
    image_format: str,
    policy_name: str,
    episodes: Sequence[tuple[Situation, int]],
    command_noise: float = 0.0,
) -> list[_Recorded]:
    """Drive and record ``episodes`` in one worker; returns closed bags in ``.partial/``."""
    dataset = DatasetRecorder(root=root, storage=storage, image_format=image_format, worker=True)
    teacher, vehicle = policy_factory(), vehicle_factory()
    results = []
    for situation, seed in episodes:
        policy = teacher
        if command_noise > 0:
            rng = episode_rng(situation, seed, _NOISE_STREAM)
            policy = NoisyPolicy(teacher, command_noise, rng)
        with dataset.new_run(situation, seed, policy_name) as run:  # discarded on any error
            record = run_episode(policy, vehicle, situation, seed, on_step=[run.record_step])
            results.append(_Recorded(str(run.close()), run.steps, record.outcome.value))
    return results


def record_demonstrations(
    policy_factory: Callable[[], Policy],
    vehicle_factory: Callable[[], Vehicle],
    episodes: Sequence[tuple[Situation, int]],
    dataset: DatasetRecorder,
    policy_name: str = "mpc",
    executor: Executor | None = None,
    save_failures: bool = False,
    progress: bool = True,
    command_noise: float = 0.0,
) -> dict:
    """Record ``episodes`` (``(situation, seed)`` pairs) into ``dataset``; counts saved/dropped.

    Each finished batch (the episodes of one situation) joins the dataset at once: on an
    interrupt the finished runs stay listed in ``dataset.runs`` and nothing half-written
    is."""
    base = dataset.next_number()
    by_situation: dict[Situation, list[tuple[int, Situation, int]]] = {}
    for k, (situation, seed) in enumerate(episodes):
        by_situation.setdefault(situation, []).append((base + k, situation, seed))
    groups = list(by_situation.values())
    batches = [
        (
            policy_factory,
            vehicle_factory,
            str(dataset.root),
            dataset.storage,
            dataset.image_format,
            policy_name,
            [(situation, seed) for _, situation, seed in group],
            command_noise,
        )
        for group in groups
    ]
    counts = {"saved": 0, "dropped": 0}

    def adopt(i: int, runs: list[_Recorded]) -> None:
        for (number, situation, seed), run in zip(groups[i], runs):
            if run.outcome == Outcome.SUCCESS.value or save_failures:
                dataset.adopt(
                    Path(run.partial),
                    situation,
                    seed,
                    policy_name,
                    run.outcome,
                    run.steps,
                    number=number,
                )
                counts["saved"] += 1
            else:
                shutil.rmtree(run.partial, ignore_errors=True)
                counts["dropped"] += 1

    run_batches(_record_batch, batches, executor, progress, "demos", len(episodes), adopt)
    return {**counts, "root": str(dataset.root)}
