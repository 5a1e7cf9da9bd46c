"""The checks of an output path before any work: :func:`check_output_file` and
:func:`check_output_dir` refuse a path too long for the file system, with a file in the way of
its folder, in a folder that cannot be written, or an existing folder where a file goes (and a
file where a folder goes): :class:`OutputPathError` (an
:class:`~sim_harness.cosim.errors.InputError`, exit 2), naming the path and the problem.
:mod:`sim_harness.cosim.outdir` re-exports these names."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from .errors import InputError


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
