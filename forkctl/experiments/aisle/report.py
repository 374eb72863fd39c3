"""The aisle protocol's results: Table II (``phase_table``), the turn scores, Fig. 7
(``plot_run``), the paths over the floor plan, and the report of a study (``write_report``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely

from forkctl.experiments.aisle.warehouse import AisleLayout
from forkctl.experiments.aisle.warehouse import floor as study_floor
from forkctl.files import atomic_write, replacing, save_figure

if TYPE_CHECKING:  # the record it reads (the protocol does not need the report)
    from forkctl.experiments.aisle.protocol import AisleRun


def _median(values: np.ndarray) -> float:
    return float(np.median(values)) if len(values) else math.nan


def window_summary(run: AisleRun, start: float, end: float) -> dict:
    """Over ``start ≤ t < end`` (s): median speed and deviation over the whole window and,
    as the paper's Table II has them, over the steps the learner drove itself; laps,
    interventions (and per lap) and the teacher's share of the driving."""
    log = run.log
    t = log["time"]
    rows = (t >= start) & (t < end)
    own = rows & ~np.asarray(log["teacher_drives"], bool)
    progress = log["progress"][rows]
    laps = (progress[-1] - progress[0]) / run.lap_length if rows.any() else 0.0
    interventions = int(log["intervention"][rows].sum())
    return {
        "from_s": start,
        "to_s": end,
        "median_speed": _median(log["speed"][rows]),
        "median_deviation": _median(log["deviation"][rows]),
        "learner_median_speed": _median(log["speed"][own]),
        "learner_median_deviation": _median(log["deviation"][own]),
        "laps": float(laps),
        "interventions": interventions,
        "interventions_per_lap": interventions / laps if laps > 0 else math.nan,
        "teacher_share": float(np.mean(log["teacher_drives"][rows])) if rows.any() else math.nan,
    }


def phase_table(run: AisleRun, tail: float = 60.0) -> list[dict]:
    """Table II: per phase (and over the last ``tail`` s of each learning phase after the
    demonstration) the median speed (m/s) and deviation (m), laps and interventions."""
    rows, start = [], 0.0
    for name, duration in run.phases:
        end = start + duration
        rows.append({"phase": name, **window_summary(run, start, end)})
        if name != "demonstration" and duration > tail:
            last = window_summary(run, end - tail, end)
            rows.append({"phase": f"{name}, last {tail:g} s", **last})
        start = end
    return rows


def turn_summary(run: AisleRun) -> dict | None:
    """Crossings taken as commanded without an intervention (``turns`` phase) and the
    control's departures (``control`` phase); ``None`` for runs without those phases."""
    names = [name for name, _ in run.phases]
    if "turns" not in names and "control" not in names:
        return None
    scored = [p for p in run.passages if p["phase"] == "turns"]
    good = [p for p in scored if p["commanded"] == p["taken"] and not p["intervened"]]
    by_turn = {}
    for turn in ("left", "straight", "right"):
        asked = [p for p in scored if p["commanded_turn"] == turn]
        by_turn[turn] = {
            "commanded": len(asked),
            "taken": sum(p["commanded"] == p["taken"] and not p["intervened"] for p in asked),
        }
    summary = {
        "crossings": len(scored),
        "as_commanded": len(good),
        "share": len(good) / len(scored) if scored else math.nan,
        "by_turn": by_turn,
    }
    start = 0.0
    for name, duration in run.phases:
        if name == "control":
            window = window_summary(run, start, start + duration)
            log = run.log
            rows = (log["time"] >= start) & (log["time"] < start + duration)
            summary["control"] = {
                "interventions": window["interventions"],
                "laps": window["laps"],
                "max_deviation": float(log["deviation"][rows].max()) if rows.any() else math.nan,
            }
        start += duration
    return summary


