"""How well could a learned controller drive if it knew the pallet's pose exactly?

    python benchmarks/pose_oracle.py DATASET [--grid known] [--attempts 5] [--epochs 60]
                                             [--controller mlp|lstm]
    python benchmarks/pose_oracle.py DATASET --checkpoint CKPT [--retrain-noise SIGMA --save OUT]

Behaviour cloning of a small MLP from the *true* truck pose in the pallet's frame (the
CNN-LSTM pose head's target, ``pose_target``) and the forward speed to the expert's
commands, on the same cached demonstrations the CNN-LSTM trains on, then evaluated on a
grid with the paper's protocol. It reads the ground truth, so it is not a policy for the
benchmark's learned-policy tables: it is the ceiling of the CNN-LSTM's control part, and
separates "the controller cannot be cloned from these demonstrations" from "the image
is not read precisely enough". About 2 minutes of training and 30 s of evaluation on
this 2-core machine.

``--controller lstm`` clones the paper's controller instead: the ``pose-bottleneck``
recipe's model with the paper's 2-layer LSTM (``lstm_layers=2``, head 64), trained by
truncated back-propagation through whole runs (32-step chunks of 16 runs, AdamW 1e-3
with cosine decay, as the recipes) on the same true poses (``CNNLSTM.control``), and
driven with them, its state carried through the episode.

``--checkpoint CKPT`` drives a ``pose-bottleneck`` checkpoint's own controller with the
true pose instead of training one: how much of the policy's failure is the controller's.
``--retrain-noise SIGMA`` first retrains that controller from a fresh initialisation on
the dataset's recorded poses (the recipe's teacher forcing, with ``_noisy``'s noise of
standard deviation SIGMA, half of it an offset per 32-step chunk; AdamW 1e-3, cosine,
``--epochs``; about 20 s on a quiet machine), and ``--save OUT`` writes the checkpoint with it, the
estimator unchanged, for ``forkctl eval --policy cnn-lstm --checkpoint OUT``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from functools import partial

import numpy as np
import torch
from torch import nn

from forkctl import GRIDS
from forkctl.bench.evaluate import evaluate
from forkctl.data.cache import Preprocess, open_cache
from forkctl.data.datasets import split_runs
from forkctl.learning.cnn_lstm import (
    CNNLSTM,
    CNNLSTMConfig,
    Normalization,
    load_checkpoint,
    pose_target,
)
from forkctl.learning.cnn_lstm.batches import RunChunks
from forkctl.learning.cnn_lstm.objectives import masked_mse as _loss
from forkctl.learning.cnn_lstm.objectives import noisy_poses as _noisy
from forkctl.learning.cnn_lstm.recipes import RECIPES
from forkctl.learning.cnn_lstm.views import pallet_frame_poses
from forkctl.sim.kinematic import KinematicSim
from forkctl.types import Command, Observation
from forkctl.world.success import relative_pose

SPEED_SCALE = 0.8  # m/s: the forward speed's input scale


def network() -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(4, 256),
        nn.ReLU(),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Linear(256, 2),
        nn.Tanh(),
    )


def inputs(relative: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """``(N, 3)`` pallet-frame poses and ``(N,)`` speeds → the MLP's ``(N, 4)`` inputs."""
    return np.concatenate([pose_target(relative), speed[:, None] / SPEED_SCALE], 1).astype(
        np.float32
    )


class PoseOracle:
    """The MLP as a ``Policy`` that reads the ground truth (``uses_privileged``)."""

    uses_privileged = True
    uses_image = False

    def __init__(self, state_dict: dict) -> None:
        torch.set_num_threads(1)
        self.model = network()
        self.model.load_state_dict(state_dict)
        self.model.eval()

    def reset(self) -> None:
        pass

    @torch.no_grad()
    def act(self, observation: Observation) -> Command:
        truth = observation.privileged
        pose = relative_pose(truth.truck, truth.pallet).as_array()[None]
        x = inputs(pose, np.array([observation.twist.linear]))
        speed, steer = self.model(torch.from_numpy(x))[0].tolist()
        return Command(speed, steer)


