"""Shared fixtures: the test model's FMU and the plant FMUs, built once per session."""

from __future__ import annotations

from pathlib import Path

import fmpy
import pytest

from fmu_src.builder.python_fmus import build_all, build_fmu


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory) -> Path:
    """The first-order test model's FMU (tests/first_order_host.py), alone in its folder."""
    from first_order_host import MODEL_SCRIPT

    return build_fmu(MODEL_SCRIPT, tmp_path_factory.mktemp("first_order"))


@pytest.fixture(scope="session")
def model(fmu_path):
    """(modelDescription, extracted folder) of the first-order test FMU."""
    return fmpy.read_model_description(str(fmu_path)), fmpy.extract(str(fmu_path))


@pytest.fixture(scope="session")
def plant_fmus(tmp_path_factory) -> dict[str, Path]:
    return {p.stem: p for p in build_all(tmp_path_factory.mktemp("plant_fmus"))}


@pytest.fixture(scope="session")
def plant_ssd(plant_fmus, tmp_path_factory) -> Path:
    """systems/sbw_plant_python.ssd (the plant on its pythonfmu FMUs: the engine's tests exercise
    pythonfmu in the host) with its component sources pointing at this session's plant FMUs."""
    from session_systems import system_on

    return system_on("sbw_plant_python.ssd", plant_fmus, tmp_path_factory.mktemp("ssd"))
