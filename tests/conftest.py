"""Shared fixtures: the plant FMUs, built once per test session from the working tree."""

from __future__ import annotations

from pathlib import Path

import pytest

from fmu_src.build import build_all


@pytest.fixture(scope="session")
def plant_fmus(tmp_path_factory) -> dict[str, Path]:
    return {p.stem: p for p in build_all(tmp_path_factory.mktemp("plant_fmus"))}
