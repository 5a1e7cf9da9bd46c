"""Build the bench's native FMUs: C99 models on one FMI 2.0 layer, no Python at run time.

``sbw-fusion build --native [ID ...] [--dest DIR]`` (``make fmus`` builds them after the pythonfmu FMUs)
builds every FMU of :data:`NATIVE_FMUS` whose Python twin is in ``DIR``. Each is described by a
:class:`NativeFmu` spec: the model's C sources (its equations and its adapter to the layer, see
``fmu_src/native/fmi/sbw_fmu.h``), the C data struct its variables live in, its Python twin and
the parameter dataclasses. From them the builder makes an FMI 2.0 co-simulation FMU:

- **its interface is the twin's**: the modelDescription is that of the Python FMU (same
  variables, value references, units, causalities, starts and descriptions) with its own model
  identifier, GUID and capability flags (``needsExecutionTool="false"``,
  ``canBeInstantiatedOnlyOncePerProcess="false"``, FMU states and their serialization) and
  ``<SourceFiles>``;
- **the table of variables** (``sbw_variables.c``/``.h``) is generated from that
  modelDescription, from the twin's starting values of its outputs and from the parameter
  dataclasses (each parameter's allowed range and choices, worded as the twin words them, and
  the order the twin checks them in), so the defaults and the ranges cannot drift apart; a
  variable the C struct lacks, or has with another type, fails the compilation; a family of
  variables ``<base>_1`` .. ``<base>_N`` named in the spec's ``arrays`` is the C array member
  ``<base>[N]`` (``<base>_i`` at ``<base>[i - 1]``), and an array of another length fails it too;
- **binaries**: ``linux64`` with gcc and ``win64`` with Debian's MinGW-w64 gcc
  (``x86_64-w64-mingw32-gcc``; without it the FMU has no win64 binary and the build says so),
  both with :data:`CFLAGS` (C99, no fused multiply-add, no fast math, ``pow`` kept a call: the
  C must give the Python's doubles), linked against libc and libm only (``-static-libgcc`` on
  Windows); a warning fails the build;
- ``sources/`` holds every C file and header (the layer, the model, the files of
  ``vehicle_models/csrc`` it uses, the generated table), so an importer can compile the FMU;
- a spec may add files next to the FMU: the estimator's FMI cross-check files go in
  ``cross-check/SbwTorqueEstimatorNative/`` (``_in.csv``, a seeded synthetic excitation over the
  default experiment, 2 s at 1 ms; ``_ref.csv``, the Python package's outputs on it; ``_ref.opt``).

The GUID is a hash of the interface and the sources, so an unchanged FMU keeps it.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import importlib
import io
import math
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

REPO_ROOT = Path(__file__).resolve().parents[1]
NATIVE_DIR = REPO_ROOT / "fmu_src" / "native"
#: the FMI layer every native FMU shares
LAYER_DIR = NATIVE_DIR / "fmi"
LAYER_SOURCES = ("sbw_fmi2.c", "sbw_state.c", "sbw_repr.c", "sbw_live.c")
LAYER_HEADERS = ("sbw_fmu.h", "sbw_state.h", "sbw_repr.h", "sbw_live.h")
#: the plant's C models, shared with their ctypes tests
CSRC_DIR = REPO_ROOT / "vehicle_models" / "csrc"
FMI2_TYPES = REPO_ROOT / "fmu_src" / "shim" / "fmi2_types.h"
GENERATED = ("sbw_variables.c", "sbw_variables.h")
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-Wall", "-Wextra",
          "-pedantic", "-shared")
MINGW_GCC = "x86_64-w64-mingw32-gcc"


class NativeBuildError(RuntimeError):
    """A native FMU could not be built (the message says what is missing or failed)."""


@dataclasses.dataclass(frozen=True)
class NativeFmu:
    """What the builder needs to know of one native FMU.

    ``places`` maps a causality (``input``, ``output``, ``parameter``) to the member path of its
    variables in ``data_type`` (``"in."``: the variable ``x`` is ``in.x``). ``parameter_sets``
    are the twin's parameter dataclasses with their variable-name prefixes, in the order the
    twin builds (and so checks) them; a parameter in none of them is not range-checked.
    ``extra_files(model_description)`` returns files to write next to the FMU (relative path ->
    text).
    """

    identifier: str
    twin: str  #: the model identifier of the Python twin FMU
    twin_class: str  #: "module:Class" of the twin's SbwSlave (its outputs' starting values)
    folder: Path  #: where the model's sources and headers are
    sources: tuple[str, ...]
    headers: tuple[str, ...]
    data_type: str
    places: Mapping[str, str]
    parameter_sets: tuple[tuple[str, str], ...]
    csrc: tuple[str, ...] = ()  #: files of vehicle_models/csrc (C files and headers)
    max_step_size: float = 1.0  #: s, the twin's SbwSlave.max_step_size
    extra_files: Callable[[bytes], dict[str, str]] | None = None
    #: False: the model's init checks every parameter itself, in the twin's order (the table
    #: still carries each range and its wording, but the layer checks none)
    layer_checks: bool = True
    #: families of variables ``<base>_1`` .. ``<base>_N`` held in one C array member ``<base>[N]``
    #: (the variable ``<base>_i`` is ``<base>[i - 1]``), by base name
    arrays: tuple[str, ...] = ()

    def files(self) -> list[Path]:
        """Every hand-written file shipped in ``sources/``, in the order of ``<SourceFiles>``
        (C files first: the layer's, the model's, then those of vehicle_models/csrc)."""
        c = [LAYER_DIR / n for n in LAYER_SOURCES] + [self.folder / n for n in self.sources] + \
            [CSRC_DIR / n for n in self.csrc if n.endswith(".c")]
        h = [LAYER_DIR / n for n in LAYER_HEADERS] + [self.folder / n for n in self.headers] + \
            [CSRC_DIR / n for n in self.csrc if not n.endswith(".c")] + [FMI2_TYPES]
        return c + h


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


def _load(dotted: str) -> Any:
    module, _, name = dotted.partition(":")
    return getattr(importlib.import_module(module), name)


def _parameter_fields(spec: NativeFmu) -> dict[str, tuple[int, Mapping[str, Any]]]:
    """Variable name -> (group, metadata) of every parameter of the spec's dataclasses, with the
    FMUs' own lower bounds (fmu_src.variables.FMU_LOWER_BOUNDS), as the twin checks them."""
    from fmu_src.variables import fmu_metadata

    out = {}
    for group, (cls, prefix) in enumerate(spec.parameter_sets):
        for field, meta in fmu_metadata(_load(cls)):
            out[prefix + field.name] = (group, meta)
    return out


