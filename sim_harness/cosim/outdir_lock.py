"""The lock of an output: :class:`Lock` takes an exclusive ``fcntl.flock`` on a lock file
(``.sbw-fusion.lock`` inside a result folder) holding the pid, command line and start time of its
holder; a second writer is refused at once with :class:`OutputBusyError`, naming the first. The
kernel drops the lock of a process that dies, so a lock file left by a killed run blocks
nothing. :mod:`sim_harness.cosim.outdir` re-exports these names."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import stat
import sys
import time
from pathlib import Path
from typing import Any

from .outdir_checks import OutputBusyError, OutputPathError

LOCK_NAME = ".sbw-fusion.lock"


def _holder_text(info: dict[str, Any] | None) -> str:
    if not info:
        return "pid unknown (it is starting)"
    return (f"pid {info.get('pid', '?')}: {info.get('command', '?')}, started {info.get('started', '?')}"
            + (f" on {info['host']}" if info.get("host") else ""))


def read_lock(path: str | Path) -> dict[str, Any] | None:
    """What the holder of the lock file ``path`` wrote into it (pid, command, started, host); None
    if it is not a plain file of at most 64 KiB (a symbolic link is not followed) or not JSON."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        info = json.loads(os.read(fd, 1 << 16).decode("utf-8"))
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)
    return info if isinstance(info, dict) else None


def _not_ours(path: Path, what: str, kind: str) -> OutputPathError:
    return OutputPathError(
        f"{what}: its lock file {path} is {kind}, not a plain file sbw-fusion created; refusing to open or write "
        "through it: remove it (a lock file left by a process that ended is reused as it is); nothing was run or "
        "written")


class Lock:
    """An exclusive, non-blocking ``fcntl.flock`` on ``path`` (created if missing), holding
    ``{"pid", "command", "started", "host"}``; refused at once if another process holds it
    (:class:`OutputBusyError` naming that process and ``what``). Released (and the file removed)
    by :meth:`release` or at the end of a ``with`` block."""

    def __init__(self, path: str | Path, *, what: str, command: str | None = None):
        self.path = Path(path)
        self.what = what
        self.command = command if command is not None else " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
        self._fd: int | None = None

    def acquire(self) -> Lock:
        """Take the lock. The file is opened with ``O_NOFOLLOW`` (a symbolic link planted at its
        name is refused, never written through) and must be a plain file; one with other hard
        links is never written into: its name is dropped and a new file made. A file left by a
        process that ended (no ``flock``) is reused."""
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC,
                             0o644)
            except OSError as exc:
                if exc.errno == errno.ELOOP:
                    raise _not_ours(self.path, self.what, "a symbolic link") from None
                raise
            try:
                if not stat.S_ISREG(os.fstat(fd).st_mode):
                    raise _not_ours(self.path, self.what, "not a plain file (a folder, FIFO or device)")
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EACCES, errno.EAGAIN):
                    raise
                raise OutputBusyError(
                    f"{self.what} is in use by another sbw-fusion process ({_holder_text(read_lock(self.path))}); "
                    "refusing to write into it at the same time: wait for that process to finish, or choose "
                    f"another path (lock file {self.path})") from None
            except BaseException:
                os.close(fd)
                raise
            st = os.fstat(fd)
            try:  # the file may have been removed by its previous holder between open and flock
                same = st.st_ino == os.lstat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same and st.st_nlink > 1:  # a hard link to a file of someone's: never written into
                os.unlink(self.path)
                same = False
            if same:
                break
            os.close(fd)
        info = {"pid": os.getpid(), "command": self.command, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "host": os.uname().nodename}
        os.ftruncate(fd, 0)
        os.write(fd, (json.dumps(info) + "\n").encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            if os.fstat(self._fd).st_ino == os.lstat(self.path).st_ino:
                os.unlink(self.path)
        except FileNotFoundError:
            pass
        finally:
            os.close(self._fd)  # drops the lock
            self._fd = None

    def __enter__(self) -> Lock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
