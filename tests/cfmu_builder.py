"""Build the plain C FMI 2.0 co-simulation test FMUs of tests/cfmu/blocks.c.

:func:`build_block_fmu` writes ``modelDescription.xml`` from the variable table in
:data:`BLOCKS`, compiles ``blocks.c`` for that block with ``gcc`` (the block and its value
references, causalities and start values go to the compiler as preprocessor definitions, so
this table is the only place they are written down) and zips both into ``<kind>.fmu``::

    ramp         y = slope t + offset, evaluated at the end of each step (a source)
    passthrough  y(t + h) = u as set before doStep(t, h)
    gain         y(t + h) = k u
    first_order  y' = (k u - y) / tau, u held over the step (exact discretisation)

Every block also has the parameter ``fail_at`` (s, default +inf): a doStep that would pass it
logs ``"<instance>: deliberate failure at t = ..."`` and returns fmi2Error. What the blocks
do, and what a pass-through means in co-simulation, is explained at the top of ``blocks.c``.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

CFMU_DIR = Path(__file__).resolve().parent / "cfmu"
SOURCE = CFMU_DIR / "blocks.c"
FMI2_HEADER_DIR = Path(__file__).resolve().parents[1] / "fmu_src" / "shim"  # fmi2_types.h

#: unit name -> exponent of the SI base unit s (the only base unit the blocks need)
UNITS = {"1": 0, "s": 1, "1/s": -1}


@dataclass(frozen=True)
class Variable:
    """One Real variable of a block: ``causality`` is independent, output, input or parameter."""

    name: str
    causality: str
    unit: str
    description: str
    start: float | None = None


@dataclass(frozen=True)
class Block:
    """A block kind: its variables and the dependencies of its output ``y``.

    ``step_dependencies`` are the knowns ``y`` depends on at a communication point (FMI 2.0
    ModelStructure/Outputs; an input set at ``t`` only acts through the next doStep, so no input
    is one of them); ``initial_dependencies`` those in Initialization Mode (InitialUnknowns).
    """

    c_kind: str
    description: str
    variables: tuple[Variable, ...]
    step_dependencies: tuple[str, ...]
    initial_dependencies: tuple[str, ...]


_TIME = Variable("time", "independent", "s", "simulation time")
_Y = Variable("y", "output", "1", "output at the end of the last step")
_U = Variable("u", "input", "1", "input, held over each communication step", 0.0)
_FAIL_AT = Variable("fail_at", "parameter", "s", "a step that would pass this time fails with fmi2Error",
                    float("inf"))
_K = Variable("k", "parameter", "1", "gain", 1.0)

BLOCKS: dict[str, Block] = {
    "ramp": Block(
        "BLOCK_RAMP", "ramp source y = slope t + offset",
        (_TIME, _Y, _FAIL_AT, Variable("slope", "parameter", "1/s", "slope", 1.0),
         Variable("offset", "parameter", "1", "value at t = 0", 0.0)),
        step_dependencies=("time",), initial_dependencies=("time", "slope", "offset")),
    "passthrough": Block(
        "BLOCK_PASSTHROUGH", "sample-and-hold pass-through: y(t + h) = u set before doStep(t, h)",
        (_TIME, _Y, _U, _FAIL_AT), step_dependencies=(), initial_dependencies=("u",)),
    "gain": Block(
        "BLOCK_GAIN", "gain: y(t + h) = k u set before doStep(t, h)",
        (_TIME, _Y, _U, _FAIL_AT, _K), step_dependencies=(), initial_dependencies=("u", "k")),
    "first_order": Block(
        "BLOCK_FIRST_ORDER", "first-order lag y' = (k u - y) / tau, u held over each step (exact)",
        (_TIME, _Y, _U, _FAIL_AT, _K, Variable("tau", "parameter", "s", "time constant", 1.0),
         Variable("y_start", "parameter", "1", "initial output", 0.0)),
        step_dependencies=(), initial_dependencies=("y_start",)),
}


class CFmuBuildError(RuntimeError):
    """gcc is missing or failed on blocks.c."""


def _c_double(value: float) -> str:
    return "INFINITY" if value == float("inf") else repr(float(value))


def _xml_double(value: float) -> str:
    return "INF" if value == float("inf") else repr(float(value))


def guid(kind: str) -> str:
    """The kind's GUID: a hash of the C source and the variable table, so it changes with either."""
    digest = hashlib.sha256(SOURCE.read_bytes() + repr(BLOCKS[kind]).encode()).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"sbw-fusion/tests/cfmu/{kind}/{digest}")) + "}"


