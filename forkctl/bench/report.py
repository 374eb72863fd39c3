"""The bench's report: ``report.md`` with its tables and figures, and ``results.json``.

Figures (PNG, beside the report):

- ``success_by_set.png``: success and clean success per set, one bar per policy × vehicle;
- ``success_map_POLICY@VEHICLE.png``: the appendix layout per pair (pallet position rows,
  orientation columns, the fraction of successful attempts) and the held-out sample as
  arrows on the floor, coloured the same way;
- ``paths_VEHICLE.png``: the paths of every policy from a few situations, overlaid.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from forkctl.bench.suite import (  # noqa: E402
    HELD_OUT_SEED,
    HELD_OUT_SIZE,
    Bench,
    BenchCell,
    environment,
)
from forkctl.files import atomic_write, save_figure  # noqa: E402
from forkctl.kinematics.footprint import transform_points  # noqa: E402
from forkctl.world.pallet import EuroPallet  # noqa: E402
from forkctl.world.situations import Situation  # noqa: E402

PATH_SITUATIONS = (
    Situation(-5.0, -10.0, -45.0),
    Situation(0.0, -10.0, 0.0),
    Situation(5.0, -10.0, 45.0),
    Situation(-2.5, -10.0, 22.5),
)
"""Where ``paths_VEHICLE.png`` overlays the policies (attempt 0 of each; the last one is on
UNKNOWN_BOTH)."""


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_@." else "_" for c in name)


def save_success_bars(bench: Bench, path: Path) -> None:
    sets = bench.config["sets"]
    cells = bench.cells
    figure, axis = plt.subplots(figsize=(max(6, 1.6 * len(sets) * max(1, len(cells)) / 3), 4))
    width = 0.8 / max(1, len(cells))
    colours = plt.get_cmap("tab10")
    for i, cell in enumerate(cells):
        x = np.arange(len(sets)) + (i - (len(cells) - 1) / 2) * width
        success = [100 * (cell.metrics[s]["success"] or 0.0) for s in sets]
        clean = [100 * (cell.metrics[s]["clean_success"] or 0.0) for s in sets]
        axis.bar(x, success, width, color=colours(i % 10), alpha=0.45)
        axis.bar(x, clean, width, color=colours(i % 10), label=cell.key)
    axis.set_xticks(np.arange(len(sets)), sets)
    axis.set_ylabel("success (light) and clean success (dark), %")
    axis.set_ylim(0, 105)
    axis.grid(axis="y", alpha=0.3)
    axis.legend(fontsize=7, ncol=2, loc="lower left")
    axis.set_title("success by set")
    figure.tight_layout()
    save_figure(figure, path, dpi=120)
    plt.close(figure)


def save_success_map(cell: BenchCell, path: Path, pallet: EuroPallet = EuroPallet()) -> None:
    """The appendix layout of every grid of ``cell`` and its held-out sample on the floor."""
    grids = [name for name in cell.records if name != "held-out"]
    rows = []  # (label, {orientation: fraction})
    for name in grids:
        fractions = cell.result(name).cell_fractions("success")
        for (x, y), row in fractions.items():
            rows.append((f"{name}\nx {x:g}, y {y:g}", row))
    held_out = cell.records.get("held-out", [])
    columns = 2 if held_out else 1
    figure, axes = plt.subplots(
        1,
        columns,
        figsize=(13 if held_out else 9, max(2.5, 0.7 * len(rows) + 1.5)),
        squeeze=False,
        gridspec_kw={"width_ratios": [2, 1]} if held_out else None,
    )
    colours = plt.get_cmap("RdYlGn")
    axis = axes[0, 0]
    for i, (_, row) in enumerate(rows):
        for yaw, fraction in row.items():
            axis.add_patch(plt.Rectangle((yaw - 2.4, i - 0.45), 4.8, 0.9, color=colours(fraction)))
            axis.text(
                yaw,
                i,
                f"{fraction:.1f}".rstrip("0").rstrip("."),
                ha="center",
                va="center",
                fontsize=6,
            )
    axis.set_xlim(-48, 48)
    axis.set_ylim(len(rows) - 0.5, -0.5)
    axis.set_yticks(range(len(rows)), [label for label, _ in rows], fontsize=7)
    axis.set_xlabel("pallet orientation θ (deg)")
    axis.set_title(f"{cell.key}: fraction of successful attempts")
    if held_out:
        axis = axes[0, 1]
        by_situation: dict[Situation, list[bool]] = {}
        for record in held_out:
            by_situation.setdefault(record.situation, []).append(record.success)
        for situation, wins in by_situation.items():
            fraction = float(np.mean(wins))
            outline = transform_points(pallet.outline, situation.pallet_pose)
            axis.fill(outline[:, 0], outline[:, 1], color=colours(fraction), lw=0)
        axis.plot([0.0], [0.0], "k^", ms=7)
        axis.set_aspect("equal")
        axis.set_xlabel("x (m)")
        axis.set_ylabel("y (m)")
        axis.set_title(
            f"held-out sample ({len(by_situation)} placements, seed {HELD_OUT_SEED})", fontsize=9
        )
        axis.grid(alpha=0.3)
    mappable = plt.cm.ScalarMappable(cmap=colours, norm=plt.Normalize(0, 1))
    figure.colorbar(mappable, ax=axes.ravel().tolist(), shrink=0.8, label="success fraction")
    save_figure(figure, path, dpi=120, bbox_inches="tight")
    plt.close(figure)


def save_paths(
    bench: Bench,
    vehicle: str,
    path: Path,
    situations: Sequence[Situation] = PATH_SITUATIONS,
    pallet: EuroPallet = EuroPallet(),
) -> bool:
    """Attempt 0 of every policy from each of ``situations`` that the bench drove (else from
    the first situation of each set), overlaid; ``False`` (nothing written) without paths."""
    cells = [c for c in bench.cells if c.vehicle == vehicle]
    driven = {r.situation for c in cells for rs in c.records.values() for r in rs}
    if not driven & set(situations):
        situations = [rs[0].situation for rs in cells[0].records.values() if rs] if cells else []
    found = []
    for situation in situations:
        paths = []
        for cell in cells:
            for records in cell.records.values():
                for record in records:
                    if record.situation == situation and record.attempt == 0 and len(record.path):
                        paths.append((cell.policy, record))
                        break
                else:
                    continue
                break
        if paths:
            found.append((situation, paths))
    if not found:
        return False
    # One scale for every panel: the same width in metres (the widest panel's), centred on
    # each panel's own paths, and one height, so that no panel is squashed.
    extents = []
    for situation, paths in found:
        points = [transform_points(pallet.outline, situation.pallet_pose), np.zeros((1, 2))]
        points += [record.path[:, :2] for _, record in paths]
        stacked = np.concatenate(points)
        extents.append((stacked.min(0), stacked.max(0)))
    width = max(4.0, max(high[0] - low[0] for low, high in extents) + 1.0)
    bottom = min(low[1] for low, _ in extents) - 0.5
    top = max(high[1] for _, high in extents) + 0.5
    panel = 5.0 * width / (top - bottom)  # inches per panel at 5 inches of height
    figure, axes = plt.subplots(
        1, len(found), figsize=(max(2.6, panel) * len(found) + 0.6, 5.6), squeeze=False
    )
    colours = plt.get_cmap("tab10")
    names = [c.policy for c in cells]
    for axis, (situation, paths), (low, high) in zip(axes[0], found, extents):
        centre = (low[0] + high[0]) / 2
        axis.set_xlim(centre - width / 2, centre + width / 2)
        axis.set_ylim(bottom, top)
        outline = transform_points(pallet.outline, situation.pallet_pose)
        axis.fill(outline[:, 0], outline[:, 1], color="0.8")
        entry = outline[[0, 3]]
        axis.plot(entry[:, 0], entry[:, 1], color="k", lw=1.6)
        for policy, record in paths:
            axis.plot(
                record.path[:, 0],
                record.path[:, 1],
                lw=1.1,
                color=colours(names.index(policy) % 10),
                ls="-" if record.success else "--",
                label=policy,
            )
        axis.plot([0.0], [0.0], "k^", ms=7)
        axis.set_aspect("equal")
        axis.set_title(str(situation), fontsize=9)
        axis.grid(alpha=0.3)
        axis.set_xlabel("x (m)")
        axis.xaxis.set_major_locator(plt.MaxNLocator(4))
    axes[0, 0].set_ylabel("y (m)")
    handles = {}
    for axis in axes[0]:
        for line in axis.get_lines():
            if not line.get_label().startswith("_"):
                handles.setdefault(line.get_label(), line)
    figure.legend(
        list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), 8),
        bbox_to_anchor=(0.5, 0.0),
        fontsize=8, frameon=False,
    )  # fmt: skip
    figure.suptitle(f"paths on {vehicle}, attempt 0 (dashed: failed)")
    figure.tight_layout(rect=(0, 0.1, 1, 1))
    save_figure(figure, path, dpi=120)
    plt.close(figure)
    return True


CAUSES = {
    "collision": "collision",
    "timeout": "timeout",
    "out_of_workspace": "left the workspace",
    "contact": "success with contact",
}
"""Why a run was not a clean success: key → the report's column heading."""


