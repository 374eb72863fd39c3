"""What the commands share: argument types, option groups (parent parsers) and helpers.

An option group is a parent parser: a command lists the groups it takes, and an option
means the same in every command that takes it (``--vehicle``, ``--checkpoint``,
``--out``, ``--workers``, ``--no-progress``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from pathlib import Path

from forkctl.types import UserError


def number(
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
    parse.range = (kind, low, high, above, below)  # what the tests draw bad numbers from
    return parse


COUNT = number(int, 1)
"""An option that counts something: an integer ≥ 1."""
SEED = number(int, 0)
"""A seed or an index: an integer ≥ 0."""
POSITIVE = number(float, 0.0, above=True)
"""A finite float > 0."""
LEARNING_RATE = number(float, 0.0, 1.0, above=True)
"""An optimizer's learning rate: in (0, 1] (a larger one only diverges)."""
FRACTION = number(float, 0.0, 1.0)
"""A finite float in [0, 1]."""
DECAY = number(float, 0.0, 1.0, below=True)
"""A per-step decay: a finite float in [0, 1) (at 1 nothing would ever move)."""
RESOLUTION = number(int, 16, 4096)
"""A camera image side, px."""


def existing(text: str) -> str:
    """An argparse type: a path that exists."""
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"no such file or folder: {text}")
    return text


def names(value: str | None) -> list[str]:
    """``A,B,…`` as a list of names (empty for ``None``)."""
    return [v.strip() for v in value.split(",") if v.strip()] if value else []


# -- option groups -------------------------------------------------------------------------
def _group() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(add_help=False)


def progress() -> argparse.ArgumentParser:
    """``--no-progress``."""
    group = _group()
    group.add_argument("--no-progress", action="store_true", help="no progress bars")
    return group


def force(what: str) -> argparse.ArgumentParser:
    """``--force``: overwrite ``what``."""
    group = _group()
    group.add_argument("--force", action="store_true", help=f"overwrite {what}")
    return group


def out(
    metavar: str = "DIR", default: str | None = None, what: str = ""
) -> argparse.ArgumentParser:
    """``--out``: where the command writes (required unless it has a ``default``)."""
    group = _group()
    help = f"where to write {what}".rstrip() + (f" (default {default})" if default else "")
    group.add_argument(
        "--out", required=default is None, default=default, metavar=metavar, help=help
    )
    return group


def vehicle(many: bool = False) -> argparse.ArgumentParser:
    """``--vehicle``: a registered vehicle or ``module:factory`` (several, comma-separated,
    with ``many``)."""
    from forkctl.sim.registry import VEHICLES

    group = _group()
    what = "vehicles, comma-separated: each" if many else "the truck:"
    group.add_argument(
        "--vehicle",
        default="kinematic",
        metavar="A,B,…" if many else "NAME",
        help=f"{what} registered ({', '.join(VEHICLES)}) or module:factory; default kinematic",
    )
    return group


def checkpoint(many: bool = False) -> argparse.ArgumentParser:
    """``--checkpoint [POLICY=]FILE``: a learned policy's saved state instead of the shipped
    one (repeatable with ``many``; a bare FILE then needs one policy)."""
    group = _group()
    group.add_argument(
        "--checkpoint",
        action="append" if many else "store",
        metavar="[POLICY=]FILE",
        help="a learned policy's saved state instead of the shipped one"
        + (" (repeatable)" if many else ""),
    )
    return group


def checkpoints(given: list[str] | str | None, policies: list[str]) -> dict[str, str]:
    """``--checkpoint`` values as ``{policy: file}``: ``POLICY=FILE``, or a bare ``FILE``
    where one policy runs; a ``UserError`` for a missing file or an unknown policy."""
    found: dict[str, str] = {}
    for item in [given] if isinstance(given, str) else given or []:
        policy, named, path = item.partition("=")
        if not named or (policy not in policies and Path(item).is_file()):
            policy, path = "", item  # a bare FILE (whose name may hold an '=')
        if not policy:
            if len(policies) != 1:
                raise UserError(f"--checkpoint {item}: name the policy (POLICY=FILE)")
            policy = policies[0]
        if policy not in policies:
            raise UserError(f"--checkpoint {item}: {policy!r} is not one of the policies run")
        if not Path(path).is_file():
            raise UserError(f"--checkpoint {item}: no such file: {path}")
        found[policy] = path
    return found


def grid(default: str = "known", sample_seed: int = 0) -> argparse.ArgumentParser:
    """``--grid`` (a paper grid or ``domain``) with ``--samples`` and ``--sample-seed``."""
    from forkctl.world.situations import GRIDS

    group = _group()
    group.add_argument(
        "--grid",
        choices=[*sorted(GRIDS), "domain"],
        default=default,
        help="a grid of the paper, or 'domain': a random sample of the whole domain",
    )
    group.add_argument(
        "--samples",
        type=number(int, 1, 100_000),
        default=100,
        help="situations for --grid domain (1 to 100,000)",
    )
    group.add_argument(
        "--sample-seed", type=SEED, default=sample_seed, help="seed of --grid domain"
    )
    return group


