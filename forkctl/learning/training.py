"""Behaviour cloning of the CNN-LSTM on cached datasets (``forkctl train``).

Named recipes:

- ``paper``: the paper's section 3.3 — MSE loss, Adagrad with a fixed learning rate of
  0.0005, 300 epochs, 160 × 160 images; shuffled fixed-length windows (16 steps), each
  starting from a zero LSTM state.
- ``default``: ours, sized for a 2-core CPU. 80 × 80 images (the 160² recording
  area-averaged 2 × 2: the pallet still spans several pixels from 12 m), AdamW with a
  cosine learning-rate decay and gradient clipping, and truncated back-propagation
  through whole runs: a batch holds whole runs, cut into 32-step chunks, the LSTM state
  carried (detached) from chunk to chunk, so training sees the state sequence the policy
  meets when it drives an episode from reset. With DAgger (``forkctl dagger``) on top.
- ``pose``: ``default`` plus what the tines need: a fovea, a second CNN on the 64²
  full-resolution (160²) patch in front of the forks, and a pose head that predicts the
  truck's pose in the pallet's frame from the image features (an auxiliary target from
  the recorded ground truth, ``pallet_frame_poses``, weighted 1 beside the commands;
  its prediction also feeds the LSTM). No angular-rate input (the copycat shortcut).
  16 epochs. The policy still reads only the image and the speed.
- ``pose-bottleneck`` (``forkctl train``'s default): the CNN as a pose estimator and a
  controller on its estimate (``CNNLSTMConfig.pose_bottleneck``): the controller reads
  the estimated pose and the forward speed, not the image features. The two halves
  learn apart, each from what teaches it best. The controller learns from the recorded
  pallet-frame poses (teacher forcing, noise-free: Gaussian noise of 0.1 standing for
  the estimate's error cost 14–25 points on KNOWN, driven by the true pose or by
  the estimate; the commands' MSE); it is memoryless (``lstm_layers=0``: an MLP, 3 × 256):
  driven by the true pose, an MLP cloned from the 285 KNOWN demonstrations succeeds in
  all 285 runs of KNOWN, the paper's 2-layer LSTM in 90.9 % (``benchmarks/pose_oracle.py
  --controller lstm``; the README has the first run of this recipe with an LSTM
  controller, 34 % on KNOWN). The estimator learns from
  recorded frames and rendered views widely around them (``PoseViews`` at 0.5 m, 1 m,
  20°; the pose MSE; a hidden layer, and ``pose_target``'s extended columns: linear
  far-field lateral offset and heading, and the distance to full insertion warped at
  5 cm). 30 epochs. The policy reads only the image and the speed; training needs the
  recorded ground truth (``forkctl demos`` writes it).

The checkpoint kept as ``best.pt`` is chosen by closed-loop rollout success on
validation situations (robomimic found loss-selected checkpoints 50–100 % worse), the
validation loss breaking ties; ``last.pt`` can be resumed. Every epoch appends a row to
``log.csv`` (losses, rollout success, seconds). Training is seeded.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from forkctl.data.cache import Cache
from forkctl.data.datasets import SequenceDataset, split_runs
from forkctl.learning.cnn_lstm import (
    CNNLSTM,
    CNNLSTMConfig,
    Normalization,
    default_device,
    load_checkpoint,
    pose_from_target,
    pose_target,
    save_checkpoint,
)
from forkctl.rollout import run_episode
from forkctl.world.situations import Situation


@dataclass(frozen=True)
class Recipe:
    """How to train: optimizer, schedule, sequences, image size, model sizes."""

    name: str
    optimizer: str = "adamw"  # "adagrad" | "adamw"
    lr: float = 1e-3
    weight_decay: float = 0.0
    epochs: int = 30
    schedule: str = "cosine"  # "constant" | "cosine"
    sequence_length: int = 32
    batch_size: int = 16  # sequences (stateful: runs) per batch
    stateful: bool = True  # truncated BPTT through whole runs, else shuffled windows
    grad_clip: float | None = 1.0
    pose_weight: float = 0.0  # weight of the pose head's MSE beside the commands' MSE
    pose_views: int = 0  # rendered views per batch for the pose head (``PoseViews``)
    view_scale: tuple[float, float, float] = (0.3, 0.5, 10.0)  # PoseViews: m, m, degrees
    pose_teacher: bool = False  # a pose_bottleneck's controller learns from recorded poses
    pose_noise: float = 0.0  # teacher poses' noise, pose_target units (half per chunk)
    pose_frames: int = 0  # with pose_teacher: recorded frames per batch for the pose head
    model: CNNLSTMConfig = field(default_factory=CNNLSTMConfig)

    def __post_init__(self) -> None:
        if self.pose_weight < 0:
            raise ValueError("Recipe.pose_weight must be ≥ 0")
        if self.pose_weight > 0 and not self.model.pose_head:
            raise ValueError("Recipe.pose_weight needs a model with pose_head=True")
        if self.pose_weight > 0 and not self.stateful:
            raise ValueError("Recipe.pose_weight needs stateful=True (runs cut into chunks)")
        if self.pose_views and not self.pose_weight:
            raise ValueError("Recipe.pose_views needs pose_weight > 0")
        if self.pose_teacher and not (self.model.pose_bottleneck and self.pose_weight > 0):
            raise ValueError("Recipe.pose_teacher needs pose_weight > 0 and a pose_bottleneck")
        if self.pose_noise < 0 or self.pose_frames < 0:
            raise ValueError("Recipe.pose_noise and pose_frames must be ≥ 0")
        object.__setattr__(self, "view_scale", tuple(float(v) for v in self.view_scale))

    @property
    def image_size(self) -> int:
        """Side of the images the model takes (the size of the cache to train on)."""
        return self.model.input_side


RECIPES = {
    "paper": Recipe(
        "paper",
        optimizer="adagrad",
        lr=5e-4,
        epochs=300,
        schedule="constant",
        sequence_length=16,
        batch_size=32,
        stateful=False,
        grad_clip=None,
        model=CNNLSTMConfig(
            image_size=160, conv_channels=(24, 36, 48, 64, 64), conv_kernels=(5, 5, 5, 3, 3)
        ),
    ),
    "default": Recipe("default"),
    "default-images-only": Recipe("default-images-only", model=CNNLSTMConfig(use_twist=False)),
    "keypoints": Recipe(
        "keypoints",
        model=CNNLSTMConfig(
            conv_channels=(16, 32, 32),
            conv_kernels=(5, 3, 3),
            conv_strides=(2, 2, 1),
            readout="spatial-softmax",
            keypoints=32,
        ),
    ),
    "default-linear": Recipe("default-linear", model=CNNLSTMConfig(use_angular=False)),
    "pose": Recipe(
        "pose",
        epochs=16,
        pose_weight=1.0,
        model=CNNLSTMConfig(input_size=160, fovea=(96, 48, 64), pose_head=True, use_angular=False),
    ),
    "pose-views": Recipe(
        "pose-views",
        epochs=16,
        pose_weight=1.0,
        pose_views=128,
        model=CNNLSTMConfig(input_size=160, fovea=(96, 48, 64), pose_head=True, use_angular=False),
    ),
    "pose-bottleneck": Recipe(
        "pose-bottleneck",
        epochs=30,
        pose_weight=1.0,
        pose_views=192,
        view_scale=(0.5, 1.0, 20.0),
        pose_teacher=True,
        pose_noise=0.0,
        pose_frames=192,
        model=CNNLSTMConfig(
            input_size=160,
            fovea=(96, 48, 64),
            pose_head=True,
            pose_hidden=128,
            pose_extended=True,
            lstm_layers=0,
            head_hidden=256,
            head_layers=3,
            pose_bottleneck=True,
            use_angular=False,
        ),
    ),
    "default-160": Recipe(
        "default-160",
        model=CNNLSTMConfig(image_size=160, conv_kernels=(8, 3, 3, 3), conv_strides=(4, 2, 2, 2)),
    ),
}


@dataclass
class TrainResult:
    """Where the checkpoints went and the per-epoch history."""

    out: Path
    history: list[dict]
    best_epoch: int
    best: dict
    seconds: float


def _loss(
    prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    error = (prediction - target) ** 2
    if mask is None:
        return error.mean()
    return (error * mask[..., None]).sum() / (error.shape[-1] * mask.sum().clamp(min=1))


def pallet_frame_poses(cache: Cache) -> np.ndarray:
    """Every frame's truck pose in its run's pallet frame, ``(N, 3)`` (along, lateral,
    heading in m, m, rad) from the recorded ground truth and the run's situation; NaN
    rows where either is missing (an imported bag without them)."""
    out = np.full((len(cache), 3), np.nan, np.float64)
    for run in cache.runs:
        situation = run.info.get("situation") if isinstance(run.info, dict) else None
        if not situation:
            continue
        pallet = Situation(**situation).pallet_pose
        truck = np.asarray(cache.poses[run.start : run.stop], dtype=np.float64)
        c, s = math.cos(pallet.yaw), math.sin(pallet.yaw)
        dx, dy = truck[:, 0] - pallet.x, truck[:, 1] - pallet.y
        heading = np.remainder(truck[:, 2] - pallet.yaw + math.pi, 2 * math.pi) - math.pi
        out[run.start : run.stop] = np.stack([c * dx + s * dy, -s * dx + c * dy, heading], 1)
    return out


class PoseViews:
    """Top views rendered around the demonstrations, labelled with their pose, for the pose
    head alone.

    Demonstrations converge onto the pallet's axis, so near the pallet a pose head trained
    on them has seen only on-axis views and learns that prior: a learner 1 m off the axis
    at 2 m is told it is on it, and drives into the blocks. The camera is a renderer, so
    views of the states around the demonstrations cost microseconds: each view takes a
    recorded frame's pose in the pallet's frame, shifts it by Gaussian offsets (``along``,
    ``lateral`` m, ``heading_deg``), keeps it if the whole pallet is in view and the
    tines are not past the entry face, and renders it with the cache's camera
    (``TopViewCamera`` at the cache's resolution, the pallet at the origin: the view
    depends only on the relative pose). Only for caches recorded by forkctl's camera,
    uncropped: their frames are these renders.
    """

    def __init__(
        self,
        caches: Sequence[Cache],
        along: float = 0.3,
        lateral: float = 0.5,
        heading_deg: float = 10.0,
        extended: bool = False,
    ) -> None:
        from forkctl.sim.camera import TopViewCamera

        self.extended = extended
        poses = [pallet_frame_poses(cache) for cache in caches]
        poses = np.concatenate(poses) if poses else np.zeros((0, 3))
        self.poses = poses[np.isfinite(poses).all(axis=1)]
        if not len(self.poses):
            raise ValueError("PoseViews: no frame has a known pose in its pallet's frame")
        sizes = {cache.images.shape[1:3] for cache in caches}
        if len(sizes) != 1 or len(next(iter(sizes))) != 2 or len(set(next(iter(sizes)))) != 1:
            raise ValueError(f"PoseViews: the caches must hold square images of one size: {sizes}")
        for cache in caches:
            if cache.preprocess.get("crop") is not None:
                raise ValueError(f"PoseViews: cache {cache.root} is cropped; views would differ")
        self.camera = TopViewCamera(resolution=next(iter(sizes))[0])
        self.scale = np.array([along, lateral, math.radians(heading_deg)])
        self.deepest = float(np.max(self.poses[:, 0]))  # the demonstrations' full insertion

    def batch(self, count: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` views ``(count, 3, H, W) uint8`` and their ``pose_target`` ``(count, 3)``
        (``(count, 6)`` with ``extended``)."""
        from forkctl.types import Pose2D

        side = self.camera.resolution
        images = np.empty((count, side, side, 3), np.uint8)
        poses = np.empty((count, 3))
        origin = Pose2D(0.0, 0.0, 0.0)
        k = 0
        while k < count:
            pose = self.poses[rng.integers(len(self.poses))] + rng.normal(0.0, self.scale)
            pose[0] = min(pose[0], self.deepest)
            pose[2] = math.remainder(pose[2], 2 * math.pi)
            truck = Pose2D(*pose)
            if not self.camera.pallet_fully_visible(truck, origin):
                continue
            images[k] = self.camera.render(truck, origin)
            poses[k] = pose
            k += 1
        return (
            torch.from_numpy(images).permute(0, 3, 1, 2),
            torch.from_numpy(pose_target(poses, self.extended)),
        )


