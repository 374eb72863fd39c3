"""The data commands: ``demos``, ``cache``, ``import-bag``, ``export`` and ``teleop``."""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

from forkctl.cli import options
from forkctl.cli.options import COUNT, RESOLUTION, existing, number
from forkctl.types import IMAGE_RESOLUTION, UserError


def _storage() -> argparse.ArgumentParser:
    """``--storage`` and ``--image-format`` of a dataset writer."""
    group = argparse.ArgumentParser(add_help=False)
    group.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    group.add_argument(
        "--image-format",
        choices=["raw", "png", "jpeg"],
        default="png",
        help="png (default): sensor_msgs/CompressedImage, lossless, about 1/40 of raw; raw: "
        "sensor_msgs/Image rgb8; jpeg: lossy",
    )
    return group


def add_demos(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="The MPC expert drives every situation of a grid RUNS times (seed k, style "
        "k); each run is recorded as a ROS 2 bag into the dataset folder OUT (created or "
        "extended).",
        parents=[
            options.grid("known", sample_seed=1),
            options.state_feedback(),
            options.out(what="the dataset (created or extended)"),
            _storage(),
            options.vehicle(),
            options.workers(),
            options.progress(),
        ],
    )
    parser.add_argument("--runs-per-situation", type=COUNT, default=5)
    parser.add_argument(
        "--nominal-style",
        action="store_true",
        help="the expert drives its nominal style every run (default: a style drawn per run)",
    )
    parser.add_argument(
        "--command-noise",
        type=number(float, 0.0, 1.0),
        default=0.0,
        help="DART: execute the expert's command plus correlated noise of this std (labels stay)",
    )
    parser.add_argument(
        "--resolution", type=RESOLUTION, default=IMAGE_RESOLUTION, help="camera image side, px"
    )
    parser.add_argument("--save-failures", action="store_true", help="keep unsuccessful runs too")
    parser.set_defaults(run=run_demos)


def run_demos(args: argparse.Namespace) -> None:
    from forkctl.data.demos import record_demonstrations
    from forkctl.data.recorder import DatasetRecorder
    from forkctl.planning.expert import MPCExpert

    expert = options.expert_options(args)
    vehicle = options.vehicle_factory(args, resolution=args.resolution)
    episodes = [(s, k) for s in options.situations(args) for k in range(args.runs_per_situation)]
    dataset = DatasetRecorder(root=args.out, storage=args.storage, image_format=args.image_format)
    listed = len(dataset.runs)
    with (
        options.executor(args.workers, args.executor) as pool,
        options.on_interrupt(
            lambda: f"kept the {len(dataset.runs) - listed} runs finished in {dataset.root}"
        ),
    ):
        counts = record_demonstrations(
            partial(MPCExpert, style_seed=None if args.nominal_style else 0, **expert),
            vehicle,
            episodes,
            dataset,
            "mpc",
            executor=pool,
            save_failures=args.save_failures,
            progress=not args.no_progress,
            command_noise=args.command_noise,
        )
    print(
        f"saved {counts['saved']} runs ({counts['dropped']} unsuccessful dropped) to "
        f"{dataset.root}; the dataset holds {_size(dataset.root)} ({args.image_format} images)"
    )


def _size(root: Path) -> str:
    """The bytes of the files under ``root``, in MB or GB."""
    total = sum(p.stat().st_size for p in Path(root).rglob("*") if p.is_file())
    if total >= 1e9:
        return f"{total / 1e9:.2f} GB"
    return f"{total / 1e6:.1f} MB" if total >= 1e6 else f"{total / 1e3:.0f} kB"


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


def add_cache(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="Read every bag of DATASET once, decode, crop and resize the images and "
        "store images, twists and commands memory-mapped in DATASET/.cache/<key>; the key "
        "hashes the bags' contents and the settings, so a changed bag or setting rebuilds.",
        parents=[options.workers(), options.progress()],
    )
    parser.add_argument("dataset", type=existing, metavar="DATASET")
    parser.add_argument(
        "--size",
        type=number(int, 8, 4096),
        default=IMAGE_RESOLUTION,
        help="image side after resizing",
    )
    parser.add_argument(
        "--crop",
        type=_crop,
        help="'square' (centred) or TOP,LEFT,HEIGHT,WIDTH fractions of the source",
    )
    parser.add_argument("--strict", action="store_true", help="fail on an unreadable run")
    parser.add_argument("--rebuild", action="store_true")
    parser.add_argument("--verify", action="store_true", help="rehash every bag")
    parser.set_defaults(run=run_cache)


def run_cache(args: argparse.Namespace) -> None:
    from forkctl.data.cache import Preprocess, open_cache

    preprocess = Preprocess(size=(args.size, args.size), crop=args.crop)
    with options.executor(args.workers, args.executor) as pool:
        cache = open_cache(
            args.dataset,
            preprocess,
            strict=args.strict,
            rebuild=args.rebuild,
            verify=args.verify,
            executor=pool,
            progress=not args.no_progress,
        )
    print(cache.describe())
    seconds = cache.index.get("build_seconds")
    if seconds:
        print(f"  built in {seconds:.1f} s ({len(cache) / seconds:,.0f} frames/s)")