def _output_starts(spec: NativeFmu) -> dict[str, Any]:
    """The twin's values of its outputs before initialization (what its getters return then)."""
    slave = _load(spec.twin_class)(instance_name="native_fmu")
    if slave._sbw_define_error is not None:
        raise NativeBuildError(f"{spec.twin_class}: {slave._sbw_define_error}")
    return {name: getattr(slave, name) for name, info in slave._sbw_info.items() if info.causality == "output"}


def _member_name(spec: NativeFmu, name: str, families: dict[str, dict[int, str]] | None = None,
                 causality: str = "") -> str:
    """The member of a variable in the model's data, past its place: ``name``, or ``base[i - 1]``
    for ``base_i`` of a family of :attr:`NativeFmu.arrays` (recorded in ``families``)."""
    base, _, index = name.rpartition("_")
    if base in spec.arrays and index.isdigit() and not index.startswith("0"):
        if families is not None:
            families[base][int(index)] = causality
        return f"{base}[{int(index) - 1}]"
    return name


_KINDS = {"Real": "SBW_REAL", "Integer": "SBW_INTEGER", "Boolean": "SBW_BOOLEAN", "String": "SBW_STRING"}
_C_TYPES = {"Real": "double *", "Integer": "int *", "Boolean": "int *"}


def variable_table(spec: NativeFmu, model_description: bytes, guid: str) -> tuple[str, str]:
    """The generated ``sbw_variables.h`` and ``sbw_variables.c`` for a twin's modelDescription."""
    from sbw_common.params import allowed_range

    fields = _parameter_fields(spec)
    output_starts = _output_starts(spec)
    root = ElementTree.fromstring(model_description)
    rows, real_outputs, checks = [], [], []
    families: dict[str, dict[int, str]] = {base: {} for base in spec.arrays}  # base -> index -> causality
    for index, sv in enumerate(root.iter("ScalarVariable")):
        name, vr, causality = sv.get("name"), int(sv.get("valueReference")), sv.get("causality")
        if vr != index:
            raise NativeBuildError(f"value references must be 0..n-1 in order: {name} has {vr}, not {index}")
        typed = next(iter(sv))
        kind = _KINDS.get(typed.tag)
        if kind is None:
            raise NativeBuildError(f"variable {name}: type {typed.tag} is not supported by the native FMU")
        if causality not in spec.places:
            raise NativeBuildError(f"variable {name}: causality {causality} is not supported")
        member = spec.places[causality] + _member_name(spec, name, families, causality)
        start: Any = output_starts[name] if causality == "output" else typed.get("start")
        start_string, start_value = "", 0.0
        if typed.tag == "String":
            start_string = str(start)
        elif typed.tag == "Boolean":
            start_value = 1.0 if start in (True, "true", "1") else 0.0
        else:
            start_value = float(start)
        low = high = 0.0
        has_low = has_high = low_open = high_open = 0
        allowed, choices, group = "", "NULL", -1
        n_choices = 0
        if causality == "parameter" and name in fields:
            group, meta = fields[name]
            if not spec.layer_checks:
                group = -1
            allowed = allowed_range(meta)
            if meta.get("choices") is not None and typed.tag in ("String", "Integer"):
                values = [str(c) for c in meta["choices"]]
                choices, n_choices = f"CHOICES_{vr}", len(values)
                checks.append(f"static const char *const CHOICES_{vr}[] = {{"
                              + ", ".join(map(_c_string, values)) + "};")
            elif meta.get("choices") is not None and typed.tag != "Boolean":
                raise NativeBuildError(f"parameter {name}: choices of a {typed.tag} are not supported")
            elif typed.tag in ("Real", "Integer"):
                if meta["low"] is not None:
                    has_low, low, low_open = 1, float(meta["low"]), int(bool(meta["low_open"]))
                if meta["high"] is not None:
                    has_high, high, high_open = 1, float(meta["high"]), int(bool(meta["high_open"]))
        if causality == "output" and typed.tag == "Real":
            real_outputs.append(vr)
        role = {"input": "SBW_INPUT", "output": "SBW_OUTPUT", "parameter": "SBW_PARAMETER"}[causality]
        rows.append((member, typed.tag,
                     f"    {{{_c_string(name)}, {kind}, {role}, offsetof({spec.data_type}, {member}), "
                     f"sizeof(MEMBER({member})), {_c_double(start_value)}, {_c_string(start_string)}, "
                     f"{has_low}, {low_open}, {has_high}, {high_open}, {_c_double(low)}, {_c_double(high)}, "
                     f"{choices}, {n_choices}, {_c_string(allowed)}, {group}}},"))
    if not real_outputs:
        real_outputs.append(-1)  # (C99 has no empty arrays; SBW_N_REAL_OUTPUTS is 0 then)
        n_real = 0
    else:
        n_real = len(real_outputs)
    # every member has its variable's type: a mismatch is an incompatible assignment (unevaluated)
    type_checks = [f"sizeof(*({_C_TYPES[tag]}*)0 = &MEMBER({member}))" if tag != "String"
                   else f"sizeof(*(char **)0 = MEMBER({member}))" for member, tag, _ in rows]
    # and every family's C array has as many elements as the family has variables
    array_checks = []
    for base, members in families.items():
        count = len(members)
        if count == 0 or sorted(members) != list(range(1, count + 1)) or len(set(members.values())) != 1:
            raise NativeBuildError(f"the variables {base}_i must be {base}_1 .. {base}_N of one causality: "
                                   f"found {sorted(members)}")
        array = spec.places[next(iter(members.values()))] + base
        array_checks.append(f"sizeof(MEMBER({array})) == {count} * sizeof(MEMBER({array})[0])")
    banner = (f"/* Generated by fmu_src/native_fmu.py from {spec.twin}.fmu's modelDescription and its parameter\n"
              " * dataclasses: do not edit. */\n")
    header = (banner + "#ifndef SBW_VARIABLES_H\n#define SBW_VARIABLES_H\n\n#include \"sbw_fmu.h\"\n\n"
              f"#define SBW_MODEL_IDENTIFIER {_c_string(spec.identifier)}\n"
              f"#define SBW_GUID {_c_string(guid)}\n"
              f"#define SBW_N_VARIABLES {len(rows)}\n"
              f"#define SBW_N_GROUPS {len(spec.parameter_sets) if spec.layer_checks else 0}\n"
              f"#define SBW_MAX_STEP_SIZE {_c_double(spec.max_step_size)} /* s */\n"
              f"#define SBW_N_REAL_OUTPUTS {n_real}\n\n"
              "/* every variable, indexed by its value reference */\n"
              "extern const sbw_variable SBW_VARIABLES[SBW_N_VARIABLES];\n"
              "/* the value references of the Real outputs (checked finite after every step) */\n"
              f"extern const unsigned SBW_REAL_OUTPUTS[{max(n_real, 1)}];\n\n#endif\n")
    model_headers = "".join(f'#include "{h}"\n' for h in spec.headers)
    source = (banner + "#include <math.h>\n#include <stddef.h>\n\n" + model_headers
              + "#include \"sbw_variables.h\"\n\n"
              f"#define MEMBER(m) ((({spec.data_type} *)0)->m)\n\n"
              "/* each member of the data has its variable's FMI type (else the compiler complains here) */\n"
              "typedef char sbw_variable_types[" + "\n    + ".join(type_checks) + "];\n\n"
              + ("/* each family of variables <base>_1..<base>_N fills its array member <base>[N] */\n"
                 "typedef char sbw_array_lengths[" + "\n    && ".join(array_checks) + " ? 1 : -1];\n\n"
                 if array_checks else "")
              + "".join(c + "\n" for c in checks) + ("\n" if checks else "")
              + "/* name, type, causality, offset, size, start, start string, has_low, low_open, has_high, "
              "high_open, low, high,\n * choices, n_choices, allowed, group */\n"
              "const sbw_variable SBW_VARIABLES[SBW_N_VARIABLES] = {\n" + "\n".join(r for _, _, r in rows) + "\n};\n\n"
              f"const unsigned SBW_REAL_OUTPUTS[{max(n_real, 1)}] = {{"
              + ", ".join(str(v) if v >= 0 else "0" for v in real_outputs) + "};\n")
    return header, source


