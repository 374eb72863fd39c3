"""forkctl as a Gymnasium environment: a third-party loop, vectorized, on either simulator.

    python examples/gym_env.py [OUT_DIR] [--vehicle kinematic|pybullet]

OUT_DIR (default: a new temporary folder) receives ``views.png``: the first frame of the
random agent and the last frame of the expert's run.

Two loops a user of another framework would write:

1. a vectorized loop of a Gymnasium-style agent (here a random one; plug in your
   agent's ``act(observations)`` where ``envs.action_space.sample()`` stands) over four
   environments, a few hundred steps;
2. forkctl's own MPC expert driving *through* the environment: it reads forkctl's
   ``Observation`` from ``env.unwrapped.observation`` (ground truth included) and its
   ``Command`` becomes the ``[speed, steer]`` action, so any forkctl ``Policy`` can be
   the agent, and any Gymnasium tooling (wrappers, recorders) can sit around it.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import forkctl.envs  # noqa: E402, F401  (registers forkctl/PalletPickup-v0)
from forkctl import KNOWN  # noqa: E402
from forkctl.planning.expert import MPCExpert  # noqa: E402


def random_agent(vehicle: str, steps: int = 300) -> np.ndarray:
    """A vectorized loop: four environments, ``steps`` steps of random actions."""
    envs = gym.make_vec(
        "forkctl/PalletPickup-v0", num_envs=4, vectorization_mode="sync", vehicle=vehicle
    )
    observations, _ = envs.reset(seed=0)
    first = observations["image"][0].copy()
    returns, episodes = np.zeros(4), 0
    for _ in range(steps):
        actions = envs.action_space.sample()  # ← your agent's act(observations) goes here
        observations, rewards, terminated, truncated, _ = envs.step(actions)
        returns += rewards
        episodes += int(np.sum(terminated | truncated))
    envs.close()
    print(
        f"random agent, 4 × {steps} steps on {vehicle}: mean return {returns.mean():+.2f}, "
        f"{episodes} episodes ended"
    )
    return first


def expert_through_the_env(vehicle: str) -> np.ndarray:
    """forkctl's MPC expert as the agent of a plain Gymnasium loop."""
    env = gym.make("forkctl/PalletPickup-v0", vehicle=vehicle, render_mode="rgb_array")
    expert = MPCExpert()
    env.reset(seed=1, options={"situation": KNOWN[40]})
    expert.reset()
    total, steps, done, info = 0.0, 0, False, {}
    while not done:
        command = expert.act(env.unwrapped.observation)  # forkctl's Observation
        _, reward, terminated, truncated, info = env.step([command.speed, command.steer])
        total, steps, done = total + reward, steps + 1, terminated or truncated
    frame = env.render()
    env.close()
    print(
        f"MPC expert through the env on {vehicle}, {KNOWN[40]}: {info['outcome']} after "
        f"{steps} steps, clean {info['clean_success']}, return {total:+.2f}"
    )
    return frame


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", nargs="?", help="output folder (default: a temporary one)")
    parser.add_argument("--vehicle", default="kinematic", choices=("kinematic", "pybullet"))
    args = parser.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="forkctl_gym_"))
    out.mkdir(parents=True, exist_ok=True)
    first = random_agent(args.vehicle)
    last = expert_through_the_env(args.vehicle)
    figure, axes = plt.subplots(1, 2, figsize=(8, 4.2))
    for axis, image, title in zip(
        axes, (first, last), ("random agent, first frame", "MPC expert, last frame")
    ):
        axis.imshow(image)
        axis.set_title(title)
        axis.axis("off")
    figure.tight_layout()
    figure.savefig(out / "views.png", dpi=100)
    print(f"wrote {out / 'views.png'}")


if __name__ == "__main__":
    main()
