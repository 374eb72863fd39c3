"""The learning commands: ``train``, ``dagger``, ``export-onnx`` and ``learn-online``."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from functools import partial
from pathlib import Path

from forkctl.cli import options
from forkctl.cli.options import (
    COUNT,
    FRACTION,
    LEARNING_RATE,
    POSITIVE,
    SEED,
    existing,
    number,
)
from forkctl.files import holding, refuse_overlap
from forkctl.types import UserError


# -- train ------------------------------------------------------------------------------------
def add_train(commands, name: str, help: str) -> None:
    from forkctl.learning.cnn_lstm.recipes import DEFAULT_RECIPE, RECIPES

    parser = commands.add_parser(
        name,
        help=help,
        description="Train the CNN-LSTM (MSE on normalized speed and steer) on the caches of "
        "DATASET folders (built on first use). best.pt is chosen by closed-loop rollout "
        "success on --rollouts situations spread over the training placements' box; last.pt "
        "resumes; log.csv has the curve.",
        parents=[
            options.out(what="best.pt, last.pt, log.csv and the learning curve"),
            options.vehicle(),
            options.rollouts(every=1),
            options.workers(default="this process (for the validation rollouts)"),
            options.keep_controller(),
            options.ema(),
            options.force("a training run already in --out"),
            options.progress(),
        ],
    )
    parser.add_argument("datasets", nargs="+", type=existing, metavar="DATASET")
    parser.add_argument(
        "--recipe",
        choices=list(RECIPES),
        default=DEFAULT_RECIPE,
        help=f"default {DEFAULT_RECIPE} (needs the recorded ground truth: forkctl demos; "
        "'bc' trains on any dataset, imported bags included)",
    )
    parser.add_argument("--epochs", type=COUNT, help="override the recipe's epochs")
    parser.add_argument(
        "--lr", type=LEARNING_RATE, help="override the recipe's learning rate, in (0, 1]"
    )
    parser.add_argument("--seed", type=SEED, default=0)
    parser.add_argument(
        "--device", type=_device, help="cpu, cuda or cuda:N (default: cuda when present)"
    )
    parser.add_argument(
        "--nproc",
        type=COUNT,
        default=1,
        help="train with N processes (torchrun, gloo on CPU, NCCL on CUDA); the global batch "
        "is the recipe's",
    )
    parser.add_argument("--threads", type=COUNT, help="torch CPU threads (default: torch's)")
    parser.add_argument(
        "--view-pool",
        type=SEED,
        default=0,
        metavar="N",
        help="render N pose views once and sample batches from them (0: fresh views every "
        "batch, default); for slow renderers, e.g. 30000 for --vehicle pybullet",
    )
    parser.add_argument(
        "--keep-rollout-checkpoints",
        action="store_true",
        help="also keep every rollout epoch's weights as epoch_NNN.pt (to study selection)",
    )
    parser.add_argument("--resume", type=existing, metavar="LAST.pt")
    parser.add_argument(
        "--init", type=existing, metavar="CHECKPOINT", help="start from these weights"
    )
    parser.set_defaults(run=run_train)


def _device(text: str) -> str:
    """An argparse type: a torch device this machine has (checked when torch is asked)."""
    kind, _, index = text.partition(":")
    if kind not in ("cpu", "cuda") or (index and not index.isdigit()) or (index and kind == "cpu"):
        raise argparse.ArgumentTypeError(f"{text!r}: a device is cpu, cuda or cuda:N")
    if kind == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text}: this machine has no CUDA device; use cpu")
        if index and int(index) >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(
                f"{text}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
    return text


def validation(args: argparse.Namespace):
    """The ``Validation`` the rollout options describe."""
    from forkctl.learning.cnn_lstm.fit import Validation

    return Validation(
        count=args.rollouts,
        seed=args.rollout_seed,
        domain=args.rollout_domain,
        every=args.rollout_every,
        mirror_average=args.mirror_average,
    )


def run_train(args: argparse.Namespace) -> int:
    import contextlib

    from forkctl.learning.cnn_lstm.train import distributed_rank

    vehicle = options.vehicle_factory(args)  # a bad --vehicle is named before any file check
    refuse_overlap(args.out, [("dataset", d) for d in args.datasets], "training run")
    # One writer per run folder; the processes of a distributed run are under the lock of
    # the command that started them.
    lock = contextlib.nullcontext() if distributed_rank()[1] > 1 else None
    with lock or holding(args.out, "training run", folder=True):
        return _run_train(args, vehicle)


def _run_train(args: argparse.Namespace, vehicle) -> int:
    from dataclasses import replace

    from forkctl.learning.cnn_lstm.diagnostics import save_learning_curve
    from forkctl.learning.cnn_lstm.fit import train_datasets
    from forkctl.learning.cnn_lstm.recipes import RECIPES
    from forkctl.learning.cnn_lstm.train import distributed_rank

    out = Path(args.out)
    earlier = [n for n in ("best.pt", "last.pt", "log.csv") if (out / n).exists()]
    if earlier and not (args.force or args.resume):
        raise UserError(
            f"{out} holds a training run ({', '.join(earlier)}); pass --resume "
            f"{out / 'last.pt'} to go on, --force to overwrite, or another --out"
        )
    options.writable(out / "log.csv")
    if args.nproc > 1:  # what each process would refuse, refused once here before they start
        _check_datasets(args.datasets)
        if args.resume:
            from forkctl.learning.cnn_lstm.train import read_resumable

            read_resumable(args.resume)
        return torchrun(args.nproc, args.argv)
    recipe = RECIPES[args.recipe]
    recipe = replace(
        recipe,
        lr=recipe.lr if args.lr is None else args.lr,
        ema=recipe.ema if args.ema is None else args.ema,
    )
    lead = distributed_rank()[0] == 0  # the one process that rolls out
    with options.executor(args.workers if lead else None, args.executor if lead else None) as pool:
        result = train_datasets(
            args.datasets,
            recipe,
            out,
            vehicle,
            validation(args),
            executor=pool,
            progress=not args.no_progress,
            epochs=args.epochs,
            seed=args.seed,
            device=args.device,
            keep_rollout_checkpoints=args.keep_rollout_checkpoints,
            resume=args.resume,
            init=args.init,
            keep_controller=args.keep_controller,
            threads=args.threads,
            view_pool=args.view_pool,
        )
    if result is None:  # another process of a distributed run reports
        return 0
    save_learning_curve(
        out / "log.csv", out / "learning_curve.png", title=f"CNN-LSTM, {args.recipe} recipe"
    )
    print(result.describe(out))
    return 0


def _check_datasets(datasets) -> None:
    """A ``UserError`` for a dataset that is not one (its index checked) or lists no runs."""
    from forkctl.data.recorder import read_dataset_index

    if not any(read_dataset_index(d)["runs"] for d in datasets):
        raise UserError(f"{', '.join(map(str, datasets))}: no runs to train on")


def torchrun(nproc: int, argv: list[str]) -> int:
    """``forkctl train --nproc N``: the same command under ``torchrun`` with N processes."""
    for k, part in enumerate(argv):  # drop --nproc N / --nproc=N
        if part == "--nproc":
            argv = argv[:k] + argv[k + 2 :]
            break
        if part.startswith("--nproc="):
            argv = argv[:k] + argv[k + 1 :]
            break
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    command += [f"--nproc-per-node={nproc}", "-m", "forkctl", *argv]
    return subprocess.call(command)


# -- dagger -----------------------------------------------------------------------------------
def add_dagger(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="Roll out the CNN-LSTM on the grid's situations (β-mixed with the MPC "
        "expert), record the expert's label of every visited state, aggregate with the "
        "demonstrations and retrain from the previous weights (a controller trained on a "
        "frozen estimator's readings starts afresh each round, unless --keep-controller); "
        "repeat for ROUNDS rounds.",
        parents=[
            options.out(what="the rounds' data and checkpoints"),
            options.force("a DAgger run already in --out (its rounds are removed first)"),
            options.grid("known", sample_seed=6),
            options.state_feedback(),
            options.vehicle(),
            options.keep_controller(),
            options.ema(),
            options.rollouts(every=2),
            options.workers(default="this process"),
            options.progress(),
        ],
    )
    parser.add_argument(
        "--checkpoint", type=existing, required=True, help="the behaviour-cloned start"
    )
    parser.add_argument("--demos", nargs="+", type=existing, required=True, metavar="DATASET")
    parser.add_argument("--rounds", type=COUNT, default=3)
    parser.add_argument("--beta", type=FRACTION, default=0.5, help="round 1's expert share")
    parser.add_argument(
        "--beta-decay", type=FRACTION, default=0.0, help="β of round r: BETA · BETA_DECAY^(r−1)"
    )
    parser.add_argument("--episodes-per-round", type=COUNT, default=114)
    parser.add_argument("--max-steps-per-round", type=COUNT)
    parser.add_argument("--epochs-per-round", type=COUNT, default=8)
    parser.add_argument(
        "--lr",
        type=LEARNING_RATE,
        default=3e-4,
        help="peak rate of each round's fine-tuning (cosine to 0; the recipe's 1e-3 is for "
        "training from scratch)",
    )
    parser.add_argument("--seed", type=SEED, default=0)
    parser.set_defaults(run=run_dagger)


def run_dagger(args: argparse.Namespace) -> None:
    refuse_overlap(args.out, [("demonstrations", d) for d in args.demos], "DAgger run")
    with holding(args.out, "DAgger run", folder=True):
        _replace_earlier_dagger(Path(args.out), args.force)
        _run_dagger(args)


def _replace_earlier_dagger(out: Path, force: bool) -> None:
    """Refuse an ``out`` that holds a DAgger run, or with ``force`` remove that run's rounds
    first (a new run's rounds never mix with an old one's rollouts)."""
    import shutil

    earlier = sorted(out.glob("round_*")) + [
        out / n for n in ("dagger.json", "best.pt") if (out / n).exists()
    ]
    if not earlier:
        return
    if not force:
        raise UserError(
            f"{out} holds a DAgger run ({', '.join(p.name for p in earlier[:3])}"
            f"{', …' if len(earlier) > 3 else ''}); pass --force to replace it, or another --out"
        )
    for path in earlier:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()


def _run_dagger(args: argparse.Namespace) -> None:
    from dataclasses import replace

    from forkctl.learning.cnn_lstm import load_checkpoint
    from forkctl.learning.cnn_lstm.fit import open_caches, views_camera
    from forkctl.learning.cnn_lstm.recipes import recipe_from_dict
    from forkctl.learning.cnn_lstm.train import checkpoint_row, round_selection_key, train
    from forkctl.learning.dagger import DaggerConfig, dagger
    from forkctl.planning.expert import MPCExpert

    expert = options.expert_options(args)
    vehicle = options.vehicle_factory(args)
    _, payload = load_checkpoint(args.checkpoint)
    recipe = recipe_from_dict(payload["recipe"])
    recipe = replace(recipe, lr=args.lr, ema=recipe.ema if args.ema is None else args.ema)
    situations = options.situations(args)
    camera = views_camera(vehicle, recipe)
    rollout = None  # the validation rollouts, on the rounds' executor when there is one

    def retrain(datasets, init, out, epochs):
        caches = open_caches(datasets, recipe.image_size, not args.no_progress)
        train(
            caches,
            recipe,
            out,
            epochs=epochs,
            seed=args.seed,
            rollout=rollout,
            rollout_every=args.rollout_every,
            init=init,
            keep_controller=args.keep_controller,
            camera=camera,
            progress=not args.no_progress,
        )
        return out / "best.pt"

    config = DaggerConfig(
        rounds=args.rounds,
        beta=args.beta,
        beta_decay=args.beta_decay,
        episodes_per_round=args.episodes_per_round,
        max_steps_per_round=args.max_steps_per_round,
        epochs_per_round=args.epochs_per_round,
    )
    parallel = args.workers is not None or args.executor  # else in this process, one β stream
    with options.executor(args.workers, args.executor) as pool:
        rollout = validation(args).rollout(
            situations, vehicle, pool if parallel else None, progress=not args.no_progress
        )
        history = dagger(
            args.checkpoint,
            args.demos,
            args.out,
            partial(MPCExpert, style_seed=None, **expert),
            vehicle,
            situations,
            config,
            retrain=retrain,
            seed=args.seed,
            progress=not args.no_progress,
            executor=pool if parallel else None,
            score=(lambda path: round_selection_key(checkpoint_row(path)))
            if rollout is not None
            else None,
        )
    for stats in history:
        print(stats.summary())
    record = json.loads((Path(args.out) / "dagger.json").read_text())
    if "best_round" in record:
        print(
            f"kept round {record['best_round']} of {config.rounds} (the best clean success on "
            f"the validation rollouts): {record['best']}"
        )
    else:
        print(f"final checkpoint: {record['checkpoint']}")


# -- export-onnx ------------------------------------------------------------------------------
def add_export_onnx(commands, name: str, help: str) -> None:
    parser = commands.add_parser(name, help=help, parents=[options.force("an existing OUT.onnx")])
    parser.add_argument("checkpoint", type=existing)
    parser.add_argument("out", metavar="OUT.onnx")
    parser.set_defaults(run=run_export_onnx)


def run_export_onnx(args: argparse.Namespace) -> None:
    from forkctl.learning.cnn_lstm.onnx import export_onnx

    if Path(args.out).resolve() == Path(args.checkpoint).resolve():
        raise UserError(f"the ONNX file would overwrite the checkpoint {args.checkpoint}")
    options.writable(args.out, force=args.force, what="ONNX file")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with holding(args.out, "ONNX file"):
        path = export_onnx(args.checkpoint, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")


# -- learn-online -----------------------------------------------------------------------------
def add_learn_online(commands, name: str, help: str) -> None:
    from forkctl.learning.hebbian.policy import FEATURES

    parser = commands.add_parser(
        name,
        help=help,
        description="The MPC expert drives every situation of a grid ATTEMPTS times (seeds "
        "0…); a Hebbian policy learns from each frame (image + twist → the expert's command) "
        "and is saved to OUT.",
        parents=[
            options.state_feedback(),
            options.vehicle(),
            options.grid("known", sample_seed=1),
            options.out(metavar="FILE.npz", what="the learner (and its round's FILE.json)"),
            options.force("an existing --out"),
            options.progress(),
        ],
    )
    parser.add_argument("--variant", choices=["qhebb", "solar"], default="solar")
    parser.add_argument(
        "--features",
        choices=list(FEATURES),
        default="gist",
        help="the paper's GIST, or the pallet's pose read off the image, coded jointly",
    )
    parser.add_argument(
        "--pose-channels",
        type=number(int, 2, 1000),
        nargs=3,
        metavar=("ALONG", "LATERAL", "HEADING"),
        help="pallet-pose: channels per pose value",
    )
    parser.add_argument("--lateral-scale", type=POSITIVE, help="pallet-pose: asinh scale, m")
    parser.add_argument(
        "--heading-scale", dest="heading_scale_deg", type=POSITIVE, help="pallet-pose: deg"
    )
    parser.add_argument("--attempts", type=COUNT, default=5)
    parser.add_argument(
        "--gamma",
        type=number(float, 0.0, 1.0, above=True),
        default=None,
        help="qHebb learning rate γ (default 0.02; 1e-5 with --features pallet-pose)",
    )
    parser.add_argument(
        "--q",
        type=number(float, 0.0, 64.0, above=True),
        default=None,
        help="qHebb power q, in (0, 64] (default 2; 1 with pallet-pose)",
    )
    parser.add_argument(
        "--beta",
        type=FRACTION,
        default=1.0,
        help="share of steps the expert drives (1: it demonstrates; below 1 the learner "
        "drives the rest and the expert labels the states it reaches)",
    )
    parser.add_argument(
        "--init", type=existing, metavar="FILE.npz", help="go on teaching this saved learner"
    )
    parser.add_argument("--seed", type=SEED, default=0, help="seed of the β draws")
    parser.add_argument(
        "--first-seed",
        type=SEED,
        default=0,
        help="run seeds FIRST_SEED … FIRST_SEED + ATTEMPTS − 1 (start perturbation, noise)",
    )
    parser.set_defaults(run=run_learn_online)


def run_learn_online(args: argparse.Namespace) -> None:
    with holding(args.out, "learner"):
        _run_learn_online(args)


def _run_learn_online(args: argparse.Namespace) -> None:
    from forkctl.learning.hebbian.online import teach_round
    from forkctl.planning.expert import MPCExpert

    expert = options.expert_options(args)
    options.writable(args.out, force=args.force, what="learner")
    options.writable(Path(args.out).with_suffix(".json"), force=args.force, what="round's counts")
    if args.init and Path(args.init).resolve() == Path(args.out).resolve():
        raise UserError(f"--init and --out are both {args.out}; write the new round elsewhere")
    overrides = {
        "gamma": args.gamma,
        "q": args.q,
        **(
            {}
            if args.init
            else {
                "pose_channels": args.pose_channels,
                "lateral_scale": args.lateral_scale,
                "heading_scale_deg": args.heading_scale_deg,
            }
        ),
    }
    seeds = range(args.first_seed, args.first_seed + args.attempts)
    stats = teach_round(
        args.out,
        MPCExpert(style_seed=0, **expert),
        options.vehicle_factory(args)(),
        [(s, k) for s in options.situations(args) for k in seeds],
        variant=args.variant,
        features=args.features,
        init=args.init,
        beta=args.beta,
        seed=args.seed,
        progress=not args.no_progress,
        **{name: value for name, value in overrides.items() if value is not None},
    )
    print(
        f"learned from {stats['frames']} frames of {stats['episodes']} runs "
        f"({stats['learner_frames']} frames driven by the learner; {stats['successes']} "
        f"runs successful); wrote {args.out}"
    )


PARSERS = {
    "train": add_train,
    "dagger": add_dagger,
    "export-onnx": add_export_onnx,
    "learn-online": add_learn_online,
}
