"""``forkctl zoo rebuild``: replay ``REBUILD`` step by step and write the shipped files with
their provenance.

Each step is a ``forkctl`` command line; ``rebuild`` hands it to ``run`` (the command's
entry point, ``forkctl.cli.main``) and logs its status and wall time in
``WORK/rebuild.json``, so that ``resume`` skips the steps that finished with the same
command line. The provenance names the commands with the scratch folder written as
``WORK``: what a user runs to reproduce a file, not where it was made.
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from forkctl.files import atomic_write, replacing, sha256
from forkctl.zoo import OUTPUTS, PRODUCED_BY, REBUILD, ZOO_DIR, dataset_checksum, step_argv

QUIET = ("demos", "train", "dagger", "learn-online", "rl train")
"""The commands whose progress bars ``progress=False`` turns off."""
RERUN = ("train", "export-onnx", "learn-online", "rl train")
"""The commands that overwrite their own earlier output in the work folder (``--force``);
``dagger`` instead starts afresh (its rounds' datasets would grow on a rerun)."""


def command(argv: Sequence[str]) -> str:
    """The command a step's argv runs: its first word, or the first two for ``rl``."""
    return " ".join(argv[:2]) if argv[0] == "rl" else argv[0]


def command_line(argv: Sequence[str], progress: bool = True) -> list[str]:
    """What a step runs: its argv, with ``--no-progress`` where the bars are off and
    ``--force`` where the command overwrites its own earlier output."""
    name = command(argv)
    extra = ["--no-progress"] if not progress and name in QUIET else []
    return [*argv, *extra, *(["--force"] if name in RERUN else [])]


class RebuildError(RuntimeError):
    """A step failed: its name, exit status and command line."""

    def __init__(self, step: str, status: int, line: str) -> None:
        super().__init__(f"{step} failed (exit {status}): {line}")
        self.status = status


def rebuild(
    run: Callable[[list[str]], int],
    work: str | Path,
    out: str | Path | None = None,
    small: bool = False,
    only: Sequence[str] | None = None,
    resume: bool = False,
    progress: bool = True,
    results: Callable[[Path, list[str]], dict] | None = None,
    say: Callable[[str], None] = print,
    install: bool = False,
    force: bool = False,
) -> list[Path]:
    """Run the steps of ``REBUILD`` (those named in ``only``, or all) in ``work``, then copy
    every output whose steps all succeeded into ``out`` (default ``WORK/zoo``) with its
    provenance; with ``install``, into the package's zoo instead, over the shipped files
    only with ``force`` (never for the ``small`` smoke test). ``results(path, argv)`` says
    what an output scored while it was made. Returns the files written; raises
    ``RebuildError`` for a step that failed, ``ValueError`` for an unknown name or a
    request that would replace shipped files unasked (before any step runs)."""
    work = Path(work)
    if install:
        if small or out is not None:
            raise ValueError(
                "--install puts the rebuilt files into the package's zoo: not with --small "
                "(a smoke test) or --out"
            )
        shipped = [name for name in OUTPUTS if (ZOO_DIR / name).exists()]
        if shipped and not force:
            raise ValueError(
                f"--install would replace the shipped {', '.join(shipped)} in {ZOO_DIR}; "
                "pass --force to replace them"
            )
    out = ZOO_DIR if install else (Path(out) if out is not None else work / "zoo")
    unknown = sorted(set(only or ()) - {s.name for s in REBUILD})
    if unknown:
        raise ValueError(
            f"no rebuild step {', '.join(map(repr, unknown))}; the steps are "
            + ", ".join(repr(s.name) for s in REBUILD)
        )
    work.mkdir(parents=True, exist_ok=True)
    log_path = work / "rebuild.json"
    _set_aside_if_damaged(log_path, say)
    for step in (s for s in REBUILD if not only or s.name in only):
        argv = step_argv(step, work, small=small)
        done = _read_log(log_path).get(step.name)
        if resume and done and done.get("argv") == argv and done.get("rc") == 0:
            say(
                f"zoo rebuild: {step.name}: done in an earlier run ({done['seconds'] / 60:.1f} min)"
            )
            continue
        line = "forkctl " + shlex.join(argv)
        say(f"zoo rebuild: {step.name}: {line}")
        start = time.perf_counter()
        if argv[0] == "dagger":  # its rounds' datasets would grow on a rerun: start afresh
            shutil.rmtree(argv[argv.index("--out") + 1], ignore_errors=True)
        rc = run(command_line(argv, progress))
        entry = {
            "argv": argv,
            "command": "forkctl " + shlex.join(step_argv(step, "WORK", small=small)),
            "rc": rc,
            "seconds": time.perf_counter() - start,
        }
        if rc == 0 and step.dataset:  # what the later steps learn from, as it was recorded
            entry["dataset_sha256"] = dataset_checksum(step.dataset.replace("{work}", str(work)))
        log = _read_log(log_path)  # re-read: rebuilds of other steps may share the folder
        log[step.name] = entry
        atomic_write(log_path, json.dumps(log, indent=1))
        if rc != 0:
            raise RebuildError(step.name, rc, line)
    return _publish(_read_log(log_path), work, out, small, results or (lambda path, argv: {}), say)


def _read_log(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def _set_aside_if_damaged(path: Path, say: Callable[[str], None]) -> None:
    """Move a damaged log (not JSON, or not a mapping of steps) to ``rebuild.json.damaged``
    with a warning: its steps count as not done, and run again."""
    try:
        log = _read_log(path)
        if isinstance(log, dict) and all(isinstance(entry, dict) for entry in log.values()):
            return
    except (ValueError, UnicodeDecodeError):  # JSONDecodeError is a ValueError
        pass
    aside = path.with_name(path.name + ".damaged")
    path.replace(aside)
    say(f"warning: {path} is damaged; moved to {aside.name}, and its steps run again")


def _publish(log: dict, work: Path, out: Path, small: bool, results, say) -> list[Path]:
    """Copy the finished outputs into ``out`` with their provenance; the files written."""
    datasets = {step.name: Path(step.dataset).name for step in REBUILD if step.dataset}
    commit = _commit()
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, source in OUTPUTS.items():
        source = Path(source.replace("{work}", str(work)))
        needed = PRODUCED_BY[name]
        if not source.is_file() or any(log.get(n, {}).get("rc") != 0 for n in needed):
            continue
        with replacing(out / name) as partial:  # a reader never sees half a file
            shutil.copyfile(source, partial)
        provenance = {
            "file": name,
            "sha256": sha256(out / name),
            "commands": [log[n]["command"] for n in needed],
            "reproduce": f"forkctl zoo rebuild --only {' '.join(shlex.quote(n) for n in needed)}",
            "wall_time_min": round(sum(log[n]["seconds"] for n in needed) / 60, 2),
            "demonstrations_sha256": {
                datasets[n]: log[n].get("dataset_sha256") for n in needed if n in datasets
            },
            "commit": commit,
            "small": bool(small),
            "notes": [f"{n}: {log[n]['stopped']}" for n in needed if "stopped" in log[n]],
            "results_at_training_time": results(source, log[needed[-1]]["argv"]),
        }
        atomic_write(out / f"{name}.provenance.json", json.dumps(provenance, indent=1) + "\n")
        written.append(out / name)
        say(f"zoo rebuild: wrote {out / name} ({(out / name).stat().st_size / 1e6:.2f} MB)")
    total = sum(entry["seconds"] for entry in log.values())
    say(f"zoo rebuild: {len(written)} files in {out}; {total / 60:.1f} min of steps in all")
    return written


def _commit() -> str:
    """The source's ``git describe``, or a note that it is not a git checkout."""
    try:
        return subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
