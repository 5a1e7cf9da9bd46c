"""Output paths of a command: checked before any work, locked while written, replaced whole.

- :func:`check_output_file` and :func:`check_output_dir` refuse, before anything is simulated,
  an output path with a file in the way of its folder, in a folder that cannot be written, or an
  existing folder where a file goes (and a file where a folder goes): :class:`OutputPathError`
  (an :class:`~sim_harness.cosim.errors.InputError`, exit 2), naming the path and the problem.
- :class:`Lock` takes an exclusive ``fcntl.flock`` on a lock file (``.sbw-fusion.lock`` inside a
  result folder) holding the pid, command line and start time of its holder; a second writer is
  refused at once with :class:`OutputBusyError`, naming the first. The kernel drops the lock of
  a process that dies, so a lock file left by a killed run blocks nothing.
- :class:`ResultFolder` puts the three together for a result folder: checked, locked, refused if
  it is not empty and not a previous result of the same run (:data:`MARK_NAME` says whose it is;
  ``force`` replaces anything), then written into a temporary sibling folder that is swapped in
  whole at the end, so no stale file survives and a run that raises leaves the previous result as
  it was. ``in_place`` (a resumable sweep) writes into the folder itself instead.
- :func:`check_result_file` does the same for a single result file (``simulate --output``).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import stat
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from . import interrupts
from .errors import InputError

LOCK_NAME = ".sbw-fusion.lock"
MARK_NAME = ".sbw-fusion.json"
#: what a result folder may hold without being "not empty": our own bookkeeping
_OURS = (LOCK_NAME, MARK_NAME)


class OutputPathError(InputError):
    """An output path cannot be written: a file in the way, a folder that is not writable, a
    folder where a file goes, or a folder holding something else (message: path and problem)."""


class OutputBusyError(OutputPathError):
    """Another process is writing the same output (the message names its pid and command)."""


# ------------------------------------------------------------------ checks before any work

#: bytes a lock or temporary name adds to the name of the output it belongs to, at most
#: (``.<name>.partial-XXXXXXXX`` beside a folder; ``.<stem>.meta.json.XXXXXXXX.part`` beside a CSV)
NAME_RESERVE = 24
#: bytes of the paths written inside an output folder, at most (a sweep's
#: ``timeseries/run_id=<id>/.data.parquet.XXXXXXXX.part``)
PATH_RESERVE = 256


def _limit(folder: Path, name: str, default: int) -> int:
    """The file system's ``pathconf`` limit ``name`` for ``folder`` (its nearest existing parent)."""
    for p in (folder, *folder.parents):
        try:
            return os.pathconf(p, name)
        except (OSError, ValueError):
            continue
    return default


def length_problem(path: str | Path) -> str | None:
    """Why ``path`` is too long to be written (with the lock and temporary files written beside it
    and, for a folder, the files written in it), as the rest of a sentence naming it, or None: a
    name longer than the file system's limit (``NAME_MAX``, 255 bytes on most) less
    :data:`NAME_RESERVE`, a folder name above it longer than that limit, or a whole path longer
    than ``PATH_MAX`` (4096 bytes) less :data:`PATH_RESERVE`."""
    path = Path(os.path.abspath(path))
    name_max = _limit(path.parent, "PC_NAME_MAX", 255)
    path_max = _limit(path.parent, "PC_PATH_MAX", 4096)
    size = len(os.fsencode(path.name))
    if size > name_max - NAME_RESERVE:
        return (f"its name is {size} bytes long: allowed at most {name_max - NAME_RESERVE} bytes (the file system's "
                f"limit of {name_max} less {NAME_RESERVE} for the lock and temporary files written beside it)")
    for part in path.parent.parts:
        if len(os.fsencode(part)) > name_max:
            return (f"the name of its folder {part[:40]}... is {len(os.fsencode(part))} bytes long: allowed at most "
                    f"{name_max} bytes (the file system's limit)")
    size = len(os.fsencode(str(path)))
    if size > path_max - PATH_RESERVE:
        return (f"the path is {size} bytes long: allowed at most {path_max - PATH_RESERVE} bytes (the file system's "
                f"limit of {path_max} less {PATH_RESERVE} for the files written in it and beside it)")
    return None


