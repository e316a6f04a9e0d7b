"""The folder a run writes into (``toast run --out DIR``): made, checked, locked and cleared.

Why: two runs writing one folder at once both report success and leave a corrupt run.mcap, so a
run holds an exclusive ``flock`` on the folder itself for as long as it writes there and a second
run is refused. A run that fails must not leave the previous run's summary.json and plot.png
beside its own recording, so the run's outputs of an earlier run are removed once the lock is held.
A folder that cannot be used (a file in the way, no write permission, a pseudo file system such as
/proc) is found here, before the run unpacks or allocates anything.
"""
from __future__ import annotations

import errno
import fcntl
import os
import tempfile
from pathlib import Path
from types import TracebackType

OUTPUTS = ("run.mcap", "can.log", "summary.json", "plot.png")  # what a run writes; removed before it starts


class RunFolderError(Exception):
    """The run's folder cannot be used: ``folder`` and ``problem`` (the message is "FOLDER: PROBLEM");
    ``toast run`` reports it as ``--out FOLDER: PROBLEM``, exit 2."""

    def __init__(self, folder: Path, problem: str):
        super().__init__(f"{folder}: {problem}")
        self.folder, self.problem = Path(folder), problem


def problem_of(exc: OSError) -> str:
    """One line for an OSError on the folder or a file in it (the errno's text, not the repr)."""
    if exc.errno in (errno.EEXIST, errno.ENOTDIR):
        return "not a folder (a file is in the way)"
    return exc.strerror or str(exc)


class RunFolder:
    """``with RunFolder(path):`` the folder exists, is writable, is this process's alone and holds
    no outputs of an earlier run; the lock is released on leaving (or when the process ends)."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._fd: int | None = None

    def __enter__(self) -> "RunFolder":
        path = self.path
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as exc:
            raise RunFolderError(path, problem_of(exc) if exc.errno in (errno.EEXIST, errno.ENOTDIR)
                                 else f"cannot create it: {problem_of(exc)}") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunFolderError(path, "another run is writing into this folder (it holds its lock); wait for "
                                           "it or choose another --out") from None
            except OSError as exc:
                raise RunFolderError(path, f"cannot lock it: {problem_of(exc)}") from None
            try:
                with tempfile.TemporaryFile(dir=path):  # an unnamed file where the system allows: nothing left
                    pass
                for name in OUTPUTS:
                    (path / name).unlink(missing_ok=True)
            except OSError as exc:
                raise RunFolderError(path, f"cannot write into it: {problem_of(exc)}") from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the descriptor releases the flock
