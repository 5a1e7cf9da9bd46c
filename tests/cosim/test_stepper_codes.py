"""The step program's operation kinds are the same numbers on both sides (stepping.Op and the
OP_* of _stepper.c), and both sides name the same version of the interface."""

from __future__ import annotations

import re
from pathlib import Path

from sim_harness.cosim import stepping
from sim_harness.cosim.stepping import Op

STEPPER_C = Path(__file__).resolve().parents[2] / "sim_harness" / "cosim" / "_stepper.c"


def test_operation_kinds_agree_with_the_c_source() -> None:
    found = dict(re.findall(r"OP_([A-Z_]+) = (\d+)", STEPPER_C.read_text(encoding="utf-8")))
    assert {name: int(v) for name, v in found.items()} == {op.name: op.value for op in Op}


def test_the_interface_version_agrees_with_the_c_source() -> None:
    found = re.findall(r"#define INTERFACE (\d+)", STEPPER_C.read_text(encoding="utf-8"))
    assert [int(v) for v in found] == [stepping._STEPPER_INTERFACE]