class RunChunks:
    """Batches of whole runs cut into chunks of ``length`` steps (truncated BPTT).

    ``epoch(rng)`` yields ``(images, twists, commands, mask, first)`` per chunk, where
    ``first`` marks the first chunk of a batch (start from a zero LSTM state) and ``mask``
    is 0 past a run's end. With ``poses=True`` each chunk also carries the pose head's
    targets (``pose_target`` of ``pallet_frame_poses``) and their mask (0 where a frame
    has no ground truth): ``(images, twists, commands, mask, first, poses, pose_mask)``;
    ``extended`` adds ``pose_target``'s extended columns.
    """

    def __init__(
        self,
        items: Sequence[tuple[Cache, int]],
        length: int,
        batch_size: int,
        poses: bool = False,
        extended: bool = False,
    ) -> None:
        self.items, self.length, self.batch_size = list(items), length, batch_size
        self.targets: dict[int, np.ndarray] = {}
        if poses:
            for cache, _ in self.items:
                if id(cache) not in self.targets:
                    self.targets[id(cache)] = pose_target(pallet_frame_poses(cache), extended)

    def frames(self) -> int:
        return sum(len(cache.runs[k]) for cache, k in self.items)

    def epoch(self, rng: np.random.Generator) -> Iterator[tuple]:
        order = rng.permutation(len(self.items))
        for b in range(0, len(order), self.batch_size):
            batch = [self.items[i] for i in order[b : b + self.batch_size]]
            longest = max(len(cache.runs[k]) for cache, k in batch)
            for start in range(0, longest, self.length):
                chunk = (*self._chunk(batch, start), start == 0)
                yield (*chunk, *self._poses(batch, start)) if self.targets else chunk

    def _poses(self, batch, start):
        width = next(iter(self.targets.values())).shape[1]
        poses = np.zeros((len(batch), self.length, width), np.float32)
        mask = np.zeros((len(batch), self.length), np.float32)
        for i, (cache, k) in enumerate(batch):
            run = cache.runs[k]
            a = run.start + start
            b = min(run.stop, a + self.length)
            if b <= a:
                continue
            target = self.targets[id(cache)][a:b]
            known = np.isfinite(target).all(axis=1)
            poses[i, : b - a] = np.where(known[:, None], target, 0.0)
            mask[i, : b - a] = known
        return torch.from_numpy(poses), torch.from_numpy(mask)

    def _chunk(self, batch, start):
        cache0 = batch[0][0]
        n, t = len(batch), self.length
        shape = cache0.images.shape[1:]
        images = np.zeros((n, t, *shape), np.uint8)
        twists = np.zeros((n, t, 2), np.float32)
        commands = np.zeros((n, t, 2), np.float32)
        mask = np.zeros((n, t), np.float32)
        for i, (cache, k) in enumerate(batch):
            run = cache.runs[k]
            a = run.start + start
            b = min(run.stop, a + t)
            if b <= a:
                continue
            images[i, : b - a] = cache.images[a:b]
            twists[i, : b - a] = cache.twists[a:b]
            commands[i, : b - a] = cache.commands[a:b]
            mask[i, : b - a] = 1.0
        return (
            torch.from_numpy(images).permute(0, 1, 4, 2, 3),
            torch.from_numpy(twists),
            torch.from_numpy(commands),
            torch.from_numpy(mask),
        )


