"""The ``forkctl`` command: one module per group of commands, each parser beside its handler.

forkctl eval --policy stop --grid known --attempts 5 --json results/stop.json

Every handler parses its options, calls one library entry point and prints what it
returns; a user error (a missing file, an impossible option, an unknown name) is raised
as ``UserError`` and printed here as one line with status 2. Only the command that runs
is imported: ``forkctl --help`` and the commands that drive no network load no network
library.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from forkctl.signals import (
    interrupt_status,
    interruptible,
    raise_if_interrupted,
    stop_on_signals,
)

# The standard library and forkctl.signals only, until main() has installed the handler:
# numpy and everything after it are imported inside main, where an interrupt is one line.

COMMANDS: dict[str, tuple[str, str]] = {
    "eval": ("evaluation", "run a policy on a grid of situations (the paper's protocol)"),
    "bench": (
        "evaluation",
        "every policy against every other on every vehicle, one table and a report",
    ),
    "demos": ("data", "record the MPC expert's demonstrations as ROS 2 bags"),
    "cache": ("data", "build (or check) the parse-once training cache of a dataset"),
    "import-bag": ("data", "import ROS 2 bags recorded elsewhere (MCAP or sqlite3) into a dataset"),
    "export": ("data", "write a dataset as a LeRobotDataset v3.0 folder or a robomimic HDF5 file"),
    "teleop": ("data", "drive the truck yourself (gamepad or keyboard) and record runs"),
    "train": ("training", "train the CNN-LSTM by behaviour cloning on cached datasets"),
    "dagger": ("training", "DAgger: the MPC expert labels the states the learner visits; retrain"),
    "export-onnx": (
        "training",
        "export one step of a CNN-LSTM checkpoint (LSTM state as inputs/outputs) to ONNX",
    ),
    "learn-online": ("training", "teach a qhebb/solar policy online while the MPC expert drives"),
    "rl": ("rl", "reinforcement learning: train PPO on the vector environment (forkctl rl train)"),
    "zoo": ("zoo", "the shipped pretrained policies: list, show provenance, rebuild from scratch"),
    "aisle": (
        "experiments",
        "SOLAR's experiment in a warehouse: aisle following learnt online from a minute "
        "of demonstration, feedback, turn priors",
    ),
}
"""Command name → (its module in ``forkctl.cli``, its one-line help)."""


class Parser(argparse.ArgumentParser):
    """argparse with the user-error convention: a bad option is one line, status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command (or, with ``only``, of that command alone, none for an
    empty string: the others are listed with their help but not built, so their modules
    are not imported)."""
    parser = Parser(prog="forkctl", description="Forklift pallet pick-up: simulate, evaluate.")
    parser.add_argument(
        "--debug", action="store_true", help="show tracebacks of user errors and interrupts"
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help) in COMMANDS.items():
        if only is None or name == only:
            importlib.import_module(f"forkctl.cli.{module}").PARSERS[name](commands, name, help)
        else:
            commands.add_parser(name, help=help)
    return parser


def _chosen(argv: list[str]) -> str | None:
    """The command ``argv`` names (its first word that is one), if any."""
    return next((word for word in argv if word in COMMANDS), None)


def main(argv: list[str] | None = None) -> int:
    """Run one command. User errors (``UserError``, a missing or unreadable file) are one
    line on stderr and status 2; Ctrl-C and SIGTERM stop the command (what was finished
    is kept, as each command documents) with status 130 (SIGINT) or 143 (SIGTERM);
    tracebacks only for bugs, or for everything with ``--debug``."""
    stop_on_signals()  # first: a stop while the libraries import is never lost
    words = list(sys.argv[1:] if argv is None else argv)
    try:
        from forkctl.files import one_line
        from forkctl.types import UserError
    except KeyboardInterrupt:
        print("forkctl: interrupted while starting; nothing was done", file=sys.stderr)
        return interrupt_status()
    try:
        args = build_parser(only=_chosen(words) or "").parse_args(words)
        raise_if_interrupted()  # one that a library's import swallowed
    except SystemExit as exit:  # --help, or a bad option (one line printed): a status
        return int(exit.code or 0)
    except KeyboardInterrupt:  # while starting up: nothing was done yet
        print("forkctl: interrupted while starting; nothing was done", file=sys.stderr)
        return interrupt_status()
    except UserError as error:  # an option's own check that needs the library
        print(f"forkctl: {one_line(error)}", file=sys.stderr)
        return 2
    prog = f"forkctl {args.command}"
    args.argv = words
    try:
        with interruptible():  # SIGTERM like Ctrl-C; neither swallowed by a solver
            status = int(args.run(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return interrupt_status()
    except (UserError, OSError) as error:
        if args.debug:
            raise
        print(f"{prog}: {one_line(error)}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:  # an optional package this command needs
        from forkctl.cli.options import missing_package

        missing = missing_package(error)
        if missing is None or args.debug:
            raise
        print(f"{prog}: {missing}", file=sys.stderr)
        return 2
    return interrupt_status() if status == 130 else status  # a command's own 130: the signal


def entry() -> None:
    """The ``forkctl`` program: ``main`` and its status. After an interrupt the process
    ends at once with that status (130 or 143): every command has kept what it keeps by
    then, and Python's own shutdown would report any interrupt that a C extension's
    embedded code saw as an uncaught Ctrl-C (status -2) instead."""
    import os

    status = main()
    if status in (130, 143):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


__all__ = ["COMMANDS", "Parser", "build_parser", "entry", "main"]
