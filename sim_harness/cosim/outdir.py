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

The checks are in :mod:`~sim_harness.cosim.outdir_checks`, the lock in
:mod:`~sim_harness.cosim.outdir_lock`, the temporary file of a result written whole in
:mod:`~sim_harness.cosim.atomic`; this module puts them together, and every name stays importable
from here.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from . import interrupts
from .atomic import private_temp
from .outdir_checks import (
    NAME_RESERVE,
    PATH_RESERVE,
    OutputBusyError,
    OutputPathError,
    check_output_dir,
    check_output_file,
    length_problem,
    output_problem,
)
from .outdir_lock import LOCK_NAME, Lock, read_lock

MARK_NAME = ".sbw-fusion.json"
#: what a result folder may hold without being "not empty": our own bookkeeping
_OURS = (LOCK_NAME, MARK_NAME)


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


__all__ = ["LOCK_NAME", "MARK_NAME", "NAME_RESERVE", "PATH_RESERVE", "Lock", "OutputBusyError", "OutputPathError",
           "ResultFile", "ResultFolder", "check_output_dir", "check_output_file", "length_problem", "output_problem",
           "private_temp", "read_lock", "read_mark", "write_mark"]
