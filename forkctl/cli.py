"""The ``forkctl`` command.

forkctl eval --policy stop --grid known --attempts 5 --json results/stop.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor
from functools import partial
from pathlib import Path

from forkctl.types import UserError
from forkctl.world.situations import DOMAIN, GRIDS, Domain, Situation


class _Parser(argparse.ArgumentParser):
    """argparse with the user-error convention: a bad option is one line, status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _number(
    kind: type, low: float | None = None, high: float | None = None, above=False, below=False
):
    """An argparse type: a finite ``kind`` (int or float) in [low, high] (low excluded
    when ``above``, high when ``below``), so that no option can silently switch off a check."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        finite = kind is int or math.isfinite(value)
        low_ok = low is None or (value > low if above else value >= low)
        high_ok = high is None or (value < high if below else value <= high)
        if not (finite and low_ok and high_ok):
            where = " and ".join(
                part
                for part in (
                    low is not None and f"{'>' if above else '≥'} {low:g}",
                    high is not None and f"{'<' if below else '≤'} {high:g}",
                )
                if part
            )
            what = "an integer" if kind is int else "a finite number"
            raise argparse.ArgumentTypeError(
                f"must be {what} {where}, got {text}".replace("  ", " ")
            )
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


COUNT = _number(int, 1)
"""An option that counts something: an integer ≥ 1."""
SEED = _number(int, 0)
"""A seed or an index: an integer ≥ 0."""
POSITIVE = _number(float, 0.0, above=True)
"""A finite float > 0."""
FRACTION = _number(float, 0.0, 1.0)
"""A finite float in [0, 1]."""
DECAY = _number(float, 0.0, 1.0, below=True)
"""A per-step decay: a finite float in [0, 1) (at 1 nothing would ever move)."""


def _crop(text: str) -> str | tuple[float, ...]:
    """``--crop``: 'square' or four fractions TOP,LEFT,HEIGHT,WIDTH inside the image."""
    if text == "square":
        return text
    try:
        top, left, height, width = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'square' or TOP,LEFT,HEIGHT,WIDTH, got {text!r}"
        ) from None
    if not (0 <= top < 1 and 0 <= left < 1 and 0 < height <= 1 - top and 0 < width <= 1 - left):
        raise argparse.ArgumentTypeError(f"the crop must lie inside the image, got {text}")
    return top, left, height, width


def _writable(path: str | Path, force: bool = True, what: str = "output") -> Path:
    """Check before the work that ``path`` can be written (its nearest existing folder is
    writable; nothing is created) and, unless ``force``, that it does not exist yet; a
    ``UserError`` naming it otherwise."""
    path = Path(path)
    if path.exists() and not force:
        raise UserError(f"{path} exists; pass --force to overwrite the {what}")
    if path.is_dir():
        raise UserError(f"{path} is a folder; the {what} must be a file")
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise UserError(f"cannot write {path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"cannot write {path}: {folder} is not writable")
    return path


def _existing(text: str) -> str:
    """An argparse type: a path that exists."""
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"no such file or folder: {text}")
    return text


@contextlib.contextmanager
def _executor(workers: int | None, address: str | None = None) -> Iterator[Executor | None]:
    """``--workers``: ``None`` lets the callee pick its default pool, 0 runs in this process,
    N uses N processes; a pool made here is shut down afterwards, at once on an error or
    an interrupt (its workers terminated). ``--executor dask://HOST:PORT`` runs on that
    Dask scheduler's workers instead (``distributed``'s ``Client.get_executor()``)."""
    from forkctl.rollout import InProcessExecutor, process_pool, stop_executor

    if address:
        with _dask_executor(address) as executor:
            yield executor
        return
    if workers is None:
        yield None
        return
    executor = InProcessExecutor() if workers == 0 else process_pool(workers)
    try:
        yield executor
    except BaseException:
        stop_executor(executor)
        raise
    executor.shutdown()


@contextlib.contextmanager
def _dask_executor(address: str) -> Iterator[Executor]:
    if not address.startswith("dask://"):
        raise UserError(f"--executor takes dask://HOST:PORT, got {address!r}")
    try:
        from distributed import Client
    except ImportError:
        raise UserError(
            "--executor dask://… needs distributed: pip install 'forkctl[dask]'"
        ) from None
    try:
        client = Client(f"tcp://{address.removeprefix('dask://')}", timeout=10)
    except OSError as error:
        raise UserError(f"no Dask scheduler at {address}: {error}") from None
    try:
        executor = client.get_executor()
        try:
            yield executor
        finally:
            executor.shutdown(wait=False)
    finally:
        client.close()


@contextlib.contextmanager
def _on_interrupt(kept: Callable[[], str]) -> Iterator[None]:
    """On Ctrl-C or SIGTERM, say what was kept (``kept()``), then let the interrupt go on.
    An interrupt that lands inside a C call can surface as another exception (see
    ``forkctl.rollout.interruptible``); that counts as the interrupt too."""
    from forkctl.rollout import interrupted

    try:
        yield
    except KeyboardInterrupt:
        print(f"\ninterrupted: {kept()}", file=sys.stderr)
        raise
    except Exception as error:
        if not interrupted():
            raise
        print(f"\ninterrupted: {kept()}", file=sys.stderr)
        raise KeyboardInterrupt("interrupted") from error


def _add_state_feedback(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--state-feedback",
        action="store_true",
        help="the expert plans a new path from the truck's pose every step, so that its "
        "command depends on the current state alone (default: it tracks the path planned "
        "at the start, replanning only far off it)",
    )
    parser.add_argument(
        "--staging-lead",
        type=float,
        metavar="M",
        help="with --state-feedback: the staging pose lies at least M metres ahead of the "
        "truck's projection onto the pallet's axis (default 0.5; 0.25 straightens the "
        "truck before the tines enter)",
    )


def _expert_options(args: argparse.Namespace) -> dict:
    """``MPCExpert`` keywords of ``--state-feedback`` and ``--staging-lead``."""
    if args.staging_lead is None:
        return {"state_feedback": args.state_feedback}
    if not args.state_feedback:
        raise UserError("--staging-lead needs --state-feedback")
    if not args.staging_lead > 0:
        raise UserError(f"--staging-lead must be > 0 m, got {args.staging_lead:g}")
    return {"state_feedback": True, "staging_lead": args.staging_lead}


def _add_vehicle(parser: argparse.ArgumentParser) -> None:
    from forkctl.sim.registry import VEHICLES

    parser.add_argument(
        "--vehicle",
        default="kinematic",
        metavar="NAME",
        help=f"registered ({', '.join(VEHICLES)}) or module:factory; default kinematic",
    )


def _vehicle(args: argparse.Namespace, command: str, **options):
    """The ``--vehicle`` factory with ``options``, or ``None`` after printing the error."""
    from forkctl.registry import UnknownNameError
    from forkctl.sim.registry import VehicleOptionError, vehicle_factory

    try:
        return vehicle_factory(args.vehicle, **options)
    except (UnknownNameError, VehicleOptionError) as error:
        print(f"forkctl {command}: {error}", file=sys.stderr)
        return None


def _add_grid(parser: argparse.ArgumentParser, default: str, sample_seed: int) -> None:
    """``--grid`` (a paper grid or ``domain``) with ``--samples`` and ``--sample-seed``."""
    parser.add_argument(
        "--grid",
        choices=[*sorted(GRIDS), "domain"],
        default=default,
        help="a grid of the paper, or 'domain': a random sample of the whole domain",
    )
    parser.add_argument("--samples", type=COUNT, default=100, help="situations for --grid domain")
    parser.add_argument(
        "--sample-seed", type=SEED, default=sample_seed, help="seed of --grid domain"
    )


def _situations(args: argparse.Namespace) -> tuple[Situation, ...]:
    """The situations ``--grid`` (with ``--samples``, ``--sample-seed``) names."""
    if args.grid == "domain":
        return DOMAIN.sample(args.samples, seed=args.sample_seed)
    return GRIDS[args.grid]


def _add_workers(parser: argparse.ArgumentParser, default: str = "all cores") -> None:
    parser.add_argument(
        "--workers", type=SEED, help=f"processes (0: in this process); default {default}"
    )
    parser.add_argument(
        "--executor",
        metavar="dask://HOST:PORT",
        help="run on a Dask cluster's workers instead (datasets need a shared file system)",
    )


def _add_ema(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--ema",
        type=DECAY,
        metavar="DECAY",
        help="validate, roll out and keep the weights' exponential moving average over the "
        "training steps (DECAY per step, e.g. 0.995) instead of the last step's weights",
    )


def _add_keep_controller(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--keep-controller",
        action="store_true",
        help="for the recipes that train a controller on a frozen estimator's readings: start "
        "the controller from the given weights too and fine-tune it (default: afresh)",
    )


def _add_rollouts(parser: argparse.ArgumentParser, every: int) -> None:
    parser.add_argument("--rollouts", type=SEED, default=40, help="validation rollouts (0: none)")
    parser.add_argument("--rollout-seed", type=SEED, default=7)
    parser.add_argument(
        "--rollout-domain",
        choices=("data", "full"),
        default="data",
        help="where the validation situations lie, on a Latin hypercube: 'data', the box "
        "spanned by the training placements (default); 'full', the whole documented domain",
    )
    parser.add_argument(
        "--rollout-every", type=COUNT, default=every, help="epochs between rollouts"
    )
    parser.add_argument(
        "--mirror-average",
        action="store_true",
        help="drive the validation rollouts mirror-averaged, as the registered cnn-lstm "
        "policy drives (default: the network alone)",
    )


def _eval(args: argparse.Namespace) -> int:
    from forkctl.bench.evaluate import evaluate
    from forkctl.bench.paper import PAPER_CNN_LSTM, paper_success_rate
    from forkctl.bench.registry import policy_factory, with_vehicle_camera

    factory, checkpoint = policy_factory(args.policy, args.checkpoint)
    if checkpoint is not None:
        factory()  # a damaged or foreign checkpoint is refused here, before any run
    for output in (args.json, args.figure):
        if output:
            _writable(output)
    situations = _situations(args)
    # Policies that never look at the image (the MPC expert) declare it: skip the camera.
    render = not args.no_render and getattr(factory, "uses_image", True)
    vehicle = _vehicle(args, "eval", noise=not args.no_noise, render=render)
    if vehicle is None:
        return 2
    if render:
        factory = with_vehicle_camera(factory, vehicle)
    with _executor(args.workers, args.executor) as executor:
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
    return 0


def _learn_online(args: argparse.Namespace) -> int:
    from forkctl.interface import top_view_camera
    from forkctl.learning.hebbian import (
        HebbianConfig,
        HebbianPolicy,
        PalletPoseFeatures,
        learn_online,
    )
    from forkctl.planning.expert import MPCExpert

    expert = _expert_options(args)
    _writable(args.out, force=args.force, what="learner")
    if args.init and Path(args.init).resolve() == Path(args.out).resolve():
        raise UserError(f"--init and --out are both {args.out}; write the new round elsewhere")
    factory = _vehicle(args, "learn-online")
    if factory is None:
        return 2
    vehicle = factory()
    side = PalletPoseFeatures.resolution  # the image side the pose front end reads
    camera = top_view_camera(vehicle, side) if args.features == "pallet-pose" else None
    overrides = {k: v for k, v in (("gamma", args.gamma), ("q", args.q)) if v is not None}
    if args.features == "pallet-pose" and not args.init:  # see the README's Hebbian section
        overrides = {"gamma": 1e-5, "q": 1.0, **overrides}
    if args.init:
        learner = HebbianPolicy.load(args.init, camera=camera, **overrides)
    else:
        for name in ("pose_channels", "lateral_scale", "heading_scale_deg"):
            if getattr(args, name) is not None:
                overrides[name] = getattr(args, name)
        config = HebbianConfig(variant=args.variant, features=args.features, **overrides)
        learner = HebbianPolicy(config, camera=camera)
    seeds = range(args.first_seed, args.first_seed + args.attempts)
    episodes = [(s, k) for s in _situations(args) for k in seeds]
    try:
        stats = learn_online(
            learner,
            MPCExpert(style_seed=0, **expert),
            vehicle,
            episodes,
            progress=not args.no_progress,
            beta=args.beta,
            seed=args.seed,
        )
    except KeyboardInterrupt:  # keep what was learned, apart from the finished round
        kept = Path(args.out).with_suffix(".interrupted.npz")
        learner.save(kept)
        print(f"\ninterrupted: the learner so far is in {kept}", file=sys.stderr)
        raise
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    learner.save(args.out)
    stats_path = Path(args.out).with_suffix(".json")  # what this round did, for provenance
    stats_path.write_text(json.dumps({"beta": args.beta, **stats}, indent=1) + "\n")
    print(
        f"learned from {stats['frames']} frames of {stats['episodes']} runs "
        f"({stats['learner_frames']} frames driven by the learner; {stats['successes']} "
        f"runs successful); wrote {args.out}"
    )
    return 0


def _demos(args: argparse.Namespace) -> int:
    from forkctl.data.demos import record_demonstrations
    from forkctl.data.recorder import DatasetRecorder
    from forkctl.planning.expert import MPCExpert

    expert = _expert_options(args)
    vehicle = _vehicle(args, "demos", resolution=args.resolution)
    if vehicle is None:
        return 2
    situations = _situations(args)
    episodes = [(s, k) for s in situations for k in range(args.runs_per_situation)]
    dataset = DatasetRecorder(root=args.out, storage=args.storage, image_format=args.image_format)
    listed = len(dataset.runs)
    with (
        _executor(args.workers, args.executor) as executor,
        _on_interrupt(
            lambda: f"kept the {len(dataset.runs) - listed} runs finished in {dataset.root}"
        ),
    ):
        counts = record_demonstrations(
            partial(
                MPCExpert,
                style_seed=None if args.nominal_style else 0,
                **expert,
            ),
            vehicle,
            episodes,
            dataset,
            "mpc",
            executor=executor,
            save_failures=args.save_failures,
            progress=not args.no_progress,
            command_noise=args.command_noise,
        )
    print(
        f"saved {counts['saved']} runs ({counts['dropped']} unsuccessful dropped) to {dataset.root}"
    )
    return 0


def _cache(args: argparse.Namespace) -> int:
    from forkctl.data.cache import Preprocess, open_cache

    preprocess = Preprocess(size=(args.size, args.size), crop=args.crop)
    with _executor(args.workers, args.executor) as executor:
        cache = open_cache(
            args.dataset,
            preprocess,
            strict=args.strict,
            rebuild=args.rebuild,
            verify=args.verify,
            executor=executor,
            progress=not args.no_progress,
        )
    print(cache.describe())
    seconds = cache.index.get("build_seconds")
    if seconds:
        print(f"  built in {seconds:.1f} s ({len(cache) / seconds:,.0f} frames/s)")
    return 0


def _import_bag(args: argparse.Namespace) -> int:
    from forkctl.data.importer import BagMapping, import_bag
    from forkctl.data.recorder import DatasetRecorder

    overrides = {
        "image": args.image,
        "twist": args.twist,
        "pose": args.pose,
        "odometry": args.odometry,
        "command": args.command_topic,
        "rate_hz": args.rate,
        "command_from_twist": True if args.command_from_twist else None,
    }
    try:
        if args.mapping:
            mapping = BagMapping.from_file(args.mapping, **overrides)
        else:
            mapping = BagMapping(**{k: v for k, v in overrides.items() if v is not None})
    except (ValueError, TypeError) as error:  # the mapping's checks, TOML/JSON syntax
        raise UserError(f"{args.mapping or 'topic options'}: {error}") from None
    dataset = DatasetRecorder(root=args.out, storage=args.storage, image_format=args.image_format)
    listed = len(dataset.runs)
    with _on_interrupt(lambda: f"kept the {len(dataset.runs) - listed} bags imported"):
        for path in args.bags:
            print(import_bag(path, dataset, mapping).summary())
    print(f"dataset {dataset.root}: {len(dataset.runs)} runs")
    return 0


def _export(args: argparse.Namespace) -> int:
    from forkctl.data.export import export_lerobot, export_robomimic

    try:
        import av  # noqa: F401
        import h5py  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as error:
        raise UserError(
            f"forkctl export needs {error.name}: pip install 'forkctl[export]'"
        ) from None
    if args.format == "lerobot":
        report = export_lerobot(
            args.dataset,
            args.out,
            **({"task": args.task} if args.task else {}),
            video=args.video,
            force=args.force,
            progress=not args.no_progress,
        )
    else:
        report = export_robomimic(
            args.dataset, args.out, force=args.force, progress=not args.no_progress
        )
    print(report.summary())
    return 0


def _teleop(args: argparse.Namespace) -> int:
    from forkctl.data.recorder import DatasetRecorder
    from forkctl.data.teleop import TeleopSession

    try:
        import pygame  # noqa: F401
    except ImportError:
        print("forkctl teleop needs pygame: pip install 'forkctl[teleop]'", file=sys.stderr)
        return 2
    factory = _vehicle(args, "teleop", resolution=args.resolution)
    if factory is None:
        return 2
    dataset = DatasetRecorder(root=args.out, storage=args.storage) if args.out else None
    session = TeleopSession(factory(), GRIDS[args.grid], dataset, scale=args.scale)
    state = session.run()
    print(f"saved {state.saved} runs, discarded {state.discarded}")
    return 0


def _open_caches(folders, size: int, progress: bool) -> list:
    from forkctl.data.cache import Preprocess, open_cache

    return [open_cache(f, Preprocess(size=(size, size)), progress=progress) for f in folders]


def _rollout(
    args: argparse.Namespace,
    placements: Sequence[Situation],
    vehicle,
    executor: Executor | None = None,
):
    """The validation rollouts of ``train``: ``--rollouts`` situations stratified over the
    box of the training ``placements`` (or over ``DOMAIN`` with ``--rollout-domain full``),
    driven on the ``vehicle`` factory (in this process, or spread over ``executor``)."""
    from forkctl.learning.cnn_lstm.train import make_rollout

    if not args.rollouts:
        return None
    domain = DOMAIN
    if args.rollout_domain == "data":
        if placements:
            domain = Domain.around(placements)
        else:
            print("no recorded placements in the datasets: validating on the whole domain")
    situations = domain.stratified(args.rollouts, seed=args.rollout_seed)
    episodes = [(s, 10_000 + k) for k, s in enumerate(situations)]
    return make_rollout(vehicle, episodes, executor=executor, mirror_average=args.mirror_average)


def _views_camera(vehicle, recipe):
    """The ``vehicle`` factory's top-view camera at the recipe's input size, for recipes that
    render pose views (``None`` for the others)."""
    from forkctl.interface import top_view_camera

    return top_view_camera(vehicle(), recipe.image_size) if recipe.pose_views else None


def _placements(caches) -> list[Situation]:
    """The pallet placements recorded in the caches' runs (runs without one are skipped)."""
    found = (run.info.get("situation") for cache in caches for run in cache.runs)
    return [Situation(**s) for s in found if isinstance(s, dict)]