def add_import_bag(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="Resample the mapped topics of each bag onto the command rate and write "
        "one run per bag into the dataset OUT. Topics come from --mapping (TOML/JSON) or the "
        "options.",
        parents=[options.out(what="the dataset (created or extended)"), _storage()],
    )
    parser.add_argument("bags", nargs="+", type=existing, metavar="BAG")
    parser.add_argument(
        "--mapping", type=existing, metavar="FILE", help="TOML or JSON topic mapping"
    )
    parser.add_argument("--image", help="sensor_msgs Image or CompressedImage topic")
    parser.add_argument("--twist", help="TwistStamped, Twist or Odometry topic")
    parser.add_argument("--pose", help="PoseStamped, PoseWithCovarianceStamped or Odometry")
    parser.add_argument("--odometry", help="one nav_msgs/Odometry topic for twist and pose")
    parser.add_argument(
        "--command", dest="command_topic", help="TwistStamped/Twist (normalized) or Joy topic"
    )
    parser.add_argument(
        "--command-from-twist",
        action="store_true",
        help="no command topic: derive it from the twist (inverse kinematics)",
    )
    parser.add_argument(
        "--rate",
        type=number(float, 1.0, 1000.0),
        help="command rate, 1-1000 Hz (default: the protocol's 10)",
    )
    parser.set_defaults(run=run_import_bag)


def run_import_bag(args: argparse.Namespace) -> None:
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
    with options.on_interrupt(lambda: f"kept the {len(dataset.runs) - listed} bags imported"):
        for path in args.bags:
            print(import_bag(path, dataset, mapping).summary())
    print(f"dataset {dataset.root}: {len(dataset.runs)} runs, {_size(dataset.root)}")


def add_export(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="Export every run of DATASET (recorded or imported) for another "
        "framework: --format lerobot (parquet + an H.264 video of the top view) or "
        "robomimic (one HDF5 file with train/valid masks).",
        parents=[
            options.out(what="the exported dataset"),
            options.force("a non-empty --out"),
            options.progress(),
        ],
    )
    parser.add_argument("dataset", type=existing, metavar="DATASET")
    parser.add_argument("--format", choices=["lerobot", "robomimic"], required=True)
    parser.add_argument(
        "--video",
        choices=["h264", "lossless"],
        default="h264",
        help="lerobot: H.264 yuv420p CRF 18 (default) or bit-exact libx264rgb",
    )
    parser.add_argument("--task", default=None, help="lerobot: the task description")
    parser.set_defaults(run=run_export)


def run_export(args: argparse.Namespace) -> None:
    for module in ("av", "h5py", "pyarrow"):
        options.needs(module)
    from forkctl.data.export import export_lerobot, export_robomimic
    from forkctl.files import holding, refuse_overlap

    refuse_overlap(args.out, [("dataset", args.dataset)], "export")  # before any lock file
    with holding(args.out, "export", folder=True):
        _export(args, export_lerobot, export_robomimic)


def _export(args: argparse.Namespace, export_lerobot, export_robomimic) -> None:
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


def add_teleop(commands, name: str, help: str) -> None:
    from forkctl.world.situations import GRIDS

    parser = commands.add_parser(
        name,
        help=help,
        description="A pygame window shows the top view. Gamepad: left stick drives; A record, "
        "B discard, X save, Y next situation. Keyboard: arrows/WASD (Shift: full speed), R "
        "record, Enter save, Backspace discard, N next, Esc quit.",
        parents=[options.vehicle()],
    )
    parser.add_argument("--grid", choices=sorted(GRIDS), default="known")
    parser.add_argument("--out", metavar="DIR", help="dataset to record into (none: just drive)")
    parser.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    parser.add_argument("--resolution", type=RESOLUTION, default=IMAGE_RESOLUTION)
    parser.add_argument(
        "--scale", type=number(int, 1, 16), default=4, help="window pixels per image pixel"
    )
    parser.set_defaults(run=run_teleop)


def run_teleop(args: argparse.Namespace) -> None:
    options.needs("pygame")
    from forkctl.data.recorder import DatasetRecorder
    from forkctl.data.teleop import TeleopSession
    from forkctl.world.situations import GRIDS

    factory = options.vehicle_factory(args, resolution=args.resolution)
    dataset = DatasetRecorder(root=args.out, storage=args.storage) if args.out else None
    session = TeleopSession(factory(), GRIDS[args.grid], dataset, scale=args.scale)
    state = session.run()
    print(f"saved {state.saved} runs, discarded {state.discarded}")


PARSERS = {
    "demos": add_demos,
    "cache": add_cache,
    "import-bag": add_import_bag,
    "export": add_export,
    "teleop": add_teleop,
}