# --- the modelDescription --------------------------------------------------------------------


def _interface(model_description: bytes) -> bytes:
    """The Python FMU's modelDescription without what differs between builds (GUID, date) and
    without its VendorAnnotations (added after the GUID was made, see fmu_src.build.declare_max_step)."""
    root = ElementTree.fromstring(model_description)
    for key in ("guid", "generationDateAndTime"):
        root.attrib.pop(key, None)
    for vendor in root.findall("VendorAnnotations"):  # the declared step: spec.max_step_size is hashed
        root.remove(vendor)
    return ElementTree.tostring(root)


def native_guid(spec: NativeFmu, model_description: bytes) -> str:
    """A hash of the interface, the hand-written C sources and headers, and the flags."""
    digest = hashlib.sha256(spec.identifier.encode())
    digest.update(_interface(model_description))
    for path in spec.files():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    digest.update(f"{spec.data_type} {sorted(spec.places.items())} {spec.parameter_sets} "
                  f"{spec.max_step_size!r} {spec.layer_checks} {spec.arrays}".encode())
    return str(uuid.UUID(bytes=digest.digest()[:16], version=4))


def native_model_description(spec: NativeFmu, model_description: bytes, guid: str) -> bytes:
    """The Python FMU's modelDescription made the native FMU's."""
    root = ElementTree.fromstring(model_description)
    root.set("modelName", spec.identifier)
    root.set("guid", guid)
    root.set("generationTool", "SBW test bench, fmu_src/native_fmu.py (C99)")
    root.set("description", root.get("description", "") + " (native C build: no Python at run time)")
    cs = root.find("CoSimulation")
    if cs is None:
        raise NativeBuildError(f"{spec.twin}'s modelDescription has no CoSimulation element")
    for key, value in (("modelIdentifier", spec.identifier), ("needsExecutionTool", "false"),
                       ("canHandleVariableCommunicationStepSize", "true"), ("canInterpolateInputs", "false"),
                       ("canBeInstantiatedOnlyOncePerProcess", "false"), ("canNotUseMemoryManagementFunctions", "true"),
                       ("canGetAndSetFMUstate", "true"), ("canSerializeFMUstate", "true"),
                       ("providesDirectionalDerivative", "false")):
        cs.set(key, value)
    from fmu_src.build import MAX_STEP_ELEMENT, MAX_STEP_TOOL

    for declared in root.iterfind(f"VendorAnnotations/Tool[@name='{MAX_STEP_TOOL}']/{MAX_STEP_ELEMENT}"):
        declared.set("value", repr(spec.max_step_size))  # the twin's, compiled in as SBW_MAX_STEP_SIZE
    for old in cs.findall("SourceFiles"):
        cs.remove(old)
    files = ElementTree.SubElement(cs, "SourceFiles")
    for path in spec.files():
        if path.suffix == ".c":
            ElementTree.SubElement(files, "File", name=path.name)
    ElementTree.SubElement(files, "File", name="sbw_variables.c")
    ElementTree.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ElementTree.tostring(root, encoding="utf-8") + b"\n"


