"""Helpers of tests/test_native_hosts.py: the C host tests/native_host/fmu_host.c, compiled for
linux64 (gcc) or win64 (x86_64-w64-mingw32-gcc, run under Wine), and its files.

The host reads no XML: :class:`Interface` reads ``modelDescription.xml`` here and the command
lines pass the model identifier, the GUID and the value references. Its inputs are a CSV file
(``time`` and one column per input, :func:`write_inputs`), its outputs a CSV file with one row per
step (:func:`read_outputs`). See the top of ``fmu_host.c`` for its commands and exit codes.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import tomllib
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import fmpy
import numpy as np

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
HOST_SOURCE = TESTS / "native_host" / "fmu_host.c"
FMI2_HEADER_DIR = REPO / "fmu_src" / "runtime" / "shim"  # fmi2_types.h
REFERENCE_DIR = TESTS / "reference"
EVALUATION_DIR = REPO / "scenarios" / "evaluation"
MINGW_GCC = "x86_64-w64-mingw32-gcc"
MINGW_OBJDUMP = "x86_64-w64-mingw32-objdump"
#: the estimator's inputs, in the order of FusionEstimator.step (and of their value references)
ESTIMATOR_INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")
#: estimator input <- column of a stored reference run (tests/reference/make_reference.py)
REFERENCE_COLUMNS = {"steer_angle": "rack.steer_angle", "yaw_rate": "vehicle.yaw_rate",
                     "lateral_accel": "vehicle.lateral_accel", "motor_current": "rack.motor_current"}


class ToolMissingError(RuntimeError):
    """A compiler or Wine is not installed; the message says which and how to get it."""


# --- compiling the host -------------------------------------------------------------------

def compile_host(dest_dir: Path, target: str = "linux64") -> Path:
    """Compile fmu_host.c into ``dest_dir``: ``fmu_host`` (gcc, linux64, with debug information for
    valgrind's reports) or ``fmu_host.exe`` (MinGW-w64, win64, linked ``-static`` so that Wine needs
    no MinGW DLL). -Wall -Wextra -Werror; raises :class:`ToolMissingError` without the compiler,
    CalledProcessError on a compiler error."""
    dest_dir = Path(dest_dir)
    common = ["-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-Werror", "-I", str(FMI2_HEADER_DIR)]
    if target == "linux64":
        gcc = shutil.which("gcc")
        if gcc is None:
            raise ToolMissingError("gcc is not installed (apt-get install gcc)")
        exe = dest_dir / "fmu_host"
        command = [gcc, *common, "-o", str(exe), str(HOST_SOURCE), "-ldl"]
    elif target == "win64":
        gcc = shutil.which(MINGW_GCC)
        if gcc is None:
            raise ToolMissingError(f"{MINGW_GCC} is not installed (tools/ensure_win64_toolchain.sh, "
                              "or apt-get install gcc-mingw-w64-x86-64)")
        exe = dest_dir / "fmu_host.exe"
        command = [gcc, *[f for f in common if f not in ("-O2", "-g")], "-O1", "-static", "-o", str(exe),
                   str(HOST_SOURCE)]
    else:
        raise ValueError(f"target {target!r}: allowed linux64, win64")
    subprocess.run(command, check=True, capture_output=True, text=True)
    return exe


def find_wine() -> str:
    """The Wine loader for 64-bit programs: ``wine64`` on PATH, Debian's /usr/lib/wine/wine64,
    or ``wine``; raises :class:`ToolMissingError` if there is none."""
    for candidate in (shutil.which("wine64"), "/usr/lib/wine/wine64", shutil.which("wine")):
        if candidate and os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
    raise ToolMissingError("Wine is not installed (tools/ensure_win64_toolchain.sh, or apt-get install wine64)")


def find_wineserver(wine: str) -> str | None:
    """The wineserver that goes with ``wine`` (None if not found)."""
    folder = Path(wine).resolve().parent
    for candidate in (folder / "wineserver64", folder / "wineserver", shutil.which("wineserver")):
        if candidate and os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return str(candidate)
    return None


def wine_environment(prefix: Path) -> dict[str, str]:
    """A minimal environment for Wine with its own prefix: no debug output, and no Mono or Gecko
    installation when the prefix is created."""
    return {"PATH": "/usr/bin:/bin", "HOME": str(Path(prefix).parent), "WINEPREFIX": str(prefix),
            "WINEDEBUG": "-all", "WINEDLLOVERRIDES": "mscoree,mshtml="}


def wine_path(path: Path | str) -> str:
    """``path`` as a Windows program under Wine sees it: drive Z: is the Unix root."""
    return "Z:" + str(Path(path).resolve()).replace("/", "\\")


# --- the FMU --------------------------------------------------------------------------------

def unzip_fmu(fmu: Path, dest_dir: Path) -> Path:
    """Extract ``fmu`` into a new folder ``dest_dir/<stem>`` and return it."""
    folder = Path(dest_dir) / Path(fmu).stem
    folder.mkdir(parents=True)
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(folder)
    return folder


@dataclass(frozen=True)
class Interface:
    """What the host needs to know of an FMU, from its modelDescription.xml."""

    model_id: str
    guid: str
    inputs: dict[str, int]  # Real inputs: name -> value reference, in value-reference order
    reals: dict[str, int]  # Real outputs
    booleans: dict[str, int]  # Boolean outputs

    @classmethod
    def of(cls, fmu_or_folder: Path | str) -> Interface:
        path = Path(fmu_or_folder)
        md = fmpy.read_model_description(str(path / "modelDescription.xml" if path.is_dir() else path))

        def table(causality: str, typ: str) -> dict[str, int]:
            chosen = sorted((v.valueReference, v.name) for v in md.modelVariables
                            if v.causality == causality and v.type == typ)
            return {name: vr for vr, name in chosen}

        return cls(md.coSimulation.modelIdentifier, md.guid, table("input", "Real"), table("output", "Real"),
                   table("output", "Boolean"))

    def vr_options(self, inputs: Sequence[str] | None = None) -> list[str]:
        """The host's --inputs, --real and --bool options (inputs: the CSV's columns, in order)."""
        names = self.inputs if inputs is None else inputs
        return ["--inputs", ",".join(str(self.inputs[n]) for n in names),
                "--real", ",".join(map(str, self.reals.values())),
                "--bool", ",".join(map(str, self.booleans.values()))]


def cross_compile_block(kind: str, folder: Path) -> Path:
    """A test block of tests/cfmu/blocks.c (cfmu_builder) compiled for win64 into the extracted
    FMU ``folder``: ``binaries/win64/<kind>.dll``, with libgcc linked in."""
    from cfmu_builder import compile_command

    gcc = shutil.which(MINGW_GCC)
    if gcc is None:
        raise ToolMissingError(f"{MINGW_GCC} is not installed (tools/ensure_win64_toolchain.sh)")
    dll = Path(folder) / "binaries" / "win64" / f"{kind}.dll"
    dll.parent.mkdir(parents=True, exist_ok=True)
    command = [gcc] + [a for a in compile_command(kind, dll)[1:] if a not in ("-fPIC", "-fvisibility=hidden")]
    subprocess.run([*command, "-static-libgcc"], check=True, capture_output=True, text=True)
    return dll


# --- files ----------------------------------------------------------------------------------

def write_inputs(path: Path, time: np.ndarray, columns: Mapping[str, np.ndarray]) -> Path:
    """The host's inputs file: a header ``time,<name>,...`` and one row per step, each number
    written with repr (it reads back as the same double)."""
    data = [np.asarray(time, dtype=float)] + [np.asarray(c, dtype=float) for c in columns.values()]
    n = len(data[0])
    assert all(len(c) == n for c in data), "every column as long as time"
    lines = [",".join(("time", *columns))]
    lines += [",".join(map(repr, row)) for row in zip(*(c.tolist() for c in data), strict=True)]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")
    return Path(path)


def read_outputs(path: Path, interface: Interface) -> dict[str, np.ndarray]:
    """The host's outputs file as {"time": ..., <output name>: ...} (Booleans as bool arrays)."""
    with open(path, encoding="ascii") as fh:
        header = fh.readline().strip().split(",")
    names = {f"real:{vr}": n for n, vr in interface.reals.items()} | \
            {f"bool:{vr}": n for n, vr in interface.booleans.items()} | {"time": "time"}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out = {}
    for j, column in enumerate(header):
        values = data[:, j]
        out[names[column]] = values != 0.0 if column.startswith("bool:") else values
    return out


