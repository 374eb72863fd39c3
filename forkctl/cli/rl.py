"""The reinforcement-learning command: ``forkctl rl train`` (PPO on the vector environment)."""

from __future__ import annotations

import argparse
from pathlib import Path

from forkctl.cli import options
from forkctl.cli.options import COUNT, POSITIVE, SEED, number
from forkctl.files import holding
from forkctl.types import UserError
from forkctl.world.situations import GRIDS

NONNEGATIVE = number(float, 0.0, 10.0)


def add_rl(commands, name: str, help: str) -> None:
    parser = commands.add_parser(name, help=help, description=help)
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    train = actions.add_parser(
        "train",
        help="train PPO from the pallet's pose on the batch simulator",
        description="PPO (one module, CleanRL's style) on forkctl/PalletPickup-v0's vector "
        "environment from the truck's pose in the pallet's frame. Every few updates the "
        "actor drives 64 validation placements closed loop (DOMAIN.stratified(64, seed=7)); "
        "best.npz is the checkpoint with the best clean success there. OUT also gets "
        "last.npz, curve.csv, curve.png (success against environment steps) and "
        "summary.json. Ctrl-C keeps what was written.",
        parents=[
            options.out(what="best.npz, last.npz, curve.csv, curve.png and summary.json"),
            options.force("a training run already in --out"),
            options.progress(),
        ],
    )
    train.add_argument(
        "--steps", type=COUNT, default=14_000_000, help="environment steps (default 14,000,000)"
    )
    train.add_argument("--envs", type=COUNT, default=128, help="lanes of the vector env")
    train.add_argument(
        "--minutes", type=POSITIVE, help="stop after this many minutes (best.npz is kept)"
    )
    train.add_argument("--seed", type=SEED, default=0)
    train.add_argument(
        "--situations",
        choices=["domain", *GRIDS],
        default="domain",
        help="where the pallets lie in training (default: drawn over the whole domain)",
    )
    train.add_argument(
        "--pose-noise",
        type=NONNEGATIVE,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("ALONG", "LATERAL", "HEADING"),
        help="sigmas (m, m, rad) of noise on the observed pose, redrawn every step",
    )
    train.add_argument(
        "--pose-bias",
        type=NONNEGATIVE,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("ALONG", "LATERAL", "HEADING"),
        help="sigmas (m, m, rad) of an offset of the observed pose, drawn per episode",
    )
    train.add_argument(
        "--near-starts",
        type=number(float, 0.0, 1.0),
        default=0.5,
        help="share of training episodes started on the pallet's axis before it, so that "
        "the last metres are met early (default 0.5; validation starts where the protocol "
        "does)",
    )
    train.add_argument(
        "--warm-start",
        type=number(int, 0, 100_000),
        default=0,
        metavar="N",
        help="first fit the actor to the state-feedback MPC expert's commands on N placements "
        "drawn over the domain (default 0: PPO from scratch)",
    )
    train.add_argument("--lr", type=number(float, 0.0, 1.0, above=True), default=3e-4)
    train.add_argument("--threads", type=COUNT, default=1, help="torch CPU threads")
    train.add_argument(
        "--backend",
        choices=("auto", "numpy", "numba"),  # BatchKinematicSim's (not imported here)
        default="auto",
        help="the batch simulator's: numba (compiled, pip install 'forkctl[fast]'), numpy, or "
        "auto (numba where it is installed; the default). Both drive every lane as the single "
        "simulator does, with different round-off: the shipped weights were trained on numpy",
    )
    train.set_defaults(run=run_train)


def run_train(args: argparse.Namespace) -> None:
    options.needs("torch")
    options.needs("gymnasium")
    from forkctl.learning.rl.ppo import PPOConfig, train

    out = Path(args.out)
    if (out / "best.npz").exists() and not args.force:
        raise UserError(f"{out} holds a training run; pass --force to overwrite it")
    config = PPOConfig(
        total_steps=args.steps,
        num_envs=args.envs,
        minutes=args.minutes,
        seed=args.seed,
        situations=args.situations,
        pose_noise=tuple(args.pose_noise),
        pose_bias=tuple(args.pose_bias),
        near_starts=args.near_starts,
        warm_start=args.warm_start,
        learning_rate=args.lr,
        threads=args.threads,
        backend=args.backend,
    )
    teacher = None
    if args.warm_start:
        from functools import partial

        from forkctl.planning.expert import state_feedback_expert

        teacher = partial(state_feedback_expert, style_seed=0)
    with holding(out, "training run", folder=True):
        summary = train(config, out, progress=not args.no_progress, teacher=teacher)
    best = summary["best"]
    if best is None:
        print(f"no validation ran; wrote {out}")
        return
    print(
        f"{summary['steps']:,} steps in {summary['minutes']:.1f} min; best.npz at "
        f"{best['steps']:,} steps: validation success {best['success']:.1%}, clean "
        f"{best['clean']:.1%}; wrote {out}"
    )


PARSERS = {"rl": add_rl}
