"""The compiled loop's failure codes are the same numbers on both sides."""

from __future__ import annotations

import re
from pathlib import Path

from sim_harness.cosim.stepping import Failed

STEPPER_C = Path(__file__).resolve().parents[2] / "sim_harness" / "cosim" / "_stepper.c"


def test_failure_codes_agree_with_the_c_source() -> None:
    found = dict(re.findall(r"FAILED_([A-Z_]+) = (\d+)", STEPPER_C.read_text(encoding="utf-8")))
    assert {name: int(v) for name, v in found.items()} == {f.name: f.value for f in Failed}
