"""Shared fixtures: the plant FMUs, built once per test session from the working tree."""

from __future__ import annotations

from pathlib import Path

import pytest

from fmu_src.build import build_all


@pytest.fixture(scope="session")
def plant_fmus(tmp_path_factory) -> dict[str, Path]:
    return {p.stem: p for p in build_all(tmp_path_factory.mktemp("plant_fmus"))}


def pytest_sessionfinish(session, exitstatus) -> None:
    session.config._sbw_exitstatus = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config) -> None:
    """The session hosted pythonfmu FMUs in this process: leave without their C exit
    handlers (a use-after-free in pythonfmu 0.7.0, see sim_harness/process.py)."""
    from sim_harness.process import exit_now

    exit_now(getattr(config, "_sbw_exitstatus", 1))
