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
    """

    uses_privileged = False

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: CNNLSTM | None = None,
        device: str | torch.device | None = None,
        threads: int | None = 1,
    ) -> None:
        if (checkpoint is None) == (model is None):
            raise ValueError("CNNLSTMPolicy: give a checkpoint or a model")
        if threads is not None:
            torch.set_num_threads(threads)
        self.device = torch.device(device) if device is not None else default_device()
        if checkpoint is not None:
            model, _ = load_checkpoint(checkpoint, self.device)
        self.model = model.to(self.device).eval()
        self.reset()

    def reset(self) -> None:
        self.state = self.model.initial_state(1, self.device)

    @torch.inference_mode()
    def act(self, observation: Observation) -> Command:
        image = observation.image
        size = self.model.config.input_side
        if image.shape[:2] != (size, size):  # the cache's area filter, to the same uint8
            image = resize_area(image[None], (size, size))[0]
        image = torch.from_numpy(np.ascontiguousarray(image)).to(self.device)
        twist = torch.tensor(
            [[observation.twist.linear, observation.twist.angular]], device=self.device
        )
        command, h, c = self.model.step(image.permute(2, 0, 1)[None], twist, *self.state)
        self.state = (h, c)
        speed, steer = command[0].tolist()
        return Command(speed, steer)


def cnn_lstm_policy(checkpoint: str | None = None, device: str | None = None) -> CNNLSTMPolicy:
    """The ``cnn-lstm`` policy (``forkctl eval --policy cnn-lstm --checkpoint FILE``)."""
    if checkpoint is None:
        raise ValueError("the cnn-lstm policy needs --checkpoint FILE (written by forkctl train)")
    return CNNLSTMPolicy(checkpoint, device=device or "cpu")
