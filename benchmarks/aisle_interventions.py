"""Interventions per window of a long autonomous phase: does the learner learn from them?

After a 60 s demonstration the learner drives for ``--autonomous`` s under the
supervisor (takeover at 0.4 m; while the teacher drives, the learner learns from it).
The table gives, per window of ``--window`` s, the interventions and the laps driven.

    python benchmarks/aisle_interventions.py [--learner qhebb] [--seeds 0,1,2]
        [--set steer_range=0.5]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from forkctl.bench.aisle import run_aisle, window_summary  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learner", default="qhebb")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--autonomous", type=float, default=600.0)
    parser.add_argument("--window", type=float, default=120.0)
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="a learner setting"
    )
    args = parser.parse_args()
    options = {key: float(value) for key, value in (item.split("=", 1) for item in args.set)}
    demonstration = 60.0
    starts = [demonstration + k * args.window for k in range(int(args.autonomous // args.window))]
    header = " | ".join(
        f"{a - demonstration:g}–{a - demonstration + args.window:g} s" for a in starts
    )
    print(f"{args.learner} {options or ''}: interventions / laps per window of autonomous driving")
    print(f"| seed | {header} | rack contacts |")
    print("|---|" + "---|" * len(starts) + "---|")
    for seed in (int(s) for s in args.seeds.split(",")):
        run = run_aisle(
            args.learner,
            phases=(("demonstration", demonstration), ("autonomous", args.autonomous)),
            seed=seed,
            learner_options=options,
            progress=False,
        )
        cells = []
        for start in starts:
            window = window_summary(run, start, start + args.window)
            cells.append(f"{window['interventions']} / {window['laps']:.2f}")
        print(f"| {seed} | " + " | ".join(cells) + f" | {run.departures} |", flush=True)


if __name__ == "__main__":
    main()
