"""``forkctl zoo``: the shipped pretrained policies: list, show provenance, rebuild."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from forkctl.cli import options
from forkctl.types import UserError


def add_zoo(commands, name: str, help: str) -> None:
    parser = commands.add_parser(
        name,
        help=help,
        description="list: the shipped files; show POLICY: one file's provenance; rebuild: "
        "every shipped file from scratch on this machine (demonstrations, training, online "
        "learning, ONNX), written into the package (or --out).",
    )
    actions = parser.add_subparsers(dest="zoo_command")
    actions.add_parser("list", help="the shipped files")
    show = actions.add_parser("show", help="one shipped file's provenance")
    show.add_argument("policy")
    rebuild = actions.add_parser("rebuild", parents=[options.progress()], help="rebuild every file")
    rebuild.add_argument("--work", default="results/zoo", metavar="DIR", help="scratch folder")
    rebuild.add_argument(
        "--out", metavar="DIR", help="where the rebuilt files go (default: WORK/zoo)"
    )
    rebuild.add_argument(
        "--install",
        action="store_true",
        help="put the rebuilt files into the installed package's zoo instead (the shipped "
        "files that eval and bench load)",
    )
    rebuild.add_argument(
        "--force", action="store_true", help="with --install: replace the shipped files"
    )
    rebuild.add_argument("--small", action="store_true", help="a few situations and one epoch")
    rebuild.add_argument("--only", nargs="+", metavar="STEP", help="run only these steps")
    rebuild.add_argument(
        "--resume", action="store_true", help="skip steps that finished in an earlier run"
    )
    parser.set_defaults(run=run_zoo, zoo_command="list")


def run_zoo(args: argparse.Namespace) -> int:
    from forkctl.zoo import SHIPPED, shipped

    if args.zoo_command == "rebuild":
        return run_rebuild(args)
    if args.zoo_command == "show":
        entry = SHIPPED.get(args.policy)
        if entry is None:
            raise UserError(f"no shipped policy {args.policy!r}; shipped: {', '.join(SHIPPED)}")
        print(f"{entry.policy}: {entry.file}{'' if entry.path.is_file() else ' (missing)'}")
        print(entry.summary)
        if entry.export is not None:
            print(f"where torch is not installed it drives its ONNX export, {entry.export}")
        print(json.dumps(entry.provenance(), indent=1))
        return 0
    for entry in SHIPPED.values():
        found = shipped(entry.policy)
        size = f"{found.path.stat().st_size / 1e6:.2f} MB" if found else "missing"
        print(f"{entry.policy:10s} {entry.file:15s} {size:>10s}  {entry.summary}")
    return 0


def run_rebuild(args: argparse.Namespace) -> int:
    import sys

    from forkctl.cli import main
    from forkctl.zoo.rebuild import RebuildError, rebuild

    try:
        rebuild(
            main,
            args.work,
            args.out,
            small=args.small,
            only=args.only,
            resume=args.resume,
            progress=not args.no_progress,
            results=training_results,
            say=lambda line: print(line, flush=True),
            install=args.install,
            force=args.force,
        )
    except ValueError as error:
        raise UserError(str(error)) from None
    except RebuildError as error:
        print(f"forkctl zoo rebuild: {error}", file=sys.stderr)
        return error.status
    return 0


def training_results(path: Path, argv: list[str]) -> dict:
    """What a rebuilt file scored while it was made: the kept epoch's validation rollouts
    (CNN-LSTM checkpoints, made by the command ``argv``), the last round's runs (Hebbian
    learners)."""
    summary = path.parent / "summary.json"
    if path.name == "best.npz" and summary.is_file():  # a PPO run: its best validation
        best = json.loads(summary.read_text())["best"] or {}
        return best | {"rollouts": "DOMAIN.stratified(64, seed=7), attempt seeds 10000…"}
    if path.suffix == ".npz":
        stats = path.with_suffix(".json")
        return json.loads(stats.read_text()) if stats.is_file() else {}
    if path.suffix != ".pt":
        return {}
    from forkctl.learning.cnn_lstm import load_checkpoint

    _, payload = load_checkpoint(path)
    row = payload.get("row") or {}
    keys = ("epoch", "rollout_success", "rollout_clean_success", "val_loss", "train_loss")
    chosen = options.rollouts(every=1).parse_known_args(argv)[0]  # the step's own options
    return {k: row[k] for k in keys if k in row} | {
        "rollouts": f"DOMAIN.stratified({chosen.rollouts}, seed={chosen.rollout_seed}), "
        "attempt seeds 10000…" + (", mirror-averaged" if chosen.mirror_average else "")
    }


PARSERS = {"zoo": add_zoo}
