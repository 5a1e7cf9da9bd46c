"""Cost of one Runge-Kutta step of the C vehicle kernel, the current build against a baseline's.

    .venv/bin/python benchmarks/bench_vehicle_kernel.py [--baseline REV] [--steps 4000]
        [--repeats 15] [--json FILE]

The kernel is ``vehicle_models/csrc/sbw_vehicle_kernel.c`` as it is in the work tree ("new") and
as it is at git revision ``--baseline`` (default ``main``; "old"). Both are compiled with the
native FMUs' flags (C99, -O2, no fused multiply-add, no fast-math, pow kept a call) into one
library, the baseline's public functions renamed (``old_sbw_vehicle_...``), together with the
native plant (``sbw_vehicle_plant.c``, its road and rng) that derives the kernel's constants from
the Python parameter sets' defaults, and ``benchmarks/bench_vehicle_kernel.c``, the timing loop.

A case is a parameter set and an input sequence (road-wheel angle, acceleration demand) sampled
every 1 ms step; each block is ``--steps`` steps of 1 ms (the shipped solver_step: one RK4 step
per 1 ms communication step) from the same initial state, timed in C between two clock reads.
The old and new blocks alternate (which goes first swaps every repeat), ``--repeats`` times; the
figures are the medians over the blocks, per step, and their ratio. The two builds must also end
in the same state, bit for bit (the new kernel's changes are meant to keep every result): a
difference is reported and fails the run (exit status 1).

On shared cores the wall times move with the load (the ratio less so: the blocks alternate). For
a figure that does not, count instructions: run this under ``valgrind --tool=callgrind`` (with
``--repeats 2 --steps 1000``) and compare the inclusive counts of ``old_sbw_vehicle_rk4_step``
and ``sbw_vehicle_rk4_step`` (``callgrind_annotate --inclusive=yes``); ``--build-dir`` keeps the
library for a profiler that reads its symbols after the run (perf report).
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CSRC = ROOT / "vehicle_models" / "csrc"
KERNEL = "vehicle_models/csrc/sbw_vehicle_kernel"
LOOP_SOURCE = Path(__file__).resolve().parent / "bench_vehicle_kernel.c"
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-Wall", "-Wextra",
          "-pedantic", "-fPIC")
#: the kernel's public functions, renamed in the baseline's object
PUBLIC = ("sbw_vehicle_kernel_set_constants", "sbw_vehicle_relaxation_length", "sbw_vehicle_magic_formula",
          "sbw_vehicle_derivatives", "sbw_vehicle_rk4_step", "sbw_vehicle_integrate", "sbw_vehicle_advance")
H = 1e-3  # s, the shipped vehicle solver_step
N_STATES = 22


def drive(kind: str, t: float) -> tuple[float, float]:
    """Road-wheel angle (rad) and acceleration demand (m/s2) at time t of an input sequence."""
    if kind == "sine":  # a gentle 0.7 Hz weave, holding speed
        return 0.04 * math.sin(2.0 * math.pi * 0.7 * t), 0.4
    if kind == "slalom":  # hard enough to lift an inner wheel, braking
        return 0.2 * math.sin(2.0 * math.pi * 1.1 * t), -2.0
    raise ValueError(kind)


#: name: (parameter changes by set, input sequence)
CASES = {
    "flat road, sine steer": ({}, "sine"),
    "class C road, sine steer": ({"road": {"road_class": 3}}, "sine"),
    "class C road, slalom": ({"road": {"road_class": 3}}, "slalom"),
}


def parameter_values(changes: dict) -> dict:
    """The native plant's parameter values (name -> value): the Python defaults with ``changes``."""
    from sbw_common.params import parameter_fields
    from vehicle_models.plant import PlantSettings
    from vehicle_models.road import RoadParameters
    from vehicle_models.sensors import VehicleSensorParameters
    from vehicle_models.steering import KingpinGeometry, SteeringLinkage
    from vehicle_models.tire import MagicFormulaTire, default_tire
    from vehicle_models.vehicle import VehicleParameters

    sets = (("vehicle", VehicleParameters, ""), ("linkage", SteeringLinkage, ""), ("kingpin", KingpinGeometry, ""),
            ("road", RoadParameters, ""), ("sensors", VehicleSensorParameters, ""),
            ("settings", PlantSettings, ""), ("tire", MagicFormulaTire, "tire_"))
    values = {}
    for key, cls, prefix in sets:
        base = default_tire() if cls is MagicFormulaTire else cls()
        params = dataclasses.replace(base, **changes.get(key, {}))
        for f in parameter_fields(cls):
            values[prefix + f.name] = getattr(params, f.name)
    values["tire_file"] = ""
    return values


class Field(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("type", ctypes.c_int), ("offset", ctypes.c_size_t)]