def _train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from forkctl.learning.cnn_lstm.diagnostics import save_learning_curve
    from forkctl.learning.cnn_lstm.recipes import RECIPES
    from forkctl.learning.cnn_lstm.train import distributed_rank

    if args.nproc > 1:
        return _torchrun(args.nproc, args.argv)
    vehicle = _vehicle(args, "train")
    if vehicle is None:
        return 2
    out = Path(args.out)
    earlier = [n for n in ("best.pt", "last.pt", "log.csv") if (out / n).exists()]
    if earlier and not (args.force or args.resume):
        raise UserError(
            f"{out} holds a training run ({', '.join(earlier)}); pass --resume "
            f"{out / 'last.pt'} to go on, --force to overwrite, or another --out"
        )
    _writable(out / "log.csv")
    rank, world = distributed_rank()
    recipe = RECIPES[args.recipe]
    if recipe.controller_poses == "estimated" and not (args.init or args.resume):
        raise UserError(
            f"the {recipe.name} recipe trains the controller of a trained pose-lstm model on "
            "what its estimator reads; give that model with --init CHECKPOINT"
        )
    if args.lr is not None:
        recipe = replace(recipe, lr=args.lr)
    if args.ema is not None:
        recipe = replace(recipe, ema=args.ema)
    if rank == 0:  # one process builds a missing cache, the others then open it
        caches = _open_caches(args.datasets, recipe.image_size, not args.no_progress)
    if world > 1:
        import torch.distributed

        torch.distributed.barrier()
        if rank > 0:
            caches = _open_caches(args.datasets, recipe.image_size, False)
    if not sum(len(cache) for cache in caches):
        raise UserError(f"{', '.join(args.datasets)}: no usable runs to train on")
    camera = _views_camera(vehicle, recipe)
    lead = rank == 0  # the one process that rolls out
    with _executor(args.workers if lead else None, args.executor if lead else None) as pool:
        result = _train_run(args, caches, recipe, vehicle, camera, pool)
    if rank > 0:
        return 0
    save_learning_curve(
        Path(args.out) / "log.csv",
        Path(args.out) / "learning_curve.png",
        title=f"CNN-LSTM, {args.recipe} recipe",
    )
    success, clean = result.best["success"], result.best.get("clean", -1.0)
    picked = f"rollout success {100 * success:.0f} %, " if success >= 0 else "no rollouts, "
    if success >= 0 and clean >= 0:
        picked += f"clean {100 * clean:.0f} %, "
    print(
        f"trained {len(result.history)} epochs in {result.seconds / 60:.1f} min; best epoch "
        f"{result.best_epoch} ({picked}val loss {result.best['val_loss']:.5f}) → "
        f"{Path(args.out) / 'best.pt'}; log {Path(args.out) / 'log.csv'}"
    )
    return 0


