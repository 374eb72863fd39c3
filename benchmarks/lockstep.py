"""The attempts of a situation driven side by side (lockstep) against one after another.

    python benchmarks/lockstep.py [--situations 6] [--policy cnn-lstm,cnn-mlp,onnx]

What the bench and ``forkctl eval`` do per situation: its 5 attempts with the shipped
network policies (mirror-averaged, as registered) on the kinematic simulator, on one
core, one thread. Baseline: ``run_episode`` on each attempt in turn, one vehicle, the
network on one row pair per step (what forkctl did before batching). Candidate:
``run_attempts``, which drives the 5 attempts on 5 vehicles side by side through the
policy's lanes, one network batch per control period for every run still going.
Interleaved per situation, both on the same situations (every fifth placement of
KNOWN); the rate is simulated steps per second of wall time, median over the
situations. It also counts the runs whose outcome or clean success differs between the
two (the batch's round-off can tip a run at a margin).
"""

from __future__ import annotations

import argparse
import statistics
import time

from _timing import pin_one_core

from forkctl import KNOWN
from forkctl.bench.registry import policy_for
from forkctl.pool import one_thread_per_process
from forkctl.rollout import run_attempts, run_episode

ATTEMPTS = 5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--situations", type=int, default=6)
    parser.add_argument("--policy", default="cnn-lstm,cnn-mlp,onnx")
    args = parser.parse_args()
    pin_one_core()
    one_thread_per_process()
    situations = KNOWN[::5][: args.situations]
    print(f"{len(situations)} situations × {ATTEMPTS} attempts, one core; steps/s of wall time")
    for name in args.policy.split(","):
        ready = policy_for(name, vehicle="kinematic", announce=lambda _: None)
        factory, vehicle = ready.factory, ready.vehicle
        rates: dict[str, list[float]] = {"one after another": [], "side by side": []}
        differ = 0
        for situation in situations:
            policy = factory()
            start = time.perf_counter()
            one = vehicle()
            alone = [run_episode(policy, one, situation, seed=k) for k in range(ATTEMPTS)]
            seconds = time.perf_counter() - start
            rates["one after another"].append(sum(r.steps for r in alone) / seconds)
            start = time.perf_counter()
            together = run_attempts(factory(), vehicle, situation, ATTEMPTS)
            seconds = time.perf_counter() - start
            rates["side by side"].append(sum(r.steps for r in together) / seconds)
            differ += sum(
                (a.outcome, a.clean_success) != (b.outcome, b.clean_success)
                for a, b in zip(alone, together)
            )
        medians = {key: statistics.median(values) for key, values in rates.items()}
        ratio = medians["side by side"] / medians["one after another"]
        print(
            f"  {name}: one after another {medians['one after another']:,.0f}, side by side "
            f"{medians['side by side']:,.0f} ({ratio:.2f}×); runs that differ: {differ} of "
            f"{len(situations) * ATTEMPTS}"
        )


if __name__ == "__main__":
    main()
