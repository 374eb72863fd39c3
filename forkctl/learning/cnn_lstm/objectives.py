"""What the CNN-LSTM learns from a batch: the trainer is generic, an objective gives the loss.

- ``CommandCloning``: the commands' MSE of the whole model on the recorded inputs
  (behaviour cloning; the ``bc`` and ``paper`` recipes), plus, where the model has a pose
  head, the pose MSE against the recorded pallet-frame poses.
- ``PoseBottleneck``: the two halves of a ``pose_bottleneck`` model learn apart. The
  controller learns the commands from the recorded poses (teacher forcing), the
  estimator the poses from ``pose_frames`` recorded frames per batch.
- ``EstimatedPoseController``: only the controller of a ``pose_bottleneck`` model, on the
  frozen estimator's readings of the recorded frames; with ``mirror``, on each chunk and
  its mirror image (readings, yaw rate and steering negated where the mirror flips them).

Either adds the pose MSE on ``PoseViews`` (views rendered around the demonstrations)
when the recipe asks for rendered views.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import torch

from forkctl.learning.cnn_lstm.model import CNNLSTM, MIRROR_SIGNS, State
from forkctl.learning.cnn_lstm.recipes import Recipe
from forkctl.learning.cnn_lstm.views import PoseViews


def masked_mse(
    prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """Mean squared error over the frames where ``mask`` is 1 (all frames without one)."""
    error = (prediction - target) ** 2
    if mask is None:
        return error.mean()
    return (error * mask[..., None]).sum() / (error.shape[-1] * mask.sum().clamp(min=1))


class Objective(Protocol):
    """``loss(model, batch, state, rng) → (total, parts, state)``: ``batch`` is
    ``(images, twists, commands, mask, poses, pose_mask)`` on the training device
    (``mask``, ``poses`` and ``pose_mask`` may be ``None``); ``parts`` names the losses
    to log (``command`` always; ``pose``, ``view`` where learned); ``state`` is the
    recurrent state to carry into the next chunk of the same runs."""

    def loss(
        self, model: CNNLSTM, batch: tuple, state: State | None, rng: np.random.Generator
    ) -> tuple[torch.Tensor, dict[str, float], State | None]: ...


class CommandCloning:
    """Behaviour cloning of the commands, with the pose head's MSE as auxiliary target."""

    def __init__(self, pose_weight: float = 0.0, views: PoseViews | None = None, count: int = 0):
        self.pose_weight, self.views, self.count = pose_weight, views, count

    def loss(self, model, batch, state, rng):
        images, twists, commands, mask, poses, pose_mask = batch
        prediction, state, pose = model(images, twists, state, with_pose=True)
        command_loss = loss = masked_mse(prediction, commands, mask)
        parts = {"command": command_loss.item()}
        if poses is not None:
            pose_loss = masked_mse(pose, poses, pose_mask)
            parts["pose"] = pose_loss.item()
            loss = command_loss + self.pose_weight * pose_loss
        return self._with_views(model, loss, parts, rng), parts, state

    def _with_views(self, model, loss, parts, rng):
        if self.views is None:
            return loss
        view_loss = view_pose_loss(model, self.views, self.count, rng)
        parts["view"] = view_loss.item()
        return loss + self.pose_weight * view_loss


class PoseBottleneck(CommandCloning):
    """A ``pose_bottleneck`` model's controller taught on the recorded poses, its
    estimator on ``frames`` recorded frames per batch (and rendered views)."""

    def __init__(
        self,
        pose_weight: float,
        noise: float = 0.0,
        frames: int = 0,
        views: PoseViews | None = None,
        count: int = 0,
    ):
        super().__init__(pose_weight, views, count)
        self.noise, self.frames = noise, frames

    def loss(self, model, batch, state, rng):
        images, twists, commands, mask, poses, pose_mask = batch
        prediction, state = model.control(noisy_poses(poses, self.noise), twists, state)
        known = mask * pose_mask  # the controller learns where the pose is known
        command_loss = loss = masked_mse(prediction, commands, known)
        parts = {"command": command_loss.item()}
        rows = torch.nonzero(known.reshape(-1)).squeeze(1)
        if self.frames:
            rows = rows[torch.randperm(len(rows), device=rows.device)[: self.frames]]
        if len(rows):
            pose = model.read(images.reshape(-1, *images.shape[2:])[rows])[1]
            pose_loss = masked_mse(pose, poses.reshape(-1, poses.shape[-1])[rows], None)
            parts["pose"] = pose_loss.item()
            loss = command_loss + self.pose_weight * pose_loss
        return self._with_views(model, loss, parts, rng), parts, state


