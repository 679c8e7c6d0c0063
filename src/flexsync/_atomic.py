"""Atomic file writes: a file is either complete or absent, never half written."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary name beside ``path``, then rename it."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write {path}: the folder {path.parent} does not exist")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def remove_leftovers(folder: str | Path) -> list[Path]:
    """Remove the temporary files that writers killed mid-write left in ``folder``
    (``.NAME.PID.part`` of a process that no longer runs); returns them."""
    removed = []
    for path in Path(folder).glob(".*.part"):
        pid = path.name.rsplit(".", 2)[-2]
        if pid.isdigit() and not _running(int(pid)):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


class FolderLock:
    """An exclusive lock on an output folder (its hidden file ``.lock``), held by any
    flexsync command that writes there: a second one gets :class:`BlockingIOError`
    from :meth:`acquire` at once. The lock goes with the process, however it ends."""

    NAME = ".lock"

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self._file = None

    def acquire(self) -> FolderLock:
        import fcntl

        self._file = open(self.folder / self.NAME, "a+")  # noqa: SIM115 - held until release
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.release()
            raise
        return self

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing the file drops the lock
            self._file = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