def model_description(kind: str) -> bytes:
    """``modelDescription.xml`` of block ``kind`` (FMI 2.0, co-simulation only)."""
    block = BLOCKS[kind]
    index = {v.name: i + 1 for i, v in enumerate(block.variables)}  # ScalarVariable index, 1-based
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": kind, "guid": guid(kind), "description": block.description,
        "generationTool": "sbw-fusion tests/cfmu_builder.py", "variableNamingConvention": "flat",
        "numberOfEventIndicators": "0"})
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": kind, "canHandleVariableCommunicationStepSize": "true",
        "canGetAndSetFMUstate": "false", "canSerializeFMUstate": "false",
        "canNotUseMemoryManagementFunctions": "false"})
    units = ET.SubElement(root, "UnitDefinitions")
    for name in sorted({v.unit for v in block.variables}):
        unit = ET.SubElement(units, "Unit", {"name": name})
        ET.SubElement(unit, "BaseUnit", {"s": str(UNITS[name])} if UNITS[name] else {})
    categories = ET.SubElement(root, "LogCategories")
    ET.SubElement(categories, "Category", {"name": "logStatusError", "description": "errors (always logged)"})
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stopTime": "1.0", "stepSize": "0.01"})
    variables = ET.SubElement(root, "ModelVariables")
    for vr, v in enumerate(block.variables):
        attrs = {"name": v.name, "valueReference": str(vr), "description": v.description,
                 "causality": v.causality}
        if v.causality == "independent":
            attrs["variability"] = "continuous"
        elif v.causality == "output":
            attrs.update(variability="continuous", initial="calculated")
        elif v.causality == "input":
            attrs["variability"] = "continuous"
        else:
            attrs.update(variability="fixed", initial="exact")
        sv = ET.SubElement(variables, "ScalarVariable", attrs)
        real = {"unit": v.unit}
        if v.start is not None:
            real["start"] = _xml_double(v.start)
        ET.SubElement(sv, "Real", real)
    structure = ET.SubElement(root, "ModelStructure")

    def unknown(parent: ET.Element, tag: str, dependencies: tuple[str, ...]) -> None:
        deps = " ".join(str(i) for i in sorted(index[d] for d in dependencies))
        ET.SubElement(parent, tag, {"index": str(index["y"]), "dependencies": deps})

    unknown(ET.SubElement(structure, "Outputs"), "Unknown", block.step_dependencies)
    unknown(ET.SubElement(structure, "InitialUnknowns"), "Unknown", block.initial_dependencies)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def compile_command(kind: str, out: Path) -> list[str]:
    """The gcc command that compiles blocks.c into the shared library ``out`` for ``kind``."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise CFmuBuildError(f"gcc was not found on PATH: it compiles {SOURCE.name} (apt-get install gcc)")
    block = BLOCKS[kind]
    kinds = ", ".join("V_" + v.causality.upper() for v in block.variables)
    starts = ", ".join(_c_double(v.start or 0.0) for v in block.variables)
    defines = [f"-DBLOCK_KIND={block.c_kind}", f'-DMODEL_GUID="{guid(kind)}"',
               f"-DN_REALS={len(block.variables)}", f"-DREAL_KINDS={{{kinds}}}",
               f"-DREAL_STARTS={{{starts}}}"]
    defines += [f"-DVR_{v.name}={vr}" for vr, v in enumerate(block.variables)]
    return [gcc, "-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
            "-I", str(FMI2_HEADER_DIR), *defines, "-o", str(out), str(SOURCE), "-lm"]


def build_block_fmu(kind: str, dest_dir: Path) -> Path:
    """Build ``dest_dir/<kind>.fmu`` for a block of :data:`BLOCKS`.

    Parameters
    ----------
    kind
        ``"ramp"``, ``"passthrough"``, ``"gain"`` or ``"first_order"``.
    dest_dir
        Existing folder for the FMU; an FMU of the same name there is replaced.

    Returns
    -------
    Path
        The FMU: ``modelDescription.xml`` and ``binaries/linux64/<kind>.so``.

    Raises
    ------
    KeyError
        For an unknown ``kind``.
    CFmuBuildError
        If ``gcc`` is missing or fails.
    """
    if kind not in BLOCKS:
        raise KeyError(f"block kind {kind!r}: allowed {', '.join(BLOCKS)}")
    dest_dir = Path(dest_dir)
    fmu = dest_dir / f"{kind}.fmu"
    with tempfile.TemporaryDirectory(prefix=f"sbw_cfmu_{kind}_") as tmp:
        library = Path(tmp) / f"{kind}.so"
        command = compile_command(kind, library)
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise CFmuBuildError(f"compiling {SOURCE.name} for {kind} failed:\n{' '.join(command)}\n{done.stderr}")
        part = Path(tmp) / fmu.name
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", model_description(kind))
            zf.write(library, f"binaries/linux64/{kind}.so")
        shutil.move(part, fmu)
    return fmu
