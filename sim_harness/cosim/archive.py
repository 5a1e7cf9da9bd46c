"""Zip archives (FMUs, SSP packages): one check, refusing any entry that could escape the
folder the archive is extracted to or overwrite another, and any archive that would inflate
past the size limits (a zip bomb), before any extraction or reading.

Size limits, read from the zip's central directory before anything is extracted:

- the total uncompressed size, at most :data:`MAX_BYTES` (2 GiB);
- the compression ratio (uncompressed / compressed), at most :data:`MAX_RATIO` (100:1) for
  every entry and for the whole archive; entries (and archives) that inflate to at most
  :data:`RATIO_ALLOWANCE` (1 MiB) are not held to it, so small, very compressible files are fine.

Raise them with the keyword arguments ``max_bytes`` / ``max_ratio`` of :func:`check_archive` and
:func:`safe_extract`, or for every archive a process opens with the environment variables
``SBW_ARCHIVE_MAX_BYTES`` / ``SBW_ARCHIVE_MAX_RATIO``. Extraction counts the bytes it actually
writes and refuses an entry that inflates past its declared size or a total past the limit
(the central directory may lie), removing what it wrote.
"""

from __future__ import annotations

import os
import posixpath
import shutil
import stat
import zipfile
import zlib
from pathlib import Path, PurePosixPath

from .errors import InputError

#: default limit of an archive's total uncompressed size, bytes
MAX_BYTES = 2 * 1024**3
#: default limit of the compression ratio of an entry and of the whole archive
MAX_RATIO = 100.0
#: entries (and archives) inflating to at most this many bytes are not held to the ratio limit
RATIO_ALLOWANCE = 1024**2
#: environment variables that replace the defaults
MAX_BYTES_ENV, MAX_RATIO_ENV = "SBW_ARCHIVE_MAX_BYTES", "SBW_ARCHIVE_MAX_RATIO"
_CHUNK = 1 << 20


class UnsafeArchiveError(InputError):
    """A zip archive (FMU or SSP) is unreadable, has an entry that would land outside its
    folder or overwrite another entry, or would inflate past the size limits."""


