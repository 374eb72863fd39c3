"""Teleoperation, headless: SDL's dummy video driver and injected events."""

import pytest

pygame = pytest.importorskip("pygame")

from forkctl import KNOWN, KinematicSim  # noqa: E402
from forkctl.data import DatasetRecorder, read_run  # noqa: E402
from forkctl.data.teleop import TeleopSession, headless  # noqa: E402
from forkctl.sim.camera import TopViewCamera  # noqa: E402


@pytest.fixture
def session(tmp_path):
    headless()
    dataset = DatasetRecorder(root=tmp_path / "ds")
    s = TeleopSession(
        KinematicSim(camera=TopViewCamera(resolution=32)), KNOWN[:3], dataset, scale=2
    )
    yield s
    s.close()


def joy_axis(axis, value):
    return pygame.event.Event(pygame.JOYAXISMOTION, axis=axis, value=value, joy=0, instance_id=0)


def joy_button(button):
    return pygame.event.Event(pygame.JOYBUTTONDOWN, button=button, joy=0, instance_id=0)


def key(kind, k):
    return pygame.event.Event(kind, key=k, mod=0, unicode="", scancode=0)


def test_gamepad_drives_records_and_saves_then_resets(session):
    session.step([joy_button(0), joy_axis(1, -0.8), joy_axis(0, -0.5)])  # A: record; stick
    assert session.command().speed == pytest.approx(0.8)
    assert session.command().steer == pytest.approx(0.5)  # stick left → left turn
    for _ in range(8):  # the first step only showed the start
        session.step([])
    moved = session.observation.twist.linear
    session.step([joy_button(2)])  # X: save
    assert moved > 0.1
    runs = session.dataset.runs
    assert len(runs) == 1 and runs[0]["length"] == 8 and runs[0]["policy"] == "human"
    data = read_run(session.dataset.root / "run_0001")
    assert data.commands[0] == pytest.approx([0.8, 0.5])
    assert session.state.situation == KNOWN[1] and session.observation.time == 0.0  # reset


def test_discard_leaves_the_dataset_unchanged(session):
    session.step([key(pygame.KEYDOWN, pygame.K_r), key(pygame.KEYDOWN, pygame.K_UP)])
    for _ in range(4):
        session.step([])
    assert session.command().speed == 0.5
    session.step([key(pygame.KEYDOWN, pygame.K_BACKSPACE)])
    assert session.dataset.runs == [] and session.state.discarded == 1
    assert not any((session.dataset.root / ".partial").iterdir())
    session.step([key(pygame.KEYUP, pygame.K_UP), key(pygame.KEYDOWN, pygame.K_LEFT)])
    assert session.command().speed == 0.0 and session.command().steer == 1.0


def test_deadzone_and_quit(session):
    session.step([joy_axis(1, 0.05), joy_axis(0, 0.03)])
    assert session.command().speed == 0.0 and session.command().steer == 0.0
    session.step([key(pygame.KEYDOWN, pygame.K_ESCAPE)])
    assert session.state.quit
