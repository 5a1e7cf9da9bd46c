"""Build SbwTorqueEstimatorNative.fmu: the estimator in C, no Python at run time.

``python -m fmu_src.native_fmu [--dest DIR]`` (``make fmus`` runs it after the pythonfmu FMUs)
turns the C sources of ``fmu_src/native/`` into an FMI 2.0 co-simulation FMU:

- **its interface is the Python FMU's**: the modelDescription is that of
  ``SbwTorqueEstimator.fmu`` (same variables, value references, units, causalities, starts and
  descriptions) with its own model identifier, GUID and capability flags
  (``needsExecutionTool="false"``, ``canBeInstantiatedOnlyOncePerProcess="false"``, FMU states
  and their serialization) and ``<SourceFiles>``;
- **the table of variables** (``sbw_variables.c``/``.h``) is generated from that
  modelDescription and from :class:`sbw_estimator.params.EstimatorParameters` (each parameter's
  allowed range, worded as the Python FMU words it), so the defaults, the shipped calibration
  and the ranges cannot drift apart; a parameter the C struct lacks fails the compilation;
- **binaries**: ``linux64`` with gcc and ``win64`` with Debian's MinGW-w64 gcc
  (``x86_64-w64-mingw32-gcc``; without it the FMU has no win64 binary and the build says so),
  both ``-std=c99 -O2 -ffp-contract=off`` (no fused multiply-add: the C must give the Python
  package's doubles), linked against libc and libm only (``-static-libgcc`` on Windows);
- ``sources/`` holds every C file and header, so an importer can compile the FMU itself;
- the FMI cross-check's files go next to the FMU, in ``cross-check/SbwTorqueEstimatorNative/``:
  ``_in.csv`` (a seeded synthetic excitation over the default experiment, 2 s at 1 ms),
  ``_ref.csv`` (the Python package's outputs on it) and ``_ref.opt``.

The GUID is a hash of the interface and the sources, so an unchanged FMU keeps it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import math
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Sequence
from pathlib import Path
from xml.etree import ElementTree

REPO_ROOT = Path(__file__).resolve().parents[1]
NATIVE_DIR = REPO_ROOT / "fmu_src" / "native"
FMI2_TYPES = REPO_ROOT / "fmu_src" / "shim" / "fmi2_types.h"
MODEL_IDENTIFIER = "SbwTorqueEstimatorNative"
PYTHON_FMU = "SbwTorqueEstimator.fmu"
#: the hand-written C files, in the order of <SourceFiles> (the generated one follows)
C_SOURCES = ("sbw_core.c", "sbw_state.c", "sbw_fmi2.c")
HEADERS = ("sbw_core.h", "sbw_model.h", "sbw_state.h")
GENERATED = ("sbw_variables.c", "sbw_variables.h")
MAX_STEP_SIZE = 1.0  # s, SbwSlave.max_step_size
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-shared")
MINGW_GCC = "x86_64-w64-mingw32-gcc"
INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")


class NativeBuildError(RuntimeError):
    """The native FMU could not be built (the message says what is missing or failed)."""


# --- the table of variables ------------------------------------------------------------------


def _c_string(text: str) -> str:
    out = []
    for ch in text:
        code = ord(ch)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= code < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def _c_double(value: float) -> str:
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "-HUGE_VAL"
    return repr(float(value))


def variable_table(model_description: bytes, guid: str) -> tuple[str, str]:
    """The generated ``sbw_variables.h`` and ``sbw_variables.c`` for a modelDescription."""
    import dataclasses

    from fmu_src.sbw_torque_estimator import _OUTPUTS
    from sbw_common.params import allowed_range
    from sbw_estimator.params import EstimatorParameters

    fields = {f.name: f for f in dataclasses.fields(EstimatorParameters)}
    output_starts = {name: start for name, start, _, _ in _OUTPUTS}
    root = ElementTree.fromstring(model_description)
    rows, real_outputs = [], []
    for index, sv in enumerate(root.iter("ScalarVariable")):
        name, vr, causality = sv.get("name"), int(sv.get("valueReference")), sv.get("causality")
        if vr != index:
            raise NativeBuildError(f"value references must be 0..n-1 in order: {name} has {vr}, not {index}")
        typed = next(iter(sv))
        kind = {"Real": "SBW_REAL", "Boolean": "SBW_BOOLEAN", "String": "SBW_STRING"}.get(typed.tag)
        if kind is None:
            raise NativeBuildError(f"variable {name}: type {typed.tag} is not supported by the native FMU")
        if causality == "input":
            where, start = f"in.{name}", float(typed.get("start"))
        elif causality == "output":
            where, start = f"est.out.{name}", float(output_starts[name])
            if kind == "SBW_REAL":
                real_outputs.append(vr)
        elif causality == "parameter":
            where = f"p.{name}"
            start = typed.get("start")
        else:
            raise NativeBuildError(f"variable {name}: causality {causality} is not supported")
        low = high = 0.0
        has_low = has_high = low_open = high_open = 0
        allowed = ""
        start_string = ""
        if causality == "parameter":
            meta = fields[name].metadata
            allowed = allowed_range(meta)
            if kind == "SBW_STRING":
                start_string, start = start, 0.0
            elif kind == "SBW_BOOLEAN":
                start = 1.0 if start == "true" else 0.0
            else:
                start = float(start)
                if meta["low"] is not None:
                    has_low, low, low_open = 1, float(meta["low"]), int(bool(meta["low_open"]))
                if meta["high"] is not None:
                    has_high, high, high_open = 1, float(meta["high"]), int(bool(meta["high_open"]))
        role = {"input": "SBW_INPUT", "output": "SBW_OUTPUT", "parameter": "SBW_PARAMETER"}[causality]
        rows.append(f"    {{{_c_string(name)}, {kind}, {role}, "
                    f"offsetof(sbw_model, {where}), {_c_double(start)}, {_c_string(start_string)}, "
                    f"{has_low}, {low_open}, {has_high}, {high_open}, {_c_double(low)}, {_c_double(high)}, "
                    f"{_c_string(allowed)}}},")
    banner = ("/* Generated by fmu_src/native_fmu.py from SbwTorqueEstimator.fmu's modelDescription and\n"
              " * sbw_estimator.params.EstimatorParameters: do not edit. */\n")
    header = (banner + "#ifndef SBW_VARIABLES_H\n#define SBW_VARIABLES_H\n\n#include \"sbw_model.h\"\n\n"
              f"#define SBW_MODEL_IDENTIFIER {_c_string(MODEL_IDENTIFIER)}\n"
              f"#define SBW_GUID {_c_string(guid)}\n"
              f"#define SBW_N_VARIABLES {len(rows)}\n"
              f"#define SBW_MAX_STEP_SIZE {_c_double(MAX_STEP_SIZE)} /* s */\n"
              f"#define SBW_N_REAL_OUTPUTS {len(real_outputs)}\n\n"
              "/* every variable, indexed by its value reference */\n"
              "extern const sbw_variable SBW_VARIABLES[SBW_N_VARIABLES];\n"
              "/* the value references of the Real outputs (checked finite after every step) */\n"
              "extern const unsigned SBW_REAL_OUTPUTS[SBW_N_REAL_OUTPUTS];\n\n#endif\n")
    source = (banner + "#include <math.h>\n#include <stddef.h>\n\n#include \"sbw_variables.h\"\n\n"
              "/* name, type, causality, offset, start, start string, has_low, low_open, has_high, "
              "high_open, low, high, allowed */\n"
              "const sbw_variable SBW_VARIABLES[SBW_N_VARIABLES] = {\n" + "\n".join(rows) + "\n};\n\n"
              "const unsigned SBW_REAL_OUTPUTS[SBW_N_REAL_OUTPUTS] = {"
              + ", ".join(map(str, real_outputs)) + "};\n")
    return header, source


# --- the modelDescription --------------------------------------------------------------------


def _interface(model_description: bytes) -> bytes:
    """The Python FMU's modelDescription without what differs between builds (GUID, date)."""
    root = ElementTree.fromstring(model_description)
    for key in ("guid", "generationDateAndTime"):
        root.attrib.pop(key, None)
    return ElementTree.tostring(root)


