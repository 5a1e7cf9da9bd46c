"""Zip archives (FMUs, SSP packages): one check, refusing any entry that could escape the
folder the archive is extracted to or overwrite another, before any extraction or reading."""

from __future__ import annotations

import posixpath
import stat
import zipfile
from pathlib import Path, PurePosixPath

from .errors import InputError


class UnsafeArchiveError(InputError):
    """A zip archive (FMU or SSP) is unreadable or has an entry that would land outside its
    folder or overwrite another entry."""


def _entry_problem(info: zipfile.ZipInfo, seen: set[str]) -> str | None:
    """Why the entry ``info`` must not be extracted, as the rest of a sentence naming it
    (None if it may be), given the normalised names of the entries before it (``seen``, which
    this adds to)."""
    name = info.orig_filename
    escapes = "escapes the folder it is extracted to"
    if "\\" in name or "\\" in info.filename:
        return f"{escapes} (a backslash in its name)"
    if name.startswith("/"):
        return f"{escapes} (an absolute path)"
    if ":" in name:
        return f"{escapes} (a drive letter or ':' in its name)"
    depth = 0
    for part in PurePosixPath(name).parts:
        depth += -1 if part == ".." else (0 if part == "." else 1)
        if depth < 0:
            return f"{escapes} ('..' above the top)"
    if stat.S_ISLNK(info.external_attr >> 16):
        return f"{escapes} (a symlink)"
    key = posixpath.normpath(name).rstrip("/")
    if key in seen:
        return "repeats the name of an earlier entry (extracting one would overwrite the other)"
    seen.add(key)
    return None


def check_archive(path: str | Path) -> list[str]:
    """Entry names of a zip archive, after refusing any entry that could escape the folder it
    is extracted to or overwrite another: an absolute path, a drive letter, a backslash, ``..``
    above the top, a symlink, a name given twice (also after normalising ``.`` and ``..``).

    The one check for every archive this package opens: FMU and SSP extraction
    (:func:`safe_extract`), reading an FMU's modelDescription and ``sbw-fusion validate``.

    Raises
    ------
    UnsafeArchiveError
        Naming the archive and the first offending entry (or saying it is not a zip archive).
    """
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UnsafeArchiveError(f"{path}: not a readable zip archive ({exc})") from None
    with zf:
        names: list[str] = []
        seen: set[str] = set()
        for info in zf.infolist():
            problem = _entry_problem(info, seen)
            if problem:
                raise UnsafeArchiveError(f"{path}: archive entry '{info.orig_filename}' {problem}; "
                                         "refusing to extract")
            names.append(info.filename)
    return names


def safe_extract(archive: str | Path, dest: str | Path) -> Path:
    """Extract a zip archive into ``dest`` after :func:`check_archive`; return ``dest``."""
    check_archive(archive)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(archive) as zf:
        zf.extractall(dest)
    return dest


