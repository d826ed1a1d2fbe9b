"""`PipedFile`: rerun's file sink writes into a pipe, a thread of ours copies it to the file.

Why not `RecordingStream.save(path)` straight to the file: when the disk fills, rerun's
own file writer (rerun 0.41) either dies, so that the next flush raises "File-writer
thread shut down prematurely", or leaves its flush waiting for an answer that never comes,
which hangs the process for good, at exit too (its at-exit shutdown flushes the same
sink). Through a pipe rerun never sees a write fail: the copying thread reads to the end
whatever happens, keeps the first error, closes the file and drops what comes after, and
the recording raises that error as an OutputError naming the file and the free space.

    pipe = PipedFile(tmp)            # tmp: the file to write
    rec.save(pipe.sink)              # /dev/fd/N, the pipe's write end
    ...                              # pipe.check() raises a write error seen so far
    rec.disconnect()
    pipe.finish(timeout_s)           # waits for the copy; raises its error
"""
from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path

from afmap_core.atomic import DISK_FULL, disk_full
from afmap_core.errors import OutputError

#: Bytes read from the pipe at a time.
CHUNK = 1 << 20


def available() -> bool:
    """Whether rerun can be given a pipe as a path (/dev/fd, Linux and macOS)."""
    return os.path.isdir("/dev/fd")


class PipedFile:
    """The file `path` (created or truncated), written from a pipe by a daemon thread.

    `name` is what errors call the file (the recording's final name, not its temporary)."""

    def __init__(self, path: str | Path, name: str | Path | None = None):
        self.path = Path(path)
        self.name = Path(name or path)
        self.error: BaseException | None = None
        self._file = open(self.path, "wb")
        read_fd, self._write_fd = os.pipe()
        self._thread = threading.Thread(target=self._copy, args=(read_fd,), daemon=True,
                                        name=f"rrd-copy {self.path.name}")
        self._thread.start()

    @property
    def sink(self) -> str:
        """The path that opens the pipe's write end (give it to `RecordingStream.save`)."""
        return f"/dev/fd/{self._write_fd}"

    def _copy(self, read_fd: int) -> None:
        with open(read_fd, "rb", buffering=0) as pipe:
            while chunk := pipe.read(CHUNK):
                if self.error is None:
                    try:
                        self._file.write(chunk)
                    except Exception as exc:  # noqa: BLE001 - kept, raised by check()
                        self.error = exc
                        # Closed now, so that deleting the file frees its space at once.
                        with contextlib.suppress(Exception):
                            self._file.close()
        try:
            self._file.close()
        except Exception as exc:  # noqa: BLE001
            self.error = self.error or exc

    def check(self) -> None:
        """The first write error so far, as an OutputError naming the file; else nothing."""
        exc = self.error
        if exc is None:
            return
        if isinstance(exc, OSError) and exc.errno in DISK_FULL:
            raise disk_full(self.name) from None
        raise OutputError(f"the recording could not be written ({type(exc).__name__}: {exc})",
                          self.name) from None

    def finish(self, timeout_s: float) -> None:
        """After rerun closed its end: close ours, wait for the copy (at most `timeout_s`),
        raise its error."""
        self.close_write_end()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise OutputError(f"the recording was not on disk after {timeout_s:.0f} s; "
                              "is the disk very slow or hung?", self.name)
        self.check()

    def close_write_end(self) -> None:
        if self._write_fd is not None:
            os.close(self._write_fd)
            self._write_fd = None
