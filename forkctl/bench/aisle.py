"""SOLAR's own experiment in a warehouse: learn aisle following online from a minute of
demonstration, drive faster than the teacher through priors and feedback, and choose the
turn at crossings.

One continuous drive on an ``AisleSim`` through phases (SOLAR IV, Fig. 7, Table II):

- ``demonstration``: the teacher (pure pursuit on the aisle centre, at a set speed)
  drives; the learner learns from every frame.
- ``autonomous``: the learner drives. A supervisor watches the deviation from the ideal
  line and takes over when it exceeds ``takeover`` m (a counted intervention), as the
  paper's human does; while the teacher drives, the learner learns from it again; the
  teacher hands back once the truck has been within ``release`` m of the line for
  ``hold`` s.
- ``feedback``: as autonomous, with SOLAR's relative prior towards higher speed and the
  supervisor's performance feedback computed from the deviation: punishment when the
  truck tends to leave the aisle (deviation above ``warn`` m and growing), reward when it
  drives along the ideal line (within ``good`` m); the reward re-learns the speed-biased
  prediction, so the mapping moves towards higher speed.
- ``self-feedback``: as autonomous, with the speed prior and SOLAR's self-feedback by
  predictive coding instead of the supervisor's feedback.
- ``turns``: the route's turn command at the coming crossing is the learner's absolute
  steer prior (a navigation system's), and each crossing passage is scored.
- ``control``: the paper's control for turn priors: off the crossings the prior asks
  for the opposite of the coming corner's turn; the truck must stay in the aisle.

Learners without feedback (qHebb, the CNN) drive the feedback phases unchanged; that is
the paper's control. The CNN baseline trains in batch when the demonstration ends.
Everything is logged per control step (``AisleRun.log``); ``phase_table`` gives Table II,
``plot_run`` Fig. 7.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from forkctl.bench.registry import AISLE_LEARNERS, AISLE_TEACHERS
from forkctl.rollout import Episode
from forkctl.sim.aisle import AisleSim
from forkctl.types import Command, Observation
from forkctl.world.aisles import (
    AisleLayout,
    CycleRoute,
    Navigator,
    RandomRoute,
    default_warehouse,
)

PHASES = ("demonstration", "autonomous", "feedback", "self-feedback", "turns", "control")

EXPERIMENTS: dict[str, tuple[tuple[str, float], ...]] = {
    "feedback": (("demonstration", 60.0), ("autonomous", 120.0), ("feedback", 300.0)),
    "self-feedback": (("demonstration", 60.0), ("autonomous", 120.0), ("self-feedback", 480.0)),
    "turns": (("demonstration", 600.0), ("turns", 600.0), ("control", 300.0)),
}
"""The protocols by name: the paper's Fig. 7a/b (``feedback``), Fig. 7c (``self-feedback``)
and the turn-choice experiment (``turns``); phase names and durations in s."""

LAP = ("SW", "A", "SE", "NE", "B", "NW")
"""The default circuit: counter-clockwise round the outer aisles, straight at both crossings."""

_OPPOSITE = {"left": "right", "right": "left", "straight": "left"}


@dataclass(frozen=True)
class Supervisor:
    """The supervisor's rules: when it takes over, when it hands back, what feedback it gives.

    Attributes:
        takeover: deviation that makes the teacher take over (an intervention), m.
        release: the teacher hands back once within this deviation ...
        hold: ... for this long, s.
        good: deviation below which the feedback is a reward, m.
        warn: deviation above which a growing deviation is punished, m.
        reward, punishment: the feedback's strengths.
        speed_bias: SOLAR's relative speed prior in the feedback phases, normalized speed
            added to the represented speed (eq. 4).
    """

    takeover: float = 0.4
    release: float = 0.15
    hold: float = 1.0
    good: float = 0.12
    warn: float = 0.3
    reward: float = 1.0
    punishment: float = 1.0
    speed_bias: float = 0.05

    def feedback(self, deviation: float, previous: float) -> float:
        """``+reward``, ``−punishment`` or 0 for a deviation (m) and the last step's."""
        if deviation > self.warn and deviation > previous:
            return -self.punishment
        if deviation < self.good:
            return self.reward
        return 0.0


