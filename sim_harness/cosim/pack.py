"""Pack an SSP system (an ``.ssd`` and the files it references) into one self-contained SSP 1.0
archive (``.ssp``), the one ``sbw-fusion pack`` writes.

The archive, as SSP 1.0 lays out a System Structure Package:

- ``SystemStructure.ssd`` at its root: the ``.ssd`` as it was (comments, connectors, inline
  parameter bindings and all), with each file it references turned into a relative URI into the
  archive: a component's ``source`` into ``resources/<FMU file name>``, a ``ParameterBinding``'s
  ``source`` into ``resources/<parameter file name>``. A relative URI is resolved against the
  SSD's own URI, so the references stay valid when the archive is unpacked anywhere.
- ``resources/``: each FMU and each parameter file (``.ssv``) the system references, byte for
  byte, once each. Entry names keep to ``[A-Za-z0-9._-]`` (any other character becomes ``_``),
  so that a name reads the same as a path and as a URI; a name that two different files would
  share (compared without case, as Windows and macOS compare them) goes into
  ``resources/<component>/`` instead.
- the files the caller adds (``resources``: entry name under ``resources/`` -> bytes), for
  example tables as CSV.

Entries are stored (an FMU is a zip archive already) or deflated (text), the two methods SSP 1.0
allows, and dated 1980-01-01 00:00, so that packing the same files twice gives the same bytes.
The archive's comment (:data:`COMMENT_PREFIX`) names the system it holds.

Before anything is written the system is loaded and checked as :func:`~.ssp.load_system` checks
it (every FMU against its modelDescription); bindings the archive could not carry faithfully are
refused too (a parameter file resolved against the component, ``sourceBase="component"``, and a
parameter file of another type than an SSP parameter set are refused by the loader). Bad input
is an :class:`~.errors.InputError` (exit 2), and nothing is written.

The archive is written into a new temporary file in the destination's folder, created with
``O_CREAT | O_EXCL | O_NOFOLLOW`` (so that it is no file or symlink that was there before),
flushed to disk, read back with :func:`~.ssp.load_system` (it must give the same components,
FMU bytes, parameters and connections as the ``.ssd``), and only then renamed over the
destination: the destination is the whole new archive or what it was before. The temporary
file is removed on any failure, Ctrl-C included.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from .errors import InputError
from .fmus import file_sha256
from .ssp import NS, System, SystemDefinitionError, load_system, parameter_values

#: the archive comment: this prefix, then the system's name in quotes
COMMENT_PREFIX = "sbw-fusion pack: system "
#: the date of every entry (the earliest a zip archive can hold): the same files, the same bytes
ENTRY_DATE = (1980, 1, 1, 0, 0, 0)
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
_PARTIAL = ".partial.ssp"


class PackError(InputError):
    """A system cannot be packed into a self-contained archive (the message says why); nothing
    was written."""


@dataclass(frozen=True)
class PackedArchive:
    """What :func:`pack_ssp` wrote: the archive and each entry's name and size in bytes."""

    path: Path
    system: str
    entries: tuple[tuple[str, int], ...]

    @property
    def size(self) -> int:
        return self.path.stat().st_size


def safe_entry_name(name: str) -> str:
    """``name`` with every character outside ``[A-Za-z0-9._-]`` replaced by ``_`` (and a name of
    dots only, such as ``..``, by ``_``): an entry name that is the same as a path and a URI."""
    safe = _UNSAFE.sub("_", name)
    return "_" if set(safe) <= {"."} else safe


def archive_identity(path: str | Path) -> str | None:
    """The system name in the comment of an archive :func:`pack_ssp` wrote, or None if ``path``
    is not a zip archive with such a comment."""
    try:
        with zipfile.ZipFile(path) as zf:
            comment = zf.comment.decode("utf-8", "replace")
    except (OSError, zipfile.BadZipFile):
        return None
    if not comment.startswith(COMMENT_PREFIX):
        return None
    return comment[len(COMMENT_PREFIX):].strip().strip("'")


def partial_files(dest: str | Path) -> list[Path]:
    """Temporary files :func:`pack_ssp` left beside ``dest`` when it was killed (it removes its
    own on every other failure): remove them only while no other pack can be writing ``dest``."""
    dest = Path(os.path.abspath(dest))
    return sorted(dest.parent.glob(f".{dest.name}.*{_PARTIAL}"))


