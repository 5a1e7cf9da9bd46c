"""The machine controls of ``make bench``: two figures the project's code does not change, measured
next to the benchmarks so that every figure can also be read as a ratio to them (a slow day then
reads as a slow day, not as a regression).

    .venv/bin/python benchmarks/bench_controls.py [--work DIR] [--blocks 4001] [--steps 5000] [--json FILE]

- the C control: ``benchmarks/control_loop.c``, a fixed floating-point workload (256 steps of a
  dependent recurrence per block) compiled here with fixed flags and run as its own process;
  the median ns per block over ``--blocks`` blocks, each timed alone;
- the trivial FMU's doStep: ``PlainPassThrough.fmu`` (``benchmarks/fmus/plain_passthrough.py``,
  a plain ``pythonfmu.Fmi2Slave`` with one input and one output, built by pythonfmu's own
  builder: no project code in it), stepped by ``benchmarks/do_step_loop.c`` as
  ``bench_estimator_fmu.py`` steps it (the input set before each step outside the timing, each
  doStep timed alone, the median less the two clock reads), ``--steps`` steps.

``--work DIR`` keeps the compiled programs and the built FMU there and reuses them (``run_all.py``
measures the controls before and after every benchmark with one folder). The process hosted a
pythonfmu FMU, so it leaves through :func:`sim_harness.cosim.process.exit_now`.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
for folder in (str(HERE), str(ROOT)):
    if folder not in sys.path:
        sys.path.insert(0, folder)

import numpy as np  # noqa: E402
from bench_estimator_fmu import H, SteppedFmu, build_plain_fmu, clock_pair_ns, compile_loop  # noqa: E402

from sim_harness.cosim.process import run_then_exit  # noqa: E402

CONTROL_SOURCE = HERE / "control_loop.c"
#: the flags of the C control: fixed, so that the figure changes only with the machine
CONTROL_FLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math"]


def c_control(work: Path, blocks: int) -> dict:
    """``control_loop.c`` compiled into ``work`` (once) and run: its JSON figures."""
    program = work / "control_loop"
    if not program.is_file():
        cc = shutil.which("gcc") or shutil.which("cc")
        if cc is None:
            raise SystemExit("bench_controls needs a C compiler (gcc or cc) on PATH")
        subprocess.run([cc, *CONTROL_FLAGS, "-o", str(program), str(CONTROL_SOURCE), "-lm"], check=True)
    done = subprocess.run([str(program), str(blocks)], capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def trivial_do_step(work: Path, steps: int) -> float:
    """The trivial FMU's doStep in the C loop, each call timed: the median, ns."""
    fmus = list((work / "plain").glob("*.fmu"))
    path = fmus[0] if fmus else build_plain_fmu(work / "plain")
    loop, why = compile_loop(work)
    if loop is None:
        raise SystemExit(f"bench_controls needs the C loop: {why}")
    clock_ns = clock_pair_ns(loop)
    fmu = SteppedFmu(path, "plain", ("u",), "y")
    inputs = np.ascontiguousarray([[0.02 * math.sin(math.pi * n * H)] for n in range(steps)], dtype=np.float64)
    fmu.block("c_do_step_each", inputs[: max(steps // 10, 1)], loop, clock_ns)  # warm up
    seconds = fmu.block("c_do_step_each", inputs, loop, clock_ns)["c_do_step_each"]
    fmu.free()
    return seconds * 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=None, help="keep (and reuse) the builds here")
    parser.add_argument("--blocks", type=int, default=4001, help="blocks of the C control (default 4001)")
    parser.add_argument("--steps", type=int, default=5000, help="doSteps of the trivial FMU (default 5000)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures")
    args = parser.parse_args(argv)
    if args.blocks < 1 or args.steps < 1:
        parser.error("--blocks and --steps must be >= 1")
    with tempfile.TemporaryDirectory(prefix="sbw_bench_controls_") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        control = c_control(work, args.blocks)
        trivial = trivial_do_step(work, args.steps)
    figures = {"c_control_ns": float(control["median_ns"]), "c_control": control, "trivial_do_step_ns": trivial,
               "trivial_steps": args.steps}
    print(f"C control ({control['block_iterations']} steps of the recurrence a block, {control['blocks']} blocks): "
          f"median {control['median_ns']} ns a block (min {control['min_ns']}, max {control['max_ns']})")
    print(f"trivial FMU doStep (C loop, each call timed, {args.steps} steps): median {trivial:.0f} ns")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    run_then_exit(main)
