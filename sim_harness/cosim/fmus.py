"""FMU files: their modelDescription (read and checked once per file content), their SHA-256,
the folder each is extracted to, and the FMI callbacks an instance gets."""

from __future__ import annotations

import hashlib
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any

from fmpy import calloc, free, read_model_description
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from .archive import UnsafeArchiveError, check_archive, safe_extract


def make_callbacks(logger) -> fmi2CallbackFunctions:
    """FMI 2.0 callbacks with ``logger(component, instance_name, status, category, message)``
    (bytes arguments) and the C allocator. Keep the returned object alive as long as the
    instance: the FMU holds pointers into it."""
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return callbacks


def variable_unit(v) -> str | None:
    """The unit of an fmpy ModelVariable, from its own attribute or its declared type."""
    if getattr(v, "unit", None):
        return v.unit
    dt = getattr(v, "declaredType", None)
    return getattr(dt, "unit", None) if dt is not None else None


_FILE_CACHE: dict[tuple, Any] = {}  # (what, path, inode, size, mtime) -> result, for this process


def _cached(what: str, path: Path, compute):
    """``compute()`` for the file ``path`` as it is now (reused while its inode, size and
    modification time stay the same: a sweep or the paper reads the same FMUs for every run)."""
    try:
        st = path.stat()
    except OSError:
        return compute()
    key = (what, str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _FILE_CACHE:
        if len(_FILE_CACHE) > 256:
            _FILE_CACHE.clear()
        _FILE_CACHE[key] = compute()
    return _FILE_CACHE[key]


def file_sha256(path: str | Path) -> str:
    def compute() -> str:
        digest = hashlib.sha256()
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
        return digest.hexdigest()

    return _cached("sha256", Path(path), compute)


def read_fmu_description(fmu: str | Path) -> tuple[Any, str | None]:
    """``(modelDescription, None)`` of an FMI 2.0 co-simulation FMU, or ``(None, problem)`` if
    the file is missing, unsafe to extract, unreadable or of another kind."""
    fmu = Path(fmu)
    if not fmu.is_file():
        return None, f"FMU file {fmu} does not exist"

    def compute() -> tuple[Any, str | None]:
        try:
            check_archive(fmu)
            md = read_model_description(str(fmu))
        except UnsafeArchiveError as exc:
            return None, str(exc)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception for bad FMUs
            return None, f"cannot read the modelDescription of {fmu}: {exc}"
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            return None, f"{fmu} is not an FMI 2.0 co-simulation FMU (fmiVersion {md.fmiVersion})"
        return md, None

    return _cached("modelDescription", fmu, compute)  # the description is only read, never changed


#: The vendor annotation by which an FMU declares the longest communication step its fmi2DoStep
#: accepts (FMI 2.0 has no attribute for it): in the modelDescription,
#: ``<VendorAnnotations><Tool name="sbw-fusion"><MaxCommunicationStepSize value="1.0" unit="s"/>``.
#: The bench's FMUs declare theirs (``max_step_size``; written by fmu_src.builder.python_fmus, which names the
#: same two strings); a run with a longer step is refused before any FMU is instantiated.
MAX_STEP_TOOL, MAX_STEP_ELEMENT = "sbw-fusion", "MaxCommunicationStepSize"


def max_step_size(fmu: str | Path) -> float | None:
    """The longest communication step (s) the FMU ``fmu`` declares (:data:`MAX_STEP_ELEMENT`), or
    None if it declares none (or none that is a finite number > 0). Call it after
    :func:`read_fmu_description` accepted the file."""
    fmu = Path(fmu)

    def compute() -> float | None:
        import zipfile

        from lxml import etree

        try:
            with zipfile.ZipFile(fmu) as zf:
                text = zf.read("modelDescription.xml")
            parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False)
            root = etree.fromstring(text, parser)
        except (OSError, KeyError, zipfile.BadZipFile, etree.XMLSyntaxError):
            return None
        for el in root.iterfind(f"VendorAnnotations/Tool[@name='{MAX_STEP_TOOL}']/{MAX_STEP_ELEMENT}"):
            try:
                value = float(el.get("value", ""))
            except ValueError:
                return None
            return value if math.isfinite(value) and value > 0 else None
        return None

    return _cached("max_step_size", fmu, compute)


_EXTRACTED: dict[str, Path] = {}  # SHA-256 of an FMU file -> its folder, for this process
_EXTRACT_ROOT: list[Path] = []


def extracted(fmu: str | Path, sha256: str) -> Path:
    """The folder ``fmu`` is extracted to, once per process and FMU content.

    Kept until the process ends (removed by an ``atexit`` handler), not per run: FMUs whose
    code runs in this process's Python (pythonfmu) import their modules from it, and Python
    keeps those modules for the life of the process, so a later FMU (or run) must still find
    the files they came from.
    """
    folder = _EXTRACTED.get(sha256)
    if folder is not None and folder.is_dir():
        return folder
    if not _EXTRACT_ROOT:
        import atexit

        _EXTRACT_ROOT.append(Path(tempfile.mkdtemp(prefix="sbw_fmus_")))
        atexit.register(shutil.rmtree, _EXTRACT_ROOT[0], True)
    folder = safe_extract(fmu, _EXTRACT_ROOT[0] / sha256[:20])
    _EXTRACTED[sha256] = folder
    return folder