LSTM_CONFIG = replace(
    RECIPES["pose-bottleneck"].model, lstm_layers=2, head_hidden=64, head_layers=1
)


class LSTMPoseOracle:
    """A ``pose_bottleneck`` model's controller as a ``Policy`` on the ground truth (its
    state carried): the LSTM of ``--controller lstm``, or a checkpoint's (``--checkpoint``)."""

    uses_privileged = True
    uses_image = False

    def __init__(
        self, state_dict: dict, normalization: Normalization, config: CNNLSTMConfig = LSTM_CONFIG
    ) -> None:
        torch.set_num_threads(1)
        self.model = CNNLSTM(config, normalization)
        self.model.load_state_dict(state_dict)
        self.model.eval()

    def reset(self) -> None:
        self.state = None

    @torch.no_grad()
    def act(self, observation: Observation) -> Command:
        truth = observation.privileged
        pose = relative_pose(truth.truck, truth.pallet).as_array()[None]
        x = torch.from_numpy(pose_target(pose, self.model.config.pose_extended))[None]
        twist = torch.tensor([[[observation.twist.linear, observation.twist.angular]]])
        command, self.state = self.model.control(x, twist, self.state)
        return Command(*command[0, 0].tolist())


def train_lstm(dataset: str, epochs: int, seed: int = 0) -> tuple[dict, Normalization, float]:
    """The LSTM controller's weights, normalization and final training MSE."""
    cache = open_cache(dataset, Preprocess(size=(80, 80)))
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    twists = np.asarray(cache.twists)
    normalization = Normalization(
        twist_mean=twists.mean(axis=0).tolist(),
        twist_std=np.maximum(twists.std(axis=0), 1e-3).tolist(),
    )
    model = CNNLSTM(LSTM_CONFIG, normalization)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, epochs)
    chunks = RunChunks([(cache, k) for k in range(len(cache.runs))], 32, 16, True, True)
    for _ in range(epochs):
        total, frames, state = 0.0, 0.0, None
        for _images, twist, command, mask, first, poses, known in chunks.epoch(rng):
            if first:
                state = None
            prediction, state = model.control(poses, twist, state)
            state = tuple(s.detach() for s in state)
            weight = mask * known
            loss = _loss(prediction, command, weight)
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
            total, frames = total + loss.item() * weight.sum().item(), frames + weight.sum().item()
        schedule.step()
    return model.state_dict(), normalization, total / frames


