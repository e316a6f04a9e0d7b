"""The folder a run writes into (``toast run --out DIR``): made, checked, locked and cleared.

Why: two runs writing one folder at once both report success and leave a corrupt run.mcap, so a
run holds an exclusive ``flock`` on the folder itself for as long as it writes there and a second
run is refused. A run refused before it starts (a CAN bus that cannot be opened, a recording that
cannot be made) must not cost the previous run's results, and a run that started must not leave
the previous run's summary.json and plot.png beside its own recording. So the new run writes
into a staging folder inside DIR (``.run-staging-*``, the same file system) and :meth:`start`
swaps it in when the run starts stepping: the earlier run's outputs are removed and the staged
files renamed into DIR (the open files keep being written through their descriptors). A run that
ends before :meth:`start` leaves DIR as it was (its staging folder is removed; one left by a
killed process is removed by the next run, under the lock).
A folder that cannot be used (a file in the way, no write permission, a pseudo file system such as
/proc) is found here, before the run unpacks or allocates anything.
"""
from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType

OUTPUTS = ("run.mcap", "can.log", "summary.json", "plot.png")  # what a run writes; replaced when it starts
STAGING_PREFIX = ".run-staging-"  # the staging folder's name in DIR (hidden: not one of the run's outputs)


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
    """``with RunFolder(path) as folder:`` the folder exists, is writable and is this process's
    alone; the run writes into ``folder.staging`` until :meth:`start` replaces the earlier run's
    outputs by the staged files (then ``staging`` is the folder itself). The lock is released on
    leaving (or when the process ends)."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.staging = self.path
        self.started = False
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
                for old in path.glob(STAGING_PREFIX + "*"):  # a killed run's (no run holds the lock now)
                    if old.is_dir():
                        shutil.rmtree(old, ignore_errors=True)
                    else:
                        old.unlink(missing_ok=True)
                self.staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=path))
            except OSError as exc:
                raise RunFolderError(path, f"cannot write into it: {problem_of(exc)}") from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def start(self) -> None:
        """The run has started: the earlier run's outputs go, the staged files take their names in
        the folder (idempotent)."""
        if self.started:
            return
        self.started = True
        staging, self.staging = self.staging, self.path
        if staging == self.path:
            return
        try:
            for name in OUTPUTS:
                (self.path / name).unlink(missing_ok=True)
            for f in sorted(staging.iterdir()):
                os.replace(f, self.path / f.name)
            staging.rmdir()
        except OSError as exc:
            raise RunFolderError(self.path, f"cannot move the run's files into it: {problem_of(exc)}") from None

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if not self.started and self.staging != self.path:  # a run that never started: DIR as it was
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = self.path
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the descriptor releases the flock
