"""``CNNLSTMPolicy``: a trained CNN-LSTM as a ``Policy`` (image and twist in, command out).

It uses only the image and the twist (never the privileged ground truth), carries the
LSTM state from step to step and resets it per episode. Runs on CPU and on CUDA when
present.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from forkctl.imaging import resize_area
from forkctl.learning.cnn_lstm.model import CNNLSTM, default_device, load_checkpoint
from forkctl.types import Command, Observation


class CNNLSTMPolicy:
    """The CNN-LSTM as a ``Policy``: image + twist in, command out, LSTM state carried.

    Args:
        checkpoint: a file written by ``forkctl train`` (or ``save_checkpoint``).
        model: an in-memory model instead of a checkpoint.
        device: default CUDA when present, else CPU.
        threads: torch intra-op threads for inference (1: one core, as benchmarked).
        mirror_average: also drive the network on the mirror image of what it sees (the
            image flipped left-right, the yaw rate negated, its own LSTM state) and average
            its command, steering mirrored back, with the direct one. The top view, the
            truck and the pallet are symmetric left-right, so the mirrored stream is one the
            network could have seen; the average is the policy's mirror-symmetric part.
    """

    uses_privileged = False

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: CNNLSTM | None = None,
        device: str | torch.device | None = None,
        threads: int | None = 1,
        mirror_average: bool = False,
    ) -> None:
        if (checkpoint is None) == (model is None):
            raise ValueError("CNNLSTMPolicy: give a checkpoint or a model")
        if threads is not None:
            torch.set_num_threads(threads)
        self.device = torch.device(device) if device is not None else default_device()
        if checkpoint is not None:
            model, _ = load_checkpoint(checkpoint, self.device)
        self.model = model.to(self.device).eval()
        self.mirror_average = mirror_average
        self.reset()

    def reset(self) -> None:
        self.state = self.model.initial_state(2 if self.mirror_average else 1, self.device)

    @torch.inference_mode()
    def act(self, observation: Observation) -> Command:
        image = observation.image
        size = self.model.config.input_side
        if image.shape[:2] != (size, size):  # the cache's area filter, to the same uint8
            image = resize_area(image[None], (size, size))[0]
        linear, angular = observation.twist.linear, observation.twist.angular
        if self.mirror_average:  # columns are the truck's lateral axis: a flip mirrors it
            image = np.stack([image, image[:, ::-1]])
            twist = [[linear, angular], [linear, -angular]]
        else:
            image, twist = image[None], [[linear, angular]]
        image = torch.from_numpy(np.ascontiguousarray(image)).to(self.device)
        twist = torch.tensor(twist, device=self.device)
        command, h, c = self.model.step(image.permute(0, 3, 1, 2), twist, *self.state)
        self.state = (h, c)
        speed, steer = command[0].tolist()
        if self.mirror_average:
            mirrored_speed, mirrored_steer = command[1].tolist()
            speed, steer = (speed + mirrored_speed) / 2, (steer - mirrored_steer) / 2
        return Command(speed, steer)


def cnn_lstm_policy(
    checkpoint: str | None = None, device: str | None = None, mirror_average: bool = True
) -> CNNLSTMPolicy:
    """The ``cnn-lstm`` policy (``forkctl eval --policy cnn-lstm --checkpoint FILE``),
    mirror-averaged: forkctl's vehicles render the top view from the truck's axis, so the
    mirrored stream is exact there. The network alone, for a camera off that axis:
    ``--policy forkctl.learning.cnn_lstm.policy:CNNLSTMPolicy --checkpoint FILE``."""
    if checkpoint is None:
        raise ValueError("the cnn-lstm policy needs --checkpoint FILE (written by forkctl train)")
    return CNNLSTMPolicy(checkpoint, device=device or "cpu", mirror_average=mirror_average)