class _Names:
    """Entry names under ``resources/``, one per file, none two files share (ignoring case)."""

    def __init__(self) -> None:
        self.by_file: dict[Path, str] = {}
        self.taken: set[str] = set()

    def take(self, name: str) -> str:
        """Reserve the entry ``name`` (a caller's file); PackError if it is taken."""
        if name.casefold() in self.taken:
            raise PackError(f"archive entry {name} is given twice")
        self.taken.add(name.casefold())
        return name

    def of(self, path: Path, component: str) -> str:
        """The entry of the file ``path`` (the same for every component that uses it)."""
        path = path.resolve()
        if path in self.by_file:
            return self.by_file[path]
        base = safe_entry_name(path.name)
        candidates = [f"resources/{base}", f"resources/{safe_entry_name(component)}/{base}"]
        stem, dot, ext = base.rpartition(".")
        stem, ext = (stem, dot + ext) if dot else (base, "")
        candidates += [f"resources/{safe_entry_name(component)}/{stem}_{n}{ext}" for n in range(2, 100)]
        name = next(c for c in candidates if c.casefold() not in self.taken)
        self.taken.add(name.casefold())
        self.by_file[path] = name
        return name


def _rewrite(ssd: Path, system: System, names: _Names):
    """The ``.ssd``'s XML tree with its references pointing into the archive, and the files to
    pack: ``[(entry name, file)]``, each file once."""
    from lxml import etree

    tree = etree.parse(str(ssd))
    root = tree.getroot()
    base = ssd.parent
    files: dict[str, Path] = {}
    system_el = root.find("ssd:System", NS)
    for el in system_el.findall("ssd:Elements/ssd:Component", NS):
        comp = system.component(el.get("name"))
        entry = names.of(comp.fmu, comp.name)
        files[entry] = comp.fmu
        el.set("source", entry)
        for b in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            if b.get("source"):
                ssv = (base / b.get("source")).resolve()
                entry = names.of(ssv, comp.name)
                files[entry] = ssv
                b.set("source", entry)
    note = etree.Comment(f" Packed by sbw-fusion pack from {ssd.name}: every source is a file of this archive. ")
    note.tail = root.text
    root.text = "\n  "
    root.insert(0, note)
    return tree, files


def _xml_bytes(tree) -> bytes:
    """The document as UTF-8: the declaration, what precedes the root (comments) a line each, the root."""
    from lxml import etree

    root = tree.getroot()
    parts = [b'<?xml version="1.0" encoding="UTF-8"?>']
    parts += [etree.tostring(node, encoding="UTF-8", with_tail=False)
              for node in reversed(list(root.itersiblings(preceding=True)))]
    parts.append(etree.tostring(root, encoding="UTF-8", with_tail=False))
    return b"\n".join(parts) + b"\n"


def _exclusive_temp(dest: Path) -> tuple[Path, int]:
    """A new, empty temporary file beside ``dest``, opened for writing: created with O_CREAT |
    O_EXCL | O_NOFOLLOW, so that it was neither a file nor a symlink before."""
    flags = os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0) \
        | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = dest.with_name(f".{dest.name}.{secrets.token_hex(6)}{_PARTIAL}")
        try:
            return tmp, os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue
    raise OSError(f"cannot create a temporary file beside {dest}")


def _entry(name: str, size: int, deflate: bool) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=ENTRY_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED
    info.create_system = 3  # Unix: the mode below is a regular file's
    info.external_attr = 0o100644 << 16
    info.file_size = size
    return info


def _write_archive(fh: BinaryIO, system_name: str, ssd_bytes: bytes, files: Mapping[str, Path],
                   extra: Mapping[str, bytes]) -> list[tuple[str, int]]:
    written = []
    with zipfile.ZipFile(fh, "w") as zf:
        zf.comment = f"{COMMENT_PREFIX}'{system_name}'".encode()
        zf.writestr(_entry("SystemStructure.ssd", len(ssd_bytes), True), ssd_bytes)
        written.append(("SystemStructure.ssd", len(ssd_bytes)))
        for name, path in files.items():
            size = path.stat().st_size
            with open(path, "rb") as src, zf.open(_entry(name, size, not name.endswith(".fmu")), "w") as out:
                shutil.copyfileobj(src, out, 1 << 20)
            written.append((name, size))
        for name, data in extra.items():
            zf.writestr(_entry(name, len(data), True), data)
            written.append((name, len(data)))
    return written


