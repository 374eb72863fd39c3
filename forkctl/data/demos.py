"""Demonstrations: a teacher policy's runs recorded into a dataset, in parallel.

Workers drive and record each run into the dataset's ``.partial/`` folder; the calling
process then numbers and indexes them in the order of the requested episodes, so the
dataset is the same whatever the executor and the finishing order. Unsaved runs
(failures, unless asked for) are deleted.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from tqdm.auto import tqdm

from forkctl.data.recorder import DatasetRecorder
from forkctl.interface import Policy, Vehicle, uses_privileged
from forkctl.types import Outcome
from forkctl.world.situations import Situation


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
) -> list[_Recorded]:
    """Drive and record ``episodes`` in one worker; returns closed bags in ``.partial/``."""
    dataset = DatasetRecorder(root=root, storage=storage, image_format=image_format)
    policy, vehicle = policy_factory(), vehicle_factory()
    results = []
    for situation, seed in episodes:
        observation = vehicle.reset(situation, seed=seed)
        policy.reset()
        run = dataset.new_run(situation, seed, policy_name)
        try:
            while True:
                command = policy.act(
                    observation if uses_privileged(policy) else observation.without_privileged()
                )
                run.record(observation, command)
                result = vehicle.step(command)
                observation = result.observation
                if result.done:
                    break
            results.append(_Recorded(str(run.close()), run.steps, result.outcome.value))
        except BaseException:
            run.discard()
            raise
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
) -> dict:
    """Record ``episodes`` (``(situation, seed)`` pairs) into ``dataset``; counts saved/dropped."""
    own = executor is None
    executor = executor or ProcessPoolExecutor(max_workers=os.cpu_count() or 1)
    by_situation: dict[Situation, list[tuple[Situation, int]]] = {}
    for situation, seed in episodes:
        by_situation.setdefault(situation, []).append((situation, seed))
    try:
        futures = [
            executor.submit(
                _record_batch,
                policy_factory,
                vehicle_factory,
                str(dataset.root),
                dataset.storage,
                dataset.image_format,
                policy_name,
                batch,
            )
            for batch in by_situation.values()
        ]
        recorded = []
        with tqdm(total=len(episodes), disable=not progress, unit="run", desc="demos") as bar:
            for future in futures:  # in submission order: numbering follows the episodes
                batch = future.result()
                recorded.append(batch)
                bar.update(len(batch))
    finally:
        if own:
            executor.shutdown(cancel_futures=True)
    saved = dropped = 0
    for batch, runs in zip(by_situation.values(), recorded):
        for (situation, seed), run in zip(batch, runs):
            if run.outcome == Outcome.SUCCESS.value or save_failures:
                dataset.adopt(
                    Path(run.partial), situation, seed, policy_name, run.outcome, run.steps
                )
                saved += 1
            else:
                shutil.rmtree(run.partial, ignore_errors=True)
                dropped += 1
    return {"saved": saved, "dropped": dropped, "root": str(dataset.root)}
