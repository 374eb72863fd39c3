"""The parse-once cache against re-parsing the bags every epoch (the paper's slow path).

    python benchmarks/loader.py /path/to/dataset      # e.g. the output of forkctl demos
    python benchmarks/loader.py                       # records a small dataset first

One epoch delivers every frame of the dataset once as the training loop sees it: the
windows of ``SequenceDataset`` (16 steps, stride 16) as ``uint8`` image and float
twist/command tensors. The slow path reads each bag with ``read_run`` (rosbags' own
reader, the images decoded and preprocessed) and cuts the same windows; the cache path
slices the memory-mapped arrays. Both run on one core, interleaved, medians of the
repeats. The same runs are also measured stored as PNG (``sensor_msgs/CompressedImage``),
where the slow path must decode every image every epoch, as with a camera's compressed
stream.

Also: the cache build rate (frames/s, all cores) and the recording overhead per step
against the simulator step with its 160² camera and against an MPC expert step.
Goals: cache ≥ 100× per epoch; build ≥ 2,000 frames/s at 160²; recording overhead small.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _timing import pin_one_core, rates

from forkctl import KNOWN, Command, KinematicSim
from forkctl.data import DatasetRecorder, read_run
from forkctl.data.cache import Preprocess, dataset_runs, open_cache
from forkctl.data.datasets import SequenceDataset
from forkctl.types import Observation, Twist

LENGTH = 16


def reparse_epoch(runs: list[Path], preprocess: Preprocess) -> int:
    frames = 0
    for path in runs:
        run = read_run(path)
        images = preprocess.apply(run.images)
        for start in range(0, len(run) - LENGTH + 1, LENGTH):
            window = slice(start, start + LENGTH)
            image = torch.from_numpy(np.ascontiguousarray(images[window])).permute(0, 3, 1, 2)
            item = {
                "image": image,
                "twist": torch.from_numpy(run.twists[window].astype(np.float32)),
                "command": torch.from_numpy(run.commands[window].astype(np.float32)),
            }
            frames += item["image"].shape[0]
    return frames


def cache_epoch(dataset: SequenceDataset) -> int:
    frames = 0
    for k in range(len(dataset)):
        frames += dataset[k]["image"].shape[0]
    return frames


def to_png(source: Path, target: Path, runs: int) -> Path:
    """The first ``runs`` runs of ``source`` re-recorded with PNG images."""
    recorder = DatasetRecorder(root=target, image_format="png")
    for path in dataset_runs(source)[:runs]:
        data = read_run(path)
        with recorder.new_run(None, None, "copy") as run:
            for k in range(len(data)):
                observation = Observation(data.images[k], Twist(*data.twists[k]), data.times[k])
                run.record(observation, Command(*data.commands[k]))
            run.save("copied")
    return recorder.root


def record_small(target: Path) -> Path:
    from forkctl.data.demos import record_demonstrations
    from forkctl.planning.expert import MPCExpert

    recorder = DatasetRecorder(root=target)
    episodes = [(s, 0) for s in KNOWN[::3]]
    record_demonstrations(MPCExpert, KinematicSim, episodes, recorder, progress=False)
    return recorder.root


def epoch_ratio(root: Path, size: int, repeats: int) -> tuple[float, float, int]:
    preprocess = Preprocess(size=(size, size))
    cache = open_cache(root, preprocess, progress=False)
    selected = list(range(len(cache.runs)))
    paths = [root / cache.runs[k].name for k in selected]
    dataset = SequenceDataset(cache, length=LENGTH, stride=LENGTH, runs=selected)
    dataset.windows = dataset.windows[
        [s + LENGTH <= len(cache.runs[r]) and s % LENGTH == 0 for r, s in dataset.windows]
    ]  # the same windows as the slow path cuts (no tail windows)
    cache_epoch(dataset)  # page the cache in, as any epoch after the first finds it
    result = rates(
        {
            "reparse": lambda: reparse_epoch(paths, preprocess),
            "cache": lambda: cache_epoch(dataset),
        },
        repeats=repeats,
    )
    return result["reparse"], result["cache"], LENGTH * len(dataset)


def recording_overhead(steps: int = 300) -> dict[str, float]:
    from forkctl.planning.expert import MPCExpert

    sim = KinematicSim()
    samples: dict[str, list[float]] = {"sim step (160² camera)": [], "record step": [], "mpc": []}
    expert = MPCExpert()
    with tempfile.TemporaryDirectory() as tmp:
        recorder = DatasetRecorder(root=tmp)
        for _ in range(5):
            observation = sim.reset(KNOWN[10], seed=0)
            expert.reset()
            with recorder.new_run(KNOWN[10], 0, "mpc") as run:
                for _ in range(steps // 5):
                    t0 = time.perf_counter()
                    command = expert.act(observation)
                    t1 = time.perf_counter()
                    run.record(observation, command)
                    t2 = time.perf_counter()
                    result = sim.step(command)
                    t3 = time.perf_counter()
                    samples["mpc"].append(t1 - t0)
                    samples["record step"].append(t2 - t1)
                    samples["sim step (160² camera)"].append(t3 - t2)
                    observation = result.observation
                    if result.done:
                        break
                run.save("benchmark")
    return {name: 1e6 * statistics.median(values) for name, values in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", help="a dataset folder (default: record one)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--png-runs", type=int, default=30, help="runs re-recorded as PNG")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.dataset) if args.dataset else record_small(Path(tmp) / "small")
        started = time.perf_counter()
        cache = open_cache(root, Preprocess(), rebuild=True, progress=False)
        build = len(cache) / cache.index["build_seconds"]
        total = time.perf_counter() - started
        print(f"dataset {root}: {len(cache)} frames in {len(cache.runs)} runs, 160² images")
        print(
            f"  cache build: {build:,.0f} frames/s (all cores, bags parsed), "
            f"{len(cache) / total:,.0f} frames/s with hashing the bags"
        )
        pin_one_core()
        for size in (160, 80):
            reparse, cached, frames = epoch_ratio(root, size, args.repeats)
            print(
                f"one epoch over {frames} frames in {LENGTH}-step windows, images {size}², "
                f"one core (median of {args.repeats} repeats):"
            )
            print(
                f"  raw bags:  reparse {reparse:>10,.0f} frames/s ({frames / reparse:.1f} s/epoch)"
            )
            print(f"             cache   {cached:>10,.0f} frames/s ({frames / cached:.2f} s/epoch)")
            print(f"             ratio   {cached / reparse:>10.0f}×")
        png = to_png(root, Path(tmp) / "png", args.png_runs)
        reparse, cached, frames = epoch_ratio(png, 160, args.repeats)
        print(f"  PNG bags, 160² ({args.png_runs} runs, {frames} frames):")
        print(f"             reparse {reparse:>10,.0f} frames/s")
        print(f"             cache   {cached:>10,.0f} frames/s")
        print(f"             ratio   {cached / reparse:>10.0f}×")
        shutil.rmtree(png, ignore_errors=True)
    overhead = recording_overhead()
    print("per control step, µs (median over 300 steps of the MPC expert driving):")
    for name, micros in overhead.items():
        print(f"  {name:<24} {micros:>8.0f}")
    print(
        f"  recording costs {overhead['record step'] / overhead['sim step (160² camera)']:.1f}× a "
        f"simulator step and {overhead['record step'] / overhead['mpc']:.2f}× an MPC step"
    )


if __name__ == "__main__":
    main()