def failure_causes(cell) -> dict[str, int]:
    """How many of a pair's runs (over all sets) ended by each of ``CAUSES``."""
    counts = dict.fromkeys(CAUSES, 0)
    for records in cell.records.values():
        for record in records:
            if record.clean_success:
                continue
            key = "contact" if record.success else record.outcome.value
            counts[key] = counts.get(key, 0) + 1
    return counts


def write_report(
    bench: Bench, out: str | Path, command: str = "", wall_seconds: float | None = None
) -> Path:
    """Write ``report.md``, ``results.json`` and the figures into ``out``; returns the report."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bench.to_json(out / "results.json")
    figures = []
    if bench.cells:
        save_success_bars(bench, out / "success_by_set.png")
        figures.append(("Success by set", "success_by_set.png"))
        for vehicle in dict.fromkeys(c.vehicle for c in bench.cells):
            name = f"paths_{_safe(vehicle)}.png"
            if save_paths(bench, vehicle, out / name):
                figures.append((f"Paths on {vehicle}", name))
        for cell in bench.cells:
            name = f"success_map_{_safe(cell.key)}.png"
            save_success_map(cell, out / name)
            figures.append((f"Success map: {cell.key}", name))
    sets = bench.config["sets"]
    lines = [
        "# forkctl bench",
        "",
        f"Every policy on every vehicle over {', '.join(sets)}, "
        f"{bench.config['attempts']} attempts per situation (attempt k: seed k). The held-out "
        f"set is {HELD_OUT_SIZE} placements on a Latin hypercube over the whole domain "
        f"(|x| ≤ 6 m, −12 ≤ y ≤ −8 m, |θ| ≤ 45°; seed {HELD_OUT_SEED}), on which no "
        "shipped policy was trained or selected.",
        "",
    ]
    if command:
        lines += ["```bash", command, "```", ""]
    if wall_seconds is not None:
        lines += [
            f"Wall time of this invocation: {wall_seconds / 60:.1f} min (pairs read back from "
            "earlier runs of the same command count only their reading; each pair's own time "
            "is in the table below).",
            "",
        ]
    env = environment()
    packages = ", ".join(f"{name} {version}" for name, version in env["packages"].items())
    lines += [
        f"Environment: Python {env['python']}, {packages}; {env['cpus']} CPU cores "
        f"({env['cpu']}). Round-off "
        "differs between library versions and between CPUs (numpy's SIMD kernels) and can "
        "tip a run at the clean-success margin.",
        "",
    ]
    lines += [
        "## Success / clean success (%)",
        "",
        "Clean success: success without any contact with the pallet's solid parts. The "
        "paper's row is its CNN-LSTM's success on its own simulator (it ignored contact).",
        "",
        bench.table(),
        "",
        "## Medians over the successful runs, speed and size",
        "",
        "Time to pick: simulated seconds to full insertion; path: the driven length; the "
        "errors are the final ones against the pallet's pockets; inference: one `act` on "
        "one thread (the MPC expert solves its problem in it); size: the checkpoint file.",
        "",
        bench.details(),
        "",
        "## Per set",
        "",
        "| policy | vehicle | set | runs | success | clean | time to pick (s) | path (m) | "
        "lateral (cm) | heading (°) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in bench.cells:
        for name, m in cell.metrics.items():

            def fmt(value, scale=1.0, digits=1):
                return "–" if value is None else f"{scale * value:.{digits}f}"

            lines.append(
                f"| `{cell.policy}` | {cell.vehicle} | {name} | {m['runs']} | "
                f"{fmt(m['success'], 100)} | {fmt(m['clean_success'], 100)} | "
                f"{fmt(m['time_to_pick_s'])} | {fmt(m['path_length_m'])} | "
                f"{fmt(m['lateral_error_m'], 100)} | {fmt(m['heading_error_deg'], digits=2)} |"
            )
    lines += [
        "",
        "## Why runs were not clean successes",
        "",
        "Runs per pair, over all sets, by how they ended: a collision (the truck shoved the "
        "pallet), a timeout (60 s without a success: the tines not in the pockets, not deep "
        "enough, or the truck not stopped), leaving the workspace, or a success with "
        "contact (the tines touched the pallet's solid parts on the way in). The success "
        "maps below show where.",
        "",
        "| policy | vehicle | runs | clean | " + " | ".join(CAUSES.values()) + " |",
        "|---|---|---|---|" + "---|" * len(CAUSES),
    ]
    for cell in bench.cells:
        causes = failure_causes(cell)
        records = [r for rs in cell.records.values() for r in rs]
        clean = sum(r.clean_success for r in records)
        lines.append(
            f"| `{cell.policy}` | {cell.vehicle} | {len(records)} | {clean} | "
            + " | ".join(str(causes[key]) for key in CAUSES)
            + " |"
        )
    checkpoints = [(c.key, c.checkpoint) for c in bench.cells if c.checkpoint]
    if checkpoints:
        lines += ["", "## Checkpoints", ""]
        lines += [f"- `{key}`: `{Path(path).name}`" for key, path in checkpoints]
    if bench.failures:
        lines += ["", "## Failed pairs", ""]
        lines += [f"- `{key}`: {error}" for key, error in bench.failures.items()]
    lines += [""]
    for title, name in figures:
        lines += [f"### {title}", "", f"![{title}]({name})", ""]
    report = out / "report.md"
    atomic_write(report, "\n".join(lines))
    return report
