"""``forkctl bench``: every policy on every vehicle over the same situation sets, one table.

A bench runs each ``(policy, vehicle)`` pair over the paper's three grids and a held-out
sample of the whole domain (``HELD_OUT``: a Latin hypercube, seed ``HELD_OUT_SEED``, on
which no shipped policy was trained or selected), ``attempts`` times each, through one
executor and one progress bar. Each finished pair is written at once to
``OUT/cells/POLICY@VEHICLE.json``, so an interrupted or failing bench loses no finished
pair, and a rerun with the same configuration picks them up instead of driving them again.

>>> from concurrent.futures import ThreadPoolExecutor
>>> from forkctl import KNOWN
>>> bench = run_bench(["stop"], ["kinematic"], sets={"known": KNOWN[:2]}, attempts=1,
...                   executor=ThreadPoolExecutor(1), progress=False, rate_steps=0)
>>> bench.cells[0].metrics["known"]["success"]
0.0
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from forkctl.bench.evaluate import EvaluationResult, _run_situations, situation_tasks
from forkctl.bench.paper import PAPER_CNN_LSTM, paper_success_rate
from forkctl.bench.registry import policy_factory, ready_to_drive
from forkctl.files import atomic_write, one_line, sha256
from forkctl.interface import capability, uses_privileged
from forkctl.pool import process_pool, run_batches, stop_executor
from forkctl.rollout import Episode, RunRecord
from forkctl.world.situations import DOMAIN, GRIDS, Situation

HELD_OUT_SEED = 20261217
"""Seed of the held-out sample (``DOMAIN.stratified(HELD_OUT_SIZE, HELD_OUT_SEED)``)."""
HELD_OUT_SIZE = 40
"""Situations in the held-out sample."""
HELD_OUT: tuple[Situation, ...] = DOMAIN.stratified(HELD_OUT_SIZE, seed=HELD_OUT_SEED)
"""The held-out domain sample: 40 placements on a Latin hypercube over the whole domain."""

SETS: dict[str, tuple[Situation, ...]] = {**GRIDS, "held-out": HELD_OUT}
"""The bench's situation sets: the paper's grids and the held-out domain sample."""

DEFAULT_POLICIES = (
    "mpc",
    "mpc-feedback",
    "cnn-lstm",
    "cnn-mlp",
    "onnx",
    "qhebb",
    "solar",
    "ppo",
    "stop",
)
"""What ``forkctl bench`` runs unless told otherwise: every registered policy but
``mpc-rti`` (the MPC expert with one real-time iteration a step drives as ``mpc`` does)
and ``ppo-cnn`` (the PPO actor on the cnn-lstm's pose estimate; it needs torch);
``--policy`` adds them."""

RATE_SITUATION = Situation(0.0, -10.0, 20.0)
"""Where the single-step inference rate is measured (one episode, seed 0)."""


@dataclass
class BenchCell:
    """One ``(policy, vehicle)`` pair: its records per set and what describes the policy."""

    policy: str
    vehicle: str
    records: dict[str, list[RunRecord]]
    attempts: int
    checkpoint: str | None = None
    inference_hz: float | None = None
    size_bytes: int | None = None
    seconds: float = 0.0
    backend: str | None = None  # what ran the network ("torch", "onnxruntime"), if any

    @property
    def key(self) -> str:
        return f"{self.policy}@{self.vehicle}"

    @property
    def metrics(self) -> dict[str, dict[str, float | None]]:
        """Per set: success, clean success, and the medians of time to pick, path length and
        final lateral and heading error over the successful runs."""
        return {name: run_metrics(records) for name, records in self.records.items()}

    def result(self, name: str) -> EvaluationResult:
        return EvaluationResult(self.records[name], self.attempts, name)

    def to_dict(self, config: dict, with_paths: bool = True) -> dict:
        return {
            "policy": self.policy,
            "vehicle": self.vehicle,
            "config": config,
            "checkpoint": self.checkpoint,
            "inference_hz": self.inference_hz,
            "backend": self.backend,
            "size_bytes": self.size_bytes,
            "seconds": self.seconds,
            "metrics": self.metrics,
            "records": {
                name: [r.to_dict(with_paths) for r in records]
                for name, records in self.records.items()
            },
        }

    @classmethod
    def from_dict(cls, document: dict) -> BenchCell:
        return cls(
            policy=document["policy"],
            vehicle=document["vehicle"],
            records={
                name: [RunRecord.from_dict(r) for r in records]
                for name, records in document["records"].items()
            },
            attempts=int(document["config"]["attempts"]),
            checkpoint=document.get("checkpoint"),
            inference_hz=document.get("inference_hz"),
            backend=document.get("backend"),
            size_bytes=document.get("size_bytes"),
            seconds=float(document.get("seconds", 0.0)),
        )


def subsample(situations: Sequence[Situation], count: int | None) -> Sequence[Situation]:
    """``count`` situations spread evenly over ``situations`` (all of them for ``None``)."""
    if not count or count >= len(situations):
        return situations
    step = len(situations) / count
    return tuple(situations[int(i * step)] for i in range(count))


def path_length(path: np.ndarray) -> float:
    """Length of a ``(N, 3)`` pose path in the plane, m."""
    if len(path) < 2:
        return math.nan
    return float(np.hypot(*np.diff(path[:, :2], axis=0).T).sum())


def run_metrics(records: Sequence[RunRecord]) -> dict[str, float | None]:
    """Success and clean success over ``records``; medians over the successful ones."""

    def median(values) -> float | None:
        values = [v for v in values if not math.isnan(v)]
        return float(np.median(values)) if values else None

    won = [r for r in records if r.success]
    return {
        "runs": len(records),
        "success": float(np.mean([r.success for r in records])) if records else None,
        "clean_success": float(np.mean([r.clean_success for r in records])) if records else None,
        "time_to_pick_s": median(r.duration for r in won),
        "path_length_m": median(path_length(r.path) for r in won),
        "lateral_error_m": median(abs(r.lateral_error) for r in won),
        "heading_error_deg": median(math.degrees(abs(r.heading_error)) for r in won),
    }


class _TimedPolicy:
    """A policy that keeps the wall time of each ``act``."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.uses_privileged = uses_privileged(policy)
        self.seconds: list[float] = []

    def reset(self) -> None:
        self.policy.reset()

    def act(self, observation):
        start = time.perf_counter()
        command = self.policy.act(observation)
        self.seconds.append(time.perf_counter() - start)
        return command


def inference_rate(
    factory: Callable[[], object], vehicle: Callable[[], object], steps: int
) -> float:
    """Median single-step rate of a policy, steps/s, on one thread, over the first ``steps``
    steps of one episode (``RATE_SITUATION``, seed 0; the first five steps are warm-up)."""
    return _timed_run(factory, vehicle, steps)[0]


def _timed_run(
    factory: Callable[[], object], vehicle: Callable[[], object], steps: int
) -> tuple[float, str | None]:
    """``inference_rate`` and the policy's ``backend`` (a policy built without driving
    where ``steps`` is 0)."""
    if not steps:
        return math.nan, capability(factory(), "backend")
    try:
        import torch
    except ImportError:  # no torch: nothing to pin
        torch = None
    threads = torch.get_num_threads() if torch is not None else None
    if torch is not None:
        torch.set_num_threads(1)
    try:
        timed = _TimedPolicy(factory())
        episode = Episode(timed, vehicle(), RATE_SITUATION, seed=0)
        while not episode.done and episode.steps < steps + 5:
            episode.step()
    finally:
        if torch is not None:
            torch.set_num_threads(threads)
    seconds = timed.seconds[5:] or timed.seconds
    rate = float(1.0 / np.median(seconds)) if seconds else math.nan
    return rate, capability(timed.policy, "backend")


@dataclass
class Bench:
    """The cells of a bench, with the configuration they were run under."""

    cells: list[BenchCell]
    config: dict
    failures: dict[str, str] = field(default_factory=dict)  # key → the one-line error

    def cell(self, policy: str, vehicle: str) -> BenchCell | None:
        return next((c for c in self.cells if (c.policy, c.vehicle) == (policy, vehicle)), None)

    def table(self) -> str:
        """Success / clean success per pair and set (%), the paper's figures as a reference row."""
        sets = self.config["sets"]
        header = "| policy | vehicle | " + " | ".join(sets) + " |"
        lines = [header, "|" + "---|" * (len(sets) + 2)]
        reference = [
            f"{100 * paper_success_rate(s):.1f}" if s in PAPER_CNN_LSTM else "–" for s in sets
        ]
        lines.append(
            "| paper's CNN-LSTM (human demonstrations) | paper's | " + " | ".join(reference) + " |"
        )
        for cell in self.cells:
            values = []
            for name in sets:
                m = cell.metrics.get(name)
                values.append(
                    "–"
                    if not m or m["success"] is None
                    else f"{100 * m['success']:.1f} / {100 * m['clean_success']:.1f}"
                )
            lines.append(f"| `{cell.policy}` | {cell.vehicle} | " + " | ".join(values) + " |")
        for key, error in self.failures.items():
            policy, vehicle = key.split("@")
            lines.append(f"| `{policy}` | {vehicle} | failed: {error} |" + " |" * (len(sets) - 1))
        return "\n".join(lines)

    def details(self) -> str:
        """Medians over all sets' successful runs and what describes each policy."""
        lines = [
            "| policy | vehicle | time to pick (s) | path (m) | lateral error (cm) | "
            "heading error (°) | inference (steps/s, 1 thread) | network on | size (MB) | "
            "driven in (min) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for cell in self.cells:
            pooled = run_metrics([r for records in cell.records.values() for r in records])

            def fmt(value, scale=1.0, digits=1):
                return "–" if value is None else f"{scale * value:.{digits}f}"

            size = "–" if cell.size_bytes is None else f"{cell.size_bytes / 1e6:.2f}"
            rate = (
                "–"
                if cell.inference_hz is None or math.isnan(cell.inference_hz)
                else f"{cell.inference_hz:,.0f}"
            )
            lines.append(
                f"| `{cell.policy}` | {cell.vehicle} | {fmt(pooled['time_to_pick_s'])} | "
                f"{fmt(pooled['path_length_m'])} | {fmt(pooled['lateral_error_m'], 100)} | "
                f"{fmt(pooled['heading_error_deg'], digits=2)} | {rate} | "
                f"{cell.backend or '–'} | {size} | "
                f"{cell.seconds / 60:.1f} |"
            )
        return "\n".join(lines)

    def to_json(self, path: str | Path) -> None:
        document = {
            "config": self.config,
            "environment": environment(),
            "held_out": [vars(s) for s in HELD_OUT] if "held-out" in self.config["sets"] else [],
            "cells": [_without_paths(c.to_dict(self.config, with_paths=False)) for c in self.cells],
            "failures": self.failures,
        }
        _write_atomic(Path(path), json.dumps(document, indent=1))


ENVIRONMENT_PACKAGES = ("numpy", "scipy", "casadi", "shapely", "torch", "onnxruntime", "pybullet")
"""The libraries whose versions a bench records: their round-off can tip a run at the
clean-success margin, so figures compare exactly only within one install."""


def environment() -> dict[str, object]:
    """This process's Python, the versions of ``ENVIRONMENT_PACKAGES`` that are installed,
    the machine's core count and CPU model (which, with the libraries, decides round-off)."""
    from importlib import metadata

    versions = {}
    for name in ENVIRONMENT_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return {
        "python": platform.python_version(),
        "packages": versions,
        "cpus": os.cpu_count(),
        "cpu": cpu_model(),
    }


def cpu_model() -> str:
    """The CPU's model name (Linux: ``/proc/cpuinfo``; elsewhere what ``platform`` knows)."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _without_paths(cell: dict) -> dict:
    """A cell's document for ``results.json``: its runs under ``runs``, last."""
    cell["runs"] = cell.pop("records")
    return cell


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, text)


def _checkpoint_size(checkpoint: str | None) -> int | None:
    if not checkpoint:
        return None
    path = Path(checkpoint)
    return path.stat().st_size if path.is_file() else None


def run_bench(
    policies: Sequence[str],
    vehicles: Sequence[str],
    sets: Mapping[str, Sequence[Situation]] | None = None,
    attempts: int = 5,
    checkpoints: Mapping[str, str] | None = None,
    out: str | Path | None = None,
    executor: Executor | None = None,
    progress: bool = True,
    rate_steps: int = 100,
    announce: Callable[[str], None] = print,
) -> Bench:
    """Run every policy on every vehicle over ``sets`` (default ``SETS``), ``attempts`` each.

    Args:
        policies: registered names or ``module:factory``.
        vehicles: registered names or ``module:factory``.
        sets: name → situations.
        attempts: runs per situation (seeds ``0 … attempts − 1``).
        checkpoints: policy → checkpoint file (default: the shipped one where it exists).
        out: where finished pairs are written (``cells/``) and picked up again.
        executor: where runs go (``None``: a process pool over all cores, one for the
            whole bench).
        progress: one progress bar over every run of the bench.
        rate_steps: steps of the single-step inference measurement (0: none).
        announce: where one-line notes go (which checkpoint a policy loads, resumed pairs).

    A pair whose policy cannot be built (no checkpoint, a missing module) or whose runs
    raise is recorded in ``Bench.failures`` with its one-line error; the others go on.
    """
    sets = dict(SETS if sets is None else sets)
    checkpoints = dict(checkpoints or {})
    config = {
        "attempts": attempts,
        "sets": list(sets),
        "situations": {name: [vars(s) for s in situations] for name, situations in sets.items()},
    }
    cells_dir = Path(out) / "cells" if out is not None else None
    runs = attempts * sum(len(s) for s in sets.values())  # per pair
    total = runs * len(policies) * len(vehicles)
    bench = Bench(
        [],
        {k: v for k, v in config.items() if k != "situations"} | {"held_out_seed": HELD_OUT_SEED},
    )
    own = executor is None  # one pool for every pair: its workers keep what they loaded
    if own:
        executor = process_pool()
    try:
        _run_pairs(
            bench, policies, vehicles, sets, attempts, checkpoints, config, cells_dir,
            runs, total, executor, progress, rate_steps, announce,
        )  # fmt: skip
    except BaseException:
        if own:
            stop_executor(executor)
        raise
    if own:
        executor.shutdown()
    return bench


def _run_pairs(
    bench: Bench,
    policies: Sequence[str],
    vehicles: Sequence[str],
    sets: Mapping[str, Sequence[Situation]],
    attempts: int,
    checkpoints: Mapping[str, str],
    config: dict,
    cells_dir: Path | None,
    runs: int,
    total: int,
    executor: Executor,
    progress: bool,
    rate_steps: int,
    announce: Callable[[str], None],
) -> None:
    """``run_bench``'s pairs, one after another, into ``bench``."""
    with tqdm(total=total, disable=not progress, unit="run", desc="bench") as bar:
        for vehicle_name in vehicles:
            for policy_name in policies:
                key = f"{policy_name}@{vehicle_name}"
                saved = cells_dir / f"{key}.json" if cells_dir is not None else None
                try:
                    factory, checkpoint = policy_factory(
                        policy_name, checkpoints.get(policy_name), announce=announce
                    )
                except (ValueError, LookupError, OSError, ImportError) as error:
                    bench.failures[key] = one_line(error, kind=True)
                    announce(f"{key}: {bench.failures[key]}")
                    bar.update(runs)
                    continue
                content = _content_key(checkpoint)
                earlier = _earlier_cell(saved, config, checkpoint, content, announce)
                if earlier is not None:
                    bench.cells.append(earlier)
                    announce(f"{key}: finished in an earlier run, read from {saved}")
                    bar.update(runs)
                    continue
                try:
                    cell = _run_cell(
                        policy_name,
                        vehicle_name,
                        factory,
                        checkpoint,
                        sets,
                        attempts,
                        executor,
                        bar,
                        rate_steps,
                    )
                except KeyboardInterrupt:
                    raise
                except Exception as error:  # one pair's failure does not end the bench
                    bench.failures[key] = one_line(error, kind=True)
                    announce(f"{key}: failed: {bench.failures[key]}")
                    continue
                bench.cells.append(cell)
                if saved is not None:
                    document = {**cell.to_dict(config), "checkpoint_sha256": content}
                    _write_atomic(saved, json.dumps(document))


def _content_key(checkpoint: str | None) -> str | None:
    """The SHA-256 of a checkpoint file (a finished cell is reused only for the same
    bytes, not only the same name); ``None`` without one."""
    if checkpoint is None or not Path(checkpoint).is_file():
        return None
    return sha256(checkpoint)


def _earlier_cell(
    saved: Path | None,
    config: dict,
    checkpoint: str | None,
    content: str | None,
    announce: Callable[[str], None],
) -> BenchCell | None:
    """The cell an earlier bench saved at ``saved`` if it was run with the same settings
    and the same checkpoint bytes; a damaged file is run again, with a warning."""
    if saved is None or not saved.is_file():
        return None
    try:
        document = json.loads(saved.read_text())
        same = (
            document.get("config") == config
            and document.get("checkpoint") == checkpoint
            and document.get("checkpoint_sha256") == content
        )
        return BenchCell.from_dict(document) if same else None
    except (ValueError, KeyError, TypeError, AttributeError, OSError) as error:
        announce(f"warning: {saved} is damaged ({one_line(error)}); running the pair again")
        return None


def _run_cell(
    policy_name: str,
    vehicle_name: str,
    factory: Callable[..., object],
    checkpoint: str | None,
    sets: Mapping[str, Sequence[Situation]],
    attempts: int,
    executor: Executor | None,
    bar: tqdm,
    rate_steps: int,
) -> BenchCell:
    ready = ready_to_drive(factory, checkpoint, vehicle_name)  # only for a pair that runs
    factory, vehicle = ready.factory, ready.vehicle
    start = time.perf_counter()
    rate, backend = _timed_run(factory, vehicle, rate_steps)
    rate = rate if rate_steps else None
    bar.set_postfix_str(f"{policy_name} on {vehicle_name}")
    tasks = [(name, t) for name, situations in sets.items() for t in situation_tasks(situations)]
    batches = [(factory, vehicle, situations, attempts) for _, situations in tasks]
    per_task = run_batches(_run_situations, batches, executor, bar)
    records: dict[str, list[RunRecord]] = {name: [] for name in sets}
    for (name, _), batch in zip(tasks, per_task):
        records[name].extend(batch)
    return BenchCell(
        policy_name,
        vehicle_name,
        records,
        attempts,
        checkpoint=checkpoint,
        inference_hz=rate,
        backend=backend,
        size_bytes=_checkpoint_size(checkpoint),
        seconds=time.perf_counter() - start,
    )


__all__ = [
    "DEFAULT_POLICIES",
    "HELD_OUT",
    "HELD_OUT_SEED",
    "SETS",
    "Bench",
    "BenchCell",
    "inference_rate",
    "run_bench",
    "run_metrics",
]
