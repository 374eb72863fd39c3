"""What a trained CNN-LSTM rests on and how well its pose head reads the scene; the
learning curve of a ``log.csv``."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from forkctl.data.cache import Cache
from forkctl.files import save_figure
from forkctl.learning.cnn_lstm.model import CNNLSTM, pose_from_target
from forkctl.learning.cnn_lstm.views import pallet_frame_poses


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
    save_figure(figure, out)
    plt.close(figure)
    return out