def workers(default: str = "all cores") -> argparse.ArgumentParser:
    """``--workers N`` and ``--executor dask://HOST:PORT``."""
    group = _group()
    group.add_argument(
        "--workers", type=SEED, help=f"processes (0: in this process); default {default}"
    )
    group.add_argument(
        "--executor",
        metavar="dask://HOST:PORT",
        help="run on a Dask cluster's workers instead (datasets need a shared file system)",
    )
    return group


def state_feedback() -> argparse.ArgumentParser:
    """The MPC expert's ``--state-feedback``, ``--staging-lead`` and ``--mpc-solver``."""
    group = _group()
    group.add_argument(
        "--mpc-solver",
        choices=["fatrop", "ipopt", "rti"],
        default="fatrop",
        help="the expert's MPC: converged by FATROP (default) or IPOPT, or one real-time "
        "iteration a step (rti: about 4x faster, first control within ~1e-3 of FATROP's)",
    )
    group.add_argument(
        "--state-feedback",
        action="store_true",
        help="the expert plans a new path from the truck's pose every step, so that its "
        "command depends on the current state alone (default: it tracks the path planned "
        "at the start, replanning only far off it)",
    )
    group.add_argument(
        "--staging-lead",
        type=number(float, 0.0, 10.0),
        metavar="M",
        help="with --state-feedback: the staging pose lies at least M metres ahead of the "
        "truck's projection onto the pallet's axis (default 0.25)",
    )
    group.add_argument(
        "--hold-lateral",
        type=number(float, 0.0, 10.0),
        metavar="M",
        help="with --state-feedback: closer than M metres to the final pose the expert "
        "keeps its lateral offset and corrects only its heading, so the tines never swing "
        "into the blocks (default 1.8; 0 corrects to the end)",
    )
    return group


def expert_options(args: argparse.Namespace) -> dict:
    """``MPCExpert`` keywords of ``--state-feedback``, ``--staging-lead`` and
    ``--mpc-solver``."""
    from forkctl.planning import MPCConfig

    chosen = {} if args.mpc_solver == "fatrop" else {"config": MPCConfig(solver=args.mpc_solver)}
    if args.hold_lateral is not None:
        if not args.state_feedback:
            raise UserError("--hold-lateral needs --state-feedback")
        chosen["hold_lateral_within"] = args.hold_lateral
    if args.staging_lead is None:
        return {"state_feedback": args.state_feedback, **chosen}
    if not args.state_feedback:
        raise UserError("--staging-lead needs --state-feedback")
    if not args.staging_lead > 0:
        raise UserError(f"--staging-lead must be > 0 m, got {args.staging_lead:g}")
    return {"state_feedback": True, "staging_lead": args.staging_lead, **chosen}


def ema() -> argparse.ArgumentParser:
    group = _group()
    group.add_argument(
        "--ema",
        type=DECAY,
        metavar="DECAY",
        help="validate, roll out and keep the weights' exponential moving average over the "
        "training steps (DECAY per step, e.g. 0.995) instead of the last step's weights",
    )
    return group


def keep_controller() -> argparse.ArgumentParser:
    group = _group()
    group.add_argument(
        "--keep-controller",
        action="store_true",
        help="for the recipes that train a controller on a frozen estimator's readings: start "
        "the controller from the given weights too and fine-tune it (default: afresh)",
    )
    return group


def rollouts(every: int) -> argparse.ArgumentParser:
    """The validation rollouts of a training: how many, where, how often, how driven."""
    group = _group()
    group.add_argument("--rollouts", type=SEED, default=40, help="validation rollouts (0: none)")
    group.add_argument("--rollout-seed", type=SEED, default=7)
    group.add_argument(
        "--rollout-domain",
        choices=("data", "full"),
        default="data",
        help="where the validation situations lie, on a Latin hypercube: 'data', the box "
        "spanned by the training placements (default); 'full', the whole documented domain",
    )
    group.add_argument("--rollout-every", type=COUNT, default=every, help="epochs between rollouts")
    group.add_argument(
        "--mirror-average",
        action="store_true",
        help="drive the validation rollouts mirror-averaged, as the registered cnn-lstm "
        "policy drives (default: the network alone)",
    )
    return group


# -- helpers --------------------------------------------------------------------------------
def situations(args: argparse.Namespace) -> tuple:
    """The situations ``--grid`` (with ``--samples``, ``--sample-seed``) names."""
    from forkctl.world.situations import DOMAIN, GRIDS

    if args.grid == "domain":
        return DOMAIN.sample(args.samples, seed=args.sample_seed)
    return GRIDS[args.grid]


