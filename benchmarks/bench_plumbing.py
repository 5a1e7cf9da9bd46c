"""What the FMI plumbing of the project's Python FMUs costs per doStep: ``VehiclePlant.fmu``
against the trivial FMU in the C timing loop, and where the plumbing's time goes.

    .venv/bin/python benchmarks/bench_plumbing.py [--steps 5000] [--repeats 9] [--json FILE]

Three FMUs, built afresh from this tree into a temporary folder before any FMU is loaded:

- ``VehiclePlant.fmu``, from ``fmu_src/models/vehicle_plant.py`` as ``make fmus`` builds it (shim included);
- ``VehiclePlantPlumbing.fmu``, the same class with a ``step_model`` that does nothing (its 33
  outputs keep their initial values): every part of a doStep but the model's own step, i.e. the
  plumbing alone (pythonfmu's wrapper, the shim, the base class's checks, state chart, input
  pull and output push with its finiteness check);
- ``PlainPassThrough.fmu``, the trivial FMU (``benchmarks/fmus/plain_passthrough.py``: a plain
  ``pythonfmu.Fmi2Slave``, one input, one output, pythonfmu's own builder, no shim).

Each is instantiated in this process (fmpy), initialised with its defaults and stepped with 1 ms
steps by ``benchmarks/do_step_loop.c`` (``sbw_loop_set_do_step_each``): the inputs set before
each step outside the timing (a 0.5 Hz steer sine), each doStep timed alone, the median per call
less the median cost of the two clock reads. The blocks of the three alternate, ``--repeats``
times, the order rotating; each figure is the median over the blocks.

Then, in the same process and on the same instances, the Python slaves behind them (the host
runs them in this interpreter) are timed from Python, blocks of ``--steps`` calls, the median
over ``--repeats`` blocks, less the cost of the empty timing loop: the slave's ``do_step`` (what
pythonfmu's wrapper calls), ``step_model`` alone (the model's own step) and the pieces of the
plumbing: ``Mirror.pull`` (the inputs the shim set, into the attributes) and
``Mirror.push_outputs`` (the outputs, checked finite, into the shim's memory). What the wrapper
and the shim add is the C-loop doStep less the Python ``do_step``.

The goal: the plumbing (``VehiclePlantPlumbing.fmu``'s doStep) at most 1.5 us above the
trivial FMU's whole doStep, both in the C loop. The process hosted pythonfmu FMUs, so it leaves
through :func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
for folder in (str(HERE), str(ROOT)):
    if folder not in sys.path:
        sys.path.insert(0, folder)

import numpy as np  # noqa: E402
from bench_estimator_fmu import H, SteppedFmu, build_plain_fmu, clock_pair_ns, compile_loop  # noqa: E402

from fmu_src.builder.python_fmus import FMU_SRC, build_fmu  # noqa: E402
from sim_harness.cosim.process import run_then_exit  # noqa: E402

GOAL_NS = 1500.0  # plumbing doStep - trivial doStep, at most

PLUMBING_ONLY = '''
"""Benchmark: VehiclePlant with a step that does nothing, i.e. its FMI plumbing alone."""

from fmu_src.models.vehicle_plant import VehiclePlant


class VehiclePlantPlumbing(VehiclePlant):
    """VehiclePlant's interface, parameters and initialisation; step_model does nothing."""

    def step_model(self, current_time: float, step_size: float) -> None:
        pass