def _torchrun(nproc: int, argv: list[str]) -> int:
    """``forkctl train --nproc N``: the same command under ``torchrun`` with N processes."""
    import subprocess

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


def _train_run(args: argparse.Namespace, caches, recipe, vehicle, camera, executor):
    """``forkctl train``'s training, its validation rollouts on ``executor`` if given."""
    from forkctl.learning.cnn_lstm.train import train

    return train(
        caches,
        recipe,
        args.out,
        epochs=args.epochs,
        seed=args.seed,
        device=args.device,
        rollout=_rollout(args, _placements(caches), vehicle, executor),
        rollout_every=args.rollout_every,
        keep_rollout_checkpoints=args.keep_rollout_checkpoints,
        resume=args.resume,
        init=args.init,
        keep_controller=args.keep_controller,
        threads=args.threads,
        camera=camera,
        view_pool=args.view_pool,
        progress=not args.no_progress,
    )


def _dagger(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from forkctl.learning.cnn_lstm import load_checkpoint
    from forkctl.learning.cnn_lstm.recipes import recipe_from_dict
    from forkctl.learning.cnn_lstm.train import checkpoint_row, round_selection_key, train
    from forkctl.learning.dagger import DaggerConfig, dagger
    from forkctl.planning.expert import MPCExpert

    expert = _expert_options(args)
    vehicle = _vehicle(args, "dagger")
    if vehicle is None:
        return 2
    _, payload = load_checkpoint(args.checkpoint)
    recipe = recipe_from_dict(payload["recipe"])
    recipe = replace(recipe, lr=args.lr, ema=recipe.ema if args.ema is None else args.ema)
    situations = _situations(args)
    camera = _views_camera(vehicle, recipe)
    rollout = None  # the validation rollouts, on the rounds' executor when there is one

    def retrain(datasets, init, out, epochs):
        caches = _open_caches(datasets, recipe.image_size, not args.no_progress)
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
    with _executor(args.workers, args.executor) as executor:
        rollout = _rollout(args, situations, vehicle, executor if parallel else None)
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
            executor=executor if parallel else None,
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
    return 0


def _export_onnx(args: argparse.Namespace) -> int:
    from forkctl.learning.cnn_lstm.onnx import export_onnx

    if Path(args.out).resolve() == Path(args.checkpoint).resolve():
        raise UserError(f"the ONNX file would overwrite the checkpoint {args.checkpoint}")
    _writable(args.out, force=args.force, what="ONNX file")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    path = export_onnx(args.checkpoint, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def _bench(args: argparse.Namespace) -> int:
    import shlex
    import time

    from forkctl.bench.report import write_report
    from forkctl.bench.suite import DEFAULT_POLICIES, SETS, run_bench

    policies = _names(args.policy) or list(DEFAULT_POLICIES)
    vehicles = _names(args.vehicle) or ["kinematic"]
    sets = _names(args.sets) or list(SETS)
    unknown = [s for s in sets if s not in SETS]
    if unknown:
        print(
            f"forkctl bench: unknown set {unknown[0]!r}; sets are {', '.join(SETS)}",
            file=sys.stderr,
        )
        return 2
    checkpoints = {}
    for item in args.checkpoint or []:
        policy, _, path = item.partition("=")
        if not path:
            print(f"forkctl bench: --checkpoint takes POLICY=FILE, got {item!r}", file=sys.stderr)
            return 2
        if not Path(path).exists():
            raise UserError(f"--checkpoint {item}: no such file: {path}")
        checkpoints[policy] = path
    (Path(args.out) / "cells").mkdir(parents=True, exist_ok=True)  # fails now, not after
    command = "forkctl " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["bench"] else ""
    start = time.perf_counter()
    interrupted = False
    bench = None
    with _executor(args.workers, args.executor) as executor:
        try:
            bench = run_bench(
                policies,
                vehicles,
                {name: _subsample(SETS[name], args.subsample) for name in sets},
                attempts=args.attempts,
                checkpoints=checkpoints,
                out=args.out,
                executor=executor,
                progress=not args.no_progress,
                rate_steps=args.rate_steps,
            )
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        print(
            f"\nforkctl bench: interrupted; every finished pair is kept in {args.out}/cells, "
            "and the same command picks them up",
            file=sys.stderr,
        )
        return 130
    wall = time.perf_counter() - start
    print()
    print(bench.table())
    print()
    print(bench.details())
    report = write_report(bench, args.out, command=command, wall_seconds=wall)
    results = Path(args.out) / "results.json"
    print(f"\nbench finished in {wall / 60:.1f} min; wrote {report}, {results}")
    return 1 if bench.failures else 0


def _subsample(situations, count: int | None):
    """``count`` situations spread evenly over ``situations`` (all of them for ``None``)."""
    if not count or count >= len(situations):
        return situations
    step = len(situations) / count
    return tuple(situations[int(i * step)] for i in range(count))


def _names(value: str | None) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()] if value else []


def _zoo(args: argparse.Namespace) -> int:
    from forkctl.zoo import SHIPPED, shipped

    if args.zoo_command == "rebuild":
        return _zoo_rebuild(args)
    if args.zoo_command == "show":
        entry = SHIPPED.get(args.policy)
        if entry is None:
            print(
                f"forkctl zoo: no shipped policy {args.policy!r}; shipped: {', '.join(SHIPPED)}",
                file=sys.stderr,
            )
            return 2

        print(f"{entry.policy}: {entry.path}{'' if entry.path.is_file() else ' (missing)'}")
        print(entry.summary)
        print(json.dumps(entry.provenance(), indent=1))
        return 0
    for entry in SHIPPED.values():
        found = shipped(entry.policy)
        size = f"{found.path.stat().st_size / 1e6:.2f} MB" if found else "missing"
        print(f"{entry.policy:10s} {entry.file:15s} {size:>10s}  {entry.summary}")
    return 0


def _zoo_rebuild(args: argparse.Namespace) -> int:
    import shlex
    import shutil
    import subprocess
    import time

    from forkctl.zoo import (
        OUTPUTS,
        PRODUCED_BY,
        REBUILD,
        ZOO_DIR,
        dataset_checksum,
        sha256,
        step_argv,
    )

    work = Path(args.work)
    out = Path(args.out) if args.out else ZOO_DIR
    work.mkdir(parents=True, exist_ok=True)
    log_path = work / "rebuild.json"
    log = json.loads(log_path.read_text()) if log_path.is_file() else {}
    unknown = sorted(set(args.only or ()) - {s.name for s in REBUILD})
    if unknown:
        raise UserError(
            f"no rebuild step {', '.join(map(repr, unknown))}; the steps are "
            + ", ".join(repr(s.name) for s in REBUILD)
        )
    steps = [s for s in REBUILD if not args.only or s.name in args.only]
    for step in steps:
        argv = step_argv(step, work, small=args.small)
        line = "forkctl " + shlex.join(argv)
        done = log.get(step.name)
        if args.resume and done and done.get("argv") == argv and done.get("rc") == 0:
            print(
                f"zoo rebuild: {step.name}: done in an earlier run ({done['seconds'] / 60:.1f} min)"
            )
            continue
        print(f"zoo rebuild: {step.name}: {line}", flush=True)
        start = time.perf_counter()
        quiet = args.no_progress and argv[0] in ("demos", "train", "dagger", "learn-online")
        rerun = argv[0] in ("train", "export-onnx", "learn-online")  # the work folder's own
        if argv[0] == "dagger":  # its rounds' datasets would grow on a rerun: start afresh
            shutil.rmtree(argv[argv.index("--out") + 1], ignore_errors=True)
        rc = main([*argv, *(["--no-progress"] if quiet else []), *(["--force"] if rerun else [])])
        entry = {"argv": argv, "command": line, "rc": rc, "seconds": time.perf_counter() - start}
        if rc == 0 and step.dataset:  # what the later steps learn from, as it was recorded
            entry["dataset_sha256"] = dataset_checksum(step.dataset.replace("{work}", str(work)))
        # Re-read before writing: rebuilds of other steps may share the folder.
        log = json.loads(log_path.read_text()) if log_path.is_file() else {}
        log[step.name] = entry
        partial_log = log_path.with_name("rebuild.json.partial")
        partial_log.write_text(json.dumps(log, indent=1))
        partial_log.replace(log_path)
        if rc != 0:
            print(f"forkctl zoo rebuild: {step.name} failed (exit {rc}): {line}", file=sys.stderr)
            return rc
    try:
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown (not a git checkout)"
    datasets = {step.name: Path(step.dataset).name for step in REBUILD if step.dataset}
    out.mkdir(parents=True, exist_ok=True)
    written = 0
    for name, source in OUTPUTS.items():
        source = Path(source.replace("{work}", str(work)))
        needed = PRODUCED_BY[name]
        if not source.is_file() or any(log.get(n, {}).get("rc") != 0 for n in needed):
            continue
        partial_copy = out / f"{name}.partial"  # a reader never sees half a file
        shutil.copyfile(source, partial_copy)
        partial_copy.replace(out / name)
        provenance = {
            "file": name,
            "sha256": sha256(out / name),
            "commands": [log[n]["command"] for n in needed],
            "reproduce": f"forkctl zoo rebuild --only {' '.join(shlex.quote(n) for n in needed)}",
            "wall_time_min": round(sum(log[n]["seconds"] for n in needed) / 60, 1),
            "demonstrations_sha256": {
                datasets[n]: log[n].get("dataset_sha256") for n in needed if n in datasets
            },
            "commit": commit,
            "small": bool(args.small),
            "notes": [f"{n}: {log[n]['stopped']}" for n in needed if "stopped" in log[n]],
            "results_at_training_time": _training_results(source, log[needed[-1]]["argv"]),
        }
        (out / f"{name}.provenance.json").write_text(json.dumps(provenance, indent=1) + "\n")
        written += 1
        print(f"zoo rebuild: wrote {out / name} ({(out / name).stat().st_size / 1e6:.2f} MB)")
    total = sum(entry["seconds"] for entry in log.values())
    print(f"zoo rebuild: {written} files in {out}; {total / 60:.1f} min of steps in all")
    return 0


def _training_results(path: Path, argv: Sequence[str]) -> dict:
    """What a rebuilt file scored while it was made: the kept epoch's validation rollouts
    (CNN-LSTM checkpoints, made by the command ``argv``), the last round's runs (Hebbian
    linkages)."""
    if path.suffix == ".npz":
        stats = path.with_suffix(".json")
        return json.loads(stats.read_text()) if stats.is_file() else {}
    if path.suffix != ".pt":
        return {}
    from forkctl.learning.cnn_lstm import load_checkpoint

    _, payload = load_checkpoint(path)
    row = payload.get("row") or {}
    keys = ("epoch", "rollout_success", "rollout_clean_success", "val_loss", "train_loss")
    rollouts = argparse.ArgumentParser(add_help=False)  # the step's own rollout options
    _add_rollouts(rollouts, every=1)
    chosen = rollouts.parse_known_args(argv)[0]
    return {k: row[k] for k in keys if k in row} | {
        "rollouts": f"DOMAIN.stratified({chosen.rollouts}, seed={chosen.rollout_seed}), "
        "attempt seeds 10000…" + (", mirror-averaged" if chosen.mirror_average else "")
    }


def build_parser() -> argparse.ArgumentParser:
    from forkctl.bench.registry import POLICIES
    from forkctl.learning.cnn_lstm.recipes import DEFAULT_RECIPE, RECIPES
    from forkctl.learning.hebbian.policy import FEATURES

    parser = _Parser(prog="forkctl", description="Forklift pallet pick-up: simulate, evaluate.")
    parser.add_argument(
        "--debug", action="store_true", help="show tracebacks of user errors and interrupts"
    )
    commands = parser.add_subparsers(dest="command", required=True)
    evaluate = commands.add_parser(
        "eval",
        help="run a policy on a grid of situations (the paper's protocol)",
        description="Run every situation of a grid ATTEMPTS times (attempt k uses seed k), print "
        "the result in the paper's appendix layout, the paper's figures beside ours.",
    )
    evaluate.add_argument(
        "--policy",
        default="stop",
        metavar="NAME",
        help=f"registered ({', '.join(POLICIES)}) or module:factory",
    )
    _add_grid(evaluate, "known", sample_seed=0)
    evaluate.add_argument("--attempts", type=COUNT, default=5)
    evaluate.add_argument("--json", metavar="FILE", help="write every run and the aggregates here")
    evaluate.add_argument(
        "--figure",
        metavar="PNG",
        help="save the paths (paper's figure 3) and, beside, the command histograms "
        "(figures 4 and 5)",
    )
    _add_vehicle(evaluate)
    _add_workers(evaluate)
    evaluate.add_argument("--no-noise", action="store_true", help="no start perturbation, no noise")
    evaluate.add_argument(
        "--no-render", action="store_true", help="skip camera images (blind policies)"
    )
    evaluate.add_argument(
        "--checkpoint", type=_existing, metavar="FILE", help="a learned policy's saved state"
    )
    evaluate.add_argument("--no-progress", action="store_true")
    evaluate.set_defaults(run=_eval)

    demos = commands.add_parser(
        "demos",
        help="record the MPC expert's demonstrations as ROS 2 bags",
        description="The MPC expert drives every situation of a grid RUNS times (seed k, style k); "
        "each run is recorded as a ROS 2 bag into the dataset folder OUT (created or extended).",
    )
    _add_grid(demos, "known", sample_seed=1)
    demos.add_argument("--runs-per-situation", type=COUNT, default=5)
    demos.add_argument(
        "--nominal-style",
        action="store_true",
        help="the expert drives its nominal style every run (default: a style drawn per run)",
    )
    _add_state_feedback(demos)
    demos.add_argument(
        "--command-noise",
        type=_number(float, 0.0, 1.0),
        default=0.0,
        help="DART: execute the expert's command plus correlated noise of this std (labels stay)",
    )
    demos.add_argument("--out", required=True, metavar="DIR")
    demos.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    demos.add_argument(
        "--resolution", type=_number(int, 16, 4096), default=160, help="camera image side, pixels"
    )
    demos.add_argument(
        "--image-format",
        choices=["raw", "png", "jpeg"],
        default="raw",
        help="raw sensor_msgs/Image (default) or sensor_msgs/CompressedImage",
    )
    _add_vehicle(demos)
    _add_workers(demos)
    demos.add_argument("--save-failures", action="store_true", help="keep unsuccessful runs too")
    demos.add_argument("--no-progress", action="store_true")
    demos.set_defaults(run=_demos)

    cache = commands.add_parser(
        "cache",
        help="build (or check) the parse-once training cache of a dataset",
        description="Read every bag of DATASET once, decode, crop and resize the images and store "
        "images, twists and commands memory-mapped in DATASET/.cache/<key>; the key hashes the "
        "bags' contents and the settings, so a changed bag or setting rebuilds.",
    )
    cache.add_argument("dataset", type=_existing, metavar="DATASET")
    cache.add_argument(
        "--size", type=_number(int, 8, 4096), default=160, help="image side after resizing"
    )
    cache.add_argument(
        "--crop",
        type=_crop,
        help="'square' (centred) or TOP,LEFT,HEIGHT,WIDTH fractions of the source",
    )
    cache.add_argument("--strict", action="store_true", help="fail on an unreadable run")
    cache.add_argument("--rebuild", action="store_true")
    cache.add_argument("--verify", action="store_true", help="rehash every bag")
    _add_workers(cache)
    cache.add_argument("--no-progress", action="store_true")
    cache.set_defaults(run=_cache)

    importer = commands.add_parser(
        "import-bag",
        help="import ROS 2 bags recorded elsewhere (MCAP or sqlite3) into a dataset",
        description="Resample the mapped topics of each bag onto the command rate and write one "
        "run per bag into the dataset OUT. Topics come from --mapping (TOML/JSON) or the options.",
    )
    importer.add_argument("bags", nargs="+", type=_existing, metavar="BAG")
    importer.add_argument("--out", required=True, metavar="DIR")
    importer.add_argument(
        "--mapping", type=_existing, metavar="FILE", help="TOML or JSON topic mapping"
    )
    importer.add_argument("--image", help="sensor_msgs Image or CompressedImage topic")
    importer.add_argument("--twist", help="TwistStamped, Twist or Odometry topic")
    importer.add_argument("--pose", help="PoseStamped, PoseWithCovarianceStamped or Odometry")
    importer.add_argument("--odometry", help="one nav_msgs/Odometry topic for twist and pose")
    importer.add_argument(
        "--command", dest="command_topic", help="TwistStamped/Twist (normalized) or Joy topic"
    )
    importer.add_argument(
        "--command-from-twist",
        action="store_true",
        help="no command topic: derive it from the twist (inverse kinematics)",
    )
    importer.add_argument(
        "--rate", type=_number(float, 0.0, 1000.0, above=True), help="command rate, Hz (default 10)"
    )
    importer.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    importer.add_argument("--image-format", choices=["raw", "png", "jpeg"], default="raw")
    importer.set_defaults(run=_import_bag)

    exporter = commands.add_parser(
        "export",
        help="write a dataset as a LeRobotDataset v3.0 folder or a robomimic HDF5 file",
        description="Export every run of DATASET (recorded or imported) for another "
        "framework: --format lerobot (parquet + an H.264 video of the top view) or "
        "robomimic (one HDF5 file with train/valid masks).",
    )
    exporter.add_argument("dataset", type=_existing, metavar="DATASET")
    exporter.add_argument("--format", choices=["lerobot", "robomimic"], required=True)
    exporter.add_argument("--out", required=True, metavar="DIR")
    exporter.add_argument(
        "--video",
        choices=["h264", "lossless"],
        default="h264",
        help="lerobot: H.264 yuv420p CRF 18 (default) or bit-exact libx264rgb",
    )
    exporter.add_argument("--task", default=None, help="lerobot: the task description")
    exporter.add_argument("--force", action="store_true", help="replace a non-empty --out")
    exporter.add_argument("--no-progress", action="store_true")
    exporter.set_defaults(run=_export)

    teleop = commands.add_parser(
        "teleop",
        help="drive the truck yourself (gamepad or keyboard) and record runs",
        description="A pygame window shows the top view. Gamepad: left stick drives; A record, "
        "B discard, X save, Y next situation. Keyboard: arrows/WASD (Shift: full speed), R record, "
        "Enter save, Backspace discard, N next, Esc quit.",
    )
    teleop.add_argument("--grid", choices=sorted(GRIDS), default="known")
    teleop.add_argument("--out", metavar="DIR", help="dataset to record into (none: just drive)")
    teleop.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    teleop.add_argument("--resolution", type=_number(int, 16, 4096), default=160)
    teleop.add_argument(
        "--scale", type=_number(int, 1, 16), default=4, help="window pixels per image pixel"
    )
    _add_vehicle(teleop)
    teleop.set_defaults(run=_teleop)

    trainer = commands.add_parser(
        "train",
        help="train the CNN-LSTM by behaviour cloning on cached datasets",
        description="Train the CNN-LSTM (MSE on normalized speed and steer) on the caches of "
        "DATASET folders (built on first use). best.pt is chosen by closed-loop rollout success "
        "on --rollouts situations spread over the training placements' box; last.pt resumes; "
        "log.csv has the curve.",
    )
    trainer.add_argument("datasets", nargs="+", type=_existing, metavar="DATASET")
    trainer.add_argument(
        "--recipe",
        choices=list(RECIPES),
        default=DEFAULT_RECIPE,
        help=f"default {DEFAULT_RECIPE} (needs the recorded ground truth: forkctl demos; "
        "'bc' trains on any dataset, imported bags included)",
    )
    trainer.add_argument("--epochs", type=COUNT, help="override the recipe's epochs")
    trainer.add_argument("--lr", type=POSITIVE, help="override the recipe's learning rate")
    trainer.add_argument("--out", required=True, metavar="DIR")
    trainer.add_argument("--seed", type=SEED, default=0)
    trainer.add_argument("--device", help="cpu or cuda (default: cuda when present)")
    trainer.add_argument(
        "--nproc",
        type=COUNT,
        default=1,
        help="train with N processes (torchrun, gloo on CPU, NCCL on CUDA); the global batch "
        "is the recipe's",
    )
    trainer.add_argument("--threads", type=COUNT, help="torch CPU threads (default: torch's)")
    trainer.add_argument(
        "--view-pool",
        type=SEED,
        default=0,
        metavar="N",
        help="render N pose views once and sample batches from them (0: fresh views every "
        "batch, default); for slow renderers, e.g. 30000 for --vehicle pybullet",
    )
    _add_vehicle(trainer)
    _add_rollouts(trainer, every=1)
    _add_workers(trainer, default="this process (for the validation rollouts)")
    trainer.add_argument(
        "--keep-rollout-checkpoints",
        action="store_true",
        help="also keep every rollout epoch's weights as epoch_NNN.pt (to study selection)",
    )
    trainer.add_argument("--resume", type=_existing, metavar="LAST.pt")
    trainer.add_argument(
        "--init", type=_existing, metavar="CHECKPOINT", help="start from these weights"
    )
    _add_keep_controller(trainer)
    _add_ema(trainer)
    trainer.add_argument(
        "--force", action="store_true", help="overwrite a training run already in --out"
    )
    trainer.add_argument("--no-progress", action="store_true")
    trainer.set_defaults(run=_train)

    dagger = commands.add_parser(
        "dagger",
        help="DAgger: the MPC expert labels the states the learner visits; retrain",
        description="Roll out the CNN-LSTM on the grid's situations (β-mixed with the MPC "
        "expert), record the expert's label of every visited state, aggregate with the "
        "demonstrations and retrain from the previous weights (a controller trained on a "
        "frozen estimator's readings starts afresh each round, unless --keep-controller); "
        "repeat for ROUNDS rounds.",
    )
    dagger.add_argument(
        "--checkpoint", type=_existing, required=True, help="the behaviour-cloned start"
    )
    dagger.add_argument("--demos", nargs="+", type=_existing, required=True, metavar="DATASET")
    dagger.add_argument("--out", required=True, metavar="DIR")
    _add_grid(dagger, "known", sample_seed=6)
    dagger.add_argument("--rounds", type=COUNT, default=3)
    dagger.add_argument("--beta", type=FRACTION, default=0.5, help="round 1's expert share")
    dagger.add_argument(
        "--beta-decay", type=FRACTION, default=0.0, help="β of round r: BETA · BETA_DECAY^(r−1)"
    )
    dagger.add_argument("--episodes-per-round", type=COUNT, default=114)
    dagger.add_argument("--max-steps-per-round", type=COUNT)
    dagger.add_argument("--epochs-per-round", type=COUNT, default=8)
    dagger.add_argument(
        "--lr",
        type=POSITIVE,
        default=3e-4,
        help="peak rate of each round's fine-tuning (cosine to 0; the recipe's 1e-3 is for "
        "training from scratch)",
    )
    dagger.add_argument("--seed", type=SEED, default=0)
    _add_state_feedback(dagger)
    _add_vehicle(dagger)
    _add_keep_controller(dagger)
    _add_ema(dagger)
    _add_rollouts(dagger, every=2)
    _add_workers(dagger, default="this process")
    dagger.add_argument("--no-progress", action="store_true")
    dagger.set_defaults(run=_dagger)

    export = commands.add_parser(
        "export-onnx",
        help="export one step of a CNN-LSTM checkpoint (LSTM state as inputs/outputs) to ONNX",
    )
    export.add_argument("checkpoint", type=_existing)
    export.add_argument("out", metavar="OUT.onnx")
    export.add_argument("--force", action="store_true", help="overwrite an existing OUT.onnx")
    export.set_defaults(run=_export_onnx)

    bench = commands.add_parser(
        "bench",
        help="every policy against every other on every vehicle, one table and a report",
        description="Runs each policy on each vehicle over the paper's three grids and a "
        "held-out sample of the whole domain, ATTEMPTS times each, and prints one comparison "
        "table; OUT gets report.md, results.json and figures. Learned policies load their "
        "shipped checkpoints unless --checkpoint says otherwise. Finished pairs are kept in "
        "OUT/cells: the same command after an interruption goes on where it stopped.",
    )
    bench.add_argument(
        "--policy",
        metavar="A,B,…",
        help="policies, comma-separated (default: every registered one)",
    )
    bench.add_argument(
        "--vehicle", metavar="A,B,…", help="vehicles, comma-separated (default kinematic)"
    )
    bench.add_argument(
        "--sets",
        metavar="A,B,…",
        help="known, unknown-position, unknown-both, held-out (default: all four)",
    )
    bench.add_argument("--attempts", type=COUNT, default=5)
    bench.add_argument(
        "--subsample",
        type=COUNT,
        metavar="N",
        help="only N situations of each set, spread evenly over it (a quick look)",
    )
    bench.add_argument(
        "--checkpoint",
        action="append",
        metavar="POLICY=FILE",
        help="a checkpoint for one policy instead of the shipped one (repeatable)",
    )
    bench.add_argument("--out", default="results/bench", metavar="DIR")
    bench.add_argument(
        "--rate-steps", type=COUNT, default=100, help="steps of the inference-rate measurement"
    )
    _add_workers(bench)
    bench.add_argument("--no-progress", action="store_true")
    bench.set_defaults(run=_bench)

    zoo = commands.add_parser(
        "zoo",
        help="the shipped pretrained policies: list, show provenance, rebuild from scratch",
        description="list: the shipped files; show POLICY: one file's provenance; rebuild: "
        "every shipped file from scratch on this machine (demonstrations, training, online "
        "learning, ONNX), written into the package (or --out).",
    )
    zoo_commands = zoo.add_subparsers(dest="zoo_command")
    zoo_commands.add_parser("list")
    show = zoo_commands.add_parser("show")
    show.add_argument("policy")
    rebuild = zoo_commands.add_parser("rebuild")
    rebuild.add_argument("--work", default="results/zoo", metavar="DIR", help="scratch folder")
    rebuild.add_argument("--out", metavar="DIR", help="where the files go (default: the package)")
    rebuild.add_argument("--small", action="store_true", help="a few situations and one epoch")
    rebuild.add_argument("--only", nargs="+", metavar="STEP", help="run only these steps")
    rebuild.add_argument(
        "--resume", action="store_true", help="skip steps that finished in an earlier run"
    )
    rebuild.add_argument("--no-progress", action="store_true")
    zoo.set_defaults(run=_zoo, zoo_command="list")

    online = commands.add_parser(
        "learn-online",
        help="teach a qhebb/solar policy online while the MPC expert drives",
        description="The MPC expert drives every situation of a grid ATTEMPTS times (seeds 0…); "
        "a Hebbian policy learns from each frame (image + twist → the expert's command) and is "
        "saved to OUT.",
    )
    online.add_argument("--variant", choices=["qhebb", "solar"], default="solar")
    online.add_argument(
        "--features",
        choices=list(FEATURES),
        default="gist",
        help="the paper's GIST, or the pallet's pose read off the image, coded jointly",
    )
    online.add_argument(
        "--pose-channels",
        type=_number(int, 2, 1000),
        nargs=3,
        metavar=("ALONG", "LATERAL", "HEADING"),
        help="pallet-pose: channels per pose value",
    )
    online.add_argument("--lateral-scale", type=POSITIVE, help="pallet-pose: asinh scale, m")
    online.add_argument(
        "--heading-scale", dest="heading_scale_deg", type=POSITIVE, help="pallet-pose: deg"
    )
    _add_state_feedback(online)
    _add_vehicle(online)
    _add_grid(online, "known", sample_seed=1)
    online.add_argument("--attempts", type=COUNT, default=5)
    online.add_argument(
        "--gamma",
        type=_number(float, 0.0, 1.0, above=True),
        default=None,
        help="qHebb learning rate γ (default 0.02; 1e-5 with --features pallet-pose)",
    )
    online.add_argument(
        "--q", type=POSITIVE, default=None, help="qHebb power q (default 2; 1 with pallet-pose)"
    )
    online.add_argument(
        "--beta",
        type=FRACTION,
        default=1.0,
        help="share of steps the expert drives (1: it demonstrates; below 1 the learner "
        "drives the rest and the expert labels the states it reaches)",
    )
    online.add_argument(
        "--init", type=_existing, metavar="FILE.npz", help="go on teaching this saved learner"
    )
    online.add_argument("--seed", type=SEED, default=0, help="seed of the β draws")
    online.add_argument(
        "--first-seed",
        type=SEED,
        default=0,
        help="run seeds FIRST_SEED … FIRST_SEED + ATTEMPTS − 1 (start perturbation, noise)",
    )
    online.add_argument("--out", required=True, metavar="FILE.npz")
    online.add_argument("--force", action="store_true", help="overwrite an existing --out")
    online.add_argument("--no-progress", action="store_true")
    online.set_defaults(run=_learn_online)

    aisle = commands.add_parser(
        "aisle",
        help="SOLAR's experiment in a warehouse: aisle following learnt online from a "
        "minute of demonstration, feedback, turn priors",
        description="One continuous drive per learner through the protocol's phases "
        "(demonstration by a pure-pursuit teacher, autonomous driving under a supervisor "
        "that takes over, feedback or self-feedback, or turn commands at crossings); writes "
        "OUT/LEARNER/{run.json,log.npz,fig7.png,paths.png} and OUT/report.md.",
    )
    aisle.add_argument(
        "--learner",
        default="solar",
        help="comma-separated learners: solar, qhebb, cnn-lstm (default solar)",
    )
    aisle.add_argument(
        "--experiment", choices=["feedback", "self-feedback", "turns"], default="feedback"
    )
    aisle.add_argument(
        "--phases",
        type=_phases,
        help="override the experiment's phases: NAME:SECONDS,… "
        "(e.g. demonstration:60,autonomous:120)",
    )
    aisle.add_argument(
        "--vehicle",
        default="kinematic",
        help="the truck: kinematic or pybullet (default kinematic)",
    )
    aisle.add_argument(
        "--teacher-speed",
        type=_number(float, 0.0, 1.0, above=True),
        default=0.35,
        help="the teacher's set speed, normalized (default 0.35: 0.56 m/s)",
    )
    aisle.add_argument("--seed", type=SEED, default=0)
    aisle.add_argument("--out", required=True, metavar="DIR")
    aisle.add_argument("--no-progress", action="store_true")
    aisle.set_defaults(run=_aisle)
    return parser


def _phases(text: str) -> tuple[tuple[str, float], ...]:
    """An argparse type: ``NAME:SECONDS,…`` phases of the aisle protocol."""
    from forkctl.bench.aisle import PHASES

    phases = []
    for part in text.split(","):
        name, _, seconds = part.partition(":")
        try:
            duration = float(seconds)
        except ValueError:
            duration = math.nan
        if name not in PHASES or not (math.isfinite(duration) and duration > 0):
            raise argparse.ArgumentTypeError(
                f"{part!r}: a phase is NAME:SECONDS with NAME one of {', '.join(PHASES)}"
            )
        phases.append((name, duration))
    return tuple(phases)


def _aisle(args: argparse.Namespace) -> int:
    from forkctl.bench.aisle import format_table, plot_paths, plot_run, run_aisle, turn_summary
    from forkctl.bench.registry import AISLE_LEARNERS
    from forkctl.sim.registry import VEHICLES

    learners = [name.strip() for name in args.learner.split(",") if name.strip()]
    for name in learners:
        if name not in AISLE_LEARNERS:
            raise UserError(
                f"unknown learner {name!r}; the aisle learners are {', '.join(AISLE_LEARNERS)}"
            )
    VEHICLES.resolve(args.vehicle)  # an unknown vehicle fails before the work
    out = Path(args.out)
    _writable(out / "report.md", what="report")
    sections = [
        f"# Aisle protocol: {args.experiment}",
        "",
        f"Command: `forkctl {' '.join(args.argv)}`",
        "",
    ]
    for name in learners:
        run = run_aisle(
            name,
            args.experiment,
            phases=args.phases,
            vehicle=args.vehicle,
            teacher_speed=args.teacher_speed,
            seed=args.seed,
            progress=not args.no_progress,
        )
        folder = run.save(out / name)
        plot_run(run, folder / "fig7.png")
        plot_paths(run, folder / "paths.png")
        table = format_table(run)
        print(f"{name} ({args.experiment}, {args.vehicle}); rack contacts: {run.departures}")
        print(table)
        sections += [f"## {name}", "", table, "", f"Rack contacts: {run.departures}", ""]
        turns = turn_summary(run)
        if turns is not None:
            line = (
                f"Crossings taken as commanded without an intervention: {turns['as_commanded']} "
                f"of {turns['crossings']} ({100 * turns['share']:.1f} %)"
            )
            if "control" in turns:
                line += (
                    f"; control (opposite prior off the crossings): "
                    f"{turns['control']['interventions']} interventions, max deviation "
                    f"{turns['control']['max_deviation']:.2f} m"
                )
            print(line)
            sections += [line, ""]
        sections += [f"![{name}]({name}/fig7.png)", "", f"![{name} paths]({name}/paths.png)", ""]
        (out / "report.md").write_text("\n".join(sections))
    print(f"report: {out / 'report.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run one command. User errors (``UserError``, a missing or unreadable file) are one
    line on stderr and status 2; Ctrl-C and SIGTERM stop the command (what was finished
    is kept, as each command documents) with status 130; tracebacks only for bugs, or
    for everything with ``--debug``."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit:  # --help, or a bad option (one line printed): a status
        return int(exit.code or 0)
    except KeyboardInterrupt:  # while starting up: nothing was done yet
        print("forkctl: interrupted while starting", file=sys.stderr)
        return 130
    from forkctl.rollout import interruptible

    prog = f"forkctl {args.command}"
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        with interruptible():  # SIGTERM like Ctrl-C; neither swallowed by a solver
            return args.run(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prog}: interrupted; finished work was kept", file=sys.stderr)
        return 130
    except (UserError, OSError) as error:
        if args.debug:
            raise
        print(f"{prog}: {_one_line(error)}", file=sys.stderr)
        return 2


def _one_line(error: BaseException) -> str:
    """A user error as one line: an ``OSError`` as 'what: file', others by message."""
    if isinstance(error, OSError) and not isinstance(error, UserError) and error.filename:
        return f"{error.strerror or error}: {error.filename}"
    return " ".join(str(error).split()) or type(error).__name__


if __name__ == "__main__":
    sys.exit(main())
