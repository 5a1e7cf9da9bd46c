"""The README: FMU variable tables from the built FMUs, real CLI commands, the latest paper results."""

from __future__ import annotations

import re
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


def test_readme_names_only_real_cli_commands() -> None:
    from sim_harness.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    used = set(re.findall(r"sbw-fusion ([a-z][a-z-]*)", README.read_text()))
    assert used and used <= set(sub.choices), used - set(sub.choices)


def test_readme_shows_the_latest_paper_results() -> None:
    """The block `python -m sim_harness.studies.paper_report --readme README.md results/paper` fills."""
    from sim_harness.studies.paper_report import README_END, README_START

    block = README.read_text().split(README_START, 1)[1].split(README_END, 1)[0]
    assert "| scenario | claim | paper | fusion_paper verdict |" in block and "| fusion verdict |" in block
    assert "Table 2 analogue" in block and "Table 1 analogue" in block and "| 36.58 |" in block