def _limit(value: float | None, env: str, default: float, kind: type) -> float:
    if value is None:
        text = os.environ.get(env, "").strip()
        if not text:
            return default
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not value >= 1:
            allowed = "an integer >= 1 (bytes)" if kind is int else "a number >= 1"
            raise InputError(f"environment variable {env}={text!r}: allowed {allowed}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 1:
        raise InputError(f"archive limit {value!r}: allowed a number >= 1")
    return value


def limits(max_bytes: int | None = None, max_ratio: float | None = None) -> tuple[int, float]:
    """``(max_bytes, max_ratio)`` in force: the arguments, else the environment variables
    (:data:`MAX_BYTES_ENV`, :data:`MAX_RATIO_ENV`), else :data:`MAX_BYTES` and :data:`MAX_RATIO`."""
    return (int(_limit(max_bytes, MAX_BYTES_ENV, MAX_BYTES, int)),
            float(_limit(max_ratio, MAX_RATIO_ENV, MAX_RATIO, float)))


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if n >= scale:
            return f"{n} bytes ({n / scale:.3g} {unit})"
    return f"{n} bytes"


def _raise_hint(kwarg: str, env: str) -> str:
    return f"raise the limit with {kwarg}= or the environment variable {env}"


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


def _ratio(size: int, compressed: int) -> float:
    return size / max(compressed, 1)


def check_archive(path: str | Path, *, max_bytes: int | None = None, max_ratio: float | None = None) -> list[str]:
    """Entry names of a zip archive, after refusing any entry that could escape the folder it
    is extracted to or overwrite another: an absolute path, a drive letter, a backslash, ``..``
    above the top, a symlink, a name given twice (also after normalising ``.`` and ``..``);
    and an archive whose central directory declares more than ``max_bytes`` uncompressed in all,
    or an entry (or the whole) compressed more than ``max_ratio``:1 (see the module docstring
    for the defaults and the small-entry allowance).

    The one check for every archive this package opens: FMU and SSP extraction
    (:func:`safe_extract`), reading an FMU's modelDescription and ``sbw-fusion validate``.

    Raises
    ------
    UnsafeArchiveError
        Naming the archive and the first offending entry (or saying it is not a zip archive),
        or the size or ratio found and the limit.
    """
    path = Path(path)
    max_bytes, max_ratio = limits(max_bytes, max_ratio)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UnsafeArchiveError(f"{path}: not a readable zip archive ({exc})") from None
    with zf:
        names: list[str] = []
        seen: set[str] = set()
        total = compressed = 0
        for info in zf.infolist():
            problem = _entry_problem(info, seen)
            if problem:
                raise UnsafeArchiveError(f"{path}: archive entry '{info.orig_filename}' {problem}; "
                                         "refusing to extract")
            ratio = _ratio(info.file_size, info.compress_size)
            if info.file_size > RATIO_ALLOWANCE and ratio > max_ratio:
                raise UnsafeArchiveError(
                    f"{path}: archive entry '{info.orig_filename}' inflates {_size(info.compress_size)} to "
                    f"{_size(info.file_size)}, a compression ratio of {ratio:.0f}:1, above the limit of "
                    f"{max_ratio:g}:1 (entries over {_size(RATIO_ALLOWANCE)}); refusing to extract a "
                    f"possible zip bomb ({_raise_hint('max_ratio', MAX_RATIO_ENV)})")
            total += info.file_size
            compressed += info.compress_size
            names.append(info.filename)
        if total > max_bytes:
            raise UnsafeArchiveError(
                f"{path}: the archive inflates to {_size(total)}, above the limit of {_size(max_bytes)}; "
                f"refusing to extract ({_raise_hint('max_bytes', MAX_BYTES_ENV)})")
        ratio = _ratio(total, compressed)
        if total > RATIO_ALLOWANCE and ratio > max_ratio:
            raise UnsafeArchiveError(
                f"{path}: the archive inflates {_size(compressed)} to {_size(total)} in {len(names)} entries, "
                f"a compression ratio of {ratio:.0f}:1, above the limit of {max_ratio:g}:1; refusing to "
                f"extract a possible zip bomb ({_raise_hint('max_ratio', MAX_RATIO_ENV)})")
    return names


def safe_extract(archive: str | Path, dest: str | Path, *, max_bytes: int | None = None,
                 max_ratio: float | None = None) -> Path:
    """Extract a zip archive into ``dest`` after :func:`check_archive`; return ``dest``.

    Counts the bytes written: an entry that inflates past the size its central directory
    declares (or fails its CRC), or a total past ``max_bytes``, is refused with an
    :class:`UnsafeArchiveError` and what was extracted is removed (``dest`` too if this created it).
    """
    archive = Path(archive)
    check_archive(archive, max_bytes=max_bytes, max_ratio=max_ratio)
    max_bytes, _ = limits(max_bytes, max_ratio)
    dest = Path(dest)
    created = not dest.exists()
    dest.mkdir(parents=True, exist_ok=True)
    written_paths: list[Path] = []
    total = 0
    try:
        with zipfile.ZipFile(archive) as zf:
            for info in zf.infolist():
                parts = PurePosixPath(posixpath.normpath(info.filename)).parts
                target = dest.joinpath(*parts) if parts != (".",) else dest
                if info.is_dir():
                    if not target.is_dir():
                        target.mkdir(parents=True, exist_ok=True)
                        written_paths.append(target)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                written = 0
                try:
                    with zf.open(info) as src, open(target, "xb") as out:
                        written_paths.append(target)
                        while chunk := src.read(_CHUNK):
                            written += len(chunk)
                            total += len(chunk)
                            if written > info.file_size:
                                raise UnsafeArchiveError(
                                    f"{archive}: archive entry '{info.orig_filename}' inflates past its declared "
                                    f"size of {_size(info.file_size)}; refusing to extract")
                            if total > max_bytes:
                                raise UnsafeArchiveError(
                                    f"{archive}: extracting wrote more than the limit of {_size(max_bytes)}; "
                                    f"refusing to extract ({_raise_hint('max_bytes', MAX_BYTES_ENV)})")
                            out.write(chunk)
                except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
                    raise UnsafeArchiveError(f"{archive}: archive entry '{info.orig_filename}' does not inflate "
                                             f"to its declared size and CRC ({exc}); refusing to extract") from None
                if written != info.file_size:
                    raise UnsafeArchiveError(
                        f"{archive}: archive entry '{info.orig_filename}' inflates to {_size(written)}, not its "
                        f"declared {_size(info.file_size)}; refusing to extract")
    except BaseException:
        if created:
            shutil.rmtree(dest, ignore_errors=True)
        else:
            for p in reversed(written_paths):
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
        raise
    return dest