def private_temp(path: Path, suffix: str = ".part") -> Path:
    """A new, empty file beside ``path`` for it to be written to and renamed over ``path``:
    ``.<name>.XXXXXXXX<suffix>``, created with ``O_EXCL`` under a random name (``mkstemp``: no
    file, symbolic link or other process's temporary file is ever written through), with the
    permissions a new file gets (the umask's, not mkstemp's 0600)."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
    finally:
        os.close(fd)
    return Path(name)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()


def _probe(folder: Path) -> str | None:
    """None if a file can be created in ``folder``, else why not (the OS's words)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".sbw-probe-", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(name)
    return None


def output_problem(path: str | Path, *, folder: bool, beside: bool = True) -> str | None:
    """Why ``path`` cannot be written as a folder (``folder``) or a file, as the rest of a
    sentence naming it, or None: too long (:func:`length_problem`), a file in the way of it or
    of a folder above it, an existing
    folder where a file goes or a file where a folder goes, a folder that cannot be written
    (an existing folder itself, and, with ``beside``, the folder it is in: a result is written
    beside it and renamed)."""
    path = Path(os.path.abspath(path))
    too_long = length_problem(path)  # first: exists() raises for a name over the limit
    if too_long:
        return too_long
    if path.exists() or path.is_symlink():
        if folder and not path.is_dir():
            return "exists and is not a folder (allowed: a folder, or a path that does not exist yet)"
        if not folder and path.is_dir():
            return "is an existing folder, where the result file goes (allowed: a file path)"
    existing = next(p for p in (path, *path.parents) if p.exists() or p.is_symlink())
    if existing != path and not existing.is_dir():
        return f"{existing} is a file, in the way of the folder {path if folder else path.parent}"
    writable = [path] if folder and existing == path else []
    if beside or existing != path:
        writable.append(existing if existing != path else path.parent)  # where it is created or renamed
    for where in writable:
        why = _probe(where)
        if why:
            return f"cannot write in the folder {where} ({why})"
    return None


def check_output_file(path: str | Path, *, option: str = "--output", also: Iterable[str | Path] = ()) -> None:
    """Refuse an output file (and the files ``also`` written beside it) that cannot be written;
    see :func:`output_problem`."""
    for p in (path, *also):
        problem = output_problem(p, folder=False)
        if problem:
            sep = ": " if problem.startswith(("its ", "the ")) else " "  # length_problem's sentences
            raise OutputPathError(f"{option} {path}: {p}{sep}{problem}; nothing was run or written" if p != path
                                  else f"{option} {path}: {problem}; nothing was run or written")


def check_output_dir(path: str | Path, *, option: str = "--out", files: Iterable[str] = (),
                     folders: Iterable[str] = (), in_place: bool = False) -> None:
    """Refuse an output folder that cannot be written (:func:`output_problem`; ``in_place``:
    written into, not beside and renamed), or holding a folder where one of ``files`` goes or a
    file where one of ``folders`` goes (names relative to it)."""
    path = Path(path)
    problem = output_problem(path, folder=True, beside=not in_place)
    if problem:
        raise OutputPathError(f"{option} {path}: {problem}; nothing was run or written")
    for name in files:
        if (path / name).is_dir():
            raise OutputPathError(f"{option} {path}: {path / name} is a folder, where the result file {name} goes; "
                                  "nothing was run or written")
    for name in folders:
        if (path / name).exists() and not (path / name).is_dir():
            raise OutputPathError(f"{option} {path}: {path / name} is a file, where the result folder {name} goes; "
                                  "nothing was run or written")


# ------------------------------------------------------------------ the lock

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


# ------------------------------------------------------------------ result folders

def read_mark(folder: str | Path) -> dict[str, Any] | None:
    """The mark a :class:`ResultFolder` left in ``folder`` (``{"identity", ...}``), or None."""
    return read_lock(Path(folder) / MARK_NAME)


def write_mark(folder: str | Path, identity: str, command: str | None = None) -> None:
    info = {"identity": identity, "command": command if command is not None else " ".join(sys.argv),
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    path = Path(folder) / MARK_NAME
    tmp = private_temp(path)
    try:
        tmp.write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in _OURS) if folder.is_dir() else []


class ResultFolder:
    """A result folder ``out`` for the run ``identity`` (e.g. "the run of scenario 'dlc_mu08'").

    On entry (before any work): :func:`check_output_dir`; refuse ``out`` if it holds anything
    and is not a previous result of the same run (its :data:`MARK_NAME`, else ``recognise(out)``,
    an identity read from the files of a result written before marks existed) unless ``force``;
    create ``out`` and take its :class:`Lock` (``out/.sbw-fusion.lock``); then :attr:`work` is
    a fresh temporary folder beside ``out`` (``.<name>.partial-*``) to write the result into.
    On a normal exit the mark is written into it and it replaces ``out`` whole (two renames);
    if the block raises, it is deleted and ``out`` is left as it was (and removed if this
    created it). Leftovers of a killed run (``.<name>.partial-*``, ``.<name>.old-*``) are removed
    once the lock is held.

    ``in_place``: :attr:`work` is ``out`` itself (a sweep, resumable: it keeps what finished),
    marked on entry; ``force`` then empties it first if it holds something else (so the forced
    run is resumable too). ``foreign(out)``: the entries of a previous result of the same run
    that the run does not write (a folder written in place would mix them in); any is refused as
    "something else" is. If the block raises, what it wrote stays (it is resumable); only
    when nothing but the mark and empty folders was added are they removed again.
    """

    def __init__(self, out: str | Path, *, identity: str, force: bool = False,
                 recognise: Callable[[Path], str | None] | None = None, in_place: bool = False,
                 option: str = "--out", files: Iterable[str] = (), folders: Iterable[str] = (),
                 foreign: Callable[[Path], list[str]] | None = None):
        self.shown = Path(out)  # as the user wrote it, for the messages
        out = Path(os.path.abspath(out))
        try:
            self.out = out.resolve() if out.is_symlink() else out
        except OSError:  # a name over the file system's limit: refused on entry (length_problem)
            self.out = out
        self.identity = identity
        self.force = force
        self.recognise = recognise
        self.in_place = in_place
        self.option = option
        self.files, self.folders = tuple(files), tuple(folders)
        self.foreign = foreign
        self.work: Path = self.out
        self.replaced: str | None = None  # what a forced run replaced
        self._lock: Lock | None = None
        self._created = False  # out did not exist: made by this run
        self._before: set[str] = set()  # out's entries before this run (in place)

    def previous(self) -> str | None:
        """Whose result ``out`` holds: None if it holds nothing (or does not exist), the identity
        of the run that wrote it, or a description of what else is there."""
        entries = _entries(self.out)
        mark = read_mark(self.out)
        if mark and mark.get("identity"):
            return str(mark["identity"])
        if not entries:
            return None
        found = self.recognise(self.out) if self.recognise is not None else None
        if found:
            return found
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        return f"{len(entries)} entr{'y' if len(entries) == 1 else 'ies'} of something else: {shown}"

    def _check_contents(self) -> bool:
        """Refuse (OutputPathError) ``out`` holding something else unless ``force``; True if it
        will be replaced by something that is not a previous result of this run."""
        whose = self.previous()
        if whose is None:
            return False
        if whose == self.identity:
            extra = self.foreign(self.out) if self.foreign is not None else []
            if not extra:
                return False
            if not self.force:
                shown = ", ".join(extra[:5]) + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
                raise OutputPathError(
                    f"{self.option} {self.shown}: the folder holds a previous result of {self.identity} and "
                    f"{len(extra)} entr{'y' if len(extra) == 1 else 'ies'} it does not write ({shown}); refusing "
                    "to write into it: move them out, pass --force to empty it first, or choose another folder; "
                    "nothing was run or written")
            self.replaced = f"{whose}, with {len(extra)} entries of something else"
            return True
        if not self.force:
            raise OutputPathError(
                f"{self.option} {self.shown}: the folder is not empty and is not a previous result of {self.identity} "
                f"(it holds {whose}); refusing to replace it: pass --force to replace it whole, or choose another "
                "folder; nothing was run or written")
        self.replaced = whose
        return True

    def __enter__(self) -> ResultFolder:
        # a signal waits until the folder is taken (or refused) whole, then is acted on here
        try:
            with interrupts.deferred():
                return self._enter()
        except BaseException:
            self._release(failed=True)
            raise

    def _enter(self) -> ResultFolder:
        check_output_dir(self.shown, option=self.option, files=self.files if self.in_place else (),
                         folders=self.folders if self.in_place else (), in_place=self.in_place)
        self._check_contents()
        self.out.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.out.mkdir()
            self._created = True
        except FileExistsError:
            pass
        try:
            self._lock = Lock(self.out / LOCK_NAME, what=f"{self.option} {self.shown}").acquire()
        except BaseException:
            if self._created:  # made by this run but locked by another: it is the other's now
                self._created = False
            raise
        try:
            foreign = self._check_contents()  # again, now that no other run of ours can change it
            self._remove_leftovers()
            if self.in_place:
                if foreign:  # --force: empty it, then run in place as into a new folder
                    for name in _entries(self.out):
                        p = self.out / name
                        shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
                self._before = set(_entries(self.out))
                self.work = self.out
                write_mark(self.out, self.identity)
            else:
                self.work = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.partial-", dir=self.out.parent))
        except BaseException:
            self._release(failed=True)
            raise
        return self

    def _remove_leftovers(self) -> None:
        for pattern in (f".{self.out.name}.partial-*", f".{self.out.name}.old-*"):
            for p in self.out.parent.glob(pattern):
                shutil.rmtree(p, ignore_errors=True)

    def _swap_in(self) -> None:
        """Replace ``out`` by :attr:`work`; the lock file is linked into it first, so the lock
        stays the same file under ``out`` throughout."""
        write_mark(self.work, self.identity)
        os.link(self.out / LOCK_NAME, self.work / LOCK_NAME)
        old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.old-", dir=self.out.parent))  # empty: renamed onto
        self.out.rename(old)
        self.work.rename(self.out)
        self.work = self.out
        shutil.rmtree(old, ignore_errors=True)

    def _release(self, *, failed: bool) -> None:
        if failed and not self.in_place and self.work != self.out:
            shutil.rmtree(self.work, ignore_errors=True)
        if failed and self.in_place and self._lock is not None:
            # a run that added nothing but our mark and empty folders leaves no trace
            added = [self.out / n for n in _entries(self.out) if n not in self._before]
            if not any(p.is_file() for a in added for p in (a, *a.rglob("*"))):
                for p in added:
                    shutil.rmtree(p, ignore_errors=True)
                if not self._before:
                    (self.out / MARK_NAME).unlink(missing_ok=True)
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if failed and self._created and self.out.is_dir() and not any(self.out.iterdir()):
            self.out.rmdir()  # made by this run, which wrote nothing

    def __exit__(self, exc_type, exc, tb) -> None:
        with interrupts.deferred():  # the swap and the release are not cut short by a signal
            if exc_type is None:
                try:
                    if not self.in_place:
                        self._swap_in()
                except BaseException:
                    self._release(failed=True)
                    raise
                self._release(failed=False)
            else:
                self._release(failed=True)


class ResultFile:
    """A result file ``path`` (and the files ``also`` written with it, e.g. a CSV's
    ``.meta.json``) for the run ``identity``: :func:`check_output_file`; refused if it exists and
    ``recognise(path)`` (the identity of the result it holds, None if it is no result) is not
    ``identity``, unless ``force``; then its folder is made and ``.<name>.lock`` beside it taken
    (:class:`Lock`) for the ``with`` block. If the block raises, the folders this made are removed
    again (if empty). The file itself is written by the caller (atomically: write_result)."""

    def __init__(self, path: str | Path, *, identity: str, force: bool = False,
                 recognise: Callable[[Path], str | None] | None = None, option: str = "--output",
                 also: Iterable[str | Path] = ()):
        self.path, self.identity, self.force = Path(path), identity, force
        self.recognise, self.option, self.also = recognise, option, tuple(Path(p) for p in also)
        self._lock: Lock | None = None
        self._made: list[Path] = []

    def _check_existing(self) -> None:
        existing = [p for p in (self.path, *self.also) if p.exists()]
        if not existing or self.force:
            return
        whose = self.recognise(self.path) if self.recognise is not None and self.path.exists() else None
        if whose == self.identity:
            return
        what = f"a result of {whose}" if whose else "not a result of sbw-fusion"
        raise OutputPathError(
            f"{self.option} {self.path}: {existing[0]} exists and is not a previous result of {self.identity} (it is "
            f"{what}); refusing to overwrite it: pass --force to replace it, or choose another file; nothing was run "
            "or written")

    def __enter__(self) -> ResultFile:
        try:
            with interrupts.deferred():  # as ResultFolder: taken or refused whole
                return self._enter()
        except BaseException:
            self._release(failed=True)
            raise

    def _enter(self) -> ResultFile:
        check_output_file(self.path, option=self.option, also=self.also)
        self._check_existing()
        folder = Path(os.path.abspath(self.path)).parent
        self._made = [p for p in (folder, *folder.parents) if not p.exists()]
        folder.mkdir(parents=True, exist_ok=True)
        try:
            self._lock = Lock(folder / f".{self.path.name}.lock", what=f"{self.option} {self.path}").acquire()
            self._check_existing()
        except BaseException:
            self._release(failed=True)
            raise
        return self

    def _release(self, *, failed: bool) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if failed:
            for p in self._made:  # innermost first
                try:
                    p.rmdir()
                except OSError:
                    break

    def __exit__(self, exc_type, exc, tb) -> None:
        with interrupts.deferred():
            self._release(failed=exc_type is not None)


__all__ = ["LOCK_NAME", "MARK_NAME", "Lock", "OutputBusyError", "OutputPathError", "ResultFile", "ResultFolder",
           "check_output_dir", "check_output_file", "output_problem", "read_lock", "read_mark", "write_mark"]