def lap_figures(run: AisleRun, laps: int = 4) -> dict:
    """The protocol's per-lap figures:

    - ``first_laps``: interventions over the first ``laps`` laps after the demonstration
      (whatever phases they fall in), and per lap;
    - for the last phase with SOLAR's speed prior (``feedback`` or ``self-feedback``),
      ``feedback_laps``: the interventions in each whole lap of it, in order;
    - ``speed_ratio``: the learner-only median speed over that phase's last 60 s over the
      teacher's median speed in the demonstration; ``deviation_ratio``: the learner-only
      median deviation there over the learner's own in the autonomous phase.
    """
    log, table = run.log, phase_table(run)
    t = log["time"]
    demonstration = dict(run.phases).get("demonstration", 0.0)
    after = t >= demonstration
    driven = log["progress"][after] - (log["progress"][after][0] if after.any() else 0.0)
    within = driven <= laps * run.lap_length
    counted = int(log["intervention"][after][within].sum())
    covered = float(driven[within][-1]) / run.lap_length if within.any() else 0.0
    figures = {
        "first_laps": {
            "laps": covered,
            "interventions": counted,
            "per_lap": counted / covered if covered > 0 else math.nan,
        }
    }
    rows = {row["phase"]: row for row in table}
    start = 0.0
    for name, duration in run.phases:
        if name in ("feedback", "self-feedback"):
            rows_in = (t >= start) & (t < start + duration)
            lap_index = np.floor(
                (log["progress"][rows_in] - log["progress"][rows_in][0]) / run.lap_length
            ).astype(int)
            whole = int(lap_index.max()) if rows_in.any() else 0  # the last lap is partial
            counts = np.bincount(lap_index, weights=log["intervention"][rows_in], minlength=whole)
            figures["feedback_laps"] = [int(c) for c in counts[:whole]]
            last = rows.get(f"{name}, last 60 s", rows[name])
            teacher = rows.get("demonstration", {}).get("median_speed", math.nan)
            own = rows.get("autonomous", {}).get("learner_median_deviation", math.nan)
            figures["speed_ratio"] = last["learner_median_speed"] / teacher
            figures["deviation_ratio"] = last["learner_median_deviation"] / own
        start += duration
    return figures


def _cell(value: float) -> str:
    return "–" if math.isnan(value) else f"{value:.3f}"