# --- compiling -------------------------------------------------------------------------------


def _run(command: list[str], what: str) -> None:
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0 or done.stderr.strip():
        raise NativeBuildError(f"{what} failed or warned:\n{' '.join(command)}\n{done.stderr}")


def compile_binary(sources: Path, out: Path, platform: str = "linux64", identifier: str = "the native FMU") -> Path:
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
                               f"{identifier} (Debian: apt-get install "
                               f"{'gcc' if platform == 'linux64' else 'gcc-mingw-w64-x86-64'})")
    files = sorted(str(p) for p in sources.glob("*.c"))
    _run([compiler, *CFLAGS, *extra, "-I", str(sources), "-o", str(out), *files, *libs],
         f"compiling the {platform} binary of {identifier}")
    return out


def write_sources(spec: NativeFmu, folder: Path, model_description: bytes, guid: str) -> None:
    """The FMU's ``sources/``: every hand-written file and the generated table, side by side."""
    folder.mkdir(parents=True, exist_ok=True)
    names: set[str] = set()
    for path in spec.files():
        if path.name in names:
            raise NativeBuildError(f"{spec.identifier}: two source files named {path.name}")
        names.add(path.name)
        if not path.is_file():
            raise NativeBuildError(f"{spec.identifier}: {path.relative_to(REPO_ROOT)} does not exist")
        shutil.copy2(path, folder / path.name)
    header, source = variable_table(spec, model_description, guid)
    (folder / "sbw_variables.h").write_text(header, encoding="utf-8")
    (folder / "sbw_variables.c").write_text(source, encoding="utf-8")


