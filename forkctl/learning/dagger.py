"""DAgger with the MPC expert (Ross, Gordon & Bagnell 2011): label what the learner visits.

A human expert can only demonstrate; the MPC expert can say what it would command from
any state. Each round:

1. roll out the current learner on training situations; at every step the expert, fed
   the full observation, gives its label (the command it would send from there). With
   probability β the expert's command is executed instead of the learner's (β-mixing,
   ``β_r = beta * beta_decay^(r−1)``), and the expert is told which command ran;
2. record every visited state with the expert's label as a run of a new dataset
   (``round_k/``), the learner's own command beside it in the run's entry;
3. retrain on the demonstrations plus all rounds so far, starting from the previous
   weights.

Like Ross et al.'s algorithm, which returns the best of the rounds' policies on
validation rather than the last, ``dagger`` given a ``score`` keeps ``out/best.pt``: a
copy of the round whose retrained checkpoint scores highest (one round's retraining can
drive worse than the round before it, more data or not).

The MPC replans from wherever the learner drifted. States it cannot recover from are
counted and reported per round, not hidden: steps where it had no plan and could only
command a stop, steps on a fallback plan after a failed solve, and episodes that
contain any such step.

``learning`` never imports ``planning``: the expert arrives as a ``Policy`` factory. It
may offer ``executed(command)`` (the MPC expert does) to follow the command that ran.

With an ``executor`` (a process pool, Dask's ``client.get_executor()``) the rollouts of a
round run in parallel, a few episodes per task, each episode with its own β-draw stream
``[seed, round, episode]``; every finished run joins the round's dataset at once, under
the number its episode reserved, so the dataset does not depend on the executor.
Without one they run here, one after the other, on one β stream.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from forkctl.data.recorder import DatasetRecorder
from forkctl.files import atomic_write, replacing
from forkctl.interface import Policy, Vehicle, capability
from forkctl.pool import run_batches
from forkctl.rollout import MixedPolicy, run_episode
from forkctl.types import Outcome
from forkctl.world.situations import Situation


@dataclass(frozen=True)
class DaggerConfig:
    """Rounds, β-mixing and the data budget.

    Attributes:
        rounds: aggregation rounds after the initial behaviour cloning.
        beta, beta_decay: probability that the expert's command is executed in round r
            is ``beta * beta_decay^(r−1)`` (default: half the steps in round 1, then the
            learner alone, so that later rounds visit the learner's own mistakes).
        episodes_per_round: learner rollouts per round (situations cycled, new seeds).
        max_steps_per_round: budget of labelled steps per round (``None``: no cap).
        epochs_per_round: retraining epochs after each round.
    """

    rounds: int = 3
    beta: float = 0.5
    beta_decay: float = 0.0
    episodes_per_round: int = 114
    max_steps_per_round: int | None = None
    epochs_per_round: int = 8

    def beta_of(self, round_index: int) -> float:
        return self.beta * self.beta_decay ** (round_index - 1)


@dataclass
class RoundStats:
    """What one round collected and what the expert could not recover from."""

    round: int
    beta: float
    episodes: int = 0
    steps: int = 0
    learner_steps: int = 0
    successes: int = 0
    outcomes: dict | None = None
    expert_stop_steps: int = 0
    expert_fallback_steps: int = 0
    unrecoverable_episodes: int = 0
    dataset: str = ""

    def summary(self) -> str:
        return (
            f"round {self.round} (β = {self.beta:.3f}): {self.episodes} rollouts, "
            f"{self.steps} labelled steps ({self.learner_steps} driven by the learner), "
            f"{self.successes} successes, outcomes {self.outcomes}; expert could not plan "
            f"on {self.expert_stop_steps} steps, fallback on {self.expert_fallback_steps}, "
            f"{self.unrecoverable_episodes} episodes with such steps"
        )


def collect_round(
    learner: Policy,
    expert: Policy,
    vehicle: Vehicle,
    episodes: Sequence[tuple[Situation, int]],
    beta: float,
    dataset: DatasetRecorder,
    round_index: int = 1,
    seed: int = 0,
    max_steps: int | None = None,
    progress: bool = True,
) -> RoundStats:
    """Roll out ``learner`` (β-mixed with ``expert``) and record the expert's labels."""
    mixed = MixedPolicy(
        expert, learner, beta, np.random.default_rng([seed, round_index]), ask_learner_always=True
    )
    stats = RoundStats(round_index, beta, outcomes={})
    expert_stats = capability(expert, "stats")
    for situation, episode_seed in tqdm(
        episodes, disable=not progress, unit="run", desc=f"dagger round {round_index}"
    ):
        if max_steps is not None and stats.steps >= max_steps:
            break
        before = _expert_counts(expert_stats)
        with dataset.new_run(situation, episode_seed, f"dagger-{round_index}") as run:
            record = run_episode(mixed, vehicle, situation, episode_seed, on_step=[run.record_step])
            outcome = record.outcome
            after = _expert_counts(expert_stats)
            stops, fallbacks = after[0] - before[0], after[1] - before[1]
            run.save(
                outcome.value,
                beta=beta,
                expert_stop_steps=stops,
                expert_fallback_steps=fallbacks,
                learner_commands=np.round(mixed.learner_commands, 4).tolist(),
            )
        stats.episodes += 1
        stats.steps += run.steps
        stats.successes += outcome is Outcome.SUCCESS
        stats.outcomes[outcome.value] = stats.outcomes.get(outcome.value, 0) + 1
        stats.expert_stop_steps += stops
        stats.expert_fallback_steps += fallbacks
        stats.unrecoverable_episodes += stops > 0
    stats.learner_steps = mixed.learner_steps
    stats.dataset = str(dataset.root)
    return stats


@dataclass(frozen=True)
class _Collected:
    partial: str
    steps: int
    outcome: str
    stops: int
    fallbacks: int
    learner_steps: int
    learner_commands: list


def _collect_batch(
    learner_factory, expert_factory, vehicle_factory, root, round_index, seed, beta, episodes
) -> list[_Collected]:
    """A worker's share of a round: episodes ``(k, situation, seed)`` into ``.partial/``."""
    learner, expert, vehicle = learner_factory(), expert_factory(), vehicle_factory()
    dataset = DatasetRecorder(root=root, worker=True)
    expert_stats = capability(expert, "stats")
    results = []
    for k, situation, episode_seed in episodes:
        rng = np.random.default_rng([seed, round_index, k])
        mixed = MixedPolicy(expert, learner, beta, rng, ask_learner_always=True)
        before = _expert_counts(expert_stats)
        with dataset.new_run(situation, episode_seed, f"dagger-{round_index}") as run:
            record = run_episode(mixed, vehicle, situation, episode_seed, on_step=[run.record_step])
            partial = run.close()  # discarded instead if the episode raised
        after = _expert_counts(expert_stats)
        results.append(
            _Collected(
                str(partial),
                run.steps,
                record.outcome.value,
                after[0] - before[0],
                after[1] - before[1],
                mixed.learner_steps,
                np.round(mixed.learner_commands, 4).tolist(),
            )
        )
    return results


def collect_round_parallel(
    learner_factory: Callable[[], Policy],
    expert_factory: Callable[[], Policy],
    vehicle_factory: Callable[[], Vehicle],
    episodes: Sequence[tuple[Situation, int]],
    beta: float,
    dataset: DatasetRecorder,
    executor,
    round_index: int = 1,
    seed: int = 0,
    progress: bool = True,
    per_task: int = 4,
) -> RoundStats:
    """``collect_round`` on ``executor`` (factories picklable for a process pool)."""
    base = dataset.next_number()
    numbered = [(k, situation, s) for k, (situation, s) in enumerate(episodes)]
    groups = [numbered[i : i + per_task] for i in range(0, len(numbered), per_task)]
    stats = RoundStats(round_index, beta, outcomes={})
    root = str(dataset.root)
    batches = [
        (learner_factory, expert_factory, vehicle_factory, root, round_index, seed, beta, g)
        for g in groups
    ]

    def adopt(i: int, collected: list[_Collected]) -> None:
        for (k, situation, episode_seed), run in zip(groups[i], collected):
            dataset.adopt(
                Path(run.partial),
                situation,
                episode_seed,
                f"dagger-{round_index}",
                run.outcome,
                run.steps,
                number=base + k,
                beta=beta,
                expert_stop_steps=run.stops,
                expert_fallback_steps=run.fallbacks,
                learner_commands=run.learner_commands,
            )
            stats.episodes += 1
            stats.steps += run.steps
            stats.learner_steps += run.learner_steps
            stats.successes += run.outcome == Outcome.SUCCESS.value
            stats.outcomes[run.outcome] = stats.outcomes.get(run.outcome, 0) + 1
            stats.expert_stop_steps += run.stops
            stats.expert_fallback_steps += run.fallbacks
            stats.unrecoverable_episodes += run.stops > 0

    desc = f"dagger round {round_index}"
    run_batches(_collect_batch, batches, executor, progress, desc, len(episodes), adopt)
    stats.outcomes = dict(sorted(stats.outcomes.items()))
    stats.dataset = root
    return stats


def _expert_counts(stats) -> tuple[int, int]:
    if stats is None:
        return 0, 0
    return stats.stops, stats.fallback_steps


def dagger(
    initial_checkpoint: str | Path,
    demonstrations: Sequence[str | Path],
    out: str | Path,
    expert_factory: Callable[[], Policy],
    vehicle_factory: Callable[[], Vehicle],
    situations: Sequence[Situation],
    config: DaggerConfig = DaggerConfig(),
    retrain: Callable[[list, Path, Path, int], Path] | None = None,
    learner_factory: Callable[[Path], Policy] | None = None,
    seed: int = 0,
    progress: bool = True,
    executor=None,
    score: Callable[[Path], tuple] | None = None,
) -> list[RoundStats]:
    """Run ``config.rounds`` DAgger rounds from ``initial_checkpoint``.

    Args:
        demonstrations: dataset folders of the expert's demonstrations (aggregated with
            every round's labels).
        out: ``out/round_k/`` holds round k's dataset (``data/``) and training (``train/``).
        retrain: ``(dataset folders, init checkpoint, out folder, epochs) → best
            checkpoint``; the CLI passes ``forkctl.learning.cnn_lstm.train.train`` on caches.
        learner_factory: checkpoint → ``Policy`` (default: ``CNNLSTMPolicy``); with an
            executor it must be picklable (a class or a ``functools.partial``).
        executor: run each round's rollouts on it (see the module docstring); the
            factories must then be picklable, and ``max_steps_per_round`` is not applied.
        score: ``checkpoint → rank`` (higher first) of a round's retrained checkpoint;
            with it and ``retrain``, ``out/best.pt`` is a copy of the best round's so far,
            and ``dagger.json`` names that round (``best_round``).
    """
    import torch

    from forkctl.learning.cnn_lstm.policy import CNNLSTMPolicy

    threads = torch.get_num_threads()
    out = Path(out)
    learner_factory = learner_factory or partial(CNNLSTMPolicy, device="cpu")
    checkpoint = Path(initial_checkpoint)
    datasets = [Path(d) for d in demonstrations]
    expert, vehicle = (
        (None, None) if executor is not None else (expert_factory(), vehicle_factory())
    )
    history, best_round, best_rank = [], None, None
    for r in range(1, config.rounds + 1):
        # New seeds every round: the learner meets fresh start perturbations and noise.
        base = 1000 * r
        episodes = [
            (situations[k % len(situations)], base + k // len(situations))
            for k in range(config.episodes_per_round)
        ]
        data = DatasetRecorder(root=out / f"round_{r}" / "data")
        if executor is not None:
            stats = collect_round_parallel(
                partial(learner_factory, str(checkpoint)),
                expert_factory,
                vehicle_factory,
                episodes,
                config.beta_of(r),
                data,
                executor,
                r,
                seed,
                progress,
            )
        else:
            stats = collect_round(
                learner_factory(checkpoint),
                expert,
                vehicle,
                episodes,
                config.beta_of(r),
                data,
                r,
                seed,
                config.max_steps_per_round,
                progress,
            )
        # The learner pins torch to one thread for its single-step inference (as deployed);
        # the retraining gets every thread back.
        torch.set_num_threads(threads)
        history.append(stats)
        if progress:
            tqdm.write(stats.summary())
        datasets.append(data.root)
        if retrain is not None:
            checkpoint = retrain(
                datasets, checkpoint, out / f"round_{r}" / "train", config.epochs_per_round
            )
            rank = score(checkpoint) if score is not None else None
            if rank is not None and (best_rank is None or rank > best_rank):  # ties: earlier
                best_round, best_rank = r, rank
                _copy(checkpoint, out / "best.pt")
        record = {
            "config": asdict(config),
            "rounds": [asdict(s) for s in history],
            "checkpoint": str(checkpoint),
        }
        if best_round is not None:
            record |= {"best_round": best_round, "best": str(out / "best.pt")}
        atomic_write(out / "dagger.json", json.dumps(record, indent=1))
    return history


def _copy(source: Path, target: Path) -> None:
    """``source`` to ``target`` through a partial file, so that no reader sees half of it."""
    with replacing(target) as partial:
        shutil.copyfile(source, partial)