def format_table(run: AisleRun) -> str:
    """Table II as markdown: per phase the medians over the whole phase and over the
    learner's own driving, the teacher's share, laps and interventions."""
    lines = [
        "| phase | time (s) | median speed (m/s) | median deviation (m) "
        "| learner-only speed (m/s) | learner-only deviation (m) | teacher share "
        "| laps | interventions |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in phase_table(run):
        lines.append(
            f"| {row['phase']} | {row['from_s']:.0f}–{row['to_s']:.0f} "
            f"| {row['median_speed']:.3f} | {row['median_deviation']:.3f} "
            f"| {_cell(row['learner_median_speed'])} | {_cell(row['learner_median_deviation'])} "
            f"| {100 * row['teacher_share']:.0f} % | {row['laps']:.2f} | {row['interventions']} |"
        )
    return "\n".join(lines)


def spread(values: Sequence[float], digits: int = 3) -> str:
    """``median (min–max)`` of per-seed values (NaNs left out); ``–`` if none."""
    finite = [v for v in values if not math.isnan(v)]
    if not finite:
        return "–"
    if len(finite) == 1:
        return f"{finite[0]:.{digits}f}"
    low, middle, high = min(finite), float(np.median(finite)), max(finite)
    return f"{middle:.{digits}f} ({low:.{digits}f}–{high:.{digits}f})"


SEED_COLUMNS = (
    ("learner-only speed (m/s)", "learner_median_speed", 1.0, 3),
    ("learner-only deviation (m)", "learner_median_deviation", 1.0, 3),
    ("teacher share (%)", "teacher_share", 100.0, 0),
    ("interventions per lap", "interventions_per_lap", 1.0, 2),
)
"""Table II's cells summarized over seeds: heading, ``window_summary`` key, scale, digits."""


def format_seed_table(runs: Sequence[AisleRun]) -> str:
    """Table II over seeds: per phase, each cell's median over the runs and its range, then
    the per-lap figures (``lap_figures``) the same way."""
    tables = [phase_table(run) for run in runs]
    lines = [
        "| phase | time (s) | " + " | ".join(column[0] for column in SEED_COLUMNS) + " |",
        "|---|---|" + "---:|" * len(SEED_COLUMNS),
    ]
    for k, row in enumerate(tables[0]):
        cells = [
            spread([t[k][key] * scale for t in tables], digits)
            for _, key, scale, digits in SEED_COLUMNS
        ]
        lines.append(
            f"| {row['phase']} | {row['from_s']:.0f}–{row['to_s']:.0f} | "
            + " | ".join(cells)
            + " |"
        )
    figures = [lap_figures(run) for run in runs]
    seeds = ", ".join(str(run.settings.get("seed")) for run in runs)
    lines += [
        "",
        f"Seeds {seeds}; median (range) over them. Interventions per lap over the first "
        f"four laps after the demonstration: "
        f"{spread([f['first_laps']['per_lap'] for f in figures], 2)}.",
    ]
    if all("speed_ratio" in f for f in figures):
        lines[-1] += (
            " Over the last 60 s of the speed-prior phase, the learner-only speed is "
            f"{spread([f['speed_ratio'] for f in figures], 2)}× the teacher's at "
            f"{spread([f['deviation_ratio'] for f in figures], 2)}× the learner's own "
            "autonomous deviation; interventions in its first / last whole lap: "
            + "; ".join(
                f"{f['feedback_laps'][0]} / {f['feedback_laps'][-1]}" if f["feedback_laps"] else "–"
                for f in figures
            )
            + "."
        )
    return "\n".join(lines)


def plot_run(run: AisleRun, path: str | Path, title: str | None = None) -> Path:
    """Fig. 7: deviation and speed over time; below, bands for the driving mode (magenta:
    the teacher drives, blue: autonomous) and the feedback (green: reward, red:
    punishment, magenta: self-feedback, white: none)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = run.log
    t = log["time"]
    fig, (ax_dev, ax_speed, ax_band) = plt.subplots(
        3, 1, figsize=(10, 5.2), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1]}
    )
    ax_dev.plot(t, log["deviation"], lw=0.7, color="tab:blue")
    ax_dev.set_ylabel("deviation (m)")
    ax_speed.plot(t, log["speed"], lw=0.7, color="tab:orange")
    ax_speed.set_ylabel("speed (m/s)")
    start = 0.0
    for name, duration in run.phases:
        for ax in (ax_dev, ax_speed):
            ax.axvline(start, color="0.6", lw=0.6, ls=":")
        ax_dev.text(  # along the phase's start line: short phases' names do not overlap
            start,
            ax_dev.get_ylim()[1] * 0.97,
            f" {name}",
            fontsize=7,
            color="0.3",
            rotation=90,
            va="top",
            ha="left",
        )
        start += duration
    mode = np.where(log["teacher_drives"], 1, 0)
    feedback = np.where(
        log["self_feedback"],
        3,
        np.where(log["feedback"] > 0, 1, np.where(log["feedback"] < 0, 2, 0)),
    )
    from matplotlib.colors import ListedColormap

    dt = float(t[1] - t[0]) if len(t) > 1 else 0.1
    extent = (t[0], t[-1] + dt, 0, 2)
    ax_band.imshow(
        feedback[None, :],
        aspect="auto",
        extent=(extent[0], extent[1], 1, 2),
        cmap=ListedColormap(["white", "green", "red", "magenta"]),
        vmin=0,
        vmax=3,
        interpolation="nearest",
    )
    ax_band.imshow(
        mode[None, :],
        aspect="auto",
        extent=(extent[0], extent[1], 0, 1),
        cmap=ListedColormap(["tab:blue", "magenta"]),
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    ax_band.set_ylim(0, 2)
    ax_band.set_yticks([0.5, 1.5], ["mode", "feedback"])
    ax_band.set_xlabel("time (s)")
    ax_dev.set_title(title or f"{run.learner}: {run.experiment}")
    fig.tight_layout()
    path = Path(path)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def plot_paths(run: AisleRun, path: str | Path, layout: AisleLayout | None = None) -> Path:
    """The driven path over the floor plan, coloured by phase."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = layout or study_floor(run.settings.get("floor", "circuit")).layout
    x0, y0, x1, y1 = layout.hall
    fig, ax = plt.subplots(figsize=(8, 0.5 + 7.5 * (y1 - y0) / (x1 - x0)))
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as DrawnPath

    for polygon in shapely.get_parts(layout.racks):  # rings with holes: one path each
        rings = [polygon.exterior, *polygon.interiors]
        outline = DrawnPath.make_compound_path(*(DrawnPath(np.asarray(r.coords)) for r in rings))
        ax.add_patch(PathPatch(outline, facecolor="0.35", edgecolor="none"))
    log = run.log
    for k, (name, _) in enumerate(run.phases):
        rows = log["phase"] == k
        ax.plot(log["x"][rows], log["y"][rows], lw=0.6, label=name)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{run.learner}: paths by phase")
    fig.tight_layout()
    path = Path(path)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def turn_line(turns: dict) -> str:
    """The turn experiment's result as one sentence."""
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
    return line


def save_run(run: AisleRun, folder: str | Path) -> Path:
    """Write ``log.npz`` and ``run.json`` (settings, passages, Table II, the turn scores)
    of ``run`` into ``folder``; ``AisleRun.load`` reads them back."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with replacing(folder / "log.npz") as partial, open(partial, "xb") as stream:
        np.savez_compressed(stream, **run.log)
    summary = {
        "learner": run.learner,
        "experiment": run.experiment,
        "phases": [list(p) for p in run.phases],
        "lap_length_m": run.lap_length,
        "settings": run.settings,
        "departures": run.departures,
        "table": phase_table(run),
        "turns": turn_summary(run),
        "passages": run.passages,
    }
    atomic_write(folder / "run.json", json.dumps(summary, indent=2))
    return folder


class StudyReport:
    """A study's ``report.md`` in ``folder``, one section per learner's run, rewritten whole
    (atomically) after each run so that an interrupted study keeps the finished ones."""

    def __init__(self, folder: str | Path, experiment: str, command: Sequence[str]) -> None:
        self.folder = Path(folder)
        self.path = self.folder / "report.md"
        self.sections = [
            f"# Aisle protocol: {experiment}",
            "",
            f"Command: `{' '.join(command)}`",
            "",
        ]

    def add(self, run: AisleRun, seeded: bool = False) -> Path:
        """Save ``run`` into ``folder/LEARNER`` (``folder/LEARNER/seed-N`` if ``seeded``)
        with its figures, add its section, rewrite."""
        name = run.learner
        if seeded:
            name = f"{name}/seed-{run.settings['seed']}"
        saved = save_run(run, self.folder / name)
        plot_run(run, saved / "fig7.png", title=f"{name}: {run.experiment}")
        plot_paths(run, saved / "paths.png")
        self.sections += [
            f"## {name}",
            "",
            format_table(run),
            "",
            f"Rack contacts: {run.departures}",
            "",
        ]
        turns = turn_summary(run)
        if turns is not None:
            self.sections += [turn_line(turns), ""]
        self.sections += [
            f"![{name}]({name}/fig7.png)",
            "",
            f"![{name} paths]({name}/paths.png)",
            "",
        ]
        return self._write()

    def add_seeds(self, runs: Sequence[AisleRun]) -> Path:
        """Add the section of one learner's runs over several seeds (``format_seed_table``)."""
        self.sections += [f"## {runs[0].learner} over seeds", "", format_seed_table(runs), ""]
        return self._write()

    def _write(self) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write(self.path, "\n".join(self.sections))
        return self.path