def native_guid(model_description: bytes) -> str:
    """A hash of the interface and of the hand-written C sources and headers."""
    digest = hashlib.sha256(MODEL_IDENTIFIER.encode())
    digest.update(_interface(model_description))
    for name in (*C_SOURCES, *HEADERS):
        digest.update(name.encode())
        digest.update((NATIVE_DIR / name).read_bytes())
    digest.update(FMI2_TYPES.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    return str(uuid.UUID(bytes=digest.digest()[:16], version=4))


def native_model_description(model_description: bytes, guid: str) -> bytes:
    """The Python FMU's modelDescription made the native FMU's."""
    root = ElementTree.fromstring(model_description)
    root.set("modelName", MODEL_IDENTIFIER)
    root.set("guid", guid)
    root.set("generationTool", "SBW test bench, fmu_src/native_fmu.py (C99)")
    root.set("description", root.get("description", "") + " (native C build: no Python at run time)")
    cs = root.find("CoSimulation")
    if cs is None:
        raise NativeBuildError("the Python FMU's modelDescription has no CoSimulation element")
    for key, value in (("modelIdentifier", MODEL_IDENTIFIER), ("needsExecutionTool", "false"),
                       ("canHandleVariableCommunicationStepSize", "true"), ("canInterpolateInputs", "false"),
                       ("canBeInstantiatedOnlyOncePerProcess", "false"), ("canNotUseMemoryManagementFunctions", "true"),
                       ("canGetAndSetFMUstate", "true"), ("canSerializeFMUstate", "true"),
                       ("providesDirectionalDerivative", "false")):
        cs.set(key, value)
    for old in cs.findall("SourceFiles"):
        cs.remove(old)
    files = ElementTree.SubElement(cs, "SourceFiles")
    for name in (*C_SOURCES, "sbw_variables.c"):
        ElementTree.SubElement(files, "File", name=name)
    ElementTree.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ElementTree.tostring(root, encoding="utf-8") + b"\n"


# --- compiling -------------------------------------------------------------------------------


def _run(command: list[str], what: str) -> None:
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0 or done.stderr.strip():
        raise NativeBuildError(f"{what} failed or warned:\n{' '.join(command)}\n{done.stderr}")


def compile_binary(sources: Path, out: Path, platform: str = "linux64") -> Path:
    """Compile the C files of ``sources`` into the shared library ``out`` for ``platform``
    (``linux64`` with gcc, ``win64`` with MinGW-w64 gcc)."""
    if platform == "linux64":
        compiler = shutil.which("gcc")
        extra = ["-fPIC", "-fvisibility=hidden"]
        libs = ["-lm"]
    elif platform == "win64":
        compiler = shutil.which(MINGW_GCC)
        extra = ["-static-libgcc"]
        libs = []
    else:
        raise NativeBuildError(f"unknown platform {platform!r}: allowed linux64, win64")
    if compiler is None:
        name = "gcc" if platform == "linux64" else MINGW_GCC
        raise NativeBuildError(f"{name} was not found on PATH: it is needed for the {platform} binary of "
                               f"{MODEL_IDENTIFIER}.fmu (Debian: apt-get install "
                               f"{'gcc' if platform == 'linux64' else 'gcc-mingw-w64-x86-64'})")
    files = sorted(str(p) for p in sources.glob("*.c"))
    _run([compiler, *CFLAGS, *extra, "-I", str(sources), "-o", str(out), *files, *libs],
         f"compiling the {platform} binary")
    return out


def _write_sources(folder: Path, model_description: bytes, guid: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in (*C_SOURCES, *HEADERS):
        shutil.copy2(NATIVE_DIR / name, folder / name)
    shutil.copy2(FMI2_TYPES, folder / FMI2_TYPES.name)
    header, source = variable_table(model_description, guid)
    (folder / "sbw_variables.h").write_text(header, encoding="utf-8")
    (folder / "sbw_variables.c").write_text(source, encoding="utf-8")


# --- the cross-check files -------------------------------------------------------------------


def cross_check_inputs(times: Sequence[float]) -> list[tuple[float, ...]]:
    """The cross-check's inputs at ``times``: a synthetic, seeded excitation of every branch.

    The speed ramps from 0 to 20 m/s over 0.5 s (the model-based parts start at ``min_speed``),
    the road-wheel angle is a 1 Hz sine of 0.03 rad, yaw rate and lateral acceleration follow
    the steady-state linear bicycle (wheelbase 2.58 m, understeer 0.0025 s2/m), the rack moves
    with the steering arm and the motor current is a phase-shifted sine; yaw rate, lateral
    acceleration and current carry white noise (numpy seed 2016).
    """
    import numpy as np

    rng = np.random.default_rng(2016)
    rows = []
    for t in times:
        speed = min(20.0, 40.0 * t)
        steer = 0.03 * math.sin(2.0 * math.pi * t)
        yaw = speed * steer / 2.58 / (1.0 + 0.0025 * speed * speed) + 0.002 * rng.standard_normal()
        accel = speed * yaw + 0.06 * rng.standard_normal()
        current = 12.0 * math.sin(2.0 * math.pi * t + 0.2) + 0.3 * rng.standard_normal()
        rows.append((steer, speed, yaw, accel, current, 0.135 * steer))
    return [tuple(float(v) for v in r) for r in rows]


def cross_check_files(model_description: bytes) -> dict[str, str]:
    """``_in.csv``, ``_ref.csv`` and ``_ref.opt`` of the FMI cross-check for the default
    experiment: :func:`cross_check_inputs` and the Python package's outputs on them (the outputs
    at ``t`` are those of the step that ends at ``t``)."""
    from sbw_estimator.estimator import FusionEstimator

    root = ElementTree.fromstring(model_description)
    experiment = root.find("DefaultExperiment")
    start = float(experiment.get("startTime", 0.0))
    stop, step = float(experiment.get("stopTime")), float(experiment.get("stepSize"))
    outputs = [(sv.get("name"), next(iter(sv)).tag) for sv in root.iter("ScalarVariable")
               if sv.get("causality") == "output"]
    times = [start + k * step for k in range(round((stop - start) / step) + 1)]
    values = cross_check_inputs(times)
    est = FusionEstimator()
    inputs, refs = io.StringIO(), io.StringIO()
    win, wref = csv.writer(inputs, lineterminator="\n"), csv.writer(refs, lineterminator="\n")
    win.writerow(["time", *INPUTS])
    wref.writerow(["time", *(n for n, _ in outputs)])
    for k, t in enumerate(times):
        win.writerow([repr(t), *map(repr, values[k])])
        out = est.out if k == 0 else est.step(step, *values[k - 1])  # k = 0: after initialization
        wref.writerow([repr(t), *(repr(float(getattr(out, name))) if kind == "Real" else str(int(getattr(out, name)))
                                  for name, kind in outputs)])
    opt = f"StartTime, {start!r}\nStopTime, {stop!r}\nStepSize, {step!r}\nRelTol, 1e-06\n"
    return {f"{MODEL_IDENTIFIER}_in.csv": inputs.getvalue(), f"{MODEL_IDENTIFIER}_ref.csv": refs.getvalue(),
            f"{MODEL_IDENTIFIER}_ref.opt": opt}


# --- the FMU ---------------------------------------------------------------------------------


def build_native_fmu(dest_dir: Path = Path("build/fmus"), python_fmu: Path | None = None,
                     platforms: Sequence[str] = ("linux64", "win64")) -> Path:
    """Build ``SbwTorqueEstimatorNative.fmu`` into ``dest_dir`` from the C sources and the
    interface of ``python_fmu`` (default: ``SbwTorqueEstimator.fmu`` in ``dest_dir``).

    A platform whose compiler is missing is left out with a message (linux64 is required).
    Returns the FMU's path.
    """
    dest_dir = Path(dest_dir)
    python_fmu = Path(python_fmu) if python_fmu is not None else dest_dir / PYTHON_FMU
    if not python_fmu.is_file():
        raise NativeBuildError(f"{python_fmu} does not exist: build the Python FMU first (make fmus)")
    with zipfile.ZipFile(python_fmu) as zf:
        python_md = zf.read("modelDescription.xml")
    guid = native_guid(python_md)
    md = native_model_description(python_md, guid)
    fmu = dest_dir / f"{MODEL_IDENTIFIER}.fmu"
    with tempfile.TemporaryDirectory(prefix="sbw_native_") as tmp:
        stage = Path(tmp)
        _write_sources(stage / "sources", python_md, guid)
        binaries = {}
        for platform in platforms:
            suffix = ".so" if platform == "linux64" else ".dll"
            out = stage / "binaries" / platform / f"{MODEL_IDENTIFIER}{suffix}"
            out.parent.mkdir(parents=True)
            try:
                binaries[platform] = compile_binary(stage / "sources", out, platform)
            except NativeBuildError as exc:
                if platform == "linux64" or shutil.which(MINGW_GCC) is not None:
                    raise
                print(f"{MODEL_IDENTIFIER}.fmu: no win64 binary: {exc}", file=sys.stderr)
        handle, tmp_name = tempfile.mkstemp(prefix=f".{fmu.name}.", suffix=".tmp", dir=dest_dir)
        os.close(handle)
        try:
            with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", md)
                for path in sorted(stage.rglob("*")):
                    if path.is_file():
                        zf.write(path, path.relative_to(stage).as_posix())
            os.chmod(tmp_name, 0o644)
            os.replace(tmp_name, fmu)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    from fmu_src.build import _validate

    _validate(fmu)
    check = dest_dir / "cross-check" / MODEL_IDENTIFIER
    check.mkdir(parents=True, exist_ok=True)
    for name, text in cross_check_files(md).items():
        (check / name).write_text(text, encoding="utf-8")
    return fmu


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fmu_src.native_fmu",
                                     description=f"Build {MODEL_IDENTIFIER}.fmu from the C sources.")
    parser.add_argument("--dest", type=Path, default=Path("build/fmus"), help="output folder")
    args = parser.parse_args(argv)
    try:
        print(f"built {build_native_fmu(args.dest)}")
    except NativeBuildError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
