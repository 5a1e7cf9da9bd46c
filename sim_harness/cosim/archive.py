"""Zip archives (FMUs, SSP packages): one check, refusing any entry that could escape the
folder the archive is extracted to or overwrite another, any entry no file system extracts, and
any archive that would inflate past the size limits (a zip bomb), before any extraction or reading.

Entry shapes (fixed limits: what file systems extract, with room for the folder extracted to):

- a file and a folder of the same name (a file ``x`` beside an entry ``x/y``);
- a name part (a file or folder name) of more than :data:`MAX_PART_BYTES` (255) bytes in UTF-8,
  the longest name common file systems store;
- a whole entry name of more than :data:`MAX_NAME_BYTES` (1024) bytes;
- more than :data:`MAX_DEPTH` (32) levels of folders.

Entry count: at most :data:`MAX_ENTRIES` (10,000; this project's FMUs have fewer than 100), as
each entry costs a file creation: 60,000 empty entries took 11 s to extract.

Size limits, read from the zip's central directory before anything is extracted:

- the total uncompressed size, at most :data:`MAX_BYTES` (2 GiB);
- the compression ratio (uncompressed / compressed), at most :data:`MAX_RATIO` (100:1) for
  every entry and for the whole archive; entries (and archives) that inflate to at most
  :data:`RATIO_ALLOWANCE` (1 MiB) are not held to it, so small, very compressible files are fine.

Raise them (and the entry count) with the keyword arguments ``max_bytes`` / ``max_ratio`` /
``max_entries`` of :func:`check_archive` and :func:`safe_extract`, or for every archive a process
opens with the environment variables ``SBW_ARCHIVE_MAX_BYTES`` / ``SBW_ARCHIVE_MAX_RATIO`` /
``SBW_ARCHIVE_MAX_ENTRIES``. Extraction counts the bytes it actually
writes and refuses an entry that inflates past its declared size or a total past the limit
(the central directory may lie), removing what it wrote.
"""

from __future__ import annotations

import errno
import os
import posixpath
import shutil
import stat
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from .errors import InputError

#: default limit of an archive's total uncompressed size, bytes
MAX_BYTES = 2 * 1024**3
#: default limit of the compression ratio of an entry and of the whole archive
MAX_RATIO = 100.0
#: entries (and archives) inflating to at most this many bytes are not held to the ratio limit
RATIO_ALLOWANCE = 1024**2
#: default limit of the number of entries (files and folders) of an archive
MAX_ENTRIES = 10_000
#: environment variables that replace the defaults
MAX_BYTES_ENV, MAX_RATIO_ENV = "SBW_ARCHIVE_MAX_BYTES", "SBW_ARCHIVE_MAX_RATIO"
MAX_ENTRIES_ENV = "SBW_ARCHIVE_MAX_ENTRIES"
#: the longest file or folder name (UTF-8 bytes) an entry may have: NAME_MAX of ext4, APFS, NTFS
MAX_PART_BYTES = 255
#: the longest entry name (UTF-8 bytes), leaving room for the folder it is extracted to within
#: Linux's 4096-byte path limit (macOS: 1024 in all)
MAX_NAME_BYTES = 1024
#: the most levels of folders an entry may lie under
MAX_DEPTH = 32
_CHUNK = 1 << 20
#: what a file system answers to a name it cannot create (the archive's fault, not the machine's)
_NAME_ERRNOS = frozenset({errno.ENAMETOOLONG, errno.EEXIST, errno.ENOTDIR, errno.EISDIR, errno.EILSEQ,
                          errno.EINVAL, errno.ELOOP})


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
            allowed = ("an integer >= 1" + (" (bytes)" if env == MAX_BYTES_ENV else "") if kind is int
                       else "a number >= 1")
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


def entry_limit(max_entries: int | None = None) -> int:
    """The number of entries allowed: the argument, else :data:`MAX_ENTRIES_ENV`, else :data:`MAX_ENTRIES`."""
    if max_entries is not None and (isinstance(max_entries, float) or not isinstance(max_entries, int)):
        raise InputError(f"archive limit max_entries={max_entries!r}: allowed an integer >= 1")
    return int(_limit(max_entries, MAX_ENTRIES_ENV, MAX_ENTRIES, int))


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if n >= scale:
            return f"{n} bytes ({n / scale:.3g} {unit})"
    return f"{n} bytes"


def _raise_hint(kwarg: str, env: str) -> str:
    return f"raise the limit with {kwarg}= or the environment variable {env}"


@dataclass
class _Seen:
    """The normalised names of the entries checked so far: every entry, the files, the folders
    (declared, or implied as the parent of an entry)."""

    names: set[str] = field(default_factory=set)
    files: set[str] = field(default_factory=set)
    folders: set[str] = field(default_factory=set)


_ONE_KIND = "allowed: a name is a file or a folder, not both"


def _shape_problem(name: str) -> str | None:
    """Why no file system extracts an entry called ``name`` (None if it may): a name part, the
    whole name or the depth over its limit."""
    parts = [p for p in name.split("/") if p not in ("", ".")]
    for part in parts:
        size = len(part.encode("utf-8", "surrogatepass"))
        if size > MAX_PART_BYTES:
            return (f"has a name part of {size} bytes ('{part[:40]}...'), over the limit of {MAX_PART_BYTES} "
                    "bytes a file system stores")
    size = len(name.encode("utf-8", "surrogatepass"))
    if size > MAX_NAME_BYTES:
        return f"has a name of {size} bytes, over the limit of {MAX_NAME_BYTES} bytes"
    depth = len(parts) - (0 if name.endswith("/") else 1)
    if depth > MAX_DEPTH:
        return f"lies {depth} folders deep, over the limit of {MAX_DEPTH} levels"
    return None


