"""Copies of the repository's SSP systems that run on this test session's FMUs.

A system loads FMUs only from its own folder and below (``sim_harness.cosim.ssp.source_problem``),
so the copies get the FMUs beside them: hard links (or copies) in ``<folder>/fmus/``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path

SYSTEMS = Path(__file__).resolve().parents[1] / "systems"


def link_fmu(fmu: Path, folder: Path) -> Path:
    """``fmu`` hard-linked (or copied, across file systems) into ``folder``; its new path."""
    folder.mkdir(parents=True, exist_ok=True)
    dest = folder / fmu.name
    if dest.exists() and dest.samefile(fmu):
        return dest
    dest.unlink(missing_ok=True)
    try:
        os.link(fmu, dest)
    except OSError:
        shutil.copy2(fmu, dest)
    return dest


def source_for(fmu: Path, folder: Path) -> str:
    """The ``source`` attribute of an ``.ssd`` in ``folder`` for ``fmu``: its path relative to
    ``folder`` if it is there or below, else that of its link in ``folder/fmus``."""
    fmu = Path(fmu).resolve()
    folder = Path(folder).resolve()
    if folder not in fmu.parents:
        fmu = link_fmu(fmu, folder / "fmus")
    return fmu.relative_to(folder).as_posix()


def system_on(name: str, fmus: Mapping[str, Path], folder: Path) -> Path:
    """``systems/<name>`` written into ``folder`` with every ``../build/fmus/<FMU>.fmu`` source
    replaced by this session's build of that FMU (none may be left), linked beside it
    (:func:`source_for`)."""
    folder.mkdir(parents=True, exist_ok=True)
    text = (SYSTEMS / name).read_text(encoding="utf-8")
    for fmu, path in fmus.items():
        text = text.replace(f'source="../build/fmus/{fmu}.fmu"', f'source="{source_for(path, folder)}"')
    assert "../build/fmus" not in text, f"{name}: a source this session did not build"
    out = folder / name
    out.write_text(text, encoding="utf-8")
    return out


def variant_of(ssd: Path, folder: Path, text: str, name: str = "variant.ssd") -> Path:
    """``text`` (an edit of ``ssd``) written as ``folder/name``, with the FMUs of ``ssd``'s
    ``fmus/`` folder linked into ``folder/fmus`` so that its relative sources still resolve."""
    folder.mkdir(parents=True, exist_ok=True)
    for fmu in sorted((ssd.parent / "fmus").glob("*.fmu")):
        link_fmu(fmu, folder / "fmus")
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path