# --- running it -----------------------------------------------------------------------------

@dataclass
class HostRun:
    """A finished host process."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str
    seconds: float

    def explain(self) -> str:
        return (f"$ {' '.join(self.args)}\nexit {self.returncode} after {self.seconds:.1f} s\n"
                f"--- stdout\n{self.stdout[-4000:]}\n--- stderr\n{self.stderr[-8000:]}")


def run_host(args: Sequence[str | Path], env: Mapping[str, str], timeout: float = 300.0,
             prefix: Sequence[str] = ()) -> HostRun:
    """Run ``prefix + args`` (prefix: e.g. valgrind's or Wine's command) with exactly ``env``.

    Its output goes to files, not pipes: Wine's helper processes (wineserver, winedevice.exe)
    inherit the descriptors and keep a pipe open after the program has ended."""
    import tempfile
    import time

    argv = [str(a) for a in (*prefix, *args)]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        done = subprocess.run(argv, env=dict(env), stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                              timeout=timeout, check=False)
        seconds = time.perf_counter() - start
        out.seek(0)
        err.seek(0)
        text = [f.read().decode("utf-8", "replace") for f in (out, err)]
    run = HostRun(argv, done.returncode, text[0], text[1], seconds)
    print(run.explain())  # what happened (pytest -s, or the failure's captured output)
    return run


@dataclass(frozen=True)
class Host:
    """A compiled fmu_host: ``exe`` run with exactly ``env``; for win64, under ``wine``."""

    exe: Path
    env: Mapping[str, str]
    wine: str | None = None

    def path(self, path: Path | str) -> str:
        return wine_path(path) if self.wine else str(path)

    def command(self, mode: str, folder: Path, interface: Interface, *rest: Path | str | float | int) -> list[str]:
        """One command line of the host (paths made Windows paths under Wine)."""
        return [mode, self.path(folder), interface.model_id, interface.guid,
                *(self.path(a) if isinstance(a, Path) else str(a) for a in rest)]

    def run(self, *commands: list[str], tool: Sequence[str] = (), timeout: float = 300.0) -> HostRun:
        """The commands chained in one process ("+" between them), under ``tool`` (e.g. valgrind)."""
        args: list[str] = [str(self.exe)]
        for i, command in enumerate(commands):
            args += (["+"] if i else []) + command
        prefix = [*tool, *([self.wine] if self.wine else [])]
        return run_host(args, self.env, timeout=timeout, prefix=prefix)


# --- the estimator's inputs from a stored reference run and the package's outputs ------------

def reference_inputs(scenario: str, h: float = 1e-3) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The estimator's six inputs on the stored reference run ``tests/reference/<scenario>.csv``,
    at steps of ``h`` from 0 to the run's last row.

    The file keeps every 10th sample of the measured steer angle, yaw rate, lateral acceleration and
    motor current: they are interpolated linearly in time. It keeps neither the speed nor the rack
    position: the speed is the scenario's initial speed (``vehicle.speed_init`` of
    scenarios/evaluation/<scenario>.toml), the rack position the steer angle times the estimator's
    steering arm (the rack's own relation, X = l_arm delta)."""
    from sbw_estimator.params import EstimatorParameters

    path = REFERENCE_DIR / f"{scenario}.csv"
    with open(path, encoding="utf-8") as fh:
        names = [h_.rsplit(" [", 1)[0] for h_ in fh.readline().strip().split(",")]
    ref = np.loadtxt(path, delimiter=",", skiprows=1)
    t_ref = ref[:, names.index("time")]
    steps = int(round(t_ref[-1] / h))
    time = np.arange(steps + 1) * h
    columns = {name: np.interp(time, t_ref, ref[:, names.index(REFERENCE_COLUMNS[name])])
               for name in REFERENCE_COLUMNS}
    scenario_file = tomllib.loads((EVALUATION_DIR / f"{scenario}.toml").read_text(encoding="utf-8"))
    speed = float(scenario_file["parameters"]["vehicle.speed_init"])
    columns["vehicle_speed"] = np.full_like(time, speed)
    columns["rack_position"] = columns["steer_angle"] * EstimatorParameters().steering_arm
    return time, {name: columns[name] for name in ESTIMATOR_INPUTS}


