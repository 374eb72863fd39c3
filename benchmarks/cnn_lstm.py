"""CNN-LSTM single-step inference on one CPU thread, torch beside onnxruntime; training rate.

    python benchmarks/cnn_lstm.py [CHECKPOINT]

One step is what ``CNNLSTMPolicy.act`` does per control period: one image (already at
the model's size) and one twist through the CNN, the velocity MLP, both LSTM layers and
the head, the LSTM state carried (no LSTM in ``pose-bottleneck``'s). Measured for the
architectures of the ``pose-lstm-controller`` (the shipped ``cnn-lstm``'s),
``pose-bottleneck`` and ``paper`` recipes (random weights: the rate does not depend on
them) or for a given checkpoint, torch (inference mode) and onnxruntime interleaved,
medians of 7 repeats; then the policies' whole ``act`` (resizing and state included),
driven directly and mirror-averaged (the network on the view and on its mirror image, as
the registered policies drive), side by side. Training: frames/s of forward + backward +
AdamW step on 32-step chunks of 16 runs (the default recipe's batches), all cores; not
for ``pose-bottleneck``, whose training runs the CNN on a fixed number of frames per
batch (its ``log.csv`` has the rate). Goal: ≥ 1,000 Hz single-step.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from _timing import pin_one_core, rates

from forkctl.learning.cnn_lstm import CNNLSTM, CNNLSTMPolicy, load_checkpoint, save_checkpoint
from forkctl.learning.cnn_lstm.onnx import OnnxPolicy, export_onnx
from forkctl.learning.cnn_lstm.recipes import RECIPES
from forkctl.types import Observation, Twist

STEPS = 200


def torch_steps(model: CNNLSTM) -> int:
    size = model.config.input_side
    image = torch.randint(0, 255, (1, 3, size, size), dtype=torch.uint8)
    twist = torch.zeros(1, 2)
    h, c = model.initial_state()
    with torch.inference_mode():
        for _ in range(STEPS):
            _, h, c = model.step(image, twist, h, c)
    return STEPS


def onnx_steps(policy: OnnxPolicy) -> int:
    size = policy.image_size
    image = np.random.default_rng(0).integers(0, 255, (size, size, 3), dtype=np.uint8)
    twist = np.zeros(2)
    for _ in range(STEPS):
        policy.step(image, twist)
    return STEPS


def act_steps(policy) -> int:
    """``STEPS`` calls of ``policy.act`` on one 160² view (the simulators' resolution)."""
    image = np.random.default_rng(0).integers(0, 255, (160, 160, 3), dtype=np.uint8)
    observation = Observation(image, Twist(0.5, 0.1), 0.0)
    policy.reset()
    for _ in range(STEPS):
        policy.act(observation)
    return STEPS


def training_rate(model: CNNLSTM, seconds: float = 20.0) -> float:
    import time

    size = model.config.input_side
    images = torch.randint(0, 255, (16, 32, 3, size, size), dtype=torch.uint8)
    twists, commands = torch.randn(16, 32, 2), torch.rand(16, 32, 2) * 2 - 1
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()
    frames, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        prediction, _ = model(images, twists)
        loss = ((prediction - commands) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        frames += images.shape[0] * images.shape[1]
    return frames / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        models = {}
        if args.checkpoint:
            models[Path(args.checkpoint).name] = (
                load_checkpoint(args.checkpoint)[0],
                args.checkpoint,
            )
        else:
            for name in ("pose-lstm-controller", "pose-bottleneck", "paper"):
                torch.manual_seed(0)
                model = CNNLSTM(RECIPES[name].model).eval()
                path = Path(tmp) / f"{name}.pt"
                save_checkpoint(path, model)
                models[f"{name} recipe"] = (model, path)
        training = {
            name: training_rate(model)
            for name, (model, _) in models.items()
            if not model.config.pose_bottleneck
        }
        pin_one_core()
        torch.set_num_threads(1)
        print("single-step inference, one CPU thread (median of 7 interleaved repeats)")
        for name, (model, path) in models.items():
            model.eval()
            onnx = OnnxPolicy(export_onnx(path, Path(tmp) / f"{Path(path).stem}.onnx"))
            result = rates(
                {"torch": lambda m=model: torch_steps(m), "onnx": lambda p=onnx: onnx_steps(p)}
            )
            size = model.config.input_side
            print(
                f"  {name} ({size}² input, {sum(p.numel() for p in model.parameters()):,} "
                f"parameters): torch {result['torch']:,.0f} Hz, "
                f"onnxruntime {result['onnx']:,.0f} Hz"
            )
            onnx_path = Path(tmp) / f"{Path(path).stem}.onnx"
            policies = {
                f"{runtime} {mode}": policy
                for mode, mirror in (("direct", False), ("mirror-averaged", True))
                for runtime, policy in (
                    ("torch", CNNLSTMPolicy(model=model, device="cpu", mirror_average=mirror)),
                    ("onnx", OnnxPolicy(onnx_path, mirror_average=mirror)),
                )
            }
            acts = rates({key: lambda p=policy: act_steps(p) for key, policy in policies.items()})
            for runtime in ("torch", "onnx"):
                direct, mirrored = acts[f"{runtime} direct"], acts[f"{runtime} mirror-averaged"]
                print(
                    f"    {runtime} act: direct {direct:,.0f} Hz, mirror-averaged "
                    f"{mirrored:,.0f} Hz ({mirrored / direct:.2f}×)"
                )
        print(f"training, all {os.cpu_count()} cores, 16 × 32-step chunks per batch:")
        for name, rate in training.items():
            print(f"  {name}: {rate:,.0f} frames/s")


if __name__ == "__main__":
    main()
