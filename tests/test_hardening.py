"""Bad input, interrupts and damaged files: each finding of a hostile review, pinned.

The numbers in the test names follow the README's "What forkctl guarantees": code from
checkpoints, interrupts, the solver cache, non-finite input, imported gaps, damage
inside bags, concurrent writers, confined paths, outputs, half states; then the
one-line user-error convention, driven through every subcommand.
"""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from rosbags.rosbag2 import Writer

from forkctl import KNOWN, Command, KinematicSim
from forkctl.bench.baselines import StopPolicy
from forkctl.cli import main
from forkctl.data import BagError, DatasetRecorder, read_run
from forkctl.data.cache import Preprocess, open_cache
from forkctl.data.demos import record_demonstrations
from forkctl.data.importer import BagMapping, import_bag
from forkctl.data.reader import TYPESTORE
from forkctl.data.recorder import DatasetError, DatasetLockedError
from forkctl.kinematics.actuators import ControllerLayer
from forkctl.kinematics.params import ForkliftParams
from forkctl.pool import InProcessExecutor
from forkctl.types import CheckpointError, UserError

ROOT = Path(__file__).resolve().parents[1]
_T = TYPESTORE.types


def _one_line_error(capsys, code: int, expected: str = "") -> str:
    """Assert the user-error convention: status 2, one stderr line, no traceback."""
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert expected in err, err
    return err


def _small_dataset(root: Path, runs: int = 2, steps: int = 8) -> DatasetRecorder:
    """A dataset of ``runs`` short scripted runs with 32² images."""
    from forkctl.sim.camera import TopViewCamera

    recorder = DatasetRecorder(root=root)
    sim = KinematicSim(camera=TopViewCamera(resolution=32))
    for r in range(runs):
        observation = sim.reset(KNOWN[r], seed=r)
        with recorder.new_run(KNOWN[r], r, "scripted") as run:
            for k in range(steps):
                command = Command(0.4, 0.1 * k)
                run.record(observation, command)
                observation = sim.step(command).observation
            run.save("timeout")
    recorder.close()
    return recorder


# -- 1. no code runs from a checkpoint ---------------------------------------------------------


def test_1_a_hebbian_file_with_pickled_objects_is_refused(tmp_path, capsys):
    evil = tmp_path / "evil.npz"
    np.savez(evil, config=np.array([print], dtype=object), linkage=np.zeros(3), updates=0)
    from forkctl.learning.hebbian import HebbianPolicy

    with pytest.raises(CheckpointError, match="not a forkctl Hebbian learner"):
        HebbianPolicy.load(evil)
    code = main(["eval", "--policy", "qhebb", "--checkpoint", str(evil), "--workers", "0"])
    _one_line_error(capsys, code, "evil.npz")


