"""Zip archives (FMUs, SSP packages) extracted only if no entry escapes its folder."""

from __future__ import annotations

import stat
import zipfile
from pathlib import Path, PurePosixPath


class UnsafeArchiveError(ValueError):
    """A zip archive (FMU or SSP) has an entry that would land outside its folder."""


def check_archive(path: str | Path) -> list[str]:
    """Entry names of a zip archive, after refusing any that could escape the folder it is
    extracted to: absolute paths, drive letters, backslashes, ``..`` above the top, symlinks.

    Raises
    ------
    UnsafeArchiveError
        Naming the archive and the first offending entry.
    """
    path = Path(path)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UnsafeArchiveError(f"{path}: not a readable zip archive ({exc})") from None
    with zf:
        names = []
        for info in zf.infolist():
            name = info.filename
            parts = PurePosixPath(name).parts
            depth, escapes = 0, False
            for part in parts:
                depth += -1 if part == ".." else (0 if part == "." else 1)
                escapes = escapes or depth < 0
            if (escapes or name.startswith("/") or "\\" in name or ":" in name
                    or stat.S_ISLNK(info.external_attr >> 16)):
                raise UnsafeArchiveError(
                    f"{path}: archive entry '{name}' escapes the folder it is extracted to "
                    "(absolute path, '..', drive, backslash or symlink); refusing to extract")
            names.append(name)
    return names


def safe_extract(archive: str | Path, dest: str | Path) -> Path:
    """Extract a zip archive into ``dest`` after :func:`check_archive`; return ``dest``."""
    check_archive(archive)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(archive) as zf:
        zf.extractall(dest)
    return dest


