"""Teleoperation: a human drives the simulated truck from the top view and records runs.

The paper's demonstrations were driven with a gamepad (section 3.1). ``forkctl teleop``
opens a pygame window with the camera's top view and a status line, and drives at the
command rate (10 Hz) in real time.

Gamepad (SDL joystick): left stick vertical → speed, left stick horizontal → steer
(left is positive, turning left); buttons ``A`` (0) start/stop recording, ``B`` (1)
discard the run, ``X`` (2) save it, ``Y`` (3) reset to the next situation.

Keyboard: arrows or W/A/S/D drive (speed ±0.5, with Shift ±1; steer ±1), ``R``
start/stop recording, ``Enter`` save, ``Backspace`` discard, ``N`` next situation,
``Esc`` quit.

A saved run is added to the dataset and the simulator resets to the next situation; a
run stays pending when the drive ends (success, collision, timeout) until it is saved
or discarded. Quitting with a run pending discards it. The session is testable headless
(``SDL_VIDEODRIVER=dummy``) by posting events; ``TeleopSession.step`` does one control
step without the real-time clock.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from forkctl.data.recorder import DatasetRecorder, RunRecorder
from forkctl.interface import Vehicle
from forkctl.rollout import Episode, EpisodeStep
from forkctl.types import CONTROL_RATE_HZ, Command, Observation, Outcome
from forkctl.world.situations import Situation

BUTTON_RECORD, BUTTON_DISCARD, BUTTON_SAVE, BUTTON_RESET = 0, 1, 2, 3
AXIS_STEER, AXIS_SPEED = 0, 1


@dataclass
class TeleopState:
    """What the session shows in its status line."""

    situation: Situation
    recording: bool = False
    outcome: Outcome = Outcome.RUNNING
    saved: int = 0
    discarded: int = 0
    quit: bool = False


class TeleopSession:
    """A window, a vehicle, an input device and (optionally) a dataset to record into.

    The human is the ``Policy`` of a ``forkctl.rollout.Episode``: each ``step`` drives the
    episode one control period with the command the input device asks for.

    Args:
        vehicle: the simulator (with a camera: the window shows ``observation.image``).
        situations: start situations, cycled through on reset.
        dataset: where saved runs go; ``None`` drives without recording.
        scale: window pixels per image pixel.
        deadzone: stick values below this count as zero.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        situations: Sequence[Situation],
        dataset: DatasetRecorder | None = None,
        scale: int = 4,
        deadzone: float = 0.08,
        seed: int = 0,
    ) -> None:
        import pygame

        self.pygame = pygame
        pygame.init()
        self.vehicle, self.dataset, self.scale, self.deadzone = vehicle, dataset, scale, deadzone
        self._situations = itertools.cycle(situations)
        self._seeds = itertools.count(seed)
        self._axes = {AXIS_SPEED: 0.0, AXIS_STEER: 0.0}
        self._keys: set[int] = set()
        self._run: RunRecorder | None = None
        self._seed = 0
        self.joysticks = [pygame.joystick.Joystick(k) for k in range(pygame.joystick.get_count())]
        self.state = TeleopState(next(self._situations))
        self.observation = self._reset(self.state.situation)
        height, width = self.observation.image.shape[:2]
        self.screen = pygame.display.set_mode((width * scale, height * scale + 24))
        pygame.display.set_caption("forkctl teleop")
        self.font = pygame.font.Font(None, 22)

    # ----- input ---------------------------------------------------------------------
    def command(self) -> Command:
        """The command the current stick position and held keys ask for."""
        pg = self.pygame
        speed = -self._axes[AXIS_SPEED]  # SDL: stick up is negative
        steer = -self._axes[AXIS_STEER]  # SDL: stick left is negative; left turn is +steer
        speed, steer = (0.0 if abs(v) < self.deadzone else v for v in (speed, steer))
        gain = 1.0 if self._keys & {pg.K_LSHIFT, pg.K_RSHIFT} else 0.5
        if self._keys & {pg.K_UP, pg.K_w}:
            speed = gain
        if self._keys & {pg.K_DOWN, pg.K_s}:
            speed = -gain
        if self._keys & {pg.K_LEFT, pg.K_a}:
            steer = 1.0
        if self._keys & {pg.K_RIGHT, pg.K_d}:
            steer = -1.0
        return Command(float(np.clip(speed, -1, 1)), float(np.clip(steer, -1, 1)))

    def handle(self, events: Iterable) -> None:
        """Apply pygame events: sticks, buttons, keys, window close."""
        pg = self.pygame
        for event in events:
            if event.type == pg.QUIT:
                self.state.quit = True
            elif event.type == pg.JOYAXISMOTION and event.axis in self._axes:
                self._axes[event.axis] = float(event.value)
            elif event.type == pg.JOYBUTTONDOWN:
                action = {
                    BUTTON_RECORD: self.toggle_recording,
                    BUTTON_DISCARD: self.discard,
                    BUTTON_SAVE: self.save,
                    BUTTON_RESET: self.next_situation,
                }.get(event.button)
                if action:
                    action()
            elif event.type == pg.JOYDEVICEADDED:
                self.joysticks.append(pg.joystick.Joystick(event.device_index))
            elif event.type == pg.KEYDOWN:
                self._keys.add(event.key)
                action = {
                    pg.K_r: self.toggle_recording,
                    pg.K_RETURN: self.save,
                    pg.K_BACKSPACE: self.discard,
                    pg.K_n: self.next_situation,
                    pg.K_ESCAPE: self.quit,
                }.get(event.key)
                if action:
                    action()
            elif event.type == pg.KEYUP:
                self._keys.discard(event.key)

    # ----- recording -----------------------------------------------------------------
    def toggle_recording(self) -> None:
        """Start recording the run from here, or pause it (the run stays pending)."""
        if self.dataset is None:
            return
        if self._run is None:
            self._run = self.dataset.new_run(self.state.situation, self._seed, "human")
        self.state.recording = not self.state.recording

    def save(self) -> None:
        """Add the pending run to the dataset, then reset to the next situation."""
        if self._run is not None and self._run.steps:
            outcome = self.state.outcome
            self._run.save((outcome if outcome is not Outcome.RUNNING else Outcome.TIMEOUT).value)
            self.state.saved += 1
            self._run = None
            self.state.recording = False
            self.next_situation()

    def discard(self) -> None:
        """Drop the pending run; the dataset stays as it was."""
        if self._run is not None:
            self._run.discard()
            self.state.discarded += 1
        self._run = None
        self.state.recording = False

    def next_situation(self) -> None:
        self.discard_silently()
        self.state.situation = next(self._situations)
        self.observation = self._reset(self.state.situation)

    def discard_silently(self) -> None:
        if self._run is not None:
            self._run.discard()
        self._run, self.state.recording = None, False

    def quit(self) -> None:
        self.state.quit = True

    def _reset(self, situation: Situation) -> Observation:
        self._seed = next(self._seeds)
        self.state.outcome = Outcome.RUNNING
        self._fresh = True  # show the new start before driving on
        self.episode = Episode(self, self.vehicle, situation, self._seed, on_step=[self._record])
        return self.episode.observation

    # ----- the human as a Policy of the episode ----------------------------------------
    def reset(self) -> None:
        """Nothing to clear: the human's state is the input device's."""

    def act(self, observation: Observation) -> Command:
        """The command the input device asks for now."""
        return self.command()

    def _record(self, step: EpisodeStep) -> None:
        if self.state.recording and self._run is not None:
            self._run.record_step(step)

    # ----- loop ----------------------------------------------------------------------
    def step(self, events: Iterable | None = None) -> None:
        """Handle ``events`` (default: pygame's queue), advance one control step, draw."""
        pg = self.pygame
        self.handle(pg.event.get() if events is None else events)
        if self.state.quit:
            return
        if self.state.outcome is Outcome.RUNNING and not self._fresh:
            result = self.episode.step()
            self.observation = result.observation
            if result.done:
                self.state.outcome = result.outcome
        self._fresh = False
        self.draw()

    def draw(self) -> None:
        pg = self.pygame
        image = np.ascontiguousarray(np.swapaxes(self.observation.image, 0, 1))
        surface = pg.surfarray.make_surface(image)
        size = (surface.get_width() * self.scale, surface.get_height() * self.scale)
        self.screen.fill((20, 20, 20))
        self.screen.blit(pg.transform.scale(surface, size), (0, 0))
        state = self.state
        text = (
            f"{'REC' if state.recording else '---'}  {state.situation}  "
            f"{state.outcome.value}  saved {state.saved}  discarded {state.discarded}  "
            f"v {self.observation.twist.linear:+.2f} m/s"
        )
        colour = (230, 60, 60) if state.recording else (220, 220, 220)
        self.screen.blit(self.font.render(text, True, colour), (6, size[1] + 4))
        pg.display.flip()

    def run(self, rate_hz: float = CONTROL_RATE_HZ) -> TeleopState:
        """Drive in real time until the window is closed or Esc; returns the final state."""
        clock = self.pygame.time.Clock()
        try:
            while not self.state.quit:
                self.step()
                clock.tick(rate_hz)
        finally:
            self.close()
        return self.state

    def close(self) -> None:
        self.discard_silently()
        self.pygame.quit()


def headless() -> None:
    """Select SDL's dummy video and audio drivers (tests, machines without a screen)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
