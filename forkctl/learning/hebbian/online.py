"""Learning online while a teacher drives (the paper's learning from demonstration), or
while the learner drives part of the time and the teacher labels (learning while driving).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from tqdm.auto import tqdm

from forkctl.interface import Policy, Vehicle
from forkctl.learning.hebbian.policy import HebbianPolicy
from forkctl.rollout import EpisodeStep, MixedPolicy, run_episode


def learn_online(
    learner: HebbianPolicy,
    teacher: Policy,
    vehicle: Vehicle,
    episodes: Sequence[tuple],
    progress: bool = True,
    beta: float = 1.0,
    seed: int = 0,
) -> dict:
    """Let ``teacher`` label ``episodes`` (``(situation, seed)`` pairs) while ``learner`` learns.

    The teacher gets the full observation (it may be a privileged expert); the learner
    learns from the image and twist only, every frame, the teacher's command as target.
    With ``beta = 1`` the teacher drives (learning from demonstration). With ``beta < 1``
    the learner's own command is executed at each step with probability ``1 − beta``
    (learning while driving, DAgger-style), so that it meets, and is taught, the states
    its own mistakes lead to; a teacher that offers ``executed(command)`` is told which
    command ran. Returns counts of frames, learner-driven frames and successes.
    """
    mixed = MixedPolicy(teacher, learner, beta, np.random.default_rng(seed))
    frames = successes = 0

    def learn(step: EpisodeStep) -> None:
        learner.learn(step.observation, step.label)

    for situation, episode_seed in tqdm(episodes, disable=not progress, unit="run", desc="learn"):
        record = run_episode(mixed, vehicle, situation, episode_seed, on_step=[learn])
        frames += record.steps
        successes += record.success
    return {
        "frames": frames,
        "learner_frames": mixed.learner_steps,
        "episodes": len(episodes),
        "successes": successes,
    }