def vehicle_factory(args: argparse.Namespace, **options) -> Callable[[], object]:
    """The ``--vehicle`` factory with ``options`` (a ``UserError`` for a bad name or option)."""
    from forkctl.sim.registry import vehicle_factory as factory

    return factory(args.vehicle, **options)


def writable(path: str | Path, force: bool = True, what: str = "output") -> Path:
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


def figure_format(path: str | Path) -> str:
    """The image format of ``path``'s suffix, checked against what matplotlib writes
    (before the work); a ``UserError`` naming the formats otherwise."""
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(path).suffix.lstrip(".").lower()
    if suffix not in formats:
        raise UserError(
            f"{path}: matplotlib cannot write .{suffix or '(no suffix)'} figures; use one "
            f"of {', '.join(sorted(formats))}"
        )
    return suffix


@contextlib.contextmanager
def executor(workers: int | None, address: str | None = None) -> Iterator[Executor | None]:
    """``--workers``: ``None`` lets the callee pick its default pool, 0 runs in this process,
    N uses N processes; a pool made here is shut down afterwards, at once on an error or
    an interrupt (its workers terminated). ``--executor dask://HOST:PORT`` runs on that
    Dask scheduler's workers instead (``distributed``'s ``Client.get_executor()``)."""
    from forkctl.pool import InProcessExecutor, process_pool, stop_executor

    if address:
        with _dask_executor(address) as pool:
            yield pool
        return
    if workers is None:
        yield None
        return
    pool = InProcessExecutor() if workers == 0 else process_pool(workers)
    try:
        yield pool
    except BaseException:
        stop_executor(pool)
        raise
    pool.shutdown()


def dask_address(address: str) -> str:
    """The scheduler's ``tcp://HOST:PORT`` for ``--executor dask://HOST:PORT``; a
    ``UserError`` for anything else (no host, no port, a port out of range, bad brackets).

    >>> dask_address("dask://10.0.0.5:8786"), dask_address("dask://[::1]:8786")
    ('tcp://10.0.0.5:8786', 'tcp://[::1]:8786')
    """
    from urllib.parse import urlsplit

    usage = f"--executor takes dask://HOST:PORT (such as dask://10.0.0.5:8786), got {address!r}"
    if not address.startswith("dask://"):
        raise UserError(usage)
    try:
        parts = urlsplit(address)
        host, port = parts.hostname, parts.port
    except ValueError as error:  # bad brackets, a port that is not a number or too large
        raise UserError(f"{usage}: {error}") from None
    if not host or port is None or not 0 < port < 65536 or parts.path or parts.query:
        raise UserError(f"{usage}: it needs a host and a port from 1 to 65535, nothing after")
    return f"tcp://{parts.netloc}"


@contextlib.contextmanager
def _dask_executor(address: str) -> Iterator[Executor]:
    scheduler = dask_address(address)
    needs("distributed")
    from distributed import Client

    try:
        client = Client(scheduler, timeout=10)
    except OSError as error:
        raise UserError(f"no Dask scheduler at {address}: {error}") from None
    try:
        pool = client.get_executor()
        try:
            yield pool
        finally:
            pool.shutdown(wait=False)
    finally:
        client.close()


@contextlib.contextmanager
def on_interrupt(kept: Callable[[], str]) -> Iterator[None]:
    """On Ctrl-C or SIGTERM, say what was kept (``kept()``), then let the interrupt go on.
    An interrupt that lands inside a C call can surface as another exception (see
    ``forkctl.signals.interruptible``); that counts as the interrupt too."""
    from forkctl.signals import interrupted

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


EXTRAS = {
    "onnx": "learning",
    "onnxruntime": "learning",
    "pybullet": "pybullet",
    "gymnasium": "gym",
    "pygame": "teleop",
    "pyarrow": "export",
    "av": "export",
    "h5py": "export",
    "distributed": "dask",
}
"""Optional packages → the extra that installs them (torch: its CPU build first)."""


def missing_package(error: ModuleNotFoundError) -> UserError | None:
    """The one-line ``UserError`` for an optional package that is not installed (``None``
    for any other missing module: a bug, reported as one)."""
    from forkctl.learning.cnn_lstm.drive import TORCH_CPU

    package = (error.name or "").split(".")[0]
    if package == "torch":
        return UserError(
            f"this needs torch, which is not installed: {TORCH_CPU} (its CPU build), then "
            "pip install 'forkctl[learning]'"
        )
    if package in EXTRAS:
        return UserError(f"{package} is not installed: pip install 'forkctl[{EXTRAS[package]}]'")
    return None


def needs(module: str) -> None:
    """The ``missing_package`` line for ``module`` where it is not importable (before the
    work that needs it)."""
    from forkctl.lazy import installed

    if not installed(module):
        raise missing_package(ModuleNotFoundError(name=module)) or UserError(
            f"{module} is not installed"
        )
