"""Runs cases of the estimator's table parameters on one FMU in a child process, for
tests/test_table_arrays.py (a crash is then a failed test, not a dead run).

``python table_arrays_host.py FMU`` reads a JSON list of cases on stdin and prints one JSON line:
per case, the outcome ``"ok"`` or ``"refused"``, the error messages the FMU logged, and the
outputs after every step as ``float.hex`` (so that equal means bit-identical). A case is

- ``set``: parameter values set before initialization, by name (a Real may be ``"nan"``,
  ``"inf"``, ``"-inf"``);
- ``steps``: how many steps of 1 ms to run after initialization, on the seeded synthetic
  excitation of the FMU's cross-check files (fmu_src.native.cross_check.cross_check_inputs) with every
  input but the speed times ``gain`` (default 1: a gain of 4 reaches |a_y| = 7 m/s2 at 0.6 s);
- ``state_at`` (optional): after that many steps, serialize the state, then restore it into a
  fresh instance initialized with its defaults and run the remaining steps there; ``read`` then
  also holds the parameters of ``set`` as the restored instance returns them.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import fmpy
from fmpy.fmi1 import FMICallException

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fmu_host import Host  # noqa: E402

from fmu_src.native.cross_check import ESTIMATOR_INPUTS, cross_check_inputs  # noqa: E402

H = 1e-3


def _value(v):
    return float(v) if v in ("nan", "inf", "-inf") else v


def _errors(host: Host) -> list[str]:
    return [m for status, m in host.logs if status >= 3 and not m.startswith("Fatal py exception")]


def _outputs(host: Host) -> list[str]:
    names = [v.name for v in host.md.modelVariables if v.causality == "output"]
    values = []
    for name in names:
        v = host.vars[name]
        if v.type == "Real":
            values.append(host.fmu.getReal([v.valueReference])[0].hex())
        else:
            values.append(str(host.fmu.getBoolean([v.valueReference])[0]))
    return values


def _run(host: Host, inputs, start: int, stop: int, gain: float) -> list[list[str]]:
    rows = []
    for k in range(start, stop):
        values = dict(zip(ESTIMATOR_INPUTS, (gain * v for v in inputs[k]), strict=True))
        values["vehicle_speed"] = inputs[k][ESTIMATOR_INPUTS.index("vehicle_speed")]
        host.set(**values)
        host.fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        rows.append(_outputs(host))
    return rows


def _read(host: Host, names) -> dict:
    out = {}
    for name in names:
        v = host.vars[name]
        if v.type == "Real":
            out[name] = host.fmu.getReal([v.valueReference])[0].hex()
        elif v.type == "Integer":
            out[name] = host.fmu.getInteger([v.valueReference])[0]
        else:
            out[name] = host.fmu.getString([v.valueReference])[0].decode()
    return out


def run_case(fmu: str, unzipped: str, case: dict, inputs) -> dict:
    host = Host(Path(fmu), unzipped)
    result: dict = {"outcome": "ok", "rows": []}
    fresh = None
    try:
        host.init(**{k: _value(v) for k, v in case.get("set", {}).items()})
        steps, at, gain = case.get("steps", 0), case.get("state_at"), case.get("gain", 1.0)
        if at is None:
            result["rows"] = _run(host, inputs, 0, steps, gain)
        else:
            result["rows"] = _run(host, inputs, 0, at, gain)
            data = host.serialized_state()
            fresh = Host(Path(fmu), unzipped, name="fresh")
            fresh.init()
            state = fresh.fmu.deSerializeFMUstate(data)
            try:
                fresh.fmu.setFMUstate(state)
            finally:
                fresh.fmu.freeFMUstate(state)
            result["read"] = _read(fresh, case.get("set", {}))
            result["rows"] += _run(fresh, inputs, at, steps, gain)
    except FMICallException:
        result["outcome"] = "refused"
    result["errors"] = _errors(host) + (_errors(fresh) if fresh is not None else [])
    for h in (host, fresh):
        if h is not None:
            h.fmu.freeInstance()
    return result


def main(fmu: str, cases: list[dict]) -> list[dict]:
    unzipped = fmpy.extract(fmu)
    steps = max([c.get("steps", 0) for c in cases] + [0])
    inputs = cross_check_inputs([k * H for k in range(steps)])
    return [run_case(fmu, unzipped, case, inputs) for case in cases]


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], json.load(sys.stdin))), flush=True)
    os._exit(0)  # without pythonfmu's exit handlers (see sim_harness/cosim/process.py)
