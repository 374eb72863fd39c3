"""Interventions per lap of the aisle learner under variations of its settings.

The autonomous protocol (a 60 s demonstration, then the learner drives with the
supervisor taking over at 0.4 m, see ``docs/results/aisle.md``) with one setting changed
at a time: the learner's steer range, ``γ`` and ``q``, a longer demonstration, and the
teacher's look-ahead. Each variant runs on several seeds (the seed sets the calibration
views and the simulator's noise); the table gives the median and the range of the
interventions per lap, and the median deviation.

    python benchmarks/aisle_variants.py [--learner solar] [--seeds 0,1,2] [--autonomous 240]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from forkctl.bench.aisle import phase_table, run_aisle  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

VARIANTS: dict[str, dict] = {
    "the defaults (γ 0.002, q 8, steer ±0.8)": {},
    "steer range ±0.35": {"learner": {"steer_range": 0.35}},
    "steer range ±0.5": {"learner": {"steer_range": 0.5}},
    "steer range ±0.65": {"learner": {"steer_range": 0.65}},
    "steer range ±1 (full lock)": {"learner": {"steer_range": 1.0}},
    "γ = 0.001": {"learner": {"gamma": 0.001}},
    "γ = 0.005": {"learner": {"gamma": 0.005}},
    "q = 4": {"learner": {"q": 4.0}},
    "q = 16": {"learner": {"q": 16.0}},
    "demonstration 180 s": {"demonstration": 180.0},
    "demonstration 300 s": {"demonstration": 300.0},
    "teacher look-ahead 0.8 m (default 1.2)": {"teacher": {"lookahead": 0.8}},
    "teacher look-ahead 2.0 m": {"teacher": {"lookahead": 2.0}},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learner", default="solar")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--autonomous", type=float, default=240.0, help="s of autonomous driving")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"{args.learner}, autonomous {args.autonomous:g} s, seeds {seeds}")
    print("| variant | interventions per lap: median (range) | median deviation (m) |")
    print("|---|---|---|")
    with tqdm(total=len(VARIANTS) * len(seeds), unit="run", leave=False) as bar:
        for name, variant in VARIANTS.items():
            per_lap, deviation = [], []
            for seed in seeds:
                phases = (
                    ("demonstration", variant.get("demonstration", 60.0)),
                    ("autonomous", args.autonomous),
                )
                run = run_aisle(
                    args.learner,
                    phases=phases,
                    seed=seed,
                    learner_options=variant.get("learner"),
                    teacher_options=variant.get("teacher"),
                    progress=False,
                )
                row = next(r for r in phase_table(run) if r["phase"] == "autonomous")
                per_lap.append(row["interventions_per_lap"])
                deviation.append(row["median_deviation"])
                bar.update()
            bar.write(
                f"| {name} | {np.median(per_lap):.2f} ({min(per_lap):.2f}–{max(per_lap):.2f}) "
                f"| {np.median(deviation):.3f} |"
            )


if __name__ == "__main__":
    main()