class EstimatedPoseController:
    """A ``pose_bottleneck`` model's controller alone, taught on poses that came with the
    batch (a frozen estimator's readings of the recorded frames); the images are unused.

    With ``mirror`` the batch is learned twice, as recorded and mirrored left-right in the
    pallet's axis (the state of a run and of its mirror image are carried side by side),
    so that every turn is taught to both sides.
    """

    def __init__(self, mirror: bool = False):
        self.mirror = mirror

    def loss(self, model, batch, state, rng):
        _images, twists, commands, mask, poses, pose_mask = batch
        if self.mirror:
            poses, twists, commands, mask, pose_mask = mirrored(
                poses, twists, commands, mask, pose_mask
            )
        prediction, state = model.control(poses, twists, state)
        loss = masked_mse(prediction, commands, mask * pose_mask)
        return loss, {"command": loss.item()}, state


def mirrored(poses, twists, commands, mask, pose_mask):
    """The batch with its mirror image appended along the batch axis: poses
    ``(B, T, P)`` times ``MIRROR_SIGNS``, yaw rate (twist column 1) and steering (command
    column 1) negated; masks (``None`` stays ``None``) repeated."""
    flip = torch.tensor([1.0, -1.0], device=twists.device)
    signs = torch.tensor(MIRROR_SIGNS[: poses.shape[-1]], device=poses.device)
    return (
        torch.cat([poses, poses * signs]),
        torch.cat([twists, twists * flip.to(twists.dtype)]),
        torch.cat([commands, commands * flip.to(commands.dtype)]),
        *(None if m is None else torch.cat([m, m]) for m in (mask, pose_mask)),
    )


def view_pose_loss(
    model: CNNLSTM, views: PoseViews, count: int, rng: np.random.Generator
) -> torch.Tensor:
    """The pose head's MSE on ``count`` freshly rendered views."""
    device = model.image_mean.device
    images, targets = views.batch(count, rng)
    pose = model.encode(images.to(device), torch.zeros(count, 2, device=device))[1]
    return masked_mse(pose, targets.to(device), None)


def noisy_poses(poses: torch.Tensor, scale: float) -> torch.Tensor:
    """``(B, T, P)`` poses plus Gaussian noise of standard deviation ``scale``, half of its
    variance an offset per sequence (the estimate's error drifts slowly), half per frame."""
    if not scale:
        return poses
    offset = torch.randn(poses.shape[0], 1, poses.shape[2], device=poses.device)
    return poses + scale * math.sqrt(0.5) * (offset + torch.randn_like(poses))


OBJECTIVES = {
    "cloning": lambda recipe, views: CommandCloning(recipe.pose_weight, views, recipe.pose_views),
    "pose-teacher": lambda recipe, views: PoseBottleneck(
        recipe.pose_weight, recipe.pose_noise, recipe.pose_frames, views, recipe.pose_views
    ),
    "estimated-controller": lambda recipe, views: EstimatedPoseController(recipe.mirror),
}
"""``Recipe.objective`` → the objective built from the recipe's options (and the rendered
views, for the objectives that learn from them)."""


def objective_for(recipe: Recipe, views: PoseViews | None) -> Objective:
    """The objective ``recipe`` names, built with its options."""
    return OBJECTIVES[recipe.objective](recipe, views)