@dataclass
class AisleLog:
    """Per control step: the drive's record."""

    time: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    teacher_drives: list[bool] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    deviation: list[float] = field(default_factory=list)
    feedback: list[float] = field(default_factory=list)
    self_feedback: list[bool] = field(default_factory=list)
    intervention: list[bool] = field(default_factory=list)
    on_aisle: list[bool] = field(default_factory=list)
    progress: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(values) for name, values in asdict(self).items()}


class SupervisedDrive:
    """The protocol's driver (a privileged ``Policy``): picks teacher or learner per step,
    teaches, supervises, gives feedback and logs. Built by ``run_aisle``."""

    uses_privileged = True

    def __init__(
        self,
        learner,
        teacher,
        navigator: Navigator,
        phases: Sequence[tuple[str, float]],
        supervisor: Supervisor,
        control_period: float,
    ) -> None:
        self.learner, self.teacher, self.navigator = learner, teacher, navigator
        self.phases = list(phases)
        self.ends = np.cumsum([duration for _, duration in phases])
        self.supervisor, self.period = supervisor, control_period
        self.log = AisleLog()
        self.passages: list[dict] = []
        self._phase = -1
        self._teacher_in_control = False
        self._calm = 0.0
        self._previous_deviation = 0.0
        self._previous_pose = None
        self._piece_intervened = False
        self._base_config = getattr(learner, "config", None)

    def reset(self) -> None:
        self.learner.reset()
        self.teacher.reset()

    def _enter(self, phase: int) -> None:
        name = self.phases[phase][0]
        if self._phase >= 0 and self.phases[self._phase][0] == "demonstration":
            end = getattr(self.learner, "end_demonstration", None)
            if end is not None:
                end()
                self.learner.reset()
        self._phase = phase
        if self._base_config is not None and hasattr(self._base_config, "speed_bias"):
            biased = name in ("feedback", "self-feedback")
            self.learner.config = replace(
                self._base_config,
                speed_bias=self.supervisor.speed_bias if biased else 0.0,
                self_feedback=name == "self-feedback",
            )

    def act(self, observation: Observation) -> Command:
        time = observation.time
        phase = min(
            int(np.searchsorted(self.ends, time + 1e-9, side="right")), len(self.phases) - 1
        )
        if phase != self._phase:
            self._enter(phase)
        name = self.phases[phase][0]
        truck = observation.privileged.truck
        state = self.navigator.update(truck)
        if state.passage is not None:
            self.passages.append(
                {
                    "phase": name,
                    "time": time,
                    **asdict(state.passage),
                    "intervened": self._piece_intervened,
                }
            )
            self._piece_intervened = False
        deviation = state.deviation
        intervention = False
        if name == "demonstration":
            teacher_drives = True
        else:
            if not self._teacher_in_control and deviation > self.supervisor.takeover:
                self._teacher_in_control, self._calm, intervention = True, 0.0, True
                self._piece_intervened = True
            elif self._teacher_in_control:
                self._calm = (
                    self._calm + self.period if deviation < self.supervisor.release else 0.0
                )
                if self._calm >= self.supervisor.hold:
                    self._teacher_in_control = False
                    self.learner.reset()
            teacher_drives = self._teacher_in_control
        blind = observation.without_privileged()
        reward, self_feedback = 0.0, False
        if teacher_drives:
            command = self.teacher.act(observation)
            self.learner.learn(blind, command)
        else:
            if hasattr(self.learner, "turn_prior"):
                self.learner.turn_prior = self._prior(name, state)
            before = getattr(self.learner, "feedback_steps", 0)
            command = self.learner.act(blind)
            if name == "feedback" and hasattr(self.learner, "feedback"):
                reward = self.supervisor.feedback(deviation, self._previous_deviation)
                self.learner.feedback(reward)
            self_feedback = (
                name == "self-feedback" and getattr(self.learner, "feedback_steps", 0) > before
            )
        speed = 0.0
        if self._previous_pose is not None:
            speed = (
                math.hypot(truck.x - self._previous_pose.x, truck.y - self._previous_pose.y)
                / self.period
            )
        self._previous_pose = truck
        self._previous_deviation = deviation
        log = self.log
        log.time.append(time)
        log.phase.append(phase)
        log.teacher_drives.append(teacher_drives)
        log.speed.append(speed)
        log.deviation.append(deviation)
        log.feedback.append(reward)
        log.self_feedback.append(self_feedback)
        log.intervention.append(intervention)
        log.progress.append(state.progress)
        log.x.append(truck.x)
        log.y.append(truck.y)
        return command

    def _prior(self, phase: str, state) -> str | None:
        if phase == "turns":
            return state.turn_command
        if phase == "control":
            if state.turn_command is not None:
                return state.turn_command
            return _OPPOSITE[state.piece.turn]
        return None


