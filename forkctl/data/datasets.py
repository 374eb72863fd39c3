"""PyTorch datasets over the parse-once cache (needs the ``learning`` extra: torch).

``SequenceDataset`` yields fixed-length windows of one run (image, twist, command) for
LSTM training; ``FrameDataset`` yields single frames. Both give random access straight
from the memory-mapped cache. ``split_runs`` splits by run (or by situation), never
inside a run, so consecutive, nearly identical frames never straddle train and validation.

Images come as ``uint8`` tensors ``(…, 3, H, W)``; normalization belongs to the model,
which stores its statistics in its checkpoint.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from forkctl.data.cache import Cache


def split_runs(
    cache: Cache, validation: float = 0.1, seed: int = 0, by: str = "run"
) -> tuple[list[int], list[int]]:
    """Indices of ``cache.runs`` for training and validation.

    Args:
        validation: fraction of runs (or situations) held out; at least one when > 0.
        by: ``"run"`` shuffles runs; ``"situation"`` holds out whole situations (every
            run of a held-out start pose), the stricter test of generalization.
    """
    if not 0 <= validation < 1:
        raise ValueError(f"split_runs: validation must be in [0, 1), got {validation}")
    if by not in ("run", "situation"):
        raise ValueError(f"split_runs: by must be 'run' or 'situation', got {by!r}")
    rng = np.random.default_rng(seed)
    if by == "run":
        groups = [[k] for k in range(len(cache.runs))]
    else:
        keyed: dict[str, list[int]] = {}
        for k, run in enumerate(cache.runs):
            keyed.setdefault(repr(run.info.get("situation", run.name)), []).append(k)
        groups = list(keyed.values())
    order = rng.permutation(len(groups))
    held = int(round(validation * len(groups)))
    held = max(held, 1) if validation > 0 and len(groups) > 1 else held
    validation_runs = sorted(k for g in order[:held] for k in groups[g])
    training_runs = sorted(k for g in order[held:] for k in groups[g])
    return training_runs, validation_runs


class FrameDataset(Dataset):
    """Single frames of the chosen runs: ``{"image", "twist", "command"}``."""

    def __init__(self, cache: Cache, runs: Sequence[int] | None = None) -> None:
        self.cache = cache
        runs = range(len(cache.runs)) if runs is None else runs
        self.rows = np.concatenate(
            [np.arange(cache.runs[k].start, cache.runs[k].stop) for k in runs] or [np.zeros(0, int)]
        )

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        row = int(self.rows[index])
        item = {
            "twist": torch.from_numpy(np.array(self.cache.twists[row])),
            "command": torch.from_numpy(np.array(self.cache.commands[row])),
        }
        if self.cache.images is not None:
            item["image"] = torch.from_numpy(np.array(self.cache.images[row])).permute(2, 0, 1)
        return item


class SequenceDataset(Dataset):
    """Windows of ``length`` consecutive steps of one run, starting every ``stride`` steps.

    The last window of each run is aligned to the run's end so that no step is left out;
    runs shorter than ``length`` are skipped and counted in ``short_runs``.
    Items: ``{"image": (T, 3, H, W) uint8, "twist": (T, 2), "command": (T, 2),
    "run": index into cache.runs, "start": first row within the run}``.
    """

    def __init__(
        self,
        cache: Cache,
        length: int = 16,
        stride: int | None = None,
        runs: Sequence[int] | None = None,
    ) -> None:
        if length < 1:
            raise ValueError(f"SequenceDataset: length must be ≥ 1, got {length}")
        stride = length if stride is None else stride
        if stride < 1:
            raise ValueError(f"SequenceDataset: stride must be ≥ 1, got {stride}")
        self.cache, self.length, self.stride = cache, length, stride
        runs = range(len(cache.runs)) if runs is None else runs
        windows, self.short_runs = [], 0
        for k in runs:
            n = len(cache.runs[k])
            if n < length:
                self.short_runs += 1
                continue
            starts = list(range(0, n - length + 1, stride))
            if starts[-1] != n - length:
                starts.append(n - length)
            windows.extend((k, s) for s in starts)
        self.windows = np.array(windows, dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | int]:
        run, start = (int(v) for v in self.windows[index])
        a = self.cache.runs[run].start + start
        b = a + self.length
        item: dict[str, torch.Tensor | int] = {
            "twist": torch.from_numpy(np.array(self.cache.twists[a:b])),
            "command": torch.from_numpy(np.array(self.cache.commands[a:b])),
            "run": run,
            "start": start,
        }
        if self.cache.images is not None:
            item["image"] = torch.from_numpy(np.array(self.cache.images[a:b])).permute(0, 3, 1, 2)
        return item