# --- the estimator's cross-check files ---------------------------------------------------------

ESTIMATOR_INPUTS = ("steer_angle", "vehicle_speed", "yaw_rate", "lateral_accel", "motor_current", "rack_position")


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


def estimator_cross_check_files(model_description: bytes) -> dict[str, str]:
    """``_in.csv``, ``_ref.csv`` and ``_ref.opt`` of the FMI cross-check for the default
    experiment, in ``cross-check/SbwTorqueEstimatorNative/``: :func:`cross_check_inputs` and the
    Python package's outputs on them (the outputs at ``t`` are those of the step that ends at
    ``t``)."""
    from sbw_estimator.estimator import FusionEstimator

    root = ElementTree.fromstring(model_description)
    identifier = root.find("CoSimulation").get("modelIdentifier")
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
    win.writerow(["time", *ESTIMATOR_INPUTS])
    wref.writerow(["time", *(n for n, _ in outputs)])
    for k, t in enumerate(times):
        win.writerow([repr(t), *map(repr, values[k])])
        out = est.out if k == 0 else est.step(step, *values[k - 1])  # k = 0: after initialization
        wref.writerow([repr(t), *(repr(float(getattr(out, name))) if kind == "Real" else str(int(getattr(out, name)))
                                  for name, kind in outputs)])
    opt = f"StartTime, {start!r}\nStopTime, {stop!r}\nStepSize, {step!r}\nRelTol, 1e-06\n"
    folder = f"cross-check/{identifier}"
    return {f"{folder}/{identifier}_in.csv": inputs.getvalue(), f"{folder}/{identifier}_ref.csv": refs.getvalue(),
            f"{folder}/{identifier}_ref.opt": opt}


