"""The README's FMU variable tables are those of the FMUs built from this tree."""

from __future__ import annotations

from pathlib import Path

from fmu_src.document import BEGIN, END, variable_tables

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_lists_every_fmu_variable_with_its_unit(plant_fmus) -> None:
    text = README.read_text()
    block = text.split(BEGIN, 1)[1].split(END, 1)[0]
    fmu_dir = next(iter(plant_fmus.values())).parent
    assert block.strip() == variable_tables(fmu_dir).strip(), (
        "stale: run python -m fmu_src.document --write README.md"
    )


def test_readme_starts_with_the_two_commands() -> None:
    text = README.read_text()
    quick = text.split("## What this is", 1)[0]
    assert "make demo" in quick and "make test" in quick