def _same_system(packed: System, original: System, label: str) -> list[str]:
    """What differs between the archive read back and the ``.ssd`` (nothing, if packing is right)."""
    problems = []
    if packed.names != original.names:
        problems.append(f"{label}: components {packed.names}, not {original.names}")
    if packed.connections != original.connections:
        problems.append(f"{label}: the connections differ")
    for a, b in zip(packed.components, original.components, strict=False):
        if file_sha256(a.fmu) != file_sha256(b.fmu):
            problems.append(f"{label}: component '{a.name}': the FMU is not {b.fmu} byte for byte")
        if parameter_values(a) != parameter_values(b):
            problems.append(f"{label}: component '{a.name}': the parameter bindings differ")
    return problems


def pack_ssp(ssd: str | Path, dest: str | Path, *,
             resources: Mapping[str, bytes] | Callable[[System], Mapping[str, bytes]] | None = None,
             allow_outside_sources: bool | None = None) -> PackedArchive:
    """Pack the ``.ssd`` file ``ssd``, its FMUs and its parameter files into the SSP archive
    ``dest`` (see the module docstring for the layout and the checks).

    Parameters
    ----------
    resources
        Further files: entry name (under ``resources/``) -> bytes, or a function of the loaded
        system that returns them (called after the system is checked, before anything is written).
    allow_outside_sources
        As :func:`~.ssp.load_system` reads the ``.ssd``: None follows ``SBW_ALLOW_OUTSIDE_FMUS``.

    Raises
    ------
    PackError
        ``ssd`` is not an ``.ssd`` file, ``dest`` does not end in ``.ssp``, or an entry name of
        ``resources`` is not under ``resources/``, is not safe or is given twice.
    SystemDefinitionError
        The system does not load (every problem, with file and line).
    FileNotFoundError
        ``ssd`` does not exist.
    """
    ssd, dest = Path(ssd), Path(dest)
    if ssd.suffix.lower() != ".ssd":
        raise PackError(f"{ssd}: allowed an .ssd file (an .ssp archive is packed already)")
    if dest.suffix.lower() != ".ssp":
        raise PackError(f"{dest}: the archive's name must end in .ssp")
    if not ssd.is_file():
        raise FileNotFoundError(f"system file {ssd} does not exist")
    dest = Path(os.path.abspath(dest))
    with load_system(ssd, allow_outside_sources=allow_outside_sources) as system:
        extra = dict(resources(system) if callable(resources) else (resources or {}))
        names = _Names()
        for name in extra:
            parts = PurePosixPath(name).parts
            if len(parts) < 2 or parts[0] != "resources" or any(safe_entry_name(p) != p for p in parts):
                raise PackError(f"archive entry {name!r}: allowed resources/<name>, each part of "
                                "[A-Za-z0-9._-] and not only dots")
            names.take(name)
        tree, files = _rewrite(ssd, system, names)
        ssd_bytes = _xml_bytes(tree)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp, fd = _exclusive_temp(dest)
        try:
            with os.fdopen(fd, "wb") as fh:
                entries = _write_archive(fh, system.name, ssd_bytes, files, extra)
                fh.flush()
                os.fsync(fh.fileno())
            label = f"{dest}!SystemStructure.ssd"
            try:
                with load_system(tmp, allow_outside_sources=False) as packed:
                    problems = _same_system(packed, system, label)
            except SystemDefinitionError as exc:
                problems = [p.replace(str(tmp), str(dest)) for p in exc.problems]
            if problems:
                raise PackError(f"the archive packed from {ssd} does not read back as the system it was packed "
                                "from; nothing was written:\n  " + "\n  ".join(problems))
            os.replace(tmp, dest)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    _sync_folder(dest.parent)
    return PackedArchive(dest, system.name, tuple(entries))


def _sync_folder(folder: Path) -> None:
    """Flush the rename to disk where the platform lets a folder be opened (not Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


__all__ = ["COMMENT_PREFIX", "PackError", "PackedArchive", "archive_identity", "pack_ssp", "partial_files",
           "safe_entry_name"]
