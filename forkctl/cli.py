"""The ``forkctl`` command.

forkctl eval --policy stop --grid known --attempts 5 --json results/stop.json
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from functools import partial
from pathlib import Path

from forkctl.world.situations import DOMAIN, GRIDS


@contextlib.contextmanager
def _executor(workers: int | None) -> Iterator[Executor | None]:
    """``--workers``: ``None`` lets the callee pick its default pool, 0 runs in this process,
    N uses N processes; a pool made here is shut down afterwards."""
    if workers is None:
        yield None
        return
    executor = ThreadPoolExecutor(1) if workers == 0 else ProcessPoolExecutor(workers)
    with executor:
        yield executor


def _add_workers(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--workers", type=int, help="processes (0: in this process); default all cores"
    )


def _eval(args: argparse.Namespace) -> int:
    from forkctl.bench.evaluate import evaluate
    from forkctl.bench.paper import PAPER_CNN_LSTM, paper_success_rate
    from forkctl.bench.registry import UnknownPolicyError, resolve_factory
    from forkctl.sim.kinematic import KinematicSim

    try:
        factory = resolve_factory(args.policy)
    except UnknownPolicyError as error:
        print(f"forkctl eval: {error}", file=sys.stderr)
        return 2
    if args.grid == "domain":
        situations = DOMAIN.sample(args.samples, seed=args.sample_seed)
    else:
        situations = GRIDS[args.grid]
    # Policies that never look at the image (the MPC expert) declare it: skip the camera.
    render = not args.no_render and getattr(factory, "uses_image", True)
    if args.checkpoint:
        factory = partial(factory, checkpoint=args.checkpoint)
    vehicle = partial(KinematicSim, noise=not args.no_noise, render=render)
    with _executor(args.workers) as executor:
        result = evaluate(
            factory,
            vehicle,
            situations,
            attempts=args.attempts,
            executor=executor,
            progress=not args.no_progress,
            grid_name=args.grid,
        )
    print(f"\npolicy {args.policy} on {args.grid} × {args.attempts} attempts")
    if args.grid == "domain":
        print(
            f"{args.samples} situations drawn uniformly from |x| ≤ 6, −12 ≤ y ≤ −8, |θ| ≤ 45° "
            f"(seed {args.sample_seed})"
        )
        for record in result.records:
            if not record.clean_success:
                print(
                    f"  {record.situation} attempt {record.attempt}: {record.outcome.value}, "
                    f"contact {record.max_contact_area:.4f} m²"
                )
    else:
        reference = PAPER_CNN_LSTM.get(args.grid)
        print(result.table("success", reference=reference))
        print()
        print(result.table("clean_success"))
    print()
    print(result.summary())
    if args.grid in PAPER_CNN_LSTM:
        print(
            f"paper's CNN-LSTM on {args.grid}: success {100 * paper_success_rate(args.grid):.1f} %"
        )
    if args.figure:
        from forkctl.bench.plots import save_command_histogram, save_trajectory_figure

        save_trajectory_figure(result, args.figure, title=f"{args.policy} on {args.grid}")
        histogram = Path(args.figure).with_name(Path(args.figure).stem + "_commands.png")
        save_command_histogram(result, histogram, title=f"{args.policy} on {args.grid}")
        print(f"wrote {args.figure} and {histogram}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        result.to_json(args.json)
        print(f"wrote {args.json}")
    return 0


def _learn_online(args: argparse.Namespace) -> int:
    from forkctl.learning.hebbian_policy import HebbianConfig, HebbianPolicy, learn_online
    from forkctl.planning.expert import MPCExpert
    from forkctl.sim.kinematic import KinematicSim

    overrides = {k: v for k, v in (("gamma", args.gamma), ("q", args.q)) if v is not None}
    learner = HebbianPolicy(HebbianConfig(variant=args.variant, **overrides))
    episodes = [(s, k) for s in GRIDS[args.grid] for k in range(args.attempts)]
    stats = learn_online(
        learner, MPCExpert(style_seed=0), KinematicSim(), episodes, progress=not args.no_progress
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    learner.save(args.out)
    print(
        f"learned from {stats['frames']} frames of {stats['episodes']} expert runs "
        f"({stats['teacher_successes']} successful); wrote {args.out}"
    )
    return 0


def _demos(args: argparse.Namespace) -> int:
    from forkctl.data.demos import record_demonstrations
    from forkctl.data.recorder import DatasetRecorder
    from forkctl.planning.expert import MPCExpert
    from forkctl.sim.camera import TopViewCamera
    from forkctl.sim.kinematic import KinematicSim

    episodes = [(s, k) for s in GRIDS[args.grid] for k in range(args.runs_per_situation)]
    dataset = DatasetRecorder(root=args.out, storage=args.storage)
    vehicle = partial(KinematicSim, camera=TopViewCamera(resolution=args.resolution))
    with _executor(args.workers) as executor:
        counts = record_demonstrations(
            MPCExpert,
            vehicle,
            episodes,
            dataset,
            "mpc",
            executor=executor,
            save_failures=args.save_failures,
            progress=not args.no_progress,
        )
    print(
        f"saved {counts['saved']} runs ({counts['dropped']} unsuccessful dropped) to {dataset.root}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forkctl", description="Forklift pallet pick-up: simulate, evaluate."
    )
    commands = parser.add_subparsers(dest="command", required=True)
    evaluate = commands.add_parser(
        "eval",
        help="run a policy on a grid of situations (the paper's protocol)",
        description="Run every situation of a grid ATTEMPTS times (attempt k uses seed k), print "
        "the result in the paper's appendix layout, the paper's figures beside ours.",
    )
    evaluate.add_argument(
        "--policy", default="stop", help="registered name (stop) or module:factory"
    )
    evaluate.add_argument(
        "--grid",
        choices=[*sorted(GRIDS), "domain"],
        default="known",
        help="a grid of the paper, or 'domain': a random sample of the domain",
    )
    evaluate.add_argument("--samples", type=int, default=100, help="situations for --grid domain")
    evaluate.add_argument("--sample-seed", type=int, default=0, help="seed of --grid domain")
    evaluate.add_argument("--attempts", type=int, default=5)
    evaluate.add_argument("--json", metavar="FILE", help="write every run and the aggregates here")
    evaluate.add_argument(
        "--figure",
        metavar="PNG",
        help="save the paths (paper's figure 3) and, beside, the command histograms "
        "(figures 4 and 5)",
    )
    _add_workers(evaluate)
    evaluate.add_argument("--no-noise", action="store_true", help="no start perturbation, no noise")
    evaluate.add_argument(
        "--no-render", action="store_true", help="skip camera images (blind policies)"
    )
    evaluate.add_argument("--checkpoint", metavar="FILE", help="a learned policy's saved state")
    evaluate.add_argument("--no-progress", action="store_true")
    evaluate.set_defaults(run=_eval)

    demos = commands.add_parser(
        "demos",
        help="record the MPC expert's demonstrations as ROS 2 bags",
        description="The MPC expert drives every situation of a grid RUNS times (seed k, style k); "
        "each run is recorded as a ROS 2 bag into the dataset folder OUT (created or extended).",
    )
    demos.add_argument("--grid", choices=sorted(GRIDS), default="known")
    demos.add_argument("--runs-per-situation", type=int, default=5)
    demos.add_argument("--out", required=True, metavar="DIR")
    demos.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    demos.add_argument("--resolution", type=int, default=160, help="camera image side, pixels")
    _add_workers(demos)
    demos.add_argument("--save-failures", action="store_true", help="keep unsuccessful runs too")
    demos.add_argument("--no-progress", action="store_true")
    demos.set_defaults(run=_demos)

    online = commands.add_parser(
        "learn-online",
        help="teach a qhebb/solar policy online while the MPC expert drives",
        description="The MPC expert drives every situation of a grid ATTEMPTS times (seeds 0…); "
        "a Hebbian policy learns from each frame (image + twist → the expert's command) and is "
        "saved to OUT.",
    )
    online.add_argument("--variant", choices=["qhebb", "solar"], default="solar")
    online.add_argument("--grid", choices=sorted(GRIDS), default="known")
    online.add_argument("--attempts", type=int, default=5)
    online.add_argument("--gamma", type=float, default=None, help="qHebb learning rate γ")
    online.add_argument("--q", type=float, default=None, help="qHebb power q")
    online.add_argument("--out", required=True, metavar="FILE.npz")
    online.add_argument("--no-progress", action="store_true")
    online.set_defaults(run=_learn_online)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
