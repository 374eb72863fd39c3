"""Files written whole or not at all, and their checksums: the one place that does both.

A reader never sees half a file: ``atomic_write`` and ``replacing`` write into a fresh
temporary file beside the target (created exclusively, so a planted link is never
written through) and rename it over the target only once it is complete; on an error or
an interrupt the temporary file is removed and the target is as it was.

>>> import tempfile, pathlib
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> _ = atomic_write(folder / "note.txt", "hello\\n")
>>> sha256(folder / "note.txt")[:12]
'5891b5b522d5'
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from forkctl.types import UserError


def temporary_beside(path: str | Path) -> Path:
    """A name for a temporary file beside ``path`` that no other writer uses (this
    process's id and a clock reading)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{time.monotonic_ns()}.partial")


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; on leaving the block it replaces
    ``path`` (one rename), or is removed if the block raised."""
    path = Path(path)
    partial = temporary_beside(path)
    try:
        yield partial
        os.replace(partial, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            partial.unlink()
        raise


class BusyError(UserError):
    """Another process is writing the same output now."""


LOCK_NAME = ".forkctl.lock"


def lock_path(target: str | Path, folder: bool = False) -> Path:
    """The lock file of an output ``target``: inside it (``.forkctl.lock``) when the
    target is a folder, so that nothing is written outside the folder the user named;
    ``.NAME.lock`` beside it when it is a file. It lies there while a writer holds it."""
    target = Path(target)
    return target / LOCK_NAME if folder else target.with_name(f".{target.name}.lock")


def own_entries(folder: Path) -> set[str]:
    """The names in ``folder`` that forkctl put there while writing it: its lock and its
    hidden ``.partial``/``.replaced`` staging entries (not the user's files)."""
    return {
        entry.name
        for entry in folder.iterdir()
        if entry.name == LOCK_NAME
        or (entry.name.startswith(".") and entry.name.endswith((".partial", ".replaced")))
    }


def user_entries(folder: Path) -> list[Path]:
    """The entries of ``folder`` other than forkctl's own (``own_entries``), sorted."""
    own = own_entries(folder)
    return sorted(entry for entry in folder.iterdir() if entry.name not in own)


@contextlib.contextmanager
def holding(target: str | Path, what: str, folder: bool = False) -> Iterator[None]:
    """Hold ``target``'s lock (``lock_path``) while the block writes it: a second writer
    of the same output is refused at once with a ``BusyError`` naming it. The lock is
    the kernel's (``flock``): it dies with its process, ``kill -9`` included, so a
    crashed writer never blocks the next one, and the lock file is removed when the
    block ends. A ``folder`` target is created if missing (and removed again if the block
    left it empty) and holds its own lock. A target or a lock file that is a symbolic
    link is refused, never followed. Without ``fcntl`` (not POSIX) the block runs
    unlocked."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no locks
        yield
        return
    target = Path(target)
    if target.is_symlink():
        raise UserError(
            f"{target} is a symbolic link; forkctl writes through none: name the place itself"
        )
    lock = lock_path(target, folder)
    created = folder and not target.exists()
    if lock.parent.exists() and not lock.parent.is_dir():
        raise UserError(f"cannot write {target}: {lock.parent} is not a folder")
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"cannot write {target}: {error.strerror} ({lock.parent})") from None
    flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | getattr(os, "O_NOFOLLOW", 0)  # POSIX only
    while True:
        try:
            descriptor = os.open(lock, flags, 0o644)
        except OSError as error:
            if lock.is_symlink():
                raise UserError(f"{lock} is a symbolic link; refusing to follow it") from None
            raise UserError(f"cannot write {target}: {error.strerror} ({lock})") from None
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            if created:
                with contextlib.suppress(OSError):
                    target.rmdir()
            raise BusyError(
                f"{target}: another forkctl is writing this {what} now; wait for it to "
                "finish or choose another --out"
            ) from None
        try:  # the file locked is still the one under that name (not one a writer removed)
            same = os.path.samestat(os.fstat(descriptor), os.stat(lock, follow_symlinks=False))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(descriptor)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)  # while still held: a waiting writer then locks a fresh file
        os.close(descriptor)
        if created:
            with contextlib.suppress(OSError):  # only if empty: nothing was written
                target.rmdir()


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` atomically, flushed to disk; the path."""
    path = Path(path)
    payload = data.encode() if isinstance(data, str) else data
    with replacing(path) as partial:
        descriptor = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(descriptor, "wb") as stream:
            stream.write(payload)
            stream.flush()
            os.fsync(stream.fileno())
    return path


def save_figure(figure, path: str | Path, **savefig) -> Path:
    """Write a matplotlib ``figure`` to ``path`` whole or not at all (``replacing``), in
    the format its suffix names; ``savefig``'s options pass through. The path."""
    path = Path(path)
    with replacing(path) as partial:
        figure.savefig(partial, format=path.suffix.lstrip(".").lower() or None, **savefig)
    return path


def sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, hex (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def one_line(error: BaseException, kind: bool = False) -> str:
    """An error as one line: an ``OSError`` as 'what: file', others by their message (with
    ``kind``: 'TypeName: its message's first line', for a report of what failed)."""
    if kind:
        text = str(error).strip().splitlines()
        return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")
    if isinstance(error, OSError) and not isinstance(error, UserError) and error.filename:
        return f"{error.strerror or error}: {error.filename}"
    return " ".join(str(error).split()) or type(error).__name__


def refuse_overlap(output: str | Path, inputs: Iterable[tuple[str, str | Path]], what: str) -> None:
    """A ``UserError`` if the folder ``output`` is one of ``inputs`` (``(name, path)``
    pairs), holds one, or lies inside one: writing (or ``--force`` replacing) it would
    destroy or mix into what the command reads. Paths are compared resolved."""
    out = Path(output).resolve()
    for name, path in inputs:
        source = Path(path).resolve()
        if out == source or out in source.parents or source in out.parents:
            relation = (
                "is" if out == source else ("holds" if out in source.parents else "lies inside")
            )
            raise UserError(
                f"{output} {relation} the {name} {path}; the {what} must go to a folder "
                f"apart from it"
            )