# --- the native FMUs -----------------------------------------------------------------------------

#: the estimator: sbw_core.c, a port of sbw_estimator
ESTIMATOR = NativeFmu(
    identifier="SbwTorqueEstimatorNative",
    twin="SbwTorqueEstimator",
    twin_class="fmu_src.sbw_torque_estimator:SbwTorqueEstimator",
    folder=NATIVE_DIR,
    sources=("sbw_core.c", "sbw_estimator_fmu.c"),
    headers=("sbw_core.h", "sbw_estimator_fmu.h"),
    data_type="sbw_estimator_model",
    places={"input": "in.", "output": "est.out.", "parameter": "p."},
    # the tables' points first: the twin checks them, and the tables held in arrays, before
    # EstimatorParameters (fmu_src/sbw_torque_estimator.py)
    parameter_sets=(("fmu_src.tables:TablePoints", ""), ("sbw_estimator.params:EstimatorParameters", "")),
    max_step_size=1.0,
    extra_files=estimator_cross_check_files,
    arrays=("keq_table_lateral_accel", "keq_table_keq", "grip_table_utilization", "grip_table_trail_ratio"),
)
MODEL_IDENTIFIER = ESTIMATOR.identifier
INPUTS = ESTIMATOR_INPUTS

PLANTS_DIR = NATIVE_DIR / "plants"

#: the rack actuator: vehicle_models/csrc/sbw_rack.c
RACK = NativeFmu(
    identifier="SbwRackActuatorNative",
    twin="SbwRackActuator",
    twin_class="fmu_src.sbw_rack_actuator:SbwRackActuator",
    folder=PLANTS_DIR,
    sources=("sbw_python_errors.c", "sbw_rack_fmu.c"),
    headers=("sbw_python_errors.h", "sbw_rack_fmu.h"),
    data_type="sbw_rack_model",
    places={"input": "in.", "output": "out.", "parameter": "p."},
    parameter_sets=(("vehicle_models.rack:RackParameters", ""), ("vehicle_models.rack:CurrentSensorParameters", ""),
                    ("vehicle_models.steering:SteeringLinkage", "")),
    csrc=("sbw_rack.c", "sbw_rng.c", "sbw_rack.h", "sbw_rng.h", "sbw_ziggurat.h"),
)

#: the driver: vehicle_models/csrc/sbw_driver.c
DRIVER = NativeFmu(
    identifier="DriverNative",
    twin="Driver",
    twin_class="fmu_src.driver:Driver",
    folder=PLANTS_DIR,
    sources=("sbw_python_errors.c", "sbw_driver_fmu.c"),
    headers=("sbw_python_errors.h", "sbw_driver_fmu.h"),
    data_type="sbw_driver_model",
    places={"input": "in.", "output": "out.", "parameter": "p."},
    parameter_sets=(("vehicle_models.driver:DriverParameters", ""),),
    csrc=("sbw_driver.c", "sbw_driver.h"),
)

