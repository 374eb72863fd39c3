"""The signal matrix: SIGINT, SIGTERM and SIGKILL, early (while the libraries import) and
mid-run, to pooled and in-process commands (demos, eval, bench) and to the data and
training commands (cache, export, train). Every stop takes under 5 s, ends with the
signal's status (130 for SIGINT, 143 for SIGTERM), says what it kept where it can speak,
and leaves no process behind: workers die with their parent, SIGKILL included, so a
dataset's lock is free again at once.

Real processes and real signals: marked slow (``python -m pytest -m slow``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from forkctl.data import DatasetRecorder

pytestmark = pytest.mark.slow

STOP_WITHIN_S = 5.0


def _session(pid: int) -> list[int]:
    """The processes still alive in the session ``pid`` leads (it and its workers)."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        state, session = fields[0], int(fields[3])
        if session == pid and state != "Z":
            alive.append(int(entry.name))
    return alive


def _commands(tmp: Path, workers: str) -> dict[str, tuple[list[str], Path | None]]:
    """Each command with its arguments, and the dataset it writes (if any)."""
    grid = ["--grid", "domain", "--samples", "400"]  # far more than 8 s of work
    return {
        "demos": (
            ["demos", *grid, "--runs-per-situation", "1", "--resolution", "32"]
            + ["--workers", workers, "--out", str(tmp / "ds")],
            tmp / "ds",
        ),
        "eval": (["eval", "--policy", "mpc", *grid, "--attempts", "3", "--workers", workers], None),
        "bench": (
            ["bench", "--policy", "mpc,stop", "--attempts", "2", "--workers", workers]
            + ["--out", str(tmp / "bench")],
            None,
        ),
    }


def _start(argv: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "forkctl.cli", *argv, "--no-progress"],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own session: what is left of it can be found
    )


def _signal_and_check(argv: list[str], cwd: Path, signum: int, after: float) -> str:
    """Start ``forkctl ARGV``, send ``signum`` to its main process after ``after`` s (as a
    service manager sends it), and check the stop: under 5 s, the signal's status, one
    line and no traceback where it could speak, and no process left of it. Its stderr."""
    process = _start(argv, cwd)
    time.sleep(after)
    assert process.poll() is None, process.communicate()
    os.kill(process.pid, signum)
    sent = time.monotonic()
    _, err = process.communicate(timeout=60)
    took = time.monotonic() - sent
    assert took < STOP_WITHIN_S, f"{argv[0]} took {took:.1f} s to stop"
    assert process.returncode in (128 + signum, -signum), (process.returncode, err)
    if signum != signal.SIGKILL:
        assert "Traceback" not in err, err
        # Only a signal before Python has read forkctl's first lines goes unanswered.
        assert "interrupted" in err or process.returncode == -signum, err
    deadline = time.monotonic() + 2.0  # the workers' watchdog looks twice a second
    while _session(process.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _session(process.pid) == [], f"processes outlived {argv[0]}"
    return err


@pytest.mark.parametrize("when", ["early", "mid"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
@pytest.mark.parametrize("workers", ["0", "2"])
@pytest.mark.parametrize("command", ["demos", "eval", "bench"])
def test_a_signal_stops_the_command_at_once_and_leaves_no_process(
    tmp_path, command, workers, signum, when
):
    argv, dataset = _commands(tmp_path, workers)[command]
    err = _signal_and_check(argv, tmp_path, signum, 0.3 if when == "early" else 8.0)
    if dataset is not None and (dataset / "dataset.json").exists():
        DatasetRecorder(root=dataset).close()  # the lock is free: a new writer opens it
        if signum != signal.SIGKILL and when == "mid":
            kept = len(json.loads((dataset / "dataset.json").read_text())["runs"])
            assert f"kept the {kept} runs" in err, err


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """57 demonstrations at the camera's full size: work enough for the data commands."""
    root = tmp_path_factory.mktemp("signals") / "known"
    argv = ["demos", "--grid", "known", "--runs-per-situation", "1", "--out", str(root)]
    subprocess.run([sys.executable, "-m", "forkctl.cli", *argv, "--no-progress"], check=True)
    return root


@pytest.mark.parametrize("when", ["early", "mid"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
@pytest.mark.parametrize("command", ["cache", "export", "train"])
def test_a_signal_stops_a_data_or_training_command_and_leaves_nothing_half_written(
    tmp_path, recorded, command, signum, when
):
    out = tmp_path / "out"
    argv = {
        "cache": ["cache", str(recorded), "--rebuild", "--workers", "0"],
        "export": ["export", str(recorded), "--format", "robomimic", "--out", str(out)],
        "train": ["train", str(recorded), "--out", str(out), "--epochs", "30"],
    }[command]
    _signal_and_check(argv, tmp_path, signum, 0.3 if when == "early" else 3.0)
    if command == "export":  # written whole or not at all: no export under its name
        from forkctl.files import user_entries

        assert not out.exists() or user_entries(out) == []
        if out.exists():  # a killed export's staging is cleared by the next one
            subprocess.run(
                [sys.executable, "-m", "forkctl.cli", *argv, "--no-progress"], check=True
            )
            assert [p.name for p in out.iterdir()] == ["forkctl.hdf5"]
