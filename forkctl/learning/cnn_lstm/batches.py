"""Training batches from caches: whole runs cut into chunks (truncated BPTT) or shuffled
fixed-length windows."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import torch

from forkctl.data.cache import Cache
from forkctl.data.datasets import SequenceDataset
from forkctl.learning.cnn_lstm.model import pose_target
from forkctl.learning.cnn_lstm.recipes import Recipe
from forkctl.learning.cnn_lstm.views import pallet_frame_poses


class RunChunks:
    """Batches of whole runs cut into chunks of ``length`` steps (truncated BPTT).

    ``epoch(rng)`` yields ``(images, twists, commands, mask, first)`` per chunk, where
    ``first`` marks the first chunk of a batch (start from a zero LSTM state) and ``mask``
    is 0 past a run's end. With ``poses=True`` each chunk also carries the pose head's
    targets (``pose_target`` of ``pallet_frame_poses``) and their mask (0 where a frame
    has no ground truth): ``(images, twists, commands, mask, first, poses, pose_mask)``;
    ``extended`` adds ``pose_target``'s extended columns. ``targets`` gives the pose
    column of some caches instead (``id(cache)`` → ``(N, P)``, e.g. an estimator's
    readings of the frames); ``images=False`` yields ``None`` for the images (a
    controller that learns from poses alone does not read them).
    """

    def __init__(
        self,
        items: Sequence[tuple[Cache, int]],
        length: int,
        batch_size: int,
        poses: bool = False,
        extended: bool = False,
        targets: dict[int, np.ndarray] | None = None,
        images: bool = True,
    ) -> None:
        self.items, self.length, self.batch_size = list(items), length, batch_size
        self.images = images
        self.targets: dict[int, np.ndarray] = dict(targets or {})
        if poses:
            for cache, _ in self.items:
                if id(cache) not in self.targets:
                    self.targets[id(cache)] = pose_target(pallet_frame_poses(cache), extended)

    def frames(self) -> int:
        return sum(len(cache.runs[k]) for cache, k in self.items)

    def epoch(self, rng: np.random.Generator, shard: tuple[int, int] = (0, 1)) -> Iterator[tuple]:
        """The epoch's chunks; with ``shard = (rank, world)`` this rank's lanes of every
        global batch (every rank draws the same order and steps through the same chunk
        count, so distributed ranks stay in step; a last batch smaller than ``world`` is
        left out on every rank)."""
        rank, world = shard
        order = rng.permutation(len(self.items))
        for b in range(0, len(order), self.batch_size):
            batch = [self.items[i] for i in order[b : b + self.batch_size]]
            if len(batch) < world:
                continue
            longest = max(len(cache.runs[k]) for cache, k in batch)
            batch = batch[rank::world]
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
        images = None
        if self.images:
            images = np.zeros((n, t, *cache0.images.shape[1:]), np.uint8)
        twists = np.zeros((n, t, 2), np.float32)
        commands = np.zeros((n, t, 2), np.float32)
        mask = np.zeros((n, t), np.float32)
        for i, (cache, k) in enumerate(batch):
            run = cache.runs[k]
            a = run.start + start
            b = min(run.stop, a + t)
            if b <= a:
                continue
            if images is not None:
                images[i, : b - a] = cache.images[a:b]
            twists[i, : b - a] = cache.twists[a:b]
            commands[i, : b - a] = cache.commands[a:b]
            mask[i, : b - a] = 1.0
        return (
            None if images is None else torch.from_numpy(images).permute(0, 1, 4, 2, 3),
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


def _window_batches(datasets, batch_size, rng, shard=(0, 1)) -> Iterator[tuple]:
    rank, world = shard
    index = [(d, w) for d, dataset in enumerate(datasets) for w in range(len(dataset))]
    order = rng.permutation(len(index))
    for b in range(0, len(order), batch_size):
        chosen = order[b : b + batch_size]
        if len(chosen) < world:
            continue
        items = [datasets[index[i][0]][index[i][1]] for i in chosen[rank::world]]
        yield (
            torch.stack([it["image"] for it in items]),
            torch.stack([it["twist"] for it in items]),
            torch.stack([it["command"] for it in items]),
            None,
            True,
        )


def epoch_batches(
    recipe: Recipe,
    items,
    rng,
    shard: tuple[int, int] = (0, 1),
    estimates: dict[int, np.ndarray] | None = None,
):
    """One epoch's training batches; ``shard = (rank, world)``: this rank's part of each
    global batch of ``recipe.batch_size`` (distributed training). ``estimates``: the
    frozen estimator's readings per cache (``Recipe.estimated_poses``),
    given as the poses, without the images."""
    if recipe.stateful:
        poses = recipe.pose_weight > 0 or estimates is not None
        extended = recipe.model.pose_extended
        chunks = RunChunks(
            items,
            recipe.sequence_length,
            recipe.batch_size,
            poses,
            extended,
            targets=estimates,
            images=estimates is None,
        )
        return chunks.epoch(rng, shard)
    windows = _windows(items, recipe.sequence_length)
    return _window_batches(windows, recipe.batch_size, rng, shard)


def frames_per_epoch(recipe: Recipe, items) -> int:
    """Frames one epoch trains on: every step of every run, or of every window."""
    if recipe.stateful:
        return sum(len(c.runs[k]) for c, k in items)
    return recipe.sequence_length * sum(len(d) for d in _windows(items, recipe.sequence_length))