@dataclass
class AisleRun:
    """One protocol run: its settings, per-step log, crossing passages and summary."""

    learner: str
    experiment: str
    phases: tuple[tuple[str, float], ...]
    log: dict[str, np.ndarray]
    passages: list[dict]
    lap_length: float
    settings: dict
    departures: int

    def save(self, folder: str | Path) -> Path:
        """Write ``log.npz``, ``run.json`` (settings, passages, table) into ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folder / "log.npz", **self.log)
        summary = {
            "learner": self.learner,
            "experiment": self.experiment,
            "phases": [list(p) for p in self.phases],
            "lap_length_m": self.lap_length,
            "settings": self.settings,
            "departures": self.departures,
            "table": phase_table(self),
            "turns": turn_summary(self),
            "passages": self.passages,
        }
        (folder / "run.json").write_text(json.dumps(summary, indent=2))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> AisleRun:
        folder = Path(folder)
        summary = json.loads((folder / "run.json").read_text())
        with np.load(folder / "log.npz") as data:
            log = {k: data[k] for k in data.files}
        return cls(
            summary["learner"],
            summary["experiment"],
            tuple((name, float(d)) for name, d in summary["phases"]),
            log,
            summary["passages"],
            summary["lap_length_m"],
            summary["settings"],
            summary["departures"],
        )


def run_aisle(
    learner: str = "solar",
    experiment: str = "feedback",
    phases: Sequence[tuple[str, float]] | None = None,
    vehicle: str = "kinematic",
    teacher: str = "pursuit",
    teacher_speed: float = 0.35,
    supervisor: Supervisor = Supervisor(),
    layout: AisleLayout | None = None,
    seed: int = 0,
    learner_options: dict | None = None,
    calibration_views: int = 300,
    progress: bool = True,
    teacher_options: dict | None = None,
) -> AisleRun:
    """Run one protocol (``EXPERIMENTS[experiment]`` unless ``phases`` are given) with a
    fresh ``learner`` (an ``AISLE_LEARNERS`` name) on ``vehicle``. ``learner_options``
    and ``teacher_options`` go to their factories (e.g. ``{"gamma": 0.001}``,
    ``{"lookahead": 0.8}``)."""
    phases = tuple(phases or EXPERIMENTS[experiment])
    for name, duration in phases:
        if name not in PHASES:
            raise ValueError(f"unknown phase {name!r}; phases are {PHASES}")
        if not duration > 0:
            raise ValueError(f"phase {name!r} needs a positive duration, got {duration}")
    layout = layout or default_warehouse()
    if any(name in ("turns", "control") for name, _ in phases):
        route = RandomRoute(layout, seed=seed, balanced=True)
        start = route.start
        lap_length = CycleRoute(layout, LAP).lap_length
    else:
        route = CycleRoute(layout, LAP)
        start, lap_length = route.start, route.lap_length
    navigator = Navigator(layout, route, start)
    total = float(sum(d for _, d in phases))
    sim = AisleSim(vehicle, layout=layout, duration=total)
    factory = AISLE_LEARNERS.resolve(learner)
    options = dict(learner_options or {})
    if not progress and learner == "cnn-lstm":
        options.setdefault("progress", False)
    student = factory(**options)
    if hasattr(student, "calibrate"):  # the input coding's ranges, from unlabelled views
        student.calibrate(sim.random_views(calibration_views, seed=seed))
    guide = AISLE_TEACHERS.resolve(teacher)(
        navigator, speed=teacher_speed, **dict(teacher_options or {})
    )
    drive = SupervisedDrive(student, guide, navigator, phases, supervisor, sim.inner.control_period)
    episode = Episode(drive, sim, navigator.start_pose, seed)
    steps = int(round(total / sim.inner.control_period))
    try:
        with tqdm(
            total=steps, desc=f"aisle {learner} {experiment}", unit="step", disable=not progress
        ) as bar:
            while not episode.done:
                episode.step()
                bar.update()
    finally:
        sim.close()
    settings = {
        "vehicle": vehicle,
        "teacher": teacher,
        "teacher_speed": teacher_speed,
        "teacher_options": dict(teacher_options or {}),
        "supervisor": asdict(supervisor),
        "seed": seed,
        "learner_options": {k: v for k, v in options.items() if k != "progress"},
        "learner_config": asdict(student.config)
        if hasattr(student, "config") and hasattr(student.config, "__dataclass_fields__")
        else None,
    }
    return AisleRun(
        learner,
        experiment,
        phases,
        drive.log.arrays(),
        drive.passages,
        lap_length,
        settings,
        sim.departures,
    )


# -- results --------------------------------------------------------------------------------
def window_summary(run: AisleRun, start: float, end: float) -> dict:
    """Over ``start ≤ t < end`` (s): median speed and deviation, laps, interventions (and
    per lap) and the teacher's share of the driving."""
    log = run.log
    t = log["time"]
    rows = (t >= start) & (t < end)
    progress = log["progress"][rows]
    laps = (progress[-1] - progress[0]) / run.lap_length if rows.any() else 0.0
    interventions = int(log["intervention"][rows].sum())
    return {
        "from_s": start,
        "to_s": end,
        "median_speed": float(np.median(log["speed"][rows])) if rows.any() else math.nan,
        "median_deviation": float(np.median(log["deviation"][rows])) if rows.any() else math.nan,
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


def format_table(run: AisleRun) -> str:
    """Table II as markdown."""
    lines = [
        "| phase | time (s) | median speed (m/s) | median deviation (m) | laps | interventions |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for row in phase_table(run):
        lines.append(
            f"| {row['phase']} | {row['from_s']:.0f}–{row['to_s']:.0f} | {row['median_speed']:.3f} "
            f"| {row['median_deviation']:.3f} | {row['laps']:.2f} | {row['interventions']} |"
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
        ax_dev.text(start + 2, ax_dev.get_ylim()[1] * 0.92, name, fontsize=7, color="0.3")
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
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_paths(run: AisleRun, path: str | Path, layout: AisleLayout | None = None) -> Path:
    """The driven path over the floor plan, coloured by phase."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = layout or default_warehouse()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    racks = layout.racks
    for polygon in getattr(racks, "geoms", [racks]):
        x, y = polygon.exterior.xy
        ax.fill(x, y, color="0.35")
    log = run.log
    for k, (name, _) in enumerate(run.phases):
        rows = log["phase"] == k
        ax.plot(log["x"][rows], log["y"][rows], lw=0.6, label=name)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{run.learner}: paths by phase")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
