"""Exclusive locks on a run folder or a cache entry, so two processes never share one.

`FolderLock(path, what)` takes an `fcntl.flock` on the file `path` (created if
needed). The kernel drops the lock when the holder exits, however it exits
(kill -9 included), so a stale lock file never blocks anyone: only a live
holder does. The holder writes who it is (pid, host, command, start time) into
the file, and a second process is told that and exits with a `LockedError`, or,
with `wait=True`, waits until the holder is done.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from afmap_core.errors import DataError


class LockedError(DataError):
    """Another live process holds the lock."""


def _open_lock_file(path: Path) -> int:
    return os.open(path, os.O_RDWR | os.O_CREAT, 0o644)


def holder_text(info: dict) -> str:
    if not info:
        return "another process (it has not said who it is yet)"
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info.get("since", 0)))
    cmd = " ".join(info.get("command", []))[:200]
    return f"process {info.get('pid')} on {info.get('host')} since {started} ({cmd})"


class FolderLock:
    """An exclusive lock held through the file `path`; a context manager.

    what: the user's word for what is locked ("the output folder", "the synthetic
    cache entry"), used in the messages.
    """

    def __init__(self, path: str | Path, what: str):
        self.path = Path(path)
        self.what = what
        self._fd: int | None = None

    def read_holder(self) -> dict:
        try:
            return json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            return {}

    def acquire(self, wait: bool = False, on_wait=None) -> "FolderLock":
        """Take the lock; LockedError naming the holder when it is taken and not `wait`.

        on_wait(message): called once before waiting (e.g. to print it).
        OSError (a read-only folder, a file in the way) becomes a DataError naming the path.
        """
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = _open_lock_file(self.path)
        except OSError as exc:
            raise DataError(f"cannot create the lock file of {self.what} "
                            f"({exc.strerror or exc}); expected a folder this user can write",
                            self.path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            holder = holder_text(self.read_holder())
            if not wait:
                os.close(fd)
                raise LockedError(f"{self.what} is in use by {holder}; wait for it to finish, "
                                  "or pass --wait to wait for it", self.path) from None
            if on_wait is not None:
                on_wait(f"{self.what} {self.path.parent} is in use by {holder}; waiting for it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        self._fd = fd
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": sys.argv,
                "since": time.time()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        return self

    def release(self) -> None:
        if self._fd is not None:
            # Leave the file (unlinking it would race a waiter that opened it already).
            with_fd, self._fd = self._fd, None
            try:
                os.ftruncate(with_fd, 0)
            except OSError:
                pass
            fcntl.flock(with_fd, fcntl.LOCK_UN)
            os.close(with_fd)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> "FolderLock":
        if not self.held:
            self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