def build(dest: Path, baseline: str) -> ctypes.CDLL:
    """The library of both kernels, the native plant and the timing loop, built in ``dest``."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise SystemExit("no C compiler (gcc or cc) on PATH")
    old = dest / "old"
    old.mkdir(exist_ok=True)
    for ext in (".c", ".h"):
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{baseline}:{KERNEL}{ext}"], capture_output=True,
                              text=True, check=True).stdout
        (old / f"sbw_vehicle_kernel{ext}").write_text(text)
    renames = [f"-D{name}=old_{name}" for name in PUBLIC]
    objects = []

    def compile_one(source: Path, out: str, *extra: str) -> None:
        command = [cc, *CFLAGS, *extra, f"-I{CSRC}", "-c", "-o", str(dest / out), str(source)]
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0 or done.stderr.strip():
            raise SystemExit(f"compiling {source.name}:\n{done.stderr}")
        objects.append(str(dest / out))

    compile_one(old / "sbw_vehicle_kernel.c", "old_kernel.o", f"-I{old}", *renames)
    for name in ("sbw_vehicle_kernel.c", "sbw_vehicle_plant.c", "sbw_road.c", "sbw_rng.c"):
        compile_one(CSRC / name, name.replace(".c", ".o"))
    compile_one(LOOP_SOURCE, "loop.o")
    lib_path = dest / "libbench_vehicle_kernel.so"
    subprocess.run([cc, "-shared", "-o", str(lib_path), *objects, "-lm"], check=True)
    lib = ctypes.CDLL(str(lib_path))
    p, s = ctypes.c_void_p, ctypes.c_size_t
    lib.sbw_vehicle_plant_sizeof.restype = s
    lib.sbw_vehicle_plant_sizeof.argtypes = [ctypes.c_int]
    lib.sbw_vehicle_plant_init.argtypes = [p, p, p, ctypes.c_char_p, s]
    lib.sbw_vehicle_plant_release.argtypes = [p]
    lib.sbw_bench_rk4.restype = ctypes.c_int64
    lib.sbw_bench_rk4.argtypes = [p, p, p, ctypes.c_double, ctypes.c_long, p, p]
    lib.sbw_bench_kernel.restype = p
    lib.sbw_bench_kernel.argtypes = [p]
    return lib


def make_plant(lib: ctypes.CDLL, values: dict):
    """The native plant's derived constants (holding the kernel) and its initial state."""
    size = lib.sbw_vehicle_plant_sizeof
    params, derived, state = (ctypes.create_string_buffer(size(i)) for i in (0, 2, 1))
    n = ctypes.c_int.in_dll(lib, "sbw_vehicle_plant_n_params").value
    fields = (Field * n).in_dll(lib, "sbw_vehicle_plant_param_fields")
    base = ctypes.addressof(params)
    for f in fields:
        value = values[f.name.decode()]
        if f.type == 0:
            ctypes.c_double.from_address(base + f.offset).value = value
        elif f.type == 1:
            ctypes.c_int.from_address(base + f.offset).value = value
        else:
            raw = value.encode()
            ctypes.memmove(base + f.offset, raw + b"\0", len(raw) + 1)
    why = ctypes.create_string_buffer(2048)
    if lib.sbw_vehicle_plant_init(params, derived, state, why, 2048) != 0:
        raise SystemExit(why.value.decode())
    x0 = list((ctypes.c_double * N_STATES).from_buffer(state))  # the state struct begins with x
    return derived, x0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="main", help="git revision of the old kernel (default main)")
    parser.add_argument("--steps", type=int, default=4000, help="1 ms steps per block (default 4000)")
    parser.add_argument("--repeats", type=int, default=15, help="blocks of each build (default 15)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    parser.add_argument("--build-dir", type=Path, default=None,
                        help="build the library here and keep it (for a profiler), not in a temporary folder")
    args = parser.parse_args(argv)

    figures: dict[str, dict] = {}
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        dest = Path(tmp) if args.build_dir is None else args.build_dir
        dest.mkdir(parents=True, exist_ok=True)
        lib = build(dest, args.baseline)
        steps = {"old": ctypes.cast(lib.old_sbw_vehicle_rk4_step, ctypes.c_void_p),
                 "new": ctypes.cast(lib.sbw_vehicle_rk4_step, ctypes.c_void_p)}
        print(f"vehicle kernel, one RK4 step of {H * 1e3:g} ms: old = {args.baseline}, new = work tree; "
              f"{args.repeats} blocks of {args.steps} steps each, median per step")
        for case, (changes, kind) in CASES.items():
            derived, x0 = make_plant(lib, parameter_values(changes))
            kernel = lib.sbw_bench_kernel(derived)
            n = args.steps
            inputs = [drive(kind, k * H) for k in range(n)]
            delta = (ctypes.c_double * n)(*(d for d, _ in inputs))
            accel = (ctypes.c_double * n)(*(a for _, a in inputs))
            times: dict[str, list[float]] = {"old": [], "new": []}
            ends: dict[str, list[float]] = {}
            for r in range(args.repeats):
                for which in (("old", "new") if r % 2 == 0 else ("new", "old")):
                    x = (ctypes.c_double * N_STATES)(*x0)
                    ns = lib.sbw_bench_rk4(steps[which], kernel, x, H, n, delta, accel)
                    times[which].append(ns / n / 1e3)
                    ends[which] = list(x)
            lib.sbw_vehicle_plant_release(derived)
            old, new = statistics.median(times["old"]), statistics.median(times["new"])
            same = ends["old"] == ends["new"]
            failed |= not same
            figures[case] = {"old_us": old, "new_us": new, "ratio": new / old, "bit_identical": same}
            print(f"  {case:28s} old {old:6.3f} us  new {new:6.3f} us  new/old {new / old:5.3f}  "
                  f"{'same bits' if same else 'RESULTS DIFFER'}")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