#: the vehicle: vehicle_models/csrc/sbw_vehicle_plant.c (its kernel, road and sensors' generator)
VEHICLE = NativeFmu(
    identifier="VehiclePlantNative",
    twin="VehiclePlant",
    twin_class="fmu_src.vehicle_plant:VehiclePlant",
    folder=PLANTS_DIR,
    sources=("sbw_python_errors.c", "sbw_vehicle_fmu.c"),
    headers=("sbw_python_errors.h", "sbw_vehicle_fmu.h"),
    data_type="sbw_vehicle_model",
    places={"input": "in.", "output": "out.", "parameter": "p."},
    parameter_sets=(("vehicle_models.tire:MagicFormulaTire", "tire_"), ("vehicle_models.vehicle:VehicleParameters", ""),
                    ("vehicle_models.steering:SteeringLinkage", ""), ("vehicle_models.steering:KingpinGeometry", ""),
                    ("vehicle_models.road:RoadParameters", ""), ("vehicle_models.sensors:VehicleSensorParameters", ""),
                    ("vehicle_models.plant:PlantSettings", "")),
    csrc=("sbw_vehicle_plant.c", "sbw_vehicle_kernel.c", "sbw_road.c", "sbw_rng.c", "sbw_vehicle_plant.h",
          "sbw_vehicle_kernel.h", "sbw_plant_constants.h", "sbw_road.h", "sbw_rng.h", "sbw_ziggurat.h"),
    layer_checks=False,
)

#: every native FMU, by model identifier
NATIVE_FMUS: dict[str, NativeFmu] = {spec.identifier: spec for spec in (ESTIMATOR, RACK, DRIVER, VEHICLE)}


def build_native_fmu(dest_dir: Path = Path("build/fmus"), python_fmu: Path | None = None,
                     platforms: Sequence[str] = ("linux64", "win64"), spec: NativeFmu = ESTIMATOR) -> Path:
    """Build ``<spec.identifier>.fmu`` into ``dest_dir`` from the C sources and the interface of
    ``python_fmu`` (default: the twin's FMU in ``dest_dir``).

    A platform whose compiler is missing is left out with a message (linux64 is required).
    Returns the FMU's path.
    """
    dest_dir = Path(dest_dir)
    python_fmu = Path(python_fmu) if python_fmu is not None else dest_dir / f"{spec.twin}.fmu"
    if not python_fmu.is_file():
        raise NativeBuildError(f"{python_fmu} does not exist: build the Python FMU first (make fmus)")
    with zipfile.ZipFile(python_fmu) as zf:
        python_md = zf.read("modelDescription.xml")
    guid = native_guid(spec, python_md)
    md = native_model_description(spec, python_md, guid)
    fmu = dest_dir / f"{spec.identifier}.fmu"
    with tempfile.TemporaryDirectory(prefix="sbw_native_") as tmp:
        stage = Path(tmp)
        write_sources(spec, stage / "sources", python_md, guid)
        for platform in platforms:
            suffix = ".so" if platform == "linux64" else ".dll"
            out = stage / "binaries" / platform / f"{spec.identifier}{suffix}"
            out.parent.mkdir(parents=True)
            try:
                compile_binary(stage / "sources", out, platform, f"{spec.identifier}.fmu")
            except NativeBuildError as exc:
                if platform == "linux64" or shutil.which(MINGW_GCC) is not None:
                    raise
                out.parent.rmdir()
                print(f"{spec.identifier}.fmu: no win64 binary: {exc}", file=sys.stderr)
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
    if spec.extra_files is not None:
        for name, text in spec.extra_files(md).items():
            path = dest_dir / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
    return fmu


def build_native_fmus(dest_dir: Path = Path("build/fmus"), platforms: Sequence[str] = ("linux64", "win64"),
                      only: Sequence[str] | None = None) -> list[Path]:
    """Build every native FMU of :data:`NATIVE_FMUS` (or those named in ``only``) whose twin's
    FMU is in ``dest_dir``; a missing twin is skipped with a message. Returns the FMU paths."""
    built = []
    for identifier, spec in NATIVE_FMUS.items():
        if only is not None and identifier not in only:
            continue
        if not (Path(dest_dir) / f"{spec.twin}.fmu").is_file():
            print(f"skipping {identifier}.fmu: its twin {spec.twin}.fmu is not in {dest_dir}")
            continue
        built.append(build_native_fmu(dest_dir, platforms=platforms, spec=spec))
    return built
