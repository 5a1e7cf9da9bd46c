"""Fixtures of the engine's tests on the C test blocks (tests/cfmu/blocks.c)."""

from __future__ import annotations

from pathlib import Path

import pytest
from cfmu_builder import BLOCKS, build_block_fmu

from sim_harness.cosim import stepping


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[str, Path]:
    """Every block's FMU, built once per session."""
    folder = tmp_path_factory.mktemp("cfmu_edge")
    return {kind: build_block_fmu(kind, folder) for kind in BLOCKS}


@pytest.fixture(params=["compiled", "python"])
def loop(request, monkeypatch) -> str:
    """Run the test with the compiled loop (when it is built) and with the Python loop."""
    monkeypatch.setenv(stepping.LOOP_ENV, request.param)
    return request.param