def _windows(items: Sequence[tuple[Cache, int]], length: int) -> list[tuple[SequenceDataset, int]]:
    by_cache: dict[int, list[int]] = {}
    caches: dict[int, Cache] = {}
    for cache, k in items:
        by_cache.setdefault(id(cache), []).append(k)
        caches[id(cache)] = cache
    return [SequenceDataset(caches[c], length, length, runs) for c, runs in by_cache.items()]


def _window_batches(datasets, batch_size, rng) -> Iterator[tuple]:
    index = [(d, w) for d, dataset in enumerate(datasets) for w in range(len(dataset))]
    order = rng.permutation(len(index))
    for b in range(0, len(order), batch_size):
        items = [datasets[index[i][0]][index[i][1]] for i in order[b : b + batch_size]]
        yield (
            torch.stack([it["image"] for it in items]),
            torch.stack([it["twist"] for it in items]),
            torch.stack([it["command"] for it in items]),
            None,
            True,
        )


def _optimizer(recipe: Recipe, model: nn.Module) -> torch.optim.Optimizer:
    if recipe.optimizer == "adagrad":
        return torch.optim.Adagrad(model.parameters(), lr=recipe.lr)
    if recipe.optimizer == "adamw":
        return torch.optim.AdamW(model.parameters(), lr=recipe.lr, weight_decay=recipe.weight_decay)
    raise ValueError(f"Recipe.optimizer must be 'adagrad' or 'adamw', got {recipe.optimizer!r}")


