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

The MPC replans from wherever the learner drifted. States it cannot recover from are
counted and reported per round, not hidden: steps where it had no plan and could only
command a stop, steps on a fallback plan after a failed solve, and episodes that
contain any such step.

``learning`` never imports ``planning``: the expert arrives as a ``Policy`` factory. It
may offer ``executed(command)`` (the MPC expert does) to follow the command that ran.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from forkctl.data.recorder import DatasetRecorder
from forkctl.interface import Policy, Vehicle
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
    expert_stats = getattr(expert, "stats", None)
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


def _expert_counts(stats) -> tuple[int, int]:
    if stats is None:
        return 0, 0
    return getattr(stats, "stops", 0), getattr(stats, "fallback_steps", 0)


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
) -> list[RoundStats]:
    """Run ``config.rounds`` DAgger rounds from ``initial_checkpoint``.

    Args:
        demonstrations: dataset folders of the expert's demonstrations (aggregated with
            every round's labels).
        out: ``out/round_k/`` holds round k's dataset (``data/``) and training (``train/``).
        retrain: ``(dataset folders, init checkpoint, out folder, epochs) → best
            checkpoint``; the CLI passes ``forkctl.learning.cnn_lstm.train.train`` on caches.
        learner_factory: checkpoint → ``Policy`` (default: ``CNNLSTMPolicy``).
    """
    import torch

    from forkctl.learning.cnn_lstm.policy import CNNLSTMPolicy

    threads = torch.get_num_threads()
    out = Path(out)
    learner_factory = learner_factory or (lambda path: CNNLSTMPolicy(path, device="cpu"))
    checkpoint = Path(initial_checkpoint)
    datasets = [Path(d) for d in demonstrations]
    expert, vehicle = expert_factory(), vehicle_factory()
    history = []
    for r in range(1, config.rounds + 1):
        # New seeds every round: the learner meets fresh start perturbations and noise.
        base = 1000 * r
        episodes = [
            (situations[k % len(situations)], base + k // len(situations))
            for k in range(config.episodes_per_round)
        ]
        data = DatasetRecorder(root=out / f"round_{r}" / "data")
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
        # the retraining gets every thread back (on one it ran at 275 frames/s, not 400).
        torch.set_num_threads(threads)
        history.append(stats)
        if progress:
            tqdm.write(stats.summary())
        datasets.append(data.root)
        if retrain is not None:
            checkpoint = retrain(
                datasets, checkpoint, out / f"round_{r}" / "train", config.epochs_per_round
            )
        (out / "dagger.json").write_text(
            json.dumps(
                {
                    "config": asdict(config),
                    "rounds": [asdict(s) for s in history],
                    "checkpoint": str(checkpoint),
                },
                indent=1,
            )
        )
    return history
