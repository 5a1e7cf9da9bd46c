"""Copies of the repository's SSP systems that run on this test session's FMUs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

SYSTEMS = Path(__file__).resolve().parents[1] / "systems"


def system_on(name: str, fmus: Mapping[str, Path], folder: Path) -> Path:
    """``systems/<name>`` written into ``folder`` with every ``../build/fmus/<FMU>.fmu`` source
    replaced by the path of this session's build of that FMU (none may be left)."""
    text = (SYSTEMS / name).read_text(encoding="utf-8")
    for fmu, path in fmus.items():
        text = text.replace(f'source="../build/fmus/{fmu}.fmu"', f'source="{path}"')
    assert "../build/fmus" not in text, f"{name}: a source this session did not build"
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / name
    out.write_text(text, encoding="utf-8")
    return out