def package_outputs(columns: Mapping[str, np.ndarray], h: float, names: Sequence[str]) -> dict[str, np.ndarray]:
    """sbw_estimator.estimator.FusionEstimator on the same inputs: row k is ``step(h, inputs of
    row k)``, which is what the FMU's outputs are after doStep(t_k, h)."""
    from sbw_estimator.estimator import FusionEstimator

    estimator = FusionEstimator()
    step = estimator.step
    rows = zip(*(np.asarray(columns[n], dtype=float).tolist() for n in ESTIMATOR_INPUTS), strict=True)
    out: dict[str, list] = {n: [] for n in names}
    appenders = [(out[n].append, n) for n in names]
    for row in rows:
        o = step(h, *row)
        for append, n in appenders:
            append(getattr(o, n))
    return {n: np.array(v, dtype=bool if isinstance(v[0], bool) else float) for n, v in out.items()}


def worst_deviation(got: np.ndarray, expected: np.ndarray, rel: float = 1e-12, floor: float = 1e-9) -> str | None:
    """None if |got - expected| <= max(rel |expected|, floor) everywhere, else where it is worst."""
    got, expected = np.asarray(got, dtype=float), np.asarray(expected, dtype=float)
    if got.shape != expected.shape:
        return f"{got.shape[0]} rows, expected {expected.shape[0]}"
    excess = np.abs(got - expected) - np.maximum(rel * np.abs(expected), floor)
    excess[np.isnan(excess)] = math.inf
    if np.all(excess <= 0.0):
        return None
    k = int(np.argmax(excess))
    bad = int(np.count_nonzero(excess > 0.0))
    return (f"{bad} of {len(got)} rows off; worst row {k}: {got[k]!r}, expected {expected[k]!r} "
            f"(|difference| {abs(got[k] - expected[k]):.3g})")