def _entry_problem(info: zipfile.ZipInfo, seen: _Seen) -> str | None:
    """Why the entry ``info`` must not be extracted, as the rest of a sentence naming it
    (None if it may be), given the entries before it (``seen``, which this adds to)."""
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
    shape = _shape_problem(name)
    if shape:
        return shape
    key = posixpath.normpath(name).rstrip("/")
    if key in seen.names:
        return "repeats the name of an earlier entry (extracting one would overwrite the other)"
    parts = key.split("/")
    parents = ["/".join(parts[:i]) for i in range(1, len(parts))] if key != "." else []
    clash = next((p for p in parents if p in seen.files), None)
    if clash is not None:
        return f"lies in a folder '{clash}' that an earlier entry is a file of ({_ONE_KIND})"
    is_folder = info.is_dir()
    if not is_folder and key in seen.folders:
        return f"is a file of the name of the folder '{key}' that earlier entries lie in ({_ONE_KIND})"
    seen.names.add(key)
    (seen.folders if is_folder else seen.files).add(key)
    seen.folders.update(parents)
    return None


def _ratio(size: int, compressed: int) -> float:
    return size / max(compressed, 1)


def check_archive(path: str | Path, *, max_bytes: int | None = None, max_ratio: float | None = None,
                  max_entries: int | None = None) -> list[str]:
    """Entry names of a zip archive, after refusing any entry that could escape the folder it
    is extracted to or overwrite another: an absolute path, a drive letter, a backslash, ``..``
    above the top, a symlink, a name given twice (also after normalising ``.`` and ``..``), a
    file and a folder of the same name; any entry no file system extracts (a name part over
    :data:`MAX_PART_BYTES`, a name over :data:`MAX_NAME_BYTES`, more than :data:`MAX_DEPTH`
    folders deep); an archive of more than ``max_entries`` entries; and an archive whose central
    directory declares more than ``max_bytes`` uncompressed in all, or an entry (or the whole)
    compressed more than ``max_ratio``:1 (see the module docstring for the defaults and the
    small-entry allowance).

    The one check for every archive this package opens: FMU and SSP extraction
    (:func:`safe_extract`), reading an FMU's modelDescription and ``sbw-fusion validate``.

    Raises
    ------
    UnsafeArchiveError
        Naming the archive and the first offending entry (or saying it is not a zip archive),
        or the size, ratio or count found and the limit.
    """
    path = Path(path)
    max_bytes, max_ratio = limits(max_bytes, max_ratio)
    max_entries = entry_limit(max_entries)
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UnsafeArchiveError(f"{path}: not a readable zip archive ({exc})") from None
    if len(zf.infolist()) > max_entries:
        zf.close()
        raise UnsafeArchiveError(
            f"{path}: the archive has {len(zf.infolist())} entries, above the limit of {max_entries} entries; "
            f"refusing to extract ({_raise_hint('max_entries', MAX_ENTRIES_ENV)})")
    with zf:
        names: list[str] = []
        seen = _Seen()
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
                 max_ratio: float | None = None, max_entries: int | None = None) -> Path:
    """Extract a zip archive into ``dest`` after :func:`check_archive`; return ``dest``.

    Counts the bytes written: an entry that inflates past the size its central directory
    declares (or fails its CRC), or a total past ``max_bytes``, is refused with an
    :class:`UnsafeArchiveError` and what was extracted is removed (``dest`` too if this created it).
    So is an entry whose name the file system refuses (:data:`_NAME_ERRNOS`: a shorter name
    limit, names that differ only in case on a case-insensitive file system, an invalid name).
    """
    archive = Path(archive)
    check_archive(archive, max_bytes=max_bytes, max_ratio=max_ratio, max_entries=max_entries)
    max_bytes, _ = limits(max_bytes, max_ratio)
    dest = Path(dest)
    created = not dest.exists()
    dest.mkdir(parents=True, exist_ok=True)
    written_paths: list[Path] = []
    total = 0
    try:
        with zipfile.ZipFile(archive) as zf:
            for info in zf.infolist():
                try:
                    total = _extract_entry(zf, info, archive, dest, total, max_bytes, written_paths)
                except OSError as exc:
                    if exc.errno not in _NAME_ERRNOS:
                        raise  # (a full disk, a permission: not the archive's fault)
                    raise UnsafeArchiveError(f"{archive}: archive entry '{info.orig_filename}' cannot be extracted "
                                             f"to {dest} ({exc.strerror or exc}); refusing to extract") from None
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


def _extract_entry(zf: zipfile.ZipFile, info: zipfile.ZipInfo, archive: Path, dest: Path, total: int,
                   max_bytes: int, written_paths: list[Path]) -> int:
    """Extract one (checked) entry under ``dest``, adding what it creates to ``written_paths``;
    the bytes written so far in all (``total`` before it)."""
    parts = PurePosixPath(posixpath.normpath(info.filename)).parts
    target = dest.joinpath(*parts) if parts != (".",) else dest
    if info.is_dir():
        if not target.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            written_paths.append(target)
        return total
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
    return total
