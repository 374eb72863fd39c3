"""The PPO policy as a ``Policy``: a small MLP on the pallet's pose, driven in numpy.

The network reads the truck's pose in the pallet's frame (coarse and asinh-warped fine
scales, so that the last centimetres are as visible as the first metres), the measured
twist and its own last command; it answers the mean of its Gaussian, clipped to the
command's range. Driving needs numpy alone (the light install drives it); training
(``forkctl.learning.rl.ppo``) needs torch and Gymnasium.

Where the pose comes from is the variant: ``ppo`` reads the ground truth
(``uses_privileged``), ``ppo-cnn`` reads the pose the shipped CNN-LSTM's estimator sees
in the top view (``forkctl.learning.rl.estimated``), which is what the imitation
learners see.

A checkpoint is an ``.npz`` of the weights and a JSON header, read without pickles.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from forkctl.types import Command, Observation, UserError
from forkctl.world.success import full_insertion_x, relative_poses

FORMAT = "forkctl-ppo-1"
"""The checkpoint's format tag (its header's ``format``)."""
FEATURES = 11
"""Width of ``features``' rows."""
_GOAL = full_insertion_x()


def features(relative: np.ndarray, twists: np.ndarray, last_actions: np.ndarray) -> np.ndarray:
    """``(N, FEATURES)`` float32 network inputs from ``(N, 3)`` truck poses in the pallet's
    frame ``(along, lateral, heading)``, ``(N, 2)`` measured twists and ``(N, 2)`` last
    commands."""
    to_go = relative[:, 0] - _GOAL
    lateral, heading = relative[:, 1], relative[:, 2]
    columns = (
        to_go / 5.0,
        lateral / 2.0,
        np.cos(heading),
        np.sin(heading),
        np.arcsinh(to_go / 0.05) / 4.0,
        np.arcsinh(lateral / 0.05) / 4.0,
        np.arcsinh(heading / 0.03) / 4.0,
        twists[:, 0] / 1.6,
        twists[:, 1],
        last_actions[:, 0],
        last_actions[:, 1],
    )
    return np.stack(columns, axis=1).astype(np.float32)


class PPONetwork:
    """The actor's MLP (``tanh`` hidden layers, linear mean) from a checkpoint's arrays."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], header: dict) -> None:
        self.layers, self.header = layers, header

    @classmethod
    def load(cls, path: str | Path) -> PPONetwork:
        """Read a checkpoint; a ``UserError`` naming the file for anything else."""
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                count = int(header["layers"])
                layers = [(data[f"w{i}"], data[f"b{i}"]) for i in range(count)]
        except FileNotFoundError:
            raise
        except Exception as error:
            raise UserError(f"{path}: not a forkctl PPO checkpoint ({error})") from None
        if header.get("format") != FORMAT or layers[0][0].shape[0] != FEATURES:
            raise UserError(f"{path}: not a {FORMAT} checkpoint")
        return cls(layers, header)

    def save(self, path: str | Path) -> None:
        arrays = {"header": np.array(json.dumps({**self.header, "layers": len(self.layers)}))}
        for i, (weight, bias) in enumerate(self.layers):
            arrays[f"w{i}"], arrays[f"b{i}"] = weight, bias
        np.savez(path, **arrays)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``(N, 2)`` mean commands of ``(N, FEATURES)`` inputs, clipped to [−1, 1]."""
        for weight, bias in self.layers[:-1]:
            x = np.tanh(x @ weight + bias)
        weight, bias = self.layers[-1]
        return np.clip(x @ weight + bias, -1.0, 1.0)


class PPOPolicy:
    """The trained PPO actor driving on the ground-truth pose (``uses_privileged``).

    Args:
        checkpoint: an ``.npz`` written by ``forkctl rl train``.
        network: an in-memory network instead.
    """

    uses_privileged = True
    uses_image = False
    backend = "numpy"

    def __init__(self, checkpoint: str | Path | None = None, network: PPONetwork | None = None):
        if (checkpoint is None) == (network is None):
            raise ValueError("PPOPolicy: give a checkpoint or a network")
        self.network = network if network is not None else PPONetwork.load(checkpoint)
        self.reset()

    def reset(self) -> None:
        self.last = np.zeros((1, 2), dtype=np.float32)

    def relative_pose(self, observation: Observation) -> np.ndarray:
        """``(3,)`` the truck's pose in the pallet's frame, from the ground truth."""
        privileged = observation.privileged
        if privileged is None:
            raise UserError("the ppo policy reads the ground-truth poses, and got none")
        return relative_poses(privileged.truck.as_array(), privileged.pallet.as_array())

    def act(self, observation: Observation) -> Command:
        twist = np.array([[observation.twist.linear, observation.twist.angular]])
        x = features(self.relative_pose(observation)[None], twist, self.last)
        action = self.network(x)
        self.last = action.astype(np.float32)
        return Command(float(action[0, 0]), float(action[0, 1]))


def ppo_policy(checkpoint: str | None = None) -> PPOPolicy:
    """The registered ``ppo`` policy (``forkctl eval --policy ppo``)."""
    if checkpoint is None:
        raise ValueError("the ppo policy needs --checkpoint FILE (written by forkctl rl train)")
    return PPOPolicy(checkpoint)


ppo_policy.uses_image = False  # type: ignore[attr-defined]