def retrain_controller(
    model: CNNLSTM, dataset: str, epochs: int, noise: float, seed: int = 0
) -> float:
    """Re-initialise ``model``'s controller (its head and velocity MLP) and teach it on the
    recorded poses of ``dataset``'s training runs (``split_runs(…, 0.1, seed)``) plus
    ``_noisy`` noise of ``noise``; the estimator is left alone. Returns the last epoch's MSE."""
    cache = open_cache(dataset, Preprocess(size=(model.config.input_side,) * 2))
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    targets = pose_target(pallet_frame_poses(cache), model.config.pose_extended)
    twists, commands = np.asarray(cache.twists), np.asarray(cache.commands)
    length = 32
    spans = [
        (a, min(a + length, cache.runs[k].stop))
        for k in split_runs(cache, 0.1, seed=seed)[0]
        for a in range(cache.runs[k].start, cache.runs[k].stop, length)
    ]
    poses = np.zeros((len(spans), length, targets.shape[1]), np.float32)
    twist = np.zeros((len(spans), length, 2), np.float32)
    command = np.zeros((len(spans), length, 2), np.float32)
    weight = np.zeros((len(spans), length), np.float32)
    for i, (a, b) in enumerate(spans):
        known = np.isfinite(targets[a:b]).all(axis=1)
        poses[i, : b - a] = np.where(known[:, None], targets[a:b], 0.0)
        twist[i, : b - a], command[i, : b - a] = twists[a:b], commands[a:b]
        weight[i, : b - a] = known
    poses, twist, command, weight = map(torch.from_numpy, (poses, twist, command, weight))
    for module in (*model.head.modules(), *model.velocity.modules()):
        if isinstance(module, nn.Linear):
            module.reset_parameters()
    parameters = [*model.head.parameters(), *model.velocity.parameters()]
    optimizer = torch.optim.AdamW(parameters, lr=1e-3)
    batch = 16
    steps = epochs * -(-len(spans) // batch)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    model.train()
    for _ in range(epochs):
        total, frames = 0.0, 0.0
        order = torch.from_numpy(rng.permutation(len(spans)))
        for b in range(0, len(order), batch):
            rows = order[b : b + batch]
            prediction, _ = model.control(_noisy(poses[rows], noise), twist[rows])
            w = weight[rows]
            loss = _loss(prediction, command[rows], w)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            total, frames = total + loss.item() * w.sum().item(), frames + w.sum().item()
    model.eval()
    return total / frames


def train(dataset: str, epochs: int, seed: int = 0) -> tuple[dict, float]:
    """The MLP's weights and its final training MSE."""
    cache = open_cache(dataset, Preprocess(size=(80, 80)))
    poses = pallet_frame_poses(cache)
    known = np.isfinite(poses).all(axis=1)
    x = torch.from_numpy(inputs(poses[known], np.asarray(cache.twists[:, 0])[known]))
    y = torch.from_numpy(np.asarray(cache.commands)[known])
    torch.manual_seed(seed)
    model = network()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, epochs)
    for _ in range(epochs):
        order = torch.randperm(len(x))
        total = 0.0
        for b in range(0, len(x), 256):
            rows = order[b : b + 256]
            loss = ((model(x[rows]) - y[rows]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(rows)
        schedule.step()
    return model.state_dict(), total / len(x)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--grid", default="known", choices=sorted(GRIDS))
    parser.add_argument("--attempts", type=int, default=5)
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--controller", choices=("mlp", "lstm"), default="mlp")
    parser.add_argument("--checkpoint", help="drive this pose-bottleneck checkpoint's controller")
    parser.add_argument("--retrain-noise", type=float, help="with --checkpoint: retrain it first")
    parser.add_argument("--save", help="with --retrain-noise: write the checkpoint here")
    args = parser.parse_args()
    if (args.retrain_noise is not None or args.save) and not args.checkpoint:
        parser.error("--retrain-noise and --save need --checkpoint")
    if args.save and args.retrain_noise is None:
        parser.error("--save needs --retrain-noise")
    started = time.perf_counter()
    if args.checkpoint:
        model, payload = load_checkpoint(args.checkpoint)
        if not model.config.pose_bottleneck:
            parser.error(f"{args.checkpoint}: not a pose-bottleneck model")
        if args.retrain_noise is not None:
            mse = retrain_controller(model, args.dataset, args.epochs, args.retrain_noise)
            print(f"retrained in {time.perf_counter() - started:.0f} s, training MSE {mse:.5f}")
            if args.save:
                torch.save({**payload, "state_dict": model.state_dict()}, args.save)
                print(f"wrote {args.save}")
        policy = partial(LSTMPoseOracle, model.state_dict(), model.normalization(), model.config)
    elif args.controller == "lstm":
        weights, normalization, mse = train_lstm(args.dataset, args.epochs)
        policy = partial(LSTMPoseOracle, weights, normalization)
    else:
        weights, mse = train(args.dataset, args.epochs)
        policy = partial(PoseOracle, weights)
    if not args.checkpoint:
        print(f"trained in {time.perf_counter() - started:.0f} s, training MSE {mse:.5f}")
    result = evaluate(
        policy,
        partial(KinematicSim, render=False),
        GRIDS[args.grid],
        attempts=args.attempts,
        grid_name=args.grid,
    )
    print(result.table("success"))
    print(result.table("clean_success"))
    print(result.summary())


if __name__ == "__main__":
    main()
