"""``ppo-cnn``: the PPO actor on the pallet pose the shipped CNN-LSTM's estimator reads.

The shipped ``cnn-lstm`` learnt to read the truck's pose in the pallet's frame off the
top view (its ``pose-lstm`` stage; its controller drives on that estimate). Here the same
estimator feeds the PPO actor instead of the ground truth, so the actor sees no more than
the imitation learners see: the camera image and the twist. Needs torch (the estimator).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from forkctl.interface import camera_image
from forkctl.learning.cnn_lstm.model import (
    FULL_INSERTION,
    POSE_EXTENDED_SCALES,
    load_checkpoint,
    pose_from_target,
)
from forkctl.learning.rl.policy import PPOPolicy
from forkctl.types import CONTROL_PERIOD, Observation, UserError

GAIN = 0.3
"""How far each new reading pulls the odometry-propagated pose (1: the reading alone)."""


class EstimatedPosePPOPolicy(PPOPolicy):
    """``PPOPolicy`` whose pose is the estimate of a CNN-LSTM checkpoint's pose head.

    Args:
        checkpoint: the PPO actor (``.npz``).
        estimator: a CNN-LSTM checkpoint with a pose head (the registered ``ppo-cnn`` binds
            the shipped cnn-lstm's).
    """

    uses_privileged = False
    uses_image = True
    backend = "numpy + torch"

    def __init__(self, checkpoint: str | Path, estimator: str | Path, gain: float = GAIN) -> None:
        super().__init__(checkpoint)
        self.gain = gain
        self.model, _ = load_checkpoint(estimator, "cpu")
        if self.model.pose_head is None:
            raise UserError(f"{estimator}: a CNN-LSTM without a pose head estimates no pose")

    def reset(self) -> None:
        super().reset()
        self.fused: np.ndarray | None = None

    @torch.inference_mode()
    def estimate(self, observation: Observation) -> np.ndarray:
        """``(3,)`` the estimator's reading of the truck's pose in the pallet's frame."""
        image = torch.from_numpy(np.ascontiguousarray(camera_image(observation.image)))
        _, pose = self.model.read(image.permute(2, 0, 1)[None])
        target = pose.numpy()
        relative = pose_from_target(target)[0]
        if target.shape[-1] >= 6:  # the extended head: the depth to full insertion, fine
            fine = FULL_INSERTION + POSE_EXTENDED_SCALES[2] * math.sinh(float(target[0, 5]))
            weight = math.exp(-(((relative[0] - FULL_INSERTION) / 0.3) ** 2))
            relative[0] = weight * fine + (1.0 - weight) * relative[0]
        return relative

    def relative_pose(self, observation: Observation) -> np.ndarray:
        """The estimate fused with odometry: the last pose moved on by the measured twist
        over the control period, then pulled towards the new reading by ``gain``."""
        reading = self.estimate(observation)
        if self.fused is None or self.gain >= 1.0:
            self.fused = reading
            return reading
        forward, yaw_rate = observation.twist.linear, observation.twist.angular
        along, lateral, heading = self.fused
        moved = np.array(
            [
                along + forward * math.cos(heading) * CONTROL_PERIOD,
                lateral + forward * math.sin(heading) * CONTROL_PERIOD,
                heading + yaw_rate * CONTROL_PERIOD,
            ]
        )
        self.fused = moved + self.gain * (reading - moved)
        return self.fused


def ppo_cnn_policy(
    checkpoint: str | None = None, estimator: str | None = None
) -> EstimatedPosePPOPolicy:
    """The registered ``ppo-cnn`` policy (``forkctl eval --policy ppo-cnn``): the shipped
    files, or a PPO ``checkpoint`` and (``estimator``) a CNN-LSTM with a pose head."""
    if checkpoint is None or estimator is None:
        raise ValueError(
            "the ppo-cnn policy needs a PPO checkpoint (forkctl rl train) and a CNN-LSTM "
            "estimator: --policy ppo-cnn alone drives the shipped ones"
        )
    return EstimatedPosePPOPolicy(checkpoint, estimator)