def train(
    caches: Sequence[Cache],
    recipe: Recipe,
    out: str | Path,
    *,
    epochs: int | None = None,
    seed: int = 0,
    device: str | torch.device | None = None,
    validation: float = 0.1,
    rollout: Callable[[CNNLSTM], dict] | None = None,
    rollout_every: int = 1,
    keep_rollout_checkpoints: bool = False,
    resume: str | Path | None = None,
    init: str | Path | None = None,
    threads: int | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train the CNN-LSTM on ``caches`` (their images at ``recipe.image_size``).

    Args:
        epochs: override the recipe's epoch count (the schedule follows it).
        validation: fraction of runs held out for the validation loss.
        rollout: ``model → {"success": rate, "clean_success": rate, ...}``, closed-loop
            success on validation situations; picks ``best.pt`` (success first, then
            clean success where given, then the validation loss). Without it the
            validation loss picks.
        rollout_every: epochs between rollouts (and always after the last epoch).
        keep_rollout_checkpoints: also save each rollout epoch's weights as
            ``epoch_NNN.pt``, to compare checkpoint-selection rules afterwards.
        resume: continue from a ``last.pt`` (model, optimizer, schedule, RNG, history).
        init: start from another checkpoint's weights (e.g. the previous DAgger round);
            of another architecture, the tensors whose names and shapes match (e.g. the
            CNNs of a ``pose`` model for a ``pose-bottleneck`` one).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    epochs = recipe.epochs if epochs is None else epochs
    device = torch.device(device) if device is not None else default_device()
    if threads is not None:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    for cache in caches:
        if cache.images is None or cache.images.shape[1:3] != (recipe.image_size,) * 2:
            shape = None if cache.images is None else cache.images.shape[1:3]
            raise ValueError(
                f"train: cache {cache.root} holds images {shape}; the recipe needs "
                f"{recipe.image_size}² (build it with Preprocess(size=({recipe.image_size}, "
                f"{recipe.image_size})))"
            )
    train_items, val_items = [], []
    for cache in caches:
        t, v = split_runs(cache, validation, seed=seed)
        train_items += [(cache, k) for k in t]
        val_items += [(cache, k) for k in v]
    if not train_items:
        raise ValueError("train: no training runs")
    if recipe.pose_teacher and not any(
        np.isfinite(pallet_frame_poses(cache)).all(axis=1).any() for cache in caches
    ):
        raise ValueError(
            f"train: the {recipe.name} recipe learns from the recorded truck and pallet poses, "
            "and no frame of these datasets has them (an imported bag?); the 'default' "
            "recipe trains on images, twists and commands alone"
        )
    all_images = np.concatenate([np.asarray(c.images[:: max(1, len(c) // 4000)]) for c in caches])
    all_twists = np.concatenate([np.asarray(c.twists) for c in caches])
    model = CNNLSTM(recipe.model, Normalization.from_arrays(all_images, all_twists, seed=seed))
    if init is not None:
        skipped = load_matching(model, load_checkpoint(init)[0].state_dict())
        if skipped and progress:
            tqdm.write(
                f"init from {init}: {len(skipped)} tensors left fresh ({', '.join(skipped)})"
            )
    model.to(device)
    optimizer = _optimizer(recipe, model)
    epoch_frames = _frames_per_epoch(recipe, train_items)
    views = None
    if recipe.pose_views:
        along, lateral, heading = recipe.view_scale
        views = PoseViews(caches, along, lateral, heading, extended=recipe.model.pose_extended)

    def learning_rate(progress: float) -> float:
        """The schedule over training progress in epochs (fractions count)."""
        if recipe.schedule == "cosine":
            return recipe.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, progress / epochs)))
        return recipe.lr

    history: list[dict] = []
    start_epoch, best, best_epoch = 0, {"success": -1.0, "val_loss": math.inf}, -1
    if resume is not None:
        payload = torch.load(resume, map_location="cpu", weights_only=False)
        model.load_state_dict(payload["state_dict"])
        optimizer.load_state_dict(payload["optimizer"])
        rng.bit_generator.state = payload["rng"]
        torch.set_rng_state(payload["torch_rng"])
        history, start_epoch = payload["history"], payload["epoch"] + 1
        best, best_epoch = payload["best"], payload["best_epoch"]
    started = time.perf_counter()
    log = out / "log.csv"
    for epoch in range(start_epoch, epochs):
        t0 = time.perf_counter()
        model.train()
        losses, pose_losses, view_losses, frames = [], [], [], 0
        batches = _batches(recipe, train_items, rng)
        bar = tqdm(
            total=epoch_frames,
            disable=not progress,
            desc=f"epoch {epoch + 1}/{epochs}",
            unit="frame",
            leave=False,
        )
        state = None
        for images, twists, commands, mask, first, *poses in batches:
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(epoch + frames / epoch_frames)
            images, twists, commands = images.to(device), twists.to(device), commands.to(device)
            mask = None if mask is None else mask.to(device)
            if first or not recipe.stateful:
                state = None
            if recipe.pose_teacher:
                targets, known = poses[0].to(device), poses[1].to(device)
                prediction, state = model.control(_noisy(targets, recipe.pose_noise), twists, state)
                known = mask * known  # the controller learns where the pose is known
                command_loss = loss = _loss(prediction, commands, known)
                rows = torch.nonzero(known.reshape(-1)).squeeze(1)
                if recipe.pose_frames:
                    rows = rows[torch.randperm(len(rows), device=rows.device)[: recipe.pose_frames]]
                if len(rows):
                    pose = model.read(images.reshape(-1, *images.shape[2:])[rows])[1]
                    pose_loss = _loss(pose, targets.reshape(-1, targets.shape[-1])[rows], None)
                    pose_losses.append(pose_loss.item())
                    loss = command_loss + recipe.pose_weight * pose_loss
            else:
                prediction, state, pose = model(images, twists, state, with_pose=True)
                command_loss = _loss(prediction, commands, mask)
                loss = command_loss
                if poses:
                    pose_loss = _loss(pose, poses[0].to(device), poses[1].to(device))
                    pose_losses.append(pose_loss.item())
                    loss = command_loss + recipe.pose_weight * pose_loss
            state = tuple(s.detach() for s in state)
            if views is not None:
                view_images, view_targets = views.batch(recipe.pose_views, rng)
                view_twists = torch.zeros(recipe.pose_views, 2, device=device)
                view_pose = model.encode(view_images.to(device), view_twists)[1]
                view_loss = _loss(view_pose, view_targets.to(device), None)
                view_losses.append(view_loss.item())
                loss = loss + recipe.pose_weight * view_loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if recipe.grad_clip:
                nn.utils.clip_grad_norm_(model.parameters(), recipe.grad_clip)
            optimizer.step()
            losses.append(command_loss.item())
            done = int(mask.sum().item()) if mask is not None else images.shape[0] * images.shape[1]
            frames += done
            bar.update(done)
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}")
        bar.close()
        row = {
            "epoch": epoch + 1,
            "train_loss": float(np.mean(losses)),
            "val_loss": evaluate_loss(model, recipe, val_items, device) if val_items else math.nan,
            **({"pose_loss": float(np.mean(pose_losses))} if pose_losses else {}),
            **({"view_loss": float(np.mean(view_losses))} if view_losses else {}),
            "lr": optimizer.param_groups[0]["lr"],
            "frames_per_s": frames / (time.perf_counter() - t0),
        }
        if rollout is not None and ((epoch + 1) % rollout_every == 0 or epoch + 1 == epochs):
            model.eval()
            row.update({f"rollout_{k}": v for k, v in rollout(model).items()})
            if keep_rollout_checkpoints:
                save_checkpoint(
                    out / f"epoch_{epoch + 1:03d}.pt",
                    model,
                    recipe=_recipe_dict(recipe),
                    epoch=epoch,
                    row=dict(row),
                )
        row["seconds"] = time.perf_counter() - t0
        history.append(row)
        score = selection_key(row)
        loss = -score[2]
        if "rollout_success" in row or rollout is None:
            kept = (best.get("success", -1.0), best.get("clean", -1.0), -best.get("loss", math.inf))
            if score > kept:
                best = {
                    "success": row.get("rollout_success", -1.0),
                    "clean": row.get("rollout_clean_success", -1.0),
                    "val_loss": row["val_loss"],
                    "loss": loss,
                }
                best_epoch = epoch + 1
                save_checkpoint(
                    out / "best.pt", model, recipe=_recipe_dict(recipe), epoch=epoch, row=row
                )
        _write_csv(log, history)
        save_checkpoint(
            out / "last.pt",
            model,
            recipe=_recipe_dict(recipe),
            epoch=epoch,
            optimizer=optimizer.state_dict(),
            rng=rng.bit_generator.state,
            torch_rng=torch.get_rng_state(),
            history=history,
            best=best,
            best_epoch=best_epoch,
        )
        if progress:
            tqdm.write(_format_row(row))
    return TrainResult(out, history, best_epoch, best, time.perf_counter() - started)


def _noisy(poses: torch.Tensor, scale: float) -> torch.Tensor:
    """``(B, T, P)`` poses plus Gaussian noise of standard deviation ``scale``, half of its
    variance an offset per sequence (the estimate's error drifts slowly), half per frame."""
    if not scale:
        return poses
    offset = torch.randn(poses.shape[0], 1, poses.shape[2], device=poses.device)
    return poses + scale * math.sqrt(0.5) * (offset + torch.randn_like(poses))


def load_matching(model: nn.Module, state_dict: dict) -> list[str]:
    """Load the tensors of ``state_dict`` whose names and shapes match ``model``'s; return
    the names of ``model``'s tensors left as they were."""
    own = model.state_dict()
    matching = {k: v for k, v in state_dict.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(matching, strict=False)
    return [k for k in own if k not in matching]


def _batches(recipe: Recipe, items, rng):
    if recipe.stateful:
        poses = recipe.pose_weight > 0
        extended = recipe.model.pose_extended
        chunks = RunChunks(items, recipe.sequence_length, recipe.batch_size, poses, extended)
        return chunks.epoch(rng)
    return _window_batches(_windows(items, recipe.sequence_length), recipe.batch_size, rng)


def _frames_per_epoch(recipe: Recipe, items) -> int:
    """Frames one epoch trains on: every step of every run, or of every window."""
    if recipe.stateful:
        return sum(len(c.runs[k]) for c, k in items)
    return recipe.sequence_length * sum(len(d) for d in _windows(items, recipe.sequence_length))


@torch.no_grad()
def evaluate_loss(model: CNNLSTM, recipe: Recipe, items, device) -> float:
    """Mean squared error over whole runs, each driven from a zero state (as deployed)."""
    model.eval()
    total, count = 0.0, 0.0
    chunks = RunChunks(items, recipe.sequence_length, max(1, recipe.batch_size))
    state = None
    for images, twists, commands, mask, first in chunks.epoch(np.random.default_rng(0)):
        if first:
            state = None
        prediction, state = model(images.to(device), twists.to(device), state)
        error = ((prediction.cpu() - commands) ** 2).sum(-1) * mask
        total += float(error.sum())
        count += float(mask.sum()) * 2
    return total / max(count, 1.0)


@torch.no_grad()
def input_reliance(model: CNNLSTM, cache: Cache, runs: int = 12, seed: int = 0) -> dict:
    """How much the model's predictions rest on each input: the RMS error (speed, steer)
    against the labels of ``runs`` demonstration runs with true inputs, and with one
    input taken from another run (a different situation) while the rest stay true.

    A model that ignores the image keeps its error when the images are swapped; one
    that copies the command from the twist (the copycat shortcut) fits well with true
    inputs and loses most when the twist is swapped. Returns ``{case: (speed, steer)}``.
    """
    model.eval()
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(cache.runs), size=min(runs, len(cache.runs)), replace=False)
    errors: dict[str, list] = {
        "true inputs": [],
        "images of another run": [],
        "twist of another run": [],
    }
    device = model.image_mean.device
    for k in picks:
        run = cache.runs[k]
        other = cache.runs[(k + len(cache.runs) // 2) % len(cache.runs)]
        n = min(len(run), len(other))
        images, twists = _run_inputs(cache, run.start, n)
        other_images, other_twists = _run_inputs(cache, other.start, n)
        labels = np.asarray(cache.commands[run.start : run.start + n])
        cases = {
            "true inputs": (images, twists),
            "images of another run": (other_images, twists),
            "twist of another run": (images, other_twists),
        }
        for case, (i, t) in cases.items():
            prediction = model(i.to(device), t.to(device))[0][0].cpu().numpy()
            errors[case].append(((prediction - labels) ** 2).mean(axis=0))
    return {case: tuple(np.sqrt(np.mean(v, axis=0)).tolist()) for case, v in errors.items()}


@torch.no_grad()
def pose_head_errors(
    model: CNNLSTM,
    cache: Cache,
    runs: Sequence[int],
    bins: Sequence[float] = (0.9, 2.0, 4.0, 7.0, 12.0),
) -> list[dict]:
    """How well the pose head reads the truck's pose in the pallet's frame on ``runs``
    of ``cache``, by distance before the pallet (``bins``, m back along its axis).

    Returns one row per bin: ``frames`` and the median absolute errors ``along``,
    ``lateral`` (m) and ``heading`` (rad), and the 90th percentile of the lateral one.
    """
    if model.pose_head is None:
        raise ValueError("pose_head_errors: the model has no pose head")
    model.eval()
    truth = pallet_frame_poses(cache)
    device = model.image_mean.device
    errors, distance = [], []
    for k in runs:
        run = cache.runs[k]
        images, twists = _run_inputs(cache, run.start, len(run))
        pose = model(images.to(device), twists.to(device), with_pose=True)[2]
        estimate = pose_from_target(pose[0].cpu().numpy())
        errors.append(np.abs(estimate - truth[run.start : run.stop]))
        distance.append(-truth[run.start : run.stop, 0])
    errors, distance = np.concatenate(errors), np.concatenate(distance)
    rows = []
    for low, high in zip(bins[:-1], bins[1:]):
        e = errors[(distance >= low) & (distance < high)]
        if not len(e):
            continue
        along, lateral, heading = np.median(e, axis=0)
        rows.append(
            {
                "from": low,
                "to": high,
                "frames": len(e),
                "along": float(along),
                "lateral": float(lateral),
                "heading": float(heading),
                "lateral_p90": float(np.percentile(e[:, 1], 90)),
            }
        )
    return rows


def _run_inputs(cache: Cache, start: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` frames from ``start`` as one sequence: images ``(1, n, 3, H, W)``, twists
    ``(1, n, 2)``."""
    images = torch.from_numpy(np.array(cache.images[start : start + n])).permute(0, 3, 1, 2)
    twists = torch.from_numpy(np.array(cache.twists[start : start + n]))
    return images[None], twists[None]


def _recipe_dict(recipe: Recipe) -> dict:
    return asdict(recipe)


def recipe_from_dict(values: dict) -> Recipe:
    values = dict(values)
    values["model"] = CNNLSTMConfig(**values["model"])
    return Recipe(**values)


def _write_csv(path: Path, history: list[dict]) -> None:
    """The whole history as CSV (rewritten each epoch: rollout columns join when they appear)."""
    fields: list[str] = []
    for row in history:
        fields += [k for k in row if k not in fields]
    partial = path.with_suffix(".csv.partial")
    with partial.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)
    partial.replace(path)


def selection_key(row: dict) -> tuple[float, float, float]:
    """How ``train`` ranks an epoch's ``log.csv`` row for ``best.pt``, higher first: rollout
    success, then rollout clean success (no contact with the pallet), then the lower
    validation loss (the training loss when nothing is held out), which alone picks
    when there are no rollouts."""
    loss = row["val_loss"] if math.isfinite(row["val_loss"]) else row["train_loss"]
    return (row.get("rollout_success", -1.0), row.get("rollout_clean_success", -1.0), -loss)


def _format_row(row: dict) -> str:
    parts = [
        f"epoch {row['epoch']}",
        f"train {row['train_loss']:.5f}",
        f"val {row['val_loss']:.5f}",
    ]
    if "rollout_success" in row:
        parts.append(f"rollout success {100 * row['rollout_success']:.0f} %")
    if "rollout_clean_success" in row:
        parts.append(f"clean {100 * row['rollout_clean_success']:.0f} %")
    parts.append(f"{row['frames_per_s']:,.0f} frames/s")
    parts.append(f"{row['seconds']:.0f} s")
    return ", ".join(parts)


__all__ = [
    "RECIPES",
    "Recipe",
    "RunChunks",
    "TrainResult",
    "evaluate_loss",
    "input_reliance",
    "load_matching",
    "pallet_frame_poses",
    "pose_head_errors",
    "PoseViews",
    "recipe_from_dict",
    "selection_key",
    "train",
]


def make_rollout(
    vehicle_factory: Callable[[], object], episodes: Sequence[tuple], progress: bool = False
) -> Callable[[CNNLSTM], dict]:
    """A ``rollout`` for ``train``: closed-loop success and clean success (no contact
    with the pallet's solid parts) of the model on ``episodes`` (``(situation, seed)``
    pairs), driven on CPU in this process."""
    import copy

    from forkctl.learning.cnn_lstm import CNNLSTMPolicy

    vehicle = vehicle_factory()

    def rollout(model: CNNLSTM) -> dict:
        policy = CNNLSTMPolicy(model=copy.deepcopy(model).cpu(), device="cpu", threads=None)
        records = [
            run_episode(policy, vehicle, situation, seed)
            for situation, seed in tqdm(episodes, disable=not progress, desc="rollout", leave=False)
        ]
        n = max(1, len(records))
        return {
            "success": sum(r.success for r in records) / n,
            "clean_success": sum(r.clean_success for r in records) / n,
            "steps": sum(r.steps for r in records),
        }

    return rollout


def save_learning_curve(log: str | Path, out: str | Path, title: str = "") -> Path:
    """Plot a ``log.csv`` of ``train``: losses (log scale) and rollout success per epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with Path(log).open() as handle:
        rows = list(csv.DictReader(handle))
    epochs = [int(r["epoch"]) for r in rows]
    figure, loss_axis = plt.subplots(figsize=(7, 3.6), dpi=120)
    for key, label, color in (
        ("train_loss", "training MSE", "tab:blue"),
        ("val_loss", "validation MSE", "tab:orange"),
        ("pose_loss", "pose head, training MSE (pose_target units)", "tab:purple"),
        ("view_loss", "pose head on rendered views", "tab:brown"),
    ):
        if not any(r.get(key) for r in rows):
            continue
        values = [float(r[key]) if r.get(key) not in (None, "", "nan") else math.nan for r in rows]
        loss_axis.plot(epochs, values, marker=".", label=label, color=color)
    loss_axis.set_yscale("log")
    loss_axis.set_xlabel("epoch")
    loss_axis.set_ylabel("MSE")
    rollout = [
        (e, float(r["rollout_success"])) for e, r in zip(epochs, rows) if r.get("rollout_success")
    ]
    if rollout:
        success_axis = loss_axis.twinx()
        success_axis.plot(*zip(*rollout), "s-", color="tab:green", label="rollout success")
        success_axis.set_ylim(0, 1)
        success_axis.set_ylabel("validation rollout success")
        success_axis.legend(loc="center right")
    loss_axis.legend(loc="upper right")
    loss_axis.set_title(title)
    figure.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)
    return out
