"""Figures of an evaluation in the paper's style: paths (figure 3), commands (figures 4, 5)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from forkctl.bench.evaluate import EvaluationResult  # noqa: E402
from forkctl.files import save_figure  # noqa: E402
from forkctl.kinematics.footprint import transform_points  # noqa: E402
from forkctl.world.pallet import EuroPallet  # noqa: E402

SPEED_BINS = np.linspace(0.0, 1.0, 6)
"""The paper's five speed-command bins over [0, 1] (figure 4)."""
STEER_BINS = np.linspace(-1.0, 1.0, 9)
"""The paper's eight steer-command bins over [−1, 1] (figure 5)."""


PAPER_FIGURE_ORIENTATIONS = (-45.0, 0.0, 45.0)
"""The orientations the paper's figure 3 shows."""


def save_trajectory_figure(
    result: EvaluationResult,
    path: str | Path,
    title: str = "",
    orientations: Sequence[float] | None = PAPER_FIGURE_ORIENTATIONS,
    pallet: EuroPallet = EuroPallet(),
) -> None:
    """Truck paths over the pallet outlines, coloured by pallet orientation (the paper's fig. 3).

    Only runs with a pallet orientation in ``orientations`` are drawn (all with ``None``,
    or when none match, as for a random sample). The entry face of each pallet is drawn
    thick; failed runs are dashed.
    """
    records = [r for r in result.records if len(r.path)]
    if orientations is not None:
        chosen = [r for r in records if r.situation.yaw_deg in orientations]
        records = chosen or records
    orientations = [r.situation.yaw_deg for r in records]
    span = max(45.0, max((abs(t) for t in orientations), default=45.0))
    colours = plt.get_cmap("coolwarm")
    figure, axis = plt.subplots(figsize=(7, 7))
    drawn = set()
    for record in records:
        colour = colours(0.5 + record.situation.yaw_deg / (2 * span))
        axis.plot(
            record.path[:, 0],
            record.path[:, 1],
            color=colour,
            lw=0.8,
            alpha=0.8,
            ls="-" if record.success else "--",
        )
        if record.situation not in drawn:
            drawn.add(record.situation)
            outline = transform_points(pallet.outline, record.situation.pallet_pose)
            axis.fill(outline[:, 0], outline[:, 1], color=colour, alpha=0.25, lw=0)
            axis.plot(*np.vstack([outline, outline[:1]]).T, color=colour, lw=0.6)
            entry = outline[[0, 3]]  # the two corners at x = −length/2 in the pallet frame
            axis.plot(entry[:, 0], entry[:, 1], color="k", lw=1.6)
    axis.plot([0.0], [0.0], "k^", ms=8, label="truck start (facing −y)")
    mappable = plt.cm.ScalarMappable(cmap=colours, norm=plt.Normalize(-span, span))
    figure.colorbar(mappable, ax=axis, shrink=0.7, label="pallet orientation θ (deg)")
    axis.set_aspect("equal")
    axis.set_xlabel("x (m), the truck's left at the start")
    axis.set_ylabel("y (m)")
    axis.set_title(title or "paths")
    axis.legend(loc="upper right", fontsize=8)
    axis.grid(alpha=0.3)
    figure.tight_layout()
    save_figure(figure, path, dpi=130)
    plt.close(figure)


def command_histograms(result: EvaluationResult) -> tuple[np.ndarray, np.ndarray]:
    """Percentages of all commands in the paper's speed bins (5) and steer bins (8).

    Reverse commands (rare) are counted in the lowest speed bin.
    """
    commands = np.vstack([r.commands for r in result.records if len(r.commands)])
    speed, _ = np.histogram(np.clip(commands[:, 0], 0.0, 1.0), SPEED_BINS)
    steer, _ = np.histogram(np.clip(commands[:, 1], -1.0, 1.0), STEER_BINS)
    return 100.0 * speed / len(commands), 100.0 * steer / len(commands)


def save_command_histogram(result: EvaluationResult, path: str | Path, title: str = "") -> None:
    """Distribution of the normalized commands, like the paper's figures 4 (speed) and 5 (steer)."""
    speed, steer = command_histograms(result)
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    for axis, values, bins, name in (
        (left, speed, SPEED_BINS, "speed"),
        (right, steer, STEER_BINS, "steer"),
    ):
        labels = [f"{a:g}…{b:g}" for a, b in zip(bins[:-1], bins[1:])]
        axis.bar(labels, values, color="tab:blue")
        for x, value in enumerate(values):
            axis.text(x, value, f"{value:.1f}", ha="center", va="bottom", fontsize=8)
        axis.set_ylabel("share of all commands (%)")
        axis.set_xlabel(f"normalized {name} command")
        axis.tick_params(axis="x", labelsize=7, rotation=30)
    figure.suptitle(title or "command distribution")
    figure.tight_layout()
    save_figure(figure, path, dpi=130)
    plt.close(figure)
