"""The batch simulator against ``KinematicSim`` one truck at a time, side by side.

    python benchmarks/batch.py          # under a minute

Every lane drives the commands of the MPC expert's runs on every fourth KNOWN
placement, one run per lane with staggered starts (so that lanes are at every stage
of a run, the last metres under the pallet included); a lane whose run has ended is
reset and starts its run again. ``KinematicSim`` steps the same commands truck by truck.
The batch runs on both of its backends, numpy and (where numba is installed) the
compiled step. All run in this process on one thread, taking turns in rounds; the
figures are medians over the rounds: truck-steps per second without images at several
batch sizes, and frames per second with 96² top views.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from threadpoolctl import threadpool_limits

from forkctl import KNOWN, Command, KinematicSim
from forkctl.planning import MPCExpert
from forkctl.sim.batch import NUMBA_AVAILABLE, BatchKinematicSim

ROUNDS, BATCH_STEPS, SINGLE_STEPS = 5, 40, 2000
LANES = (64, 512, 4096)
IMAGE_LANES, IMAGE_SIDE = 256, 96


def recorded_runs() -> list[tuple]:
    """The placements and the MPC expert's commands on them, run by run."""
    runs = []
    for situation in KNOWN[::4]:
        expert, sim, commands = MPCExpert(style_seed=0), KinematicSim(render=False), []
        expert.reset()
        observation = sim.reset(situation, seed=3)
        while True:
            command = expert.act(observation)
            commands.append((command.speed, command.steer))
            result = sim.step(command)
            observation = result.observation
            if result.done:
                break
        runs.append((situation, np.array(commands)))
    return runs


class Drive:
    """``lanes`` lanes replaying the recorded runs, staggered; ended lanes restart."""

    def __init__(self, runs, lanes: int, **options) -> None:
        self.runs, self.lanes = runs, lanes
        self.batch = BatchKinematicSim(lanes, **options)
        self.which = np.arange(lanes) % len(runs)
        self.batch.reset([runs[i][0] for i in self.which], list(range(lanes)))
        self.at = np.zeros(lanes, dtype=int)
        rng = np.random.default_rng(0)
        for _ in range(int(rng.integers(0, 120))):  # stagger: everyone a different way in
            self.step()
        self.at = rng.integers(0, 100, lanes) % np.array([len(runs[i][1]) for i in self.which])

    def step(self) -> None:
        actions = np.zeros((self.lanes, 2))
        for lane in range(self.lanes):
            commands = self.runs[self.which[lane]][1]
            actions[lane] = commands[min(self.at[lane], len(commands) - 1)]
        result = self.batch.step(actions)
        self.at += 1
        ended = np.flatnonzero(result.ended)
        if ended.size:
            self.batch.reset([self.runs[self.which[i]][0] for i in ended], ended.tolist(), ended)
            self.at[ended] = 0


def timed_batch(drive: Drive, steps: int) -> float:
    """Truck-steps per second of ``steps`` batch steps (the replay's bookkeeping excluded)."""
    actions = np.zeros((drive.lanes, 2))
    spent = 0.0
    for _ in range(steps):
        for lane in range(drive.lanes):
            commands = drive.runs[drive.which[lane]][1]
            actions[lane] = commands[min(drive.at[lane], len(commands) - 1)]
        start = time.perf_counter()
        result = drive.batch.step(actions)
        spent += time.perf_counter() - start
        drive.at += 1
        ended = np.flatnonzero(result.ended)
        if ended.size:
            start = time.perf_counter()
            drive.batch.reset([drive.runs[drive.which[i]][0] for i in ended], ended.tolist(), ended)
            spent += time.perf_counter() - start
            drive.at[ended] = 0
    return drive.lanes * steps / spent


def timed_single(runs, steps: int, render: bool = False) -> float:
    """Steps per second of ``KinematicSim`` replaying the runs one after another."""
    sim = KinematicSim(render=render, resolution=IMAGE_SIDE)
    spent, done, k = 0.0, 0, 0
    while done < steps:
        situation, commands = runs[k % len(runs)]
        k += 1
        start = time.perf_counter()
        sim.reset(situation, seed=k)
        for speed, steer in commands:
            if sim.step(Command(speed, steer)).done:
                break
            done += 1
        spent += time.perf_counter() - start
    return done / spent


def main() -> None:
    backends = ("numpy", "numba") if NUMBA_AVAILABLE else ("numpy",)
    with threadpool_limits(1):
        runs = recorded_runs()
        drives = {(b, n): Drive(runs, n, backend=b) for b in backends for n in LANES}
        imaged = {
            b: Drive(runs, IMAGE_LANES, render=True, resolution=IMAGE_SIDE, backend=b)
            for b in backends
        }
        figures: dict[str, list[float]] = {"single": [], "single 96²": []}
        for _ in range(ROUNDS):
            figures["single"].append(timed_single(runs, SINGLE_STEPS))
            figures["single 96²"].append(timed_single(runs, SINGLE_STEPS // 4, render=True))
            for (b, n), drive in drives.items():
                rate = timed_batch(drive, max(4, BATCH_STEPS * 64 // n))
                figures.setdefault(f"{b} {n}", []).append(rate)
            for b, drive in imaged.items():
                figures.setdefault(f"{b} images", []).append(timed_batch(drive, 4))
    median = {name: statistics.median(values) for name, values in figures.items()}
    single = median["single"]
    print(f"KinematicSim, one truck, no images:          {single:>12,.0f} steps/s")
    for b in backends:
        for n in LANES:
            rate = median[f"{b} {n}"]
            print(
                f"BatchKinematicSim, {b:>5}, {n:>5} lanes:   {rate:>12,.0f} truck-steps/s  "
                f"{rate / single:5.1f}×"
            )
    print(f"KinematicSim, one truck, 96² images:         {median['single 96²']:>12,.0f} frames/s")
    for b in backends:
        rate = median[f"{b} images"]
        print(
            f"BatchKinematicSim, {b:>5}, {IMAGE_LANES} lanes, 96²: {rate:>12,.0f} frames/s  "
            f"{rate / median['single 96²']:5.1f}×"
        )
    print(f"(medians of {ROUNDS} rounds, one thread)")


if __name__ == "__main__":
    main()
