"""MPC solve times, FATROP against IPOPT on the same problems, and the closed-loop speed.

    python benchmarks/mpc.py            # about two minutes (the first run also compiles)

1. Closed loop: the MPC expert drives KNOWN × 1 on the simulator; every control
   step's problem (state, reference, weights) is recorded.
2. The recorded problems are solved again, in order, by FATROP and by IPOPT, both
   compiled (JIT) and warm-started from their own shifted previous solution,
   interleaved problem by problem in this one process; FATROP on CasADi's virtual
   machine (no JIT) runs beside them for reference.
3. The protocol: ``evaluate`` of the expert on KNOWN × 5 through the default process
   pool, wall time.

Goals: FATROP median ≤ 1 ms and p99 ≤ 5 ms per control step, ≥ 5× faster than IPOPT;
KNOWN × 5 (285 runs) in ≤ 30 s wall.
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np

from forkctl import KNOWN, KinematicSim
from forkctl.bench import evaluate
from forkctl.planning import MPCConfig, MPCExpert, PathTrackingMPC
from forkctl.rollout import run_episode


class RecordingMPC(PathTrackingMPC):
    """A ``PathTrackingMPC`` that keeps every problem it was asked to solve."""

    problems: list = []

    def solve(self, state, reference, weights=None):
        RecordingMPC.problems.append((state.copy(), reference.copy(), weights))
        return super().solve(state, reference, weights)


def record_closed_loop() -> tuple[list, list[int], float, float]:
    """Drive KNOWN × 1 with the expert; the problems, episode starts, sim time and wall time."""
    expert = MPCExpert(style_seed=0)
    expert.mpc = RecordingMPC(expert.params, expert.config, expert.style.weights)
    vehicle = KinematicSim(render=False)
    starts, simulated = [], 0.0
    wall = time.perf_counter()
    for situation in KNOWN:
        starts.append(len(RecordingMPC.problems))
        simulated += run_episode(expert, vehicle, situation, seed=0).duration
    return RecordingMPC.problems, starts, simulated, time.perf_counter() - wall


def replay(problems: list, starts: list[int], configs: dict[str, MPCConfig]) -> dict[str, dict]:
    """Solve every recorded problem with each configuration, interleaved; times and iterations."""
    solvers = {name: PathTrackingMPC(config=config) for name, config in configs.items()}
    results = {name: {"times": [], "iterations": [], "failures": 0} for name in configs}
    episode_starts = set(starts)
    for index, (state, reference, weights) in enumerate(problems):
        for name, mpc in solvers.items():
            if index in episode_starts:
                mpc.reset()
            solution = mpc.solve(state, reference, weights)
            results[name]["times"].append(solution.solve_time)
            results[name]["iterations"].append(solution.iterations)
            results[name]["failures"] += not solution.ok
    return results


def main() -> None:
    problems, starts, simulated, wall = record_closed_loop()
    steps = len(problems)
    print(
        f"closed loop, expert + simulator, KNOWN × 1: {steps} control steps, "
        f"{simulated:.0f} s simulated in {wall:.1f} s wall: "
        f"real-time factor {simulated / wall:.0f}×, "
        f"{1e3 * wall / steps:.2f} ms per step"
    )
    configs = {
        "FATROP (JIT)": MPCConfig(),
        "IPOPT (JIT)": MPCConfig(solver="ipopt"),
        "FATROP (VM, no JIT)": MPCConfig(jit=False),
    }
    results = replay(problems, starts, configs)
    print(f"\nsolve time per control step over the same {steps} problems, interleaved")
    print(f"{'solver':<22}{'median':>9}{'p95':>9}{'p99':>9}{'max':>9}  iterations  failures")
    for name, r in results.items():
        t = 1e3 * np.array(r["times"])
        print(
            f"{name:<22}{np.median(t):>7.3f}ms{np.percentile(t, 95):>7.3f}ms"
            f"{np.percentile(t, 99):>7.3f}ms{t.max():>7.2f}ms  {np.median(r['iterations']):>6.0f}"
            f"      {r['failures']:>4}"
        )
    fatrop = np.median(results["FATROP (JIT)"]["times"])
    ipopt = np.median(results["IPOPT (JIT)"]["times"])
    p99 = {name: np.percentile(r["times"], 99) for name, r in results.items()}
    print(
        f"FATROP is {ipopt / fatrop:.1f}× faster than IPOPT (medians), "
        f"{p99['IPOPT (JIT)'] / p99['FATROP (JIT)']:.1f}× at p99"
    )

    start = time.perf_counter()
    result = evaluate(
        MPCExpert, partial(KinematicSim, render=False), KNOWN, attempts=5, progress=False
    )
    elapsed = time.perf_counter() - start
    print(
        f"\nKNOWN × 5 through the default process pool: {len(result.records)} runs "
        f"in {elapsed:.1f} s wall, "
        f"success {100 * result.success_rate:.1f} %, clean {100 * result.clean_success_rate:.1f} %"
    )


if __name__ == "__main__":
    main()
