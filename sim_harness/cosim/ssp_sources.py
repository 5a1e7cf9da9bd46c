"""Where a system may load its FMUs and parameter files from (:func:`source_problem`).

An ``.ssp`` loads them only from inside itself; a bare ``.ssd`` only from its folder and below, or
from the trusted folders (:func:`trusted_fmu_dirs`: :data:`TRUSTED_FMU_DIRS`, replaced by the
environment variable ``SBW_FMU_DIRS``). ``SBW_ALLOW_OUTSIDE_FMUS=1`` (the command line's
``--allow-outside-fmus``) lifts the rule. :mod:`sim_harness.cosim.ssp` re-exports these names.
"""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

from .errors import InputError

#: environment variable: "1" lets every system load FMUs from anywhere (the command line's
#: ``--allow-outside-fmus`` sets it, so worker processes see it too)
ALLOW_OUTSIDE_ENV = "SBW_ALLOW_OUTSIDE_FMUS"
#: environment variable: folders (``os.pathsep``-separated) a bare ``.ssd`` may also load FMUs from,
#: replacing the default :data:`TRUSTED_FMU_DIRS`
FMU_DIRS_ENV = "SBW_FMU_DIRS"
#: the folder ``sbw-fusion build`` writes this checkout's FMUs to (``systems/*.ssd`` use
#: ``../build/fmus/``): FMUs built from this repository's own sources
TRUSTED_FMU_DIRS = (Path(__file__).resolve().parents[2] / "build" / "fmus",)


def _env_allows_outside() -> bool:
    text = os.environ.get(ALLOW_OUTSIDE_ENV, "").strip()
    if text not in ("", "0", "1"):
        raise InputError(f"environment variable {ALLOW_OUTSIDE_ENV}={text!r}: allowed 1 (allow FMUs from "
                         "outside the system), 0 or unset (do not)")
    return text == "1"


def trusted_fmu_dirs() -> tuple[Path, ...]:
    """Folders a bare ``.ssd`` may load FMUs from besides its own: ``SBW_FMU_DIRS`` if set
    (``os.pathsep``-separated; empty: none), else :data:`TRUSTED_FMU_DIRS`."""
    text = os.environ.get(FMU_DIRS_ENV)
    if text is None:
        return TRUSTED_FMU_DIRS
    return tuple(Path(p).resolve() for p in text.split(os.pathsep) if p.strip())


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def source_problem(source: str, base: Path, trusted: tuple[Path, ...] = (), *, archive: bool = False,
                   what: str = "FMUs") -> str | None:
    """Why the FMU ``source`` (as written in the ``.ssd`` in folder ``base``) must not be loaded,
    as the rest of a sentence (None if it may): it is outside ``base`` (for an archive: outside
    the archive), by an absolute path, a drive letter or URI scheme, ``..`` above ``base``, or a
    symlink resolving out of it; and it is not inside one of the ``trusted`` folders. ``what``
    the message calls the files (a ``ParameterBinding``'s source: "parameter files")."""
    where = "the archive" if archive else f"the folder of the .ssd ({base})"
    target = (base / source).resolve()
    if any(_inside(target, Path(t).resolve()) for t in trusted):
        return None
    parts = PurePosixPath(source.replace("\\", "/")).parts
    reason = None
    if source.startswith(("/", "\\")) or Path(source).is_absolute():
        reason = "an absolute path"
    elif parts and ":" in parts[0]:
        reason = "a drive letter or URI scheme"
    else:
        depth = 0
        for part in parts:
            depth += -1 if part == ".." else (0 if part == "." else 1)
            if depth < 0:
                reason = "'..' above the top"
                break
    if reason is None and not _inside(target, base.resolve()):
        reason = f"it resolves to {target} through a symlink"
    if reason is None:
        return None
    allowed = (f"an .ssp loads {what} only from inside itself" if archive else
               f"an .ssd loads {what} only from its folder and below"
               + (f" or from {', '.join(map(str, trusted))} ({FMU_DIRS_ENV})" if trusted else ""))
    return (f"is outside {where} ({reason}); {allowed}; to load it anyway pass allow_outside_sources=True "
            f"(command line: --allow-outside-fmus)")
