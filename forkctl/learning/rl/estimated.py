"""``ppo-cnn``: the PPO actor on the pallet pose the shipped CNN-LSTM's estimator reads.

The shipped ``cnn-lstm`` learnt to read the truck's pose in the pallet's frame off the
top view (its ``pose-lstm`` stage; its controller drives on that estimate). Here the same
estimator feeds the PPO actor instead of the ground truth, so the actor sees no more than
the imitation learners see: the camera image and the twist. Needs torch (the estimator).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from forkctl.interface import camera_image
from forkctl.learning.cnn_lstm.model import load_checkpoint, pose_from_target
from forkctl.learning.rl.policy import PPOPolicy
from forkctl.types import Observation, UserError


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

    def __init__(self, checkpoint: str | Path, estimator: str | Path) -> None:
        super().__init__(checkpoint)
        self.model, _ = load_checkpoint(estimator, "cpu")
        if self.model.pose_head is None:
            raise UserError(f"{estimator}: a CNN-LSTM without a pose head estimates no pose")
        self.estimator = str(estimator)

    @torch.inference_mode()
    def relative_pose(self, observation: Observation) -> np.ndarray:
        image = torch.from_numpy(np.ascontiguousarray(camera_image(observation.image)))
        _, pose = self.model.read(image.permute(2, 0, 1)[None])
        return pose_from_target(pose.numpy())[0]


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
