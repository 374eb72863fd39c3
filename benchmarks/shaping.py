"""The batch set-point shaper against ruckig one truck at a time, side by side.

    python benchmarks/shaping.py        # about a minute

The targets are those of the MPC experts' runs on every fourth KNOWN placement (both
the path-tracking and the state-feedback expert), one run per lane, repeated over
4,096 lanes with staggered starts so that the lanes are at different stages; a lane
whose run has ended holds its last targets. ``BatchSetpointShaper`` shapes all lanes
per control period; ``SetpointShaper`` (ruckig) shapes each lane in turn, on a subset
of the lanes (its cost is the same for every lane). Both run interleaved, period by
period, in this process; the figures are medians over the periods. The largest
difference between the two over the subset is printed too, and the time of ruckig's
own calculation alone (its C++ through its binding, without the sampling), repeated on
the inputs the single shapers set.
"""

from __future__ import annotations

import time

import numpy as np

from forkctl import KNOWN, KinematicSim
from forkctl.kinematics import ForkliftParams, SetpointShaper, actuators
from forkctl.kinematics.shaping import BatchSetpointShaper
from forkctl.planning import MPCExpert
from forkctl.planning.expert import state_feedback_expert
from forkctl.rollout import run_episode

LANES, SUBSET, PERIODS, DT, STEPS = 4096, 256, 150, 0.01, 10


def recorded_targets() -> list[list[tuple[float, float]]]:
    """Each run's set-point targets, period by period."""
    runs: list[list[tuple[float, float]]] = []
    profile = actuators.SetpointShaper.profile

    def recording(self, speed_target, swivel_target, steps):
        runs[-1].append((speed_target, swivel_target))
        return profile(self, speed_target, swivel_target, steps)

    actuators.SetpointShaper.profile = recording
    try:
        for factory in (MPCExpert, state_feedback_expert):
            for situation in KNOWN[::4]:
                runs.append([])
                run_episode(factory(style_seed=0), KinematicSim(render=False), situation, seed=3)
    finally:
        actuators.SetpointShaper.profile = profile
    return runs


def main() -> None:
    runs = recorded_targets()
    rng = np.random.default_rng(0)
    lane_runs = rng.integers(0, len(runs), LANES)
    offsets = rng.integers(0, 60, LANES)  # staggered: some lanes start mid-run
    params = ForkliftParams()
    batch = BatchSetpointShaper(params, DT, LANES)
    singles = [SetpointShaper(params, DT) for _ in range(SUBSET)]
    batch_times, single_times, calculate_times, worst = [], [], [], 0.0
    for period in range(PERIODS):
        targets = np.array(
            [runs[r][min(period + o, len(runs[r]) - 1)] for r, o in zip(lane_runs, offsets)]
        )
        start = time.perf_counter()
        speeds, swivels = batch.profile(targets[:, 0], targets[:, 1], STEPS)
        batch_times.append(time.perf_counter() - start)
        start = time.perf_counter()
        expected = [single.profile(*targets[lane], STEPS) for lane, single in enumerate(singles)]
        single_times.append((time.perf_counter() - start) / SUBSET)
        # ruckig's own calculation alone, again on the inputs each single shaper just set.
        start = time.perf_counter()
        for single in singles:
            single._otg.calculate(single._input, single._trajectory)
        calculate_times.append((time.perf_counter() - start) / SUBSET)
        for lane, (lane_speeds, lane_swivels) in enumerate(expected):
            worst = max(
                worst,
                float(np.abs(speeds[:, lane] - lane_speeds).max()),
                float(np.abs(swivels[:, lane] - lane_swivels).max()),
            )
    batch_rate = LANES / np.median(batch_times)
    single_rate = 1.0 / np.median(single_times)
    print(
        f"{LANES} lanes, {PERIODS} control periods of {STEPS} internal steps each:\n"
        f"  BatchSetpointShaper  {1e3 * np.median(batch_times):.2f} ms a period, "
        f"{batch_rate:,.0f} lane-periods/s\n"
        f"  SetpointShaper       {1e6 * np.median(single_times):.1f} µs a lane, "
        f"{single_rate:,.0f} lane-periods/s\n"
        f"  of which ruckig's calculate alone {1e6 * np.median(calculate_times):.2f} µs a lane\n"
        f"  {batch_rate / single_rate:.1f}× on one core; {batch.handed_to_ruckig} of "
        f"{LANES * PERIODS} lane-periods handed to ruckig; largest difference over "
        f"{SUBSET} lanes {worst:.1e}"
    )


if __name__ == "__main__":
    main()