'''

#: contender key -> (label, inputs, output checked after each block)
CONTENDERS = {
    "plain": ("trivial FMU (plain pythonfmu, 1 in, 1 out)", ("u",), "y"),
    "plumbing": ("VehiclePlantPlumbing.fmu (VehiclePlant, step_model does nothing)",
                 ("steer_angle", "accel_cmd"), "rack_force"),
    "plant": ("VehiclePlant.fmu", ("steer_angle", "accel_cmd"), "rack_force"),
}
CLASS_NAMES = {"plain": "PlainPassThrough", "plumbing": "VehiclePlantPlumbing", "plant": "VehiclePlant"}


def steer(n: int) -> float:
    """The road-wheel angle of step ``n``, rad: a 0.5 Hz sine of 0.02 rad."""
    return 0.02 * math.sin(math.pi * n * H)


def inputs_of(key: str, first: int, steps: int) -> np.ndarray:
    """One row per step, one column per input of contender ``key`` (accel_cmd: 0)."""
    delta = [steer(n) for n in range(first, first + steps)]
    rows = [(d,) if key == "plain" else (d, 0.0) for d in delta]
    return np.ascontiguousarray(rows, dtype=np.float64)


def slave_of(instance_name: str, class_name: str):
    """The Python slave behind the FMU instance ``instance_name`` (the host runs it in-process)."""
    found = [o for o in gc.get_objects()
             if type(o).__name__ == class_name and getattr(o, "instance_name", None) == instance_name]
    if len(found) != 1:
        raise RuntimeError(f"expected one slave {class_name} called {instance_name!r}, found {len(found)}")
    return found[0]


def per_call(body, steps: int) -> float:
    """Seconds per call of ``body(k)`` over ``k`` in ``range(steps)``, less the empty loop's."""
    clock = time.perf_counter
    start = clock()
    for k in range(steps):
        body(k)
    full = clock() - start
    start = clock()
    for k in range(steps):
        _nothing(k)
    return (full - (clock() - start)) / steps


def _nothing(k: int) -> None:
    pass


def python_blocks(fmu: SteppedFmu, slave, steps: int, with_pieces: bool) -> dict[str, float]:
    """The slave's own calls timed from Python (seconds per call): ``do_step`` (advancing the
    instance's time as the C loop does), ``step_model``, and with ``with_pieces`` the mirror's
    ``pull`` and ``push_outputs`` (whose timing does not advance the instance)."""
    t0 = fmu.n * H
    do_step = slave.do_step
    figures = {"py_do_step": per_call(lambda k: do_step(t0 + k * H, H), steps)}
    fmu.n += steps
    if not with_pieces:
        return figures
    t1 = fmu.n * H
    step_model = slave.step_model
    figures["py_step_model"] = per_call(lambda k: step_model(t1 + k * H, H), steps)
    mirror = getattr(slave, "_sbw_mirror", None)
    if mirror is not None:
        pull, push = mirror.pull, mirror.push_outputs
        figures["py_pull"] = per_call(lambda k: pull(slave), steps)
        figures["py_push_outputs"] = per_call(lambda k: push(slave), steps)
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="steps per block (default 5000)")
    parser.add_argument("--repeats", type=int, default=9, help="blocks per contender and timing (default 9)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")

    with tempfile.TemporaryDirectory(prefix="sbw_bench_plumbing_") as tmp:
        tmp = Path(tmp)
        script = tmp / "vehicle_plant_plumbing.py"
        script.write_text(PLUMBING_ONLY, encoding="utf-8")
        paths = {"plain": build_plain_fmu(tmp / "plain"),  # every build before any FMU is loaded
                 "plumbing": build_fmu(script, tmp / "fmus"),
                 "plant": build_fmu(FMU_SRC / "vehicle_plant.py", tmp / "fmus")}
        loop, why = compile_loop(tmp)
        if loop is None:
            raise SystemExit(f"bench_plumbing needs the C loop: {why}")
        clock_ns = clock_pair_ns(loop)
        fmus = {key: SteppedFmu(paths[key], key, inputs, output) for key, (_, inputs, output) in CONTENDERS.items()}
        slaves = {key: slave_of(key, CLASS_NAMES[key]) for key in fmus}
        blocks: dict[str, dict[str, list[float]]] = {}

        def add(key: str, figures: dict[str, float]) -> None:
            for name, value in figures.items():
                blocks.setdefault(name, {}).setdefault(key, []).append(value * 1e9)

        keys = list(fmus)
        wall = time.perf_counter()
        for repeat in range(args.repeats):
            order = keys[repeat % len(keys):] + keys[:repeat % len(keys)]
            for key in order:
                gc.collect()
                table = inputs_of(key, fmus[key].n, args.steps)
                add(key, {"c_do_step": fmus[key].block("c_do_step_each", table, loop, clock_ns)["c_do_step_each"]})
            for key in order:
                gc.collect()
                add(key, python_blocks(fmus[key], slaves[key], args.steps, with_pieces=key != "plain"))
        wall = time.perf_counter() - wall
        for fmu in fmus.values():
            fmu._check_output()
            fmu.free()

    ns = {name: {key: statistics.median(v) for key, v in by.items()} for name, by in blocks.items()}
    c, py = ns["c_do_step"], ns["py_do_step"]
    excess = c["plumbing"] - c["plain"]
    figures = {
        "steps": args.steps, "repeats": args.repeats, "clock_pair_ns": clock_ns,
        "labels": {k: v[0] for k, v in CONTENDERS.items()}, "ns_per_call": ns,
        "spread_ns": {name: {k: (min(v), max(v)) for k, v in by.items()} for name, by in blocks.items()},
        "plumbing_over_plain_ns": excess, "goal_ns": GOAL_NS, "goal_met": excess <= GOAL_NS,
        "model_step_ns": c["plant"] - c["plumbing"],
        "wrapper_and_shim_ns": {k: c[k] - py[k] for k in c},
        "python_plumbing_ns": py["plant"] - ns["py_step_model"]["plant"],
    }
    print(f"doStep per call, C loop, each call timed (less {clock_ns:.0f} ns of clock reads); {args.repeats} "
          f"interleaved blocks of {args.steps} steps ({wall:.1f} s); medians over the blocks")
    for key, (label, _, _) in CONTENDERS.items():
        low, high = figures["spread_ns"]["c_do_step"][key]
        print(f"  {label:66s} {c[key]:8.0f} ns  (blocks {low:.0f} .. {high:.0f})")
    print(f"\n  the plumbing above the trivial FMU's whole doStep: {excess:.0f} ns   goal <= {GOAL_NS:.0f} ns: "
          f"{'met' if excess <= GOAL_NS else 'NOT met'}")
    print(f"  VehiclePlant's own step (VehiclePlant - VehiclePlantPlumbing, C loop): {figures['model_step_ns']:.0f} ns")
    print("\n  from Python, per call (blocks of calls, less the empty loop):")
    for name, label in (("py_do_step", "the slave's do_step (what pythonfmu's wrapper calls)"),
                        ("py_step_model", "step_model alone"), ("py_pull", "Mirror.pull (inputs)"),
                        ("py_push_outputs", "Mirror.push_outputs (outputs, checked finite)")):
        if name in ns:
            print(f"    {label:56s} " + " / ".join(f"{k} {v:.0f} ns" for k, v in ns[name].items()))
    for key in ("plain", "plumbing", "plant"):
        print(f"    {key}: pythonfmu's wrapper and the shim (C doStep - Python do_step): "
              f"{figures['wrapper_and_shim_ns'][key]:.0f} ns")
    # the plumbing FMU's doStep in pieces (its step_model call, a no-op, is in the rest)
    pieces = {"mirror pull": ns["py_pull"]["plumbing"], "output push and finiteness": ns["py_push_outputs"]["plumbing"]}
    pieces["checks, state chart, the step call (the rest)"] = py["plumbing"] - sum(pieces.values())
    pieces["wrapper and shim"] = figures["wrapper_and_shim_ns"]["plumbing"]
    figures["breakdown_ns"] = pieces
    print("  the plumbing's doStep: " + ", ".join(f"{k} {v:.0f} ns" for k, v in pieces.items()))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    run_then_exit(main)
