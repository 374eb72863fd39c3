"""How cleanly does the state-feedback MPC expert pick, as a function of its staging lead?

    python benchmarks/staging_lead.py [--leads 0.5,0.25,0.1] [--sets known,held-out]
                                      [--attempts 5] [--style drawn|nominal]

The state-feedback expert (``state_feedback_expert``, the bench's ``mpc-feedback``; it
labels DAgger's rounds and records the CNN-LSTM's demonstrations) plans a new path from
the truck's pose every step, with the staging pose at least ``staging_lead`` metres ahead
of the truck's projection onto the pallet's axis. With the default 0.5 m and a style
drawn per run the truck is often still turning by about 3° when its tines reach the
entry face, and they brush a block strip in about one run in six. A learner that
imitates it learns that too. Prints success and clean success per lead and set (the
bench's protocol: seeds 0 … attempts − 1, the kinematic simulator with its noise).
``--style drawn`` (default) draws a driving style per episode, as ``mpc-feedback`` and
``forkctl demos`` do; ``nominal`` drives the nominal style every episode, as DAgger's
labeller does. About 1 min per lead and set on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from functools import partial

from forkctl.bench.evaluate import evaluate
from forkctl.bench.suite import SETS
from forkctl.planning.expert import state_feedback_expert
from forkctl.sim.kinematic import KinematicSim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--leads", default="0.5,0.25,0.1", help="staging leads, m")
    parser.add_argument("--sets", default="known,held-out", help=", ".join(SETS))
    parser.add_argument("--attempts", type=int, default=5)
    parser.add_argument("--style", choices=("drawn", "nominal"), default="drawn")
    args = parser.parse_args()
    leads = [float(v) for v in args.leads.split(",")]
    sets = args.sets.split(",")
    unknown = sorted(set(sets) - set(SETS))
    if unknown:
        parser.error(f"unknown sets {unknown}; choose from {', '.join(SETS)}")
    print("| staging lead (m) | " + " | ".join(sets) + " | wall (s) |")
    print("|---|" + "---|" * (len(sets) + 1))
    for lead in leads:
        start = time.perf_counter()
        cells = []
        for name in sets:
            expert = partial(
                state_feedback_expert,
                staging_lead=lead,
                style_seed=0 if args.style == "drawn" else None,
            )
            result = evaluate(
                expert, KinematicSim, SETS[name], attempts=args.attempts, progress=False
            )
            cells.append(f"{100 * result.success_rate:.1f} / {100 * result.clean_success_rate:.1f}")
        wall = time.perf_counter() - start
        print(f"| {lead:g} | " + " | ".join(cells) + f" | {wall:.0f} |", flush=True)


if __name__ == "__main__":
    main()
