"""``forkctl eval`` and ``forkctl bench``: policies driven on the paper's protocol."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from forkctl.cli import options
from forkctl.cli.options import COUNT
from forkctl.types import UserError


def add_eval(commands, name: str, help: str) -> None:
    from forkctl.bench.registry import POLICIES

    parser = commands.add_parser(
        name,
        help=help,
        description="Run every situation of a grid ATTEMPTS times (attempt k uses seed k), "
        "print the result in the paper's appendix layout, the paper's figures beside ours.",
        parents=[
            options.grid("known", sample_seed=0),
            options.vehicle(),
            options.checkpoint(),
            options.workers(),
            options.progress(),
        ],
    )
    parser.add_argument(
        "--policy",
        default="stop",
        metavar="NAME",
        help=f"registered ({', '.join(POLICIES)}) or module:factory",
    )
    parser.add_argument("--attempts", type=COUNT, default=5)
    parser.add_argument("--json", metavar="FILE", help="write every run and the aggregates here")
    parser.add_argument(
        "--figure",
        metavar="PNG",
        help="save the paths (paper's figure 3) and, beside, the command histograms "
        "(figures 4 and 5)",
    )
    parser.add_argument("--no-noise", action="store_true", help="no start perturbation, no noise")
    parser.add_argument(
        "--no-render", action="store_true", help="skip camera images (blind policies)"
    )
    parser.set_defaults(run=run_eval)


def run_eval(args: argparse.Namespace) -> None:
    from forkctl.bench.evaluate import evaluate
    from forkctl.bench.registry import policy_for
    from forkctl.world.situations import DOMAIN

    checkpoint = options.checkpoints(args.checkpoint, [args.policy]).get(args.policy)
    ready = policy_for(
        args.policy,
        checkpoint,
        args.vehicle,
        noise=not args.no_noise,
        render=not args.no_render,
        check=True,
    )
    for output in (args.json, args.figure):
        if output:
            options.writable(output)
    if args.figure:
        options.figure_format(args.figure)
    with options.executor(args.workers, args.executor) as pool:
        result = evaluate(
            ready.factory,
            ready.vehicle,
            options.situations(args),
            attempts=args.attempts,
            executor=pool,
            progress=not args.no_progress,
            grid_name=args.grid,
        )
    domain = f"{args.samples} situations drawn uniformly from {DOMAIN} (seed {args.sample_seed})"
    print("\n" + result.report(args.policy, domain=domain))
    if args.json:  # the record first: a figure that fails must not lose it
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        result.to_json(args.json)
        print(f"wrote {args.json}")
    if args.figure:
        from forkctl.bench.plots import save_command_histogram, save_trajectory_figure

        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        save_trajectory_figure(result, args.figure, title=f"{args.policy} on {args.grid}")
        histogram = Path(args.figure).with_name(Path(args.figure).stem + "_commands.png")
        save_command_histogram(result, histogram, title=f"{args.policy} on {args.grid}")
        print(f"wrote {args.figure} and {histogram}")


def add_bench(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="Runs each policy on each vehicle over the paper's three grids and a "
        "held-out sample of the whole domain, ATTEMPTS times each, and prints one comparison "
        "table; OUT gets report.md, results.json and figures. Learned policies load their "
        "shipped checkpoints unless --checkpoint says otherwise. Finished pairs are kept in "
        "OUT/cells: the same command after an interruption goes on where it stopped.",
        parents=[
            options.vehicle(many=True),
            options.checkpoint(many=True),
            options.out(default="results/bench", what="the report"),
            options.workers(),
            options.progress(),
        ],
    )
    parser.add_argument(
        "--policy",
        metavar="A,B,…",
        help="policies, comma-separated (default: every registered one but mpc-rti and ppo-cnn)",
    )
    parser.add_argument(
        "--sets",
        metavar="A,B,…",
        help="known, unknown-position, unknown-both, held-out (default: all four)",
    )
    parser.add_argument("--attempts", type=COUNT, default=5)
    parser.add_argument(
        "--subsample",
        type=COUNT,
        metavar="N",
        help="only N situations of each set, spread evenly over it (a quick look)",
    )
    parser.add_argument(
        "--rate-steps", type=COUNT, default=100, help="steps of the inference-rate measurement"
    )
    parser.set_defaults(run=run_bench)


def run_bench(args: argparse.Namespace) -> int:
    from forkctl.bench.report import write_report
    from forkctl.bench.suite import DEFAULT_POLICIES, SETS, run_bench, subsample

    policies = options.names(args.policy) or list(DEFAULT_POLICIES)
    vehicles = options.names(args.vehicle) or ["kinematic"]
    sets = options.names(args.sets) or list(SETS)
    unknown = [s for s in sets if s not in SETS]
    if unknown:
        raise UserError(f"unknown set {unknown[0]!r}; sets are {', '.join(SETS)}")
    checkpoints = options.checkpoints(args.checkpoint, policies)
    _check_names(policies, vehicles)
    (Path(args.out) / "cells").mkdir(parents=True, exist_ok=True)  # fails now, not after
    command = "forkctl " + shlex.join(args.argv)
    start = time.perf_counter()
    with options.executor(args.workers, args.executor) as pool:
        try:
            bench = run_bench(
                policies,
                vehicles,
                {name: subsample(SETS[name], args.subsample) for name in sets},
                attempts=args.attempts,
                checkpoints=checkpoints,
                out=args.out,
                executor=pool,
                progress=not args.no_progress,
                rate_steps=args.rate_steps,
            )
        except KeyboardInterrupt:
            print(
                f"\nforkctl bench: interrupted; every finished pair is kept in {args.out}/cells, "
                "and the same command picks them up",
                file=sys.stderr,
            )
            return 130
    wall = time.perf_counter() - start
    print(f"\n{bench.table()}\n\n{bench.details()}")
    report = write_report(bench, args.out, command=command, wall_seconds=wall)
    results = Path(args.out) / "results.json"
    print(f"\nbench finished in {wall / 60:.1f} min; wrote {report}, {results}")
    return 1 if bench.failures else 0


def _check_names(policies: list[str], vehicles: list[str]) -> None:
    """An ``UnknownNameError`` (one line) for a policy or vehicle name that is neither
    registered nor an importable ``module:factory``, before any pair runs. A pair that
    fails later (a missing package, a damaged checkpoint) is reported as a failed row."""
    from forkctl.bench.registry import POLICIES
    from forkctl.sim.registry import VEHICLES

    for registry, names in ((POLICIES, policies), (VEHICLES, vehicles)):
        for name in names:
            if name not in registry:
                registry.resolve(name)


PARSERS = {"eval": add_eval, "bench": add_bench}
