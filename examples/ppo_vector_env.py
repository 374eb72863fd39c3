"""The shipped PPO actor driving 256 pick-ups at once through the vector environment.

    python examples/ppo_vector_env.py [--lanes 256]

``gym.make_vec(..., vectorization_mode="vector_entry_point")`` builds the environment on
one batch simulator (no subprocesses); the actor (numpy only) answers all lanes in one
call. Each lane's first episode is counted; the script prints the success and clean
shares and the steps per second (about 5 s on a 2-core machine).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import forkctl.envs  # noqa: F401  (registers forkctl/PalletPickup-v0)
from forkctl.learning.rl.policy import PPONetwork, features
from forkctl.world.success import relative_poses
from forkctl.zoo import SHIPPED


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lanes", type=int, default=256)
    lanes = parser.parse_args().lanes
    shipped = SHIPPED["ppo"]
    shipped.verify()  # the file is the one the provenance records
    actor = PPONetwork.load(shipped.path)
    envs = gym.make_vec(
        "forkctl/PalletPickup-v0",
        num_envs=lanes,
        vectorization_mode="vector_entry_point",
        situations="domain",
        privileged=True,
        images=False,
    )
    observations, _ = envs.reset(seed=0)
    last = np.zeros((lanes, 2), dtype=np.float32)
    outcome = np.full(lanes, "", dtype=object)
    clean = np.zeros(lanes, dtype=bool)
    steps, start = 0, time.perf_counter()
    while (outcome == "").any():
        pose = observations["pose"].astype(np.float64)
        x = features(relative_poses(pose[:, :3], pose[:, 3:]), observations["twist"], last)
        actions = actor(x)
        observations, _, terminated, truncated, info = envs.step(actions)
        last = actions.astype(np.float32)
        last[terminated | truncated] = 0.0  # the next step restarts those lanes
        first = (terminated | truncated) & (outcome == "")
        if first.any():
            outcome[first] = info["outcome"][first]
            clean[first] = info["clean_success"][first]
        steps += lanes
    seconds = time.perf_counter() - start
    success = np.mean(outcome == "success")
    print(
        f"{lanes} pick-ups over the domain: success {success:.1%}, clean {clean.mean():.1%} "
        f"({steps:,} truck-steps in {seconds:.1f} s, {steps / seconds:,.0f} a second)"
    )


if __name__ == "__main__":
    main()