def test_1_a_damaged_onnx_file_is_refused_with_its_name(tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(os.urandom(2000))
    code = main(["eval", "--policy", "onnx", "--checkpoint", str(bad), "--workers", "0"])
    _one_line_error(capsys, code, "bad.onnx: not a forkctl ONNX export")


# -- 2. an interrupt keeps every finished run --------------------------------------------------


class _InterruptOnReset:
    """A vehicle that is interrupted (as by Ctrl-C) when the ``at``-th run starts."""

    def __init__(self, at: int) -> None:
        self.sim, self.at, self.resets = KinematicSim(render=False, timeout=0.5), at, 0

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def reset(self, situation, seed=0, start=None):
        self.resets += 1
        if self.resets == self.at:
            raise KeyboardInterrupt
        return self.sim.reset(situation, seed, start)

    def step(self, command):
        return self.sim.step(command)


def test_2_an_interrupt_keeps_the_runs_finished_before_it(tmp_path):
    dataset = DatasetRecorder(root=tmp_path / "ds")
    vehicle = _InterruptOnReset(at=3)
    episodes = [(KNOWN[k], 0) for k in range(5)]
    with pytest.raises(KeyboardInterrupt):
        record_demonstrations(
            StopPolicy,
            lambda: vehicle,
            episodes,
            dataset,
            executor=InProcessExecutor(),
            save_failures=True,
            progress=False,
        )
    index = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert [run["number"] for run in index["runs"]] == [1, 2]
    for run in index["runs"]:
        assert len(read_run(tmp_path / "ds" / run["path"])) == run["length"] == 5
    assert not list((tmp_path / "ds" / ".partial").iterdir())


def _wait_for_runs(index: Path, count: int, process, limit: float = 180.0) -> None:
    start = time.monotonic()
    while time.monotonic() - start < limit:
        if index.exists() and len(json.loads(index.read_text())["runs"]) >= count:
            return
        assert process.poll() is None, process.communicate()
        time.sleep(0.2)
    raise AssertionError(f"no {count} runs listed after {limit} s")


def _forkctl(*argv: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "forkctl.cli", *argv],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize(("workers", "signum"), [("0", signal.SIGINT), ("2", signal.SIGTERM)])
def test_2_ctrl_c_or_sigterm_stops_demos_at_once_and_keeps_the_finished_runs(
    tmp_path, workers, signum
):
    out = tmp_path / "ds"
    process = _forkctl(
        "demos",
        "--grid",
        "domain",
        "--samples",
        "12",
        "--runs-per-situation",
        "1",
        "--resolution",
        "32",
        "--workers",
        workers,
        "--no-progress",
        "--out",
        str(out),
        cwd=tmp_path,
    )
    _wait_for_runs(out / "dataset.json", 1, process)
    process.send_signal(signum)
    sent = time.monotonic()
    _, err = process.communicate(timeout=60)
    assert process.returncode == 128 + signum, err  # 130 for SIGINT, 143 for SIGTERM
    assert time.monotonic() - sent < 20, "the command did not stop promptly"
    assert "kept the" in err and "Traceback" not in err
    listed = json.loads((out / "dataset.json").read_text())["runs"]
    assert 1 <= len(listed) < 12
    for run in listed:
        assert len(read_run(out / run["path"])) == run["length"]
    on_disk = sorted(p.name for p in out.glob("run_*"))
    assert on_disk == sorted(run["path"] for run in listed)
    with (
        pytest.warns(UserWarning, match="unfinished")
        if any((out / ".partial").glob("*"))
        else _no_warning()
    ):
        DatasetRecorder(root=out).close()  # the next open cleans what the interrupt left
    assert not list((out / ".partial").glob("*"))


class _no_warning:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_2_an_interrupt_that_surfaces_as_another_error_still_says_what_was_kept(capsys):
    """A signal that lands inside a C call may come out as, e.g., ``SystemError``."""
    from forkctl import signals
    from forkctl.cli.options import on_interrupt as _on_interrupt

    with pytest.raises(ValueError):  # no interrupt: an error stays the error
        with _on_interrupt(lambda: "kept the 3 runs"):
            raise ValueError("a bug")
    assert "kept" not in capsys.readouterr().err
    with pytest.raises(KeyboardInterrupt), signals.interruptible():
        signals._INTERRUPTED.set()  # what the signal handler does first
        with _on_interrupt(lambda: "kept the 3 runs"):
            raise SystemError("error return without exception set")
    assert "interrupted: kept the 3 runs" in capsys.readouterr().err


def test_2_ctrl_c_stops_an_in_process_evaluation_at_once(tmp_path):
    process = _forkctl(
        "eval",
        "--policy",
        "mpc",
        "--attempts",
        "20",  # about a minute of runs: still driving when the signal comes
        "--workers",
        "0",
        "--no-progress",
        cwd=tmp_path,
    )
    time.sleep(20)  # started, and driving
    assert process.poll() is None
    process.send_signal(signal.SIGINT)
    sent = time.monotonic()
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130 and time.monotonic() - sent < 15, err
    assert "interrupted" in err and "Traceback" not in err


# -- 3. the compiled-solver cache --------------------------------------------------------------

_SOLVE = """
from forkctl import KNOWN, KinematicSim
from forkctl.planning.expert import MPCExpert
sim = KinematicSim(render=False, noise=False)
observation = sim.reset(KNOWN[0], seed=0)
expert = MPCExpert()
expert.reset()
print(expert.act(observation))
"""


def _solve(cache: Path, cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "FORKCTL_CACHE": str(cache), "PYTHONWARNINGS": "always"}
    return subprocess.Popen(
        [sys.executable, "-c", _SOLVE],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_3_the_solver_cache_survives_concurrent_first_use_and_a_truncated_file(tmp_path):
    cache, cwd = tmp_path / "cache", tmp_path / "work"
    cwd.mkdir()
    first = [_solve(cache, cwd) for _ in range(2)]  # both find no compiled solver
    for process in first:
        out, err = process.communicate(timeout=600)
        assert process.returncode == 0 and "Command(" in out, err
    assert not list(cwd.iterdir()), "compiler temporaries landed in the working directory"
    (solver,) = cache.glob("*.casadi")
    solver.write_bytes(solver.read_bytes()[: solver.stat().st_size // 2])  # truncated
    process = _solve(cache, cwd)
    out, err = process.communicate(timeout=600)
    assert process.returncode == 0 and "Command(" in out, err  # was a segfault (rc 139)
    assert "incomplete or damaged; compiling it again" in err
    assert not list(cwd.iterdir())


# -- 4. non-finite input stops at the boundary -------------------------------------------------


@dataclass
class _LooseCommand:  # any object with speed and steer, as a user's framework might send
    speed: float
    steer: float


def test_4_a_nan_command_of_any_type_is_refused_not_driven_in_reverse():
    with pytest.raises(ValueError, match="non-finite command"):
        ControllerLayer(ForkliftParams()).setpoints(_LooseCommand(math.nan, 0.0))
    sim = KinematicSim(render=False)
    sim.reset(KNOWN[0], seed=0)
    with pytest.raises(ValueError, match="non-finite command"):
        sim.step(_LooseCommand(math.nan, 0.0))
    with pytest.raises(ValueError, match="non-finite command"):
        sim.step(_LooseCommand(0.5, math.inf))


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True))
def test_4_any_command_is_refused_or_driven_within_the_limits(speed, steer):
    params = ForkliftParams()
    layer = ControllerLayer(params)
    if math.isfinite(speed) and math.isfinite(steer):
        wheel, swivel = layer.setpoints(_LooseCommand(speed, steer))
        assert abs(wheel) <= params.max_speed and abs(swivel) <= params.max_swivel
        assert math.copysign(1, wheel) == math.copysign(1, speed) or wheel == 0
    else:
        with pytest.raises(ValueError, match="non-finite"):
            layer.setpoints(_LooseCommand(speed, steer))


@pytest.mark.parametrize(
    "option", [{"max_contact_area": math.nan}, {"timeout": math.inf}, {"control_rate": 0.0}]
)
def test_4_an_argument_that_would_switch_off_a_check_is_refused(option):
    with pytest.raises(ValueError, match="positive and finite"):
        KinematicSim(render=False, **option)


# -- 5. import-bag makes nothing up ------------------------------------------------------------


def _odometry_bag(path: Path, stamps_s, speed=lambda k: 0.5) -> Path:
    """A bag with one nav_msgs/Odometry topic at the given receive stamps (s), message k
    moving at ``speed(k)``."""
    with Writer(path, version=9) as writer:
        connection = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=TYPESTORE)
        for k, stamp in enumerate(stamps_s):
            ns = int(round(stamp * 1e9))
            header = _T["std_msgs/msg/Header"](
                stamp=_T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                frame_id="odom",
            )
            vector = _T["geometry_msgs/msg/Vector3"]
            message = _T["nav_msgs/msg/Odometry"](
                header=header,
                child_frame_id="base_link",
                pose=_T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=_T["geometry_msgs/msg/Pose"](
                        position=_T["geometry_msgs/msg/Point"](x=0.01 * k, y=0.0, z=0.0),
                        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=_T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=_T["geometry_msgs/msg/Twist"](
                        linear=vector(x=speed(k), y=0.0, z=0.0),
                        angular=vector(x=0.0, y=0.0, z=0.0),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            raw = TYPESTORE.serialize_cdr(message, "nav_msgs/msg/Odometry")
            writer.write(connection, ns, raw)
    return path


def test_5_a_long_silence_splits_the_run_instead_of_inventing_steps(tmp_path):
    start = 1_700_000_000.0
    stamps = [start + 0.02 * k for k in range(100)]  # 2 s at 50 Hz
    stamps += [start + 1000.0 + 0.02 * k for k in range(100)]  # 1000 s later, 2 s more
    bag = _odometry_bag(tmp_path / "gap", stamps)
    dataset = DatasetRecorder(root=tmp_path / "ds")
    report = import_bag(bag, dataset, BagMapping(odometry="/odom", command_from_twist=True))
    # Two runs of 2 s at 10 Hz, each held at most max_age (0.5 s) past its last message.
    assert len(report.runs) == 2 and report.steps <= 2 * (20 + 5)
    assert report.gaps and report.gaps[0][0] == "/odom" and report.gaps[0][1] > 990
    assert "gap of" in report.summary()
    assert sum(len(read_run(tmp_path / "ds" / name)) for name in report.runs) == report.steps


def test_5_a_message_stamped_decades_late_is_an_error_naming_it(tmp_path):
    start = 100_000_000.0  # 1973: thirty years later still fits the header's int32 seconds
    stamps = [start + 0.1 * k for k in range(20)] + [start + 30 * 365.25 * 86400]
    bag = _odometry_bag(tmp_path / "late", stamps)
    dataset = DatasetRecorder(root=tmp_path / "ds")
    with pytest.raises(BagError, match="message 20 of /odom is stamped"):
        import_bag(bag, dataset, BagMapping(odometry="/odom", command_from_twist=True))


# -- 6. damage inside a bag is found and named -------------------------------------------------


def test_6_bytes_overwritten_inside_a_bag_are_detected_by_the_recorded_checksum(tmp_path):
    _small_dataset(tmp_path / "ds", runs=2)
    (bag,) = (tmp_path / "ds" / "run_0001").glob("*.mcap")
    data = bytearray(bag.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)  # same size, framing intact around it
    bag.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="run_0001: damaged"):
        cache = open_cache(tmp_path / "ds", Preprocess(size=(16, 16)), progress=False)
    assert [run.name for run in cache.runs] == ["run_0002"]
    assert cache.skipped_runs[0]["name"] == "run_0001"
    with pytest.raises(BagError, match="run_0001: damaged"):
        open_cache(tmp_path / "ds", Preprocess(size=(16, 16)), strict=True, progress=False)


# -- 7. stray folders and second writers -------------------------------------------------------


def test_7_an_unlisted_run_folder_is_skipped_by_the_numbering(tmp_path):
    (tmp_path / "ds" / "run_0001").mkdir(parents=True)
    recorder = _small_dataset(tmp_path / "ds", runs=1)
    assert [run["path"] for run in recorder.runs] == ["run_0002"]


def test_7_a_second_writer_is_refused_at_start(tmp_path, capsys):
    first = DatasetRecorder(root=tmp_path / "ds")
    with pytest.raises(DatasetLockedError, match="another process is writing"):
        DatasetRecorder(root=tmp_path / "ds")
    code = main(["demos", "--out", str(tmp_path / "ds"), "--workers", "0", "--no-progress"])
    _one_line_error(capsys, code, "another process is writing")
    first.close()
    DatasetRecorder(root=tmp_path / "ds").close()  # free again


# -- 8. run paths stay inside the dataset ------------------------------------------------------


def test_8_a_run_path_outside_the_dataset_is_an_error_naming_the_entry(tmp_path, capsys):
    _small_dataset(tmp_path / "ds", runs=1)
    index_path = tmp_path / "ds" / "dataset.json"
    index = json.loads(index_path.read_text())
    index["runs"][0]["path"] = "../../../../etc"
    index_path.write_text(json.dumps(index))
    with pytest.raises(DatasetError, match="run entry 0 points outside the dataset"):
        open_cache(tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds" / ".cache").exists()  # nothing hashed
    _one_line_error(capsys, main(["cache", str(tmp_path / "ds")]), "points outside")


# Every write, rename and removal of this process, while a test records them (Python's
# audit events: they see the standard library's calls, which forkctl's own writes are).
_WRITES: list[tuple[str, str]] | None = None
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND
_WRITE_EVENTS = ("os.rename", "os.remove", "os.mkdir", "os.rmdir", "os.symlink", "os.link")
_WRITE_EVENTS += ("shutil.rmtree", "os.truncate", "os.chmod", "os.utime")


def _record_writes(event, args):
    if _WRITES is None:
        return
    if event == "open":
        path, mode, flags = args
        writes = any(c in mode for c in "wax+") if isinstance(mode, str) else flags & _WRITE_FLAGS
        if writes and isinstance(path, str | bytes | os.PathLike):
            _WRITES.append((event, os.fsdecode(path)))
    elif event in _WRITE_EVENTS and isinstance(args[0], str | bytes | os.PathLike):
        _WRITES.append((event, os.fsdecode(args[0])))
        if event == "os.rename":
            _WRITES.append((event, os.fsdecode(args[1])))


sys.addaudithook(_record_writes)

CONFINED = {  # command: its argv, and the places it names (inputs under {in})
    "demos": (["demos", "--grid", "domain", "--samples", "1", "--out", "{out}/ds",
               "--workers", "0"], ["ds"]),
    "cache": (["cache", "{out}/ds"], ["ds"]),
    "train": (["train", "{out}/ds", "--out", "{out}/t", "--epochs", "1", "--rollouts", "0"],
              ["ds", "t"]),
    "dagger": (["dagger", "--checkpoint", "{ckpt}", "--demos", "{out}/ds", "--grid", "domain",
                "--samples", "1", "--rounds", "1", "--episodes-per-round", "1",
                "--epochs-per-round", "1", "--rollouts", "0", "--out", "{out}/d"], ["ds", "d"]),
    "export lerobot": (["export", "{in}/ds", "--format", "lerobot", "--out", "{out}/lr"],
                       ["lr"]),
    "export robomimic": (["export", "{in}/ds", "--format", "robomimic", "--out", "{out}/rm"],
                         ["rm"]),
    "export-onnx": (["export-onnx", "{ckpt}", "{out}/m.onnx"], ["."]),  # a file: its folder
    "learn-online": (["learn-online", "--grid", "domain", "--samples", "1", "--attempts", "1",
                      "--out", "{out}/x.npz"], ["."]),
    "eval": (["eval", "--policy", "stop", "--grid", "domain", "--samples", "1", "--attempts",
              "1", "--json", "{out}/r.json", "--figure", "{out}/f.png", "--workers", "0"],
             ["."]),
    "bench": (["bench", "--policy", "stop", "--vehicle", "kinematic", "--attempts", "1",
               "--subsample", "20", "--out", "{out}/b", "--workers", "0"], ["b"]),
    "import-bag": (["import-bag", "{bag}", "--out", "{out}/ib", "--odometry",
                    "/ins/odometry", "--command-from-twist"], ["ib"]),
}  # fmt: skip


@pytest.mark.parametrize("command", list(CONFINED))
def test_8_a_command_writes_renames_and_removes_only_inside_the_places_it_was_given(
    tmp_path, monkeypatch, capsys, command
):
    global _WRITES
    import tempfile

    import forkctl.zoo

    inputs, outputs, scratch = tmp_path / "in", tmp_path / "out", tmp_path / "scratch"
    _small_dataset(inputs / "ds")
    if command in ("cache", "train", "dagger"):  # a dataset given is theirs to cache in
        _small_dataset(outputs / "ds")
    scratch.mkdir()
    outputs.mkdir(exist_ok=True)  # where the user points; what lies in it is named below
    monkeypatch.setenv("FORKCTL_CACHE", str(tmp_path / "solver-cache"))
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # libraries' scratch files
    bag = ROOT / "tests" / "data" / "realbags" / "autoware-ins-odometry"
    ckpt = forkctl.zoo.SHIPPED["cnn-mlp"].path
    argv, named = CONFINED[command]
    argv = [a.format(**{"in": inputs, "out": outputs, "ckpt": ckpt, "bag": bag}) for a in argv]
    _WRITES = []
    try:
        quiet = [] if command in ("export-onnx", "import-bag") else ["--no-progress"]
        code = main([*argv, *quiet])
    finally:
        writes, _WRITES = _WRITES, None
    assert code == 0, capsys.readouterr().err
    allowed = [outputs / n for n in named] + [tmp_path / "solver-cache", scratch]
    outside = {
        (event, path)
        for event, path in writes
        if not any(Path(os.path.abspath(path)).is_relative_to(root) for root in allowed)
        and not path.startswith("/dev/")
    }
    assert not outside, sorted(outside)
    assert any(Path(os.path.abspath(p)).is_relative_to(outputs) for _, p in writes)


# -- 9. results are neither lost nor overwritten -----------------------------------------------


def test_9_export_onnx_onto_its_checkpoint_is_refused(tmp_path, capsys):
    checkpoint = ROOT / "forkctl" / "zoo" / "cnn_lstm.pt"
    copy = tmp_path / "model.pt"
    copy.write_bytes(checkpoint.read_bytes())
    _one_line_error(capsys, main(["export-onnx", str(copy), str(copy)]), "overwrite")
    assert copy.read_bytes() == checkpoint.read_bytes()
    existing = tmp_path / "model.onnx"
    existing.write_text("mine")
    _one_line_error(capsys, main(["export-onnx", str(copy), str(existing)]), "--force")
    assert existing.read_text() == "mine"


def test_9_a_full_disk_during_export_onnx_leaves_no_file_and_one_line(
    tmp_path, capsys, monkeypatch
):
    import errno

    import onnx

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(args[1]))

    monkeypatch.setattr(onnx, "save", full_disk)
    out = tmp_path / "model.onnx"
    checkpoint = ROOT / "forkctl" / "zoo" / "cnn_lstm.pt"
    _one_line_error(capsys, main(["export-onnx", str(checkpoint), str(out)]), "No space left")
    assert list(tmp_path.iterdir()) == []  # neither the file nor a temporary beside it


@pytest.mark.parametrize("option", ["--json", "--figure"])
def test_9_an_unwritable_output_fails_before_the_work(tmp_path, capsys, option):
    blocker = tmp_path / "file"
    blocker.write_text("")
    start = time.monotonic()
    code = main(["eval", "--policy", "stop", option, str(blocker / "out"), "--workers", "0"])
    _one_line_error(capsys, code, "cannot write")
    assert time.monotonic() - start < 5  # no run was driven


def test_9_the_json_is_written_before_a_figure_that_fails(tmp_path, capsys, monkeypatch):
    import forkctl.bench.plots as plots

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device", "figure.png")

    monkeypatch.setattr(plots, "save_trajectory_figure", broken)
    out = tmp_path / "r.json"
    argv = ["eval", "--policy", "stop", "--grid", "domain", "--samples", "1", "--attempts", "1"]
    figure = str(tmp_path / "f.png")
    code = main([*argv, "--workers", "0", "--no-progress", "--json", str(out), "--figure", figure])
    _one_line_error(capsys, code, "No space left")
    assert json.loads(out.read_text())["runs"]


def test_9_learn_online_and_train_refuse_to_overwrite_or_write_nowhere(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    argv = ["learn-online", "--grid", "domain", "--samples", "1", "--attempts", "1"]
    _one_line_error(capsys, main([*argv, "--out", str(blocker / "l.npz")]), "cannot write")
    run = tmp_path / "run"
    run.mkdir()
    (run / "best.pt").write_bytes(b"earlier")
    _small_dataset(tmp_path / "ds", runs=1)
    code = main(["train", str(tmp_path / "ds"), "--out", str(run), "--no-progress"])
    _one_line_error(capsys, code, "--force")
    assert (run / "best.pt").read_bytes() == b"earlier"


# -- 10. no half states ------------------------------------------------------------------------


def test_10_a_figure_that_fails_half_written_leaves_nothing_under_its_name(tmp_path):
    import matplotlib.pyplot as plt

    from forkctl.files import save_figure

    figure, axis = plt.subplots()
    axis.plot([0, 1], [0, 1])
    earlier = tmp_path / "f.png"
    earlier.write_bytes(b"earlier")

    def interrupted(path, **kwargs):
        Path(path).write_bytes(b"half a PNG")
        raise KeyboardInterrupt

    figure.savefig = interrupted  # the instance's, over the class's
    with pytest.raises(KeyboardInterrupt):
        save_figure(figure, earlier, dpi=50)
    assert earlier.read_bytes() == b"earlier" and sorted(tmp_path.iterdir()) == [earlier]
    del figure.savefig
    save_figure(figure, tmp_path / "g.svg")  # the format is the suffix's, not .partial's
    assert (tmp_path / "g.svg").read_text().lstrip().startswith("<?xml")
    plt.close(figure)


def test_10_a_reset_that_fails_leaves_the_vehicle_as_it_was():
    sim = KinematicSim(render=False)
    sim.reset(KNOWN[0], seed=3)
    sim.step(Command(0.5, 0.2))
    before = (sim.pallet_pose, sim._x, sim._y, sim._yaw, sim.steps, sim.seed)
    with pytest.raises(ValueError):
        sim.reset(KNOWN[40], seed=-1)
    assert (sim.pallet_pose, sim._x, sim._y, sim._yaw, sim.steps, sim.seed) == before


def test_10_a_damaged_hash_store_is_repaired(tmp_path, capsys):
    _small_dataset(tmp_path / "ds", runs=1)
    first = open_cache(tmp_path / "ds", Preprocess(size=(16, 16)), progress=False)
    store = tmp_path / "ds" / ".cache" / "hashes.json"
    store.write_bytes(b"\xff\x00 not json")
    with pytest.warns(UserWarning, match="damaged, rehashing"):
        again = open_cache(tmp_path / "ds", Preprocess(size=(16, 16)), progress=False)
    assert again.key == first.key
    store.write_bytes(b'{"run_0001/x": 3}')  # valid JSON, wrong shape
    code = main(["cache", str(tmp_path / "ds"), "--size", "16", "--rebuild", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    assert isinstance(json.loads(store.read_text()), dict)


def test_10_an_empty_dataset_is_one_clear_line_for_train(tmp_path, capsys):
    DatasetRecorder(root=tmp_path / "empty").close()
    code = main(["train", str(tmp_path / "empty"), "--out", str(tmp_path / "t"), "--no-progress"])
    _one_line_error(capsys, code, "no usable runs")


def test_10_the_controller_recipe_without_init_is_one_clear_line(tmp_path, capsys):
    _small_dataset(tmp_path / "ds")
    argv = ["train", str(tmp_path / "ds"), "--recipe", "pose-lstm-controller", "--out"]
    code = main([*argv, str(tmp_path / "t"), "--no-progress"])
    _one_line_error(capsys, code, "--init CHECKPOINT")


@pytest.mark.parametrize(
    "argv, says",
    [
        (["demos", "--out", "x", "--staging-lead", "0.25"], "needs --state-feedback"),
        (["demos", "--out", "x", "--state-feedback", "--staging-lead", "0"], "must be > 0"),
        (
            ["dagger", "--checkpoint", ".", "--demos", ".", "--out", "x", "--staging-lead", "1"],
            "needs --state-feedback",
        ),  # fmt: skip
    ],
)
def test_10_a_staging_lead_without_state_feedback_is_one_line(tmp_path, argv, says, capsys):
    argv = [a if a != "x" else str(tmp_path / "x") for a in argv]
    _one_line_error(capsys, main(argv), says)
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_the_expert_options_reach_the_expert(capsys):
    from argparse import Namespace

    from forkctl.cli.options import expert_options as _expert_options
    from forkctl.planning import MPCConfig

    def given(**chosen):
        defaults = {"state_feedback": False, "staging_lead": None, "hold_lateral": None}
        return Namespace(**(defaults | {"mpc_solver": "fatrop"} | chosen))

    options = _expert_options(given(state_feedback=True, staging_lead=0.5))
    assert options == {"state_feedback": True, "staging_lead": 0.5}
    assert _expert_options(given()) == {"state_feedback": False}
    held = _expert_options(given(state_feedback=True, hold_lateral=0.0))
    assert held == {"state_feedback": True, "hold_lateral_within": 0.0}
    assert _expert_options(given(mpc_solver="rti"))["config"] == MPCConfig(solver="rti")
    with pytest.raises(UserError, match="--hold-lateral needs --state-feedback"):
        _expert_options(given(hold_lateral=1.0))


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "--grid", "domain", "--samples", "0"],
        ["train", ".", "--out", "x", "--epochs", "0"],
        ["train", ".", "--out", "x", "--ema", "1"],
        ["import-bag", ".", "--out", "x", "--rate", "1e10"],
        ["dagger", "--checkpoint", ".", "--demos", ".", "--out", "x", "--beta", "nan"],
        ["demos", "--out", "x", "--command-noise", "-1"],
    ],
)
def test_10_an_impossible_number_is_one_line_naming_the_option(argv, capsys):
    err = _one_line_error(capsys, main(argv))
    assert err.startswith(f"forkctl {argv[0]}: argument --")


# -- the convention, through every subcommand --------------------------------------------------


@pytest.fixture
def garbage(tmp_path):
    """A missing path, a file of random bytes and a dataset folder with a garbage index."""
    junk = tmp_path / "junk.bin"
    junk.write_bytes(os.urandom(4000))
    folder = tmp_path / "junkset"
    folder.mkdir()
    (folder / "dataset.json").write_bytes(os.urandom(300))
    return {"missing": str(tmp_path / "nowhere"), "file": str(junk), "dataset": str(folder)}


_EVERY_COMMAND = {
    "eval": [
        ["eval", "--policy", "cnn-lstm", "--checkpoint", "{missing}"],
        ["eval", "--policy", "cnn-lstm", "--checkpoint", "{file}", "--workers", "0"],
        ["eval", "--attempts", "-3"],
    ],
    "demos": [
        ["demos", "--out", "{file}/inside", "--workers", "0"],
        ["demos", "--out", "{dataset}", "--workers", "0"],
        ["demos", "--out", "x", "--runs-per-situation", "0"],
    ],
    "cache": [
        ["cache", "{missing}"],
        ["cache", "{dataset}"],
        ["cache", "{dataset}", "--size", "0"],
    ],
    "import-bag": [
        ["import-bag", "{missing}", "--out", "x"],
        ["import-bag", "{file}", "--out", "{dataset}/../imported", "--odometry", "/odom"],
        ["import-bag", "{file}", "--out", "x", "--rate", "0"],
    ],
    "teleop": [
        ["teleop", "--out", "{file}/x"],
        ["teleop", "--out", "{dataset}"],
        ["teleop", "--scale", "0"],
    ],
    "train": [
        ["train", "{missing}", "--out", "x"],
        ["train", "{dataset}", "--out", "{missing}"],
        ["train", "{dataset}", "--out", "x", "--lr", "-1"],
    ],
    "dagger": [
        ["dagger", "--checkpoint", "{missing}", "--demos", "{dataset}", "--out", "x"],
        ["dagger", "--checkpoint", "{file}", "--demos", "{dataset}", "--out", "{missing}"],
        ["dagger", "--checkpoint", "{file}", "--demos", "{dataset}", "--out", "x", "--rounds", "0"],
    ],
    "export-onnx": [
        ["export-onnx", "{missing}", "{missing}.onnx"],
        ["export-onnx", "{file}", "{missing}.onnx"],
        ["export-onnx", "{file}", "{file}"],
    ],
    "bench": [
        ["bench", "--policy", "cnn-lstm", "--checkpoint", "cnn-lstm={missing}"],
        ["bench", "--policy", "stop", "--out", "{file}"],
        ["bench", "--attempts", "0"],
    ],
    "zoo": [
        ["zoo", "show", "nowhere"],
        ["zoo", "rebuild", "--work", "{file}"],
        ["zoo", "rebuild", "--only", "no-such-step"],
    ],
    "learn-online": [
        ["learn-online", "--init", "{missing}", "--out", "x.npz"],
        ["learn-online", "--init", "{file}", "--out", "{missing}.npz", "--samples", "1"],
        ["learn-online", "--out", "x.npz", "--gamma", "inf"],
    ],
}


@pytest.mark.parametrize("command", sorted(_EVERY_COMMAND))
def test_every_command_answers_a_missing_file_garbage_and_a_bad_number_in_one_line(
    command, garbage, capsys, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    for argv in _EVERY_COMMAND[command]:
        filled = [part.format(**garbage) for part in argv]
        code = main(filled)
        err = capsys.readouterr().err.strip()
        assert code == 2, (filled, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (filled, err)
        assert err.startswith(f"forkctl {command}"), (filled, err)


def test_debug_shows_the_traceback_of_a_user_error(tmp_path, capsys):
    with pytest.raises(CheckpointError):
        main(["--debug", "export-onnx", str(ROOT / "README.md"), str(tmp_path / "m.onnx")])


def test_process_pool_user_errors_arrive_as_one_line(tmp_path, capsys):
    """A user error raised inside a pool worker keeps its type through the pool."""
    code = main(
        ["eval", "--policy", "qhebb", "--checkpoint", str(ROOT / "README.md"), "--workers", "1"]
    )
    _one_line_error(capsys, code, "not a forkctl Hebbian learner")


_PLANTED = "import pathlib\npathlib.Path('PLANTED').write_text('ran')\n"
_RESOLVE = """
import sys
from forkctl.sim.registry import VEHICLES
VEHICLES.resolve("kinematic")  # a registered name: the working directory stays off the path
import threadpoolctl
if len(sys.argv) > 1:
    factory = VEHICLES.resolve("my_truck:make")  # the user's module, from this folder
    import json  # an installed module, imported after the folder went on the path
    assert factory() == "mine", factory
    import threadpoolctl  # noqa: F811  (already imported: the installed one stays)
    del sys.modules["threadpoolctl"]
    import threadpoolctl  # noqa: F811  (looked up again: the installed one wins)
print(threadpoolctl.__file__)
"""


@pytest.mark.parametrize("with_spec", [False, True])
def test_3_a_file_in_the_working_directory_never_shadows_an_installed_module(tmp_path, with_spec):
    """A ``threadpoolctl.py`` where forkctl runs is not executed, neither for registered
    names nor once a ``module:factory`` from that folder has put it on the path."""
    (tmp_path / "threadpoolctl.py").write_text(_PLANTED)
    (tmp_path / "my_truck.py").write_text("def make():\n    return 'mine'\n")
    argv = [sys.executable, "-P", "-c", _RESOLVE] + (["spec"] if with_spec else [])
    done = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert not (tmp_path / "PLANTED").exists()
    assert str(tmp_path) not in done.stdout


@pytest.mark.parametrize("planted", [".partial", ".partial/run_1", ".lock"])
def test_8_a_link_planted_in_a_dataset_never_reaches_outside_it(tmp_path, planted):
    """A dataset someone sent you may hold links: opening it as a writer neither empties
    nor writes into what they point to."""
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "precious.txt").write_text("keep me")
    root = tmp_path / "dataset"
    (root / ".partial").mkdir(parents=True)
    link = root / planted
    if planted == ".partial":
        link.rmdir()
    link.symlink_to(victim if planted != ".lock" else victim / "precious.txt")
    try:
        recorder = DatasetRecorder(root=root)
    except DatasetError as error:
        assert planted != ".partial/run_1" and "symbolic link" in str(error)
        assert str(link) in str(error) and "\n" not in str(error)
    else:
        assert planted == ".partial/run_1"  # a link inside .partial/: only the link goes
        assert not link.is_symlink() and not link.exists()
        recorder.close()
    assert (victim / "precious.txt").read_text() == "keep me"


@pytest.mark.parametrize("command", ["train", "dagger"])
def test_8_a_run_folder_over_its_own_data_is_refused(tmp_path, capsys, command):
    root = tmp_path / "ds"
    DatasetRecorder(root=root).close()
    before = sorted(p.name for p in root.iterdir())
    if command == "train":
        argv = ["train", str(root), "--out", str(tmp_path), "--force"]
    else:
        (tmp_path / "x.pt").write_bytes(b"")  # never read: the overlap is refused first
        argv = ["dagger", "--checkpoint", str(tmp_path / "x.pt"), "--demos", str(root)]
        argv += ["--out", str(root / "rounds")]
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    assert "must go to a folder apart from it" in error and "\n" not in error
    assert sorted(p.name for p in root.iterdir()) == before


def test_9_a_figure_format_matplotlib_cannot_write_is_refused_before_the_work(tmp_path, capsys):
    start = time.monotonic()
    code = main(["eval", "--policy", "stop", "--figure", str(tmp_path / "paths.xyz")])
    _one_line_error(capsys, code, "cannot write .xyz figures")
    assert time.monotonic() - start < 5 and not list(tmp_path.iterdir())


def test_9_a_device_this_machine_lacks_is_one_line(tmp_path, capsys):
    import torch

    code = main(["train", str(tmp_path), "--device", "gpu", "--out", str(tmp_path / "t")])
    _one_line_error(capsys, code, "a device is cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        code = main(["train", str(tmp_path), "--device", "cuda", "--out", str(tmp_path / "t")])
        _one_line_error(capsys, code, "no CUDA device")


def test_9_a_dataset_entry_without_a_run_number_is_one_line(tmp_path, capsys):
    root = tmp_path / "ds"
    (root / "run_0001").mkdir(parents=True)
    entry = {"path": "run_0001", "outcome": "success"}
    index = {"format": "forkctl-dataset-1", "storage": "mcap", "runs": [entry]}
    (root / "dataset.json").write_text(json.dumps(index))
    code = main(["demos", "--out", str(root), "--grid", "domain", "--samples", "1"])
    _one_line_error(capsys, code, "run entry 0 (run_0001) has no run number")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["demos", "--state-feedback", "--staging-lead", "inf"], "--staging-lead"),
        (
            ["eval", "--policy", "stop", "--grid", "domain", "--samples", "1000000000000"],
            "≤ 100000",
        ),
        (["train", ".", "--lr", "1e308"], "≤ 1"),
        (["learn-online", "--q", "1e308"], "≤ 64"),
        (["import-bag", ".", "--rate", "0.001"], "≥ 1 and ≤ 1000"),
        (["bench", "--policy", "nosuch"], "unknown policy 'nosuch'"),
        (["bench", "--policy", "stop", "--vehicle", "nosuch"], "unknown vehicle 'nosuch'"),
    ],
)
def test_9_numbers_past_any_sensible_range_are_one_line(tmp_path, capsys, argv, message):
    code = main([*argv, "--out", str(tmp_path / "out")])
    _one_line_error(capsys, code, message)


def test_8_zoo_rebuild_replaces_the_shipped_files_only_when_asked(tmp_path, capsys):
    """Without --install it writes into WORK/zoo; --install refuses the shipped files
    without --force, and never takes the small smoke test; all before any step runs."""
    shipped = {p.name: p.stat().st_mtime_ns for p in (ROOT / "forkctl" / "zoo").iterdir()}
    start = time.monotonic()
    work = ["--work", str(tmp_path / "work")]
    code = main(["zoo", "rebuild", *work, "--install", "--only", "onnx"])
    _one_line_error(capsys, code, "pass --force to replace them")
    code = main(["zoo", "rebuild", *work, "--install", "--small", "--force"])
    _one_line_error(capsys, code, "not with --small")
    assert time.monotonic() - start < 10 and not (tmp_path / "work").exists()
    assert {p.name: p.stat().st_mtime_ns for p in (ROOT / "forkctl" / "zoo").iterdir()} == shipped


def blind_vehicle(**options):
    """A vehicle that never renders, whatever it is asked (``module:factory`` below)."""
    return KinematicSim(render=False, noise=options.get("noise", True))


@pytest.mark.parametrize("how", ["--no-render", "a vehicle without a camera"])
def test_9_an_image_policy_without_images_is_one_line(capsys, how):
    argv = ["eval", "--policy", "cnn-lstm", "--grid", "domain", "--samples", "1"]
    argv += ["--attempts", "1", "--workers", "0", "--no-progress"]
    if how == "--no-render":
        argv.append("--no-render")
    else:
        argv += ["--vehicle", "test_hardening:blind_vehicle"]
    _one_line_error(capsys, main(argv), "reads the camera image")


class _NoGroundTruth(KinematicSim):
    """A vehicle that does not know the poses (a real truck without localization)."""

    def _observe(self, *args):
        observation = super()._observe(*args)
        return observation.without_privileged()


def no_ground_truth_vehicle(**options):
    return _NoGroundTruth(render=False, noise=options.get("noise", True))


def test_9_the_expert_on_a_vehicle_without_ground_truth_is_one_line(capsys):
    argv = ["eval", "--policy", "mpc", "--grid", "domain", "--samples", "1", "--attempts", "1"]
    argv += [
        "--workers",
        "0",
        "--no-progress",
        "--vehicle",
        "test_hardening:no_ground_truth_vehicle",
    ]
    _one_line_error(capsys, main(argv), "needs the true truck and pallet poses")


# -- user errors of the second round: each one line ---------------------------------------------


class _AnswersNone:
    uses_image = False

    def reset(self):
        pass

    def act(self, observation):
        return None


class _AnswersATuple(_AnswersNone):
    def act(self, observation):
        return (0.3, 0.0)


class _AnswersAString(_AnswersNone):
    def act(self, observation):
        return "fast"


@pytest.mark.parametrize(
    ("policy", "shown"),
    [("_AnswersNone", "NoneType None"), ("_AnswersATuple", "tuple (0.3, 0.0)"),
     ("_AnswersAString", "str 'fast'")],
)  # fmt: skip
def test_9_a_policy_that_answers_no_command_is_one_line_naming_it(capsys, policy, shown):
    argv = ["eval", "--policy", f"test_hardening:{policy}", "--grid", "domain", "--samples"]
    argv += ["1", "--attempts", "1", "--workers", "0", "--no-progress"]
    _one_line_error(capsys, main(argv), f"{policy}.act returned {shown}; a policy returns")


@pytest.mark.parametrize(
    ("address", "says"),
    [("dask://", "needs a host and a port"), ("dask://:8786", "needs a host and a port"),
     ("dask://host:port", "Port could not be cast"), ("dask://[::1", "Invalid IPv6"),
     ("dask://host:99999", "out of range"), ("dask://host:8786/path", "nothing after"),
     ("tcp://host:8786", "takes dask://HOST:PORT")],
)  # fmt: skip
def test_9_a_malformed_dask_address_is_one_line_before_any_connection(capsys, address, says):
    argv = ["eval", "--policy", "stop", "--grid", "known", "--executor", address]
    _one_line_error(capsys, main([*argv, "--no-progress"]), says)


def test_5_an_empty_topic_is_one_line_naming_the_bag_and_the_topic(tmp_path, capsys):
    bag = _odometry_bag(tmp_path / "empty", [])
    argv = ["import-bag", str(bag), "--odometry", "/odom", "--command-from-twist"]
    _one_line_error(capsys, main([*argv, "--out", str(tmp_path / "ds")]), "empty: topic /odom")


def test_5_non_finite_values_are_skipped_and_counted_never_imported(tmp_path, capsys):
    start = 1_700_000_000.0
    stamps = [start + 0.02 * k for k in range(100)]
    bag = _odometry_bag(tmp_path / "nan", stamps, speed=lambda k: math.nan if k >= 50 else 0.5)
    dataset = DatasetRecorder(root=tmp_path / "ds")
    mapping = BagMapping(odometry="/odom", command_from_twist=True)
    report = import_bag(bag, dataset, mapping)
    # The last second at 10 Hz reads a NaN message at each of its 10 ticks: none imported.
    assert report.skipped["/odom: undecodable (non-finite values)"] == 10
    assert all(np.isfinite(read_run(tmp_path / "ds" / name).twists).all() for name in report.runs)
    everything = _odometry_bag(tmp_path / "all-nan", stamps, speed=lambda k: math.inf)
    argv = ["import-bag", str(everything), "--odometry", "/odom", "--command-from-twist"]
    err = _one_line_error(capsys, main([*argv, "--out", str(tmp_path / "ds2")]), "all-nan")
    assert "no step could be assembled from /odom" in err and "non-finite values" in err


def test_9_resume_from_a_checkpoint_without_training_state_is_one_line(tmp_path, capsys):
    import forkctl.zoo

    _small_dataset(tmp_path / "ds")
    shipped = str(forkctl.zoo.SHIPPED["cnn-mlp"].path)
    for nproc in ("1", "2"):
        argv = ["train", str(tmp_path / "ds"), "--out", str(tmp_path / f"run{nproc}")]
        code = main([*argv, "--resume", shipped, "--nproc", nproc, "--no-progress"])
        _one_line_error(capsys, code, f"holds no training state to resume ({'optimizer'}")


def test_9_several_processes_on_an_empty_dataset_is_one_line_before_they_start(tmp_path, capsys):
    DatasetRecorder(root=tmp_path / "empty").close()
    argv = ["train", str(tmp_path / "empty"), "--out", str(tmp_path / "run"), "--nproc", "2"]
    _one_line_error(capsys, main(argv), "no runs to train on")


def test_10_a_damaged_rebuild_log_is_set_aside_with_a_warning(tmp_path, capsys):
    from forkctl.zoo.rebuild import rebuild

    (tmp_path / "rebuild.json").write_text("{garbage")
    said, ran = [], []
    rebuild(lambda argv: ran.append(argv) or 0, tmp_path, only=["onnx"], resume=True,
            say=said.append)  # fmt: skip
    assert ran and ran[0][0] == "export-onnx"  # not skipped as done: the log was unreadable
    assert (tmp_path / "rebuild.json.damaged").read_text() == "{garbage"
    assert any("rebuild.json is damaged" in line for line in said)
    assert json.loads((tmp_path / "rebuild.json").read_text())["onnx"]["rc"] == 0


@pytest.mark.parametrize(
    ("build", "says"),
    [
        (lambda: BagMapping(odometry="/o", command_from_twist=True, max_age_s=1e6),
         "max_age_s must be in [0.01, 2]"),
        (lambda: BagMapping(odometry="/o", command_from_twist=True, rate_hz=0.001),
         "rate_hz must be in [1, 1000]"),
        (lambda: KinematicSim(control_rate=1e6), "control_rate × substeps must be ≤ 10000"),
        (lambda: KinematicSim(timeout=1e9), "timeout must be ≤ 3600"),
        (lambda: __import__("forkctl.sim.bullet").sim.bullet.BulletSim(physics_rate=1e7),
         "physics_rate must be ≤ 10000"),
    ],
)  # fmt: skip
def test_9_constructor_limits_past_their_documented_range_are_refused(build, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        build()


@pytest.mark.parametrize("vehicle", ["kinematic", "pybullet"])
def test_9_a_pallet_where_the_truck_starts_is_refused_by_every_vehicle(vehicle):
    from forkctl.sim.registry import vehicle_factory
    from forkctl.world.situations import Situation
    from forkctl.world.success import PlacementError

    sim = vehicle_factory(vehicle, render=False)()
    with pytest.raises(PlacementError, match="overlaps the truck at its start"):
        sim.reset(Situation(0.0, -1.0, 0.0), seed=0)
    sim.reset(KNOWN[0], seed=0)  # a placement in the domain still resets


@pytest.mark.parametrize(
    ("argv", "what"),
    [
        (["train", "{ds}", "--out", "{out}"], "training run"),
        (["dagger", "--checkpoint", "{ckpt}", "--demos", "{ds}", "--out", "{out}"], "DAgger run"),
        (["learn-online", "--out", "{out}"], "learner"),
        (["export", "{ds}", "--format", "robomimic", "--out", "{out}"], "export"),
        (["export-onnx", "{ckpt}", "{out}"], "ONNX file"),
    ],
)
def test_8_a_second_writer_of_a_run_folder_is_refused_at_start(tmp_path, capsys, argv, what):
    import forkctl.zoo
    from forkctl.files import holding

    _small_dataset(tmp_path / "ds")
    ckpt = str(forkctl.zoo.SHIPPED["cnn-mlp"].path)
    out = tmp_path / "out"
    argv = [a.format(ds=tmp_path / "ds", out=out, ckpt=ckpt) for a in argv]
    folder = argv[0] in ("train", "dagger", "export")  # a run folder holds its own lock
    with holding(out, what, folder=folder):  # another forkctl writing the same output now
        code = main([*argv, "--no-progress"] if argv[0] != "export-onnx" else argv)
        _one_line_error(capsys, code, f"{out}: another forkctl is writing this {what} now")
        # nothing of the second writer's was written: only the first one's lock lies there
        if folder:
            assert [p.name for p in out.iterdir()] == [".forkctl.lock"]
        else:
            assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == [
                ".out.lock",
                "ds",
            ]
    assert not out.exists() if folder else not (tmp_path / ".out.lock").exists()


def test_8_a_writer_killed_with_sigkill_never_blocks_the_next(tmp_path):
    from forkctl.files import holding

    out = tmp_path / "out"
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from forkctl.files import holding\n"
         f"with holding({str(out)!r}, 'export'):\n    print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert child.stdout.readline().strip() == "held"
    with pytest.raises(Exception, match="another forkctl is writing this export now"):
        with holding(out, "export"):
            pass
    child.kill()
    child.wait()
    with holding(out, "export"):  # the kernel dropped the dead writer's lock
        pass


def test_8_dagger_into_a_folder_holding_a_dagger_run_is_refused_without_force(tmp_path, capsys):
    import forkctl.zoo

    _small_dataset(tmp_path / "ds")
    (tmp_path / "out" / "round_1").mkdir(parents=True)
    argv = ["dagger", "--checkpoint", str(forkctl.zoo.SHIPPED["cnn-mlp"].path), "--demos"]
    argv += [str(tmp_path / "ds"), "--out", str(tmp_path / "out"), "--no-progress"]
    _one_line_error(capsys, main(argv), "holds a DAgger run (round_1); pass --force")
    assert (tmp_path / "out" / "round_1").is_dir()


def _full_disk_for(name: str):
    """A writer that fails with ENOSPC when it writes a file called ``name`` (or its
    temporary sibling), as a full disk does, and writes everything else."""
    import errno

    def fails(path) -> bool:
        return Path(path).name == name or Path(path).name.startswith(f".{name}.")

    return fails, OSError(errno.ENOSPC, "No space left on device")


def test_9_a_full_disk_at_the_end_of_learn_online_keeps_the_learner_elsewhere(
    tmp_path, capsys, monkeypatch
):
    from forkctl.learning.hebbian.policy import HebbianPolicy

    fails, full = _full_disk_for("l.npz")
    save = HebbianPolicy.save

    def save_on_a_full_disk(self, path):
        if fails(path):
            raise full
        save(self, path)

    monkeypatch.setattr(HebbianPolicy, "save", save_on_a_full_disk)
    argv = ["learn-online", "--grid", "domain", "--samples", "1", "--attempts", "1"]
    code = main([*argv, "--out", str(tmp_path / "l.npz"), "--no-progress"])
    err = _one_line_error(capsys, code, "No space left on device")
    kept = Path(err.split("is kept in ")[1].split(":")[0])
    assert HebbianPolicy.load(kept).learner.state_dict()["updates"] > 0  # the round's work
    kept.unlink()
    assert not (tmp_path / "l.npz").exists()


def test_9_a_full_disk_during_training_names_the_epoch_kept(tmp_path, capsys, monkeypatch):
    import forkctl.learning.cnn_lstm.train as training

    _small_dataset(tmp_path / "ds", runs=3)
    save = training.save_checkpoint
    epochs = []

    def full_from_the_second_epoch(path, *args, **kwargs):
        if Path(path).name == "last.pt":
            epochs.append(kwargs["epoch"])
            if len(epochs) > 1:
                raise OSError(28, "No space left on device")
        save(path, *args, **kwargs)

    monkeypatch.setattr(training, "save_checkpoint", full_from_the_second_epoch)
    run = tmp_path / "run"
    argv = ["train", str(tmp_path / "ds"), "--out", str(run), "--epochs", "3", "--rollouts", "0"]
    code = main([*argv, "--no-progress"])
    _one_line_error(capsys, code, f"{run / 'last.pt'} holds epoch 1: free space, then go on")
    assert training.read_resumable(run / "last.pt")["epoch"] == 0


def _numeric_options() -> list[tuple[list[str], str, tuple]]:
    """Every numeric option of every command: (the command's words, the option, its range)."""
    import argparse

    from forkctl.cli import build_parser

    found = []

    def walk(parser, words):
        for action in parser._actions:  # argparse keeps the options here and nowhere public
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, [*words, name])
            elif action.option_strings and action.type in (int, float):
                found.append((words, action.option_strings[-1], None))  # a range is missing
            elif action.option_strings and hasattr(action.type, "range"):
                found.append((words, action.option_strings[-1], action.type.range))

    walk(build_parser(), [])
    return found


_NUMERIC = _numeric_options()


def test_9_every_numeric_option_has_a_checked_range():
    assert len(_NUMERIC) > 50
    unchecked = [f"{' '.join(w)} {o}" for w, o, r in _NUMERIC if r is None]
    assert unchecked == [], f"numeric options without a range: {unchecked}"


def _outside(kind, low, high, above, below):
    """Values an option with this range must refuse."""
    bad = [st.sampled_from(["nan", "inf", "-inf", "1e999", "x", ""])]
    if kind is int:
        bad.append(st.sampled_from(["1.5", "2e3"]))
    step = st.floats(min_value=1e-6, max_value=1e12)
    if low is not None:  # below the lowest (an integer: the next one down)
        under = step.map(lambda d: math.floor(low - d) if kind is int else low - d)
        bad.append(under.filter(lambda v: v < low).map(repr))
        if above:
            bad.append(st.just(str(kind(low))))
    if high is not None:
        over = step.map(lambda d: math.ceil(high + d) if kind is int else high + d)
        bad.append(over.filter(lambda v: v > high).map(repr))
        if below:
            bad.append(st.just(str(kind(high))))
    return st.one_of(bad)


@given(st.data())
@pytest.mark.filterwarnings("ignore")
def test_9_a_bad_number_for_any_numeric_option_of_any_command_is_one_line(data):
    import contextlib
    import io

    words, option, limits = data.draw(st.sampled_from([n for n in _NUMERIC if n[2]]))
    value = data.draw(_outside(*limits))
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main([*words, f"{option}={value}"])
    text = err.getvalue().strip()
    assert code == 2, (words, option, value, text)
    assert len(text.splitlines()) == 1 and "Traceback" not in text, text
    assert option in text, text


@pytest.mark.parametrize("command", ["train", "export", "learn-online"])
def test_8_an_output_that_is_a_symbolic_link_is_refused_not_written_through(
    tmp_path, capsys, command
):
    _small_dataset(tmp_path / "ds")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    link = tmp_path / ("link.npz" if command == "learn-online" else "link")
    link.symlink_to(elsewhere / "target.npz" if command == "learn-online" else elsewhere)
    argv = {
        "train": ["train", str(tmp_path / "ds"), "--out", str(link)],
        "export": ["export", str(tmp_path / "ds"), "--format", "robomimic", "--out", str(link)],
        "learn-online": ["learn-online", "--out", str(link)],
    }[command]
    _one_line_error(capsys, main([*argv, "--no-progress"]), "is a symbolic link")
    assert list(elsewhere.iterdir()) == []


def test_1_a_checkpoint_whose_weights_are_not_finite_is_refused_on_load(tmp_path):
    """NaN weights would otherwise load and fail only in the middle of an evaluation."""
    import onnx
    import torch
    from onnx import numpy_helper

    import forkctl.zoo
    from forkctl.learning.cnn_lstm.model import load_checkpoint, read_payload
    from forkctl.learning.cnn_lstm.onnx import OnnxPolicy
    from forkctl.learning.hebbian.policy import HebbianPolicy

    entry = forkctl.zoo.SHIPPED["cnn-mlp"]
    payload = read_payload(entry.path)
    name = max(payload["state_dict"], key=lambda k: payload["state_dict"][k].numel())
    payload["state_dict"][name] = torch.full_like(payload["state_dict"][name], float("nan"))
    torch.save(payload, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match="weights hold NaN or infinite values"):
        load_checkpoint(tmp_path / "nan.pt")

    graph = onnx.load(str(entry.export_path))
    largest = max(graph.graph.initializer, key=lambda t: int(np.prod(t.dims)))
    values = numpy_helper.to_array(largest).astype(np.float32)
    largest.CopyFrom(numpy_helper.from_array(np.full_like(values, np.inf), largest.name))
    onnx.save(graph, str(tmp_path / "inf.onnx"))
    with pytest.raises(CheckpointError, match="answers NaN or infinity"):
        OnnxPolicy(tmp_path / "inf.onnx")

    with np.load(forkctl.zoo.SHIPPED["qhebb"].path, allow_pickle=False) as data:
        stored = {key: data[key] for key in data.files}
    stored["linkage"] = stored["linkage"].copy()
    stored["linkage"].flat[7] = np.nan
    np.savez_compressed(tmp_path / "nan.npz", **stored)
    with pytest.raises(CheckpointError, match="linkage holds NaN or infinite values"):
        HebbianPolicy.load(tmp_path / "nan.npz")
