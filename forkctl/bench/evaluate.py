"""The evaluation protocol: every situation of a grid, ``attempts`` times, any policy, any vehicle.

Attempt ``k`` of a situation uses seed ``k``. Runs go through any
``concurrent.futures.Executor`` (default: a local process pool), so a Dask or Ray
executor runs them unchanged; the factories must then be picklable (a class, a
module-level function or a ``functools.partial`` of one).

>>> from functools import partial
>>> from forkctl import KNOWN, KinematicSim
>>> from forkctl.bench.baselines import StopPolicy
>>> from concurrent.futures import ThreadPoolExecutor
>>> result = evaluate(StopPolicy, partial(KinematicSim, render=False), KNOWN[:2], attempts=1,
...                   executor=ThreadPoolExecutor(1), progress=False)
>>> result.success_rate, len(result.records)
(0.0, 2)
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from forkctl.files import atomic_write
from forkctl.interface import Policy, Vehicle, batches
from forkctl.pool import run_batches
from forkctl.rollout import RunRecord, run_attempts
from forkctl.world.situations import Situation

PolicyFactory = Callable[[], Policy]
VehicleFactory = Callable[[], Vehicle]


SITUATIONS_PER_TASK = 2
"""Situations a worker drives per task: a policy that batches drives all their attempts
side by side (10 runs at 5 attempts: a network's batch is then about a tenth cheaper per
run than at 5)."""


def _run_situations(
    policy_factory: PolicyFactory,
    vehicle_factory: VehicleFactory,
    situations: Sequence[Situation],
    attempts: int,
) -> list[RunRecord]:
    """All attempts of ``situations``, situation by situation, in one worker: all side by
    side through one policy where it batches (each run its own lane, its state fresh);
    otherwise one policy per situation, as the protocol has it (a policy's state may
    run on from one episode to the next: the experts draw their style from an episode
    counter, SOLAR learns while it drives)."""
    policy = policy_factory()
    if batches(policy):
        return run_attempts(policy, vehicle_factory, situations, attempts)
    records = []
    for k, situation in enumerate(situations):
        fresh = policy if k == 0 else policy_factory()
        records += run_attempts(fresh, vehicle_factory, situation, attempts)
    return records


def situation_tasks(
    situations: Sequence[Situation], per_task: int = SITUATIONS_PER_TASK
) -> list[tuple[Situation, ...]]:
    """``situations`` in consecutive groups of ``per_task`` (the last one may be shorter)."""
    return [tuple(situations[i : i + per_task]) for i in range(0, len(situations), per_task)]


def evaluate(
    policy_factory: PolicyFactory,
    vehicle_factory: VehicleFactory,
    situations: Sequence[Situation],
    attempts: int = 5,
    executor: Executor | None = None,
    progress: bool | tqdm = True,
    grid_name: str | None = None,
) -> EvaluationResult:
    """Run every situation ``attempts`` times (seeds ``0 … attempts − 1``) and collect the records.

    Args:
        policy_factory: builds a fresh ``Policy`` (called once per situation, in the
            worker; once per task of ``SITUATIONS_PER_TASK`` for a policy that batches).
        vehicle_factory: builds a fresh ``Vehicle``.
        situations: e.g. ``forkctl.KNOWN``.
        attempts: runs per situation (the paper's 5).
        executor: where runs go; ``None`` is a process pool over all cores.
        progress: show a progress bar (or count on this ``tqdm`` bar).
        grid_name: stored with the result, selects the paper's figures for tables.
    """
    if attempts < 1:
        raise ValueError("evaluate: attempts must be at least 1")
    batches = [(policy_factory, vehicle_factory, t, attempts) for t in situation_tasks(situations)]
    per_task = run_batches(
        _run_situations, batches, executor, progress, "eval", len(situations) * attempts
    )
    records = [record for batch in per_task for record in batch]
    return EvaluationResult(records, attempts, grid_name)


@dataclass
class EvaluationResult:
    """The records of an evaluation and their aggregates, in the paper's appendix layout."""

    records: list[RunRecord]
    attempts: int
    grid_name: str | None = None

    @property
    def success_rate(self) -> float:
        """Fraction of all runs that succeeded."""
        return float(np.mean([r.success for r in self.records])) if self.records else 0.0

    @property
    def clean_success_rate(self) -> float:
        """Fraction of all runs that succeeded without touching the pallet's solid parts."""
        return float(np.mean([r.clean_success for r in self.records])) if self.records else 0.0

    def outcome_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for record in self.records:
            counts[record.outcome.value] = counts.get(record.outcome.value, 0) + 1
        return counts

    def cell_fractions(
        self, metric: str = "success"
    ) -> dict[tuple[float, float], dict[float, float]]:
        """``{(x, y): {orientation: fraction of attempts}}`` of ``success`` or ``clean_success``."""
        if metric not in ("success", "clean_success"):
            raise ValueError(f"metric must be 'success' or 'clean_success', got {metric!r}")
        cells: dict[tuple[float, float], dict[float, list[bool]]] = {}
        for record in self.records:
            row = cells.setdefault(record.situation.position, {})
            won = record.success if metric == "success" else record.clean_success
            row.setdefault(record.situation.yaw_deg, []).append(won)
        return {pos: {t: float(np.mean(v)) for t, v in row.items()} for pos, row in cells.items()}

    def table(self, metric: str = "success", reference: dict | None = None) -> str:
        """The appendix layout: rows = pallet position, columns = orientation, cells = fractions.

        ``reference`` (e.g. ``PAPER_CNN_LSTM["known"]``) adds the paper's row under each of ours.
        """
        cells = self.cell_fractions(metric)
        orientations = sorted({t for row in cells.values() for t in row})
        width = max(5, *(len(f"{t:g}") + 1 for t in orientations))
        header = f"{'x':>5} {'y':>6} |" + "".join(f"{t:>{width}g}" for t in orientations)
        title = "Pallet position | Pallet orientation (deg): " + (
            "fraction of successful attempts"
            if metric == "success"
            else "fraction of clean successes"
        )
        lines = [title, header, "-" * len(header)]
        for (x, y), row in cells.items():
            values = "".join(f"{_cell(row.get(t)):>{width}}" for t in orientations)
            lines.append(f"{x:>5g} {y:>6g} |{values}")
            if reference and (x, y) in reference:
                paper = reference[(x, y)]
                values = "".join(f"{_cell(paper.get(t)):>{width}}" for t in orientations)
                lines.append(f"{'paper':>12} |{values}")
        return "\n".join(lines)

    def summary(self) -> str:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(self.outcome_counts().items()))
        return (
            f"{len(self.records)} runs: success {100 * self.success_rate:.1f} %, "
            f"clean success {100 * self.clean_success_rate:.1f} % ({counts})"
        )

    def report(self, policy: str, domain: str | None = None) -> str:
        """What ``forkctl eval`` prints: the per-situation tables in the paper's appendix
        layout with the paper's CNN-LSTM beside ours (for a paper grid), or the runs that
        were not clean successes (for a sample of the domain, described by ``domain``),
        then the summary."""
        from forkctl.bench.paper import PAPER_CNN_LSTM, paper_success_rate

        grid = self.grid_name
        lines = [f"policy {policy} on {grid} × {self.attempts} attempts"]
        if grid in PAPER_CNN_LSTM:
            lines += [self.table("success", reference=PAPER_CNN_LSTM[grid]), ""]
            lines += [self.table("clean_success")]
        else:
            lines += [domain] if domain else []
            lines += [
                f"  {record.situation} attempt {record.attempt}: {record.outcome.value}, "
                f"contact {record.max_contact_area:.4f} m²"
                for record in self.records
                if not record.clean_success
            ]
        lines += ["", self.summary()]
        if grid in PAPER_CNN_LSTM:
            lines += [f"paper's CNN-LSTM on {grid}: success {100 * paper_success_rate(grid):.1f} %"]
        return "\n".join(lines)

    def to_json(self, path: str | Path, with_paths: bool = True) -> None:
        """Write the records and aggregates as JSON."""
        document = {
            "grid": self.grid_name,
            "attempts": self.attempts,
            "success_rate": self.success_rate,
            "clean_success_rate": self.clean_success_rate,
            "outcomes": self.outcome_counts(),
            "runs": [r.to_dict(with_paths) for r in self.records],
        }
        atomic_write(path, json.dumps(document, indent=1))


def _cell(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:.1f}".rstrip("0").rstrip(".") if value not in (0.0, 1.0) else f"{value:g}"
