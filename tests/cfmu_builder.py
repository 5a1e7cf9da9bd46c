"""Build the plain C FMI 2.0 co-simulation test FMUs of tests/cfmu/blocks.c.

:func:`build_block_fmu` writes ``modelDescription.xml`` from the variable table in
:data:`BLOCKS`, compiles ``blocks.c`` for that block with ``gcc`` (the block and its value
references, causalities and start values go to the compiler as preprocessor definitions, so
this table is the only place they are written down) and zips both into ``<kind>.fmu``::

    ramp           y = slope t + offset, evaluated at the end of each step (a source)
    passthrough    y(t + h) = u as set before doStep(t, h)
    gain           y(t + h) = k u
    first_order    y' = (k u - y) / tau, u held over the step (exact discretisation)
    feedthrough    direct feedthrough of every type at every instant: y = k u (Real),
                   int_y = int_u, bool_y = bool_u, str_y = str_u (String)
    counter        count(t + h) = count(t) + increment (Integer input), odd (Boolean)
    bouncing_ball  height h and velocity v of a bouncing ball, impacts located exactly inside
                   the step (state events), bounces counted (Integer)
    terminate      Stair-like: counter (Integer) + 1 at every multiple of period; at
                   counter_max, fmi2DoStep returns fmi2Discard and the FMU asks to end the
                   simulation (fmi2Terminated, or not if ask_to_terminate is false)

Every block also has the parameter ``fail_at`` (s, default +inf): a doStep that would pass it
logs ``"<instance>: deliberate failure at t = ..."`` and returns fmi2Error. The ramp and
passthrough blocks also have ``fail_get_at`` and ``fail_set_at`` (s, default +inf: their getters or
setters fail from that time on) and ``fail_status`` (2, 3 or 4: the status every deliberate
failure of theirs returns, default 3 fmi2Error), to test how a master handles a failing
fmi2Get* or fmi2Set* and each failing status. What the blocks
do, and what a pass-through means in co-simulation, is explained at the top of ``blocks.c``.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

CFMU_DIR = Path(__file__).resolve().parent / "cfmu"
#: pytest marks of a test module that builds the blocks (``pytestmark = BUILDABLE``)
BUILDABLE = [
    pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is needed to compile tests/cfmu/blocks.c"),
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the C blocks are built for linux64 only"),
]
SOURCE = CFMU_DIR / "blocks.c"
FMI2_HEADER_DIR = Path(__file__).resolve().parents[1] / "fmu_src" / "runtime" / "shim"  # fmi2_types.h

#: unit name -> its exponents of the SI base units (of those the blocks need: m, s)
UNITS = {"1": {}, "s": {"s": 1}, "1/s": {"s": -1}, "m": {"m": 1}, "m/s": {"m": 1, "s": -1},
         "m/s2": {"m": 1, "s": -2}, "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "A": {"A": 1},
         "N.m": {"kg": 1, "m": 2, "s": -2}}
#: FMI 2.0 variable type -> the prefix of its C definitions (N_REALS, REAL_KINDS, REAL_STARTS, ...)
C_TABLES = {"Real": "REAL", "Integer": "INTEGER", "Boolean": "BOOLEAN", "String": "STRING"}


@dataclass(frozen=True)
class Variable:
    """One variable of a block: ``causality`` is independent, output, input or parameter;
    ``type`` Real, Integer, Boolean or String (only a Real has a unit)."""

    name: str
    causality: str
    unit: str | None
    description: str
    start: float | int | bool | str | None = None
    type: str = "Real"


@dataclass(frozen=True)
class Block:
    """A block kind: its variables, the dependencies of each output and its DefaultExperiment.

    ``dependencies`` holds ``(output, step dependencies, initial dependencies)`` for every
    output: the knowns the output depends on at a communication point (FMI 2.0
    ModelStructure/Outputs; for most blocks an input set at ``t`` only acts through the next
    doStep, so no input is one of them; the feedthrough block's outputs depend on its inputs)
    and those in Initialization Mode (InitialUnknowns). ``experiment`` is (startTime,
    stopTime, stepSize).
    """

    c_kind: str
    description: str
    variables: tuple[Variable, ...]
    dependencies: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...]
    experiment: tuple[float, float, float] = (0.0, 1.0, 0.01)


_TIME = Variable("time", "independent", "s", "simulation time")
_Y = Variable("y", "output", "1", "output at the end of the last step")
_U = Variable("u", "input", "1", "input, held over each communication step", 0.0)
_FAIL_AT = Variable("fail_at", "parameter", "s", "a step that would pass this time fails with fmi2Error",
                    float("inf"))
_K = Variable("k", "parameter", "1", "gain", 1.0)
#: deliberate failures of the getters and setters, and the status of every deliberate failure
#: (the ramp and passthrough blocks: see blocks.c)
_FAILURES = (
    Variable("fail_get_at", "parameter", "s", "from this time on, every fmi2Get* fails with fail_status",
             float("inf")),
    Variable("fail_set_at", "parameter", "s", "from this time on, every fmi2Set* fails with fail_status",
             float("inf")),
    Variable("fail_status", "parameter", None, "the status of a deliberate failure: 2 fmi2Discard, 3 fmi2Error, "
             "4 fmi2Fatal", 3, "Integer"),
)

BLOCKS: dict[str, Block] = {
    "ramp": Block(
        "BLOCK_RAMP", "ramp source y = slope t + offset",
        (_TIME, _Y, _FAIL_AT, Variable("slope", "parameter", "1/s", "slope", 1.0),
         Variable("offset", "parameter", "1", "value at t = 0", 0.0), *_FAILURES),
        (("y", ("time",), ("time", "slope", "offset")),)),
    "passthrough": Block(
        "BLOCK_PASSTHROUGH", "sample-and-hold pass-through: y(t + h) = u set before doStep(t, h)",
        (_TIME, _Y, _U, _FAIL_AT, *_FAILURES), (("y", (), ("u",)),)),
    "gain": Block(
        "BLOCK_GAIN", "gain: y(t + h) = k u set before doStep(t, h)",
        (_TIME, _Y, _U, _FAIL_AT, _K), (("y", (), ("u", "k")),)),
    "first_order": Block(
        "BLOCK_FIRST_ORDER", "first-order lag y' = (k u - y) / tau, u held over each step (exact)",
        (_TIME, _Y, _U, _FAIL_AT, _K, Variable("tau", "parameter", "s", "time constant", 1.0),
         Variable("y_start", "parameter", "1", "initial output", 0.0)),
        (("y", (), ("y_start",)),)),
    "feedthrough": Block(
        "BLOCK_FEEDTHROUGH", "direct feedthrough at every instant: y = k u, int_y = int_u, bool_y = bool_u, "
        "str_y = str_u",
        (_TIME, Variable("y", "output", "1", "k u, at once"), Variable("u", "input", "1", "Real input", 0.0),
         _FAIL_AT, _K,
         Variable("int_u", "input", None, "Integer input", 0, "Integer"),
         Variable("int_y", "output", None, "int_u, at once", None, "Integer"),
         Variable("bool_u", "input", None, "Boolean input", False, "Boolean"),
         Variable("bool_y", "output", None, "bool_u, at once", None, "Boolean"),
         Variable("str_u", "input", None, "String input", "Set me!", "String"),
         Variable("str_y", "output", None, "str_u, at once", None, "String")),
        (("y", ("u",), ("u", "k")), ("int_y", ("int_u",), ("int_u",)), ("bool_y", ("bool_u",), ("bool_u",)),
         ("str_y", ("str_u",), ("str_u",)))),
    "counter": Block(
        "BLOCK_COUNTER", "Integer counter: count(t + h) = count(t) + increment set before doStep(t, h)",
        (_TIME, _FAIL_AT,
         Variable("increment", "input", None, "added to count by each step", 1, "Integer"),
         Variable("count_start", "parameter", None, "count at the start", 0, "Integer"),
         Variable("count", "output", None, "the sum of the increments so far", None, "Integer"),
         Variable("odd", "output", None, "count is odd", None, "Boolean")),
        (("count", (), ("count_start",)), ("odd", (), ("count_start",)))),
    "bouncing_ball": Block(
        "BLOCK_BOUNCING_BALL", "bouncing ball: exact motion under gravity, impacts located inside the step",
        (_TIME, Variable("h", "output", "m", "height above the ground"),
         Variable("v", "output", "m/s", "velocity, upwards"), _FAIL_AT,
         Variable("g", "parameter", "m/s2", "gravitational acceleration (downwards)", 9.81),
         Variable("e", "parameter", "1", "coefficient of restitution: v after = -e v before an impact", 0.7),
         Variable("h_start", "parameter", "m", "initial height", 1.0),
         Variable("v_start", "parameter", "m/s", "initial velocity", 0.0),
         Variable("v_min", "parameter", "m/s", "a ball leaving the ground slower than this rests on it", 0.1),
         Variable("bounces", "output", None, "impacts so far", None, "Integer")),
        (("h", (), ("h_start",)), ("v", (), ("v_start",)), ("bounces", (), ())),
        experiment=(0.0, 3.0, 0.01)),
    "terminate": Block(
        "BLOCK_TERMINATE", "Stair-like counter that ends the simulation (fmi2Discard, fmi2Terminated) at "
        "counter_max",
        (_TIME, _FAIL_AT, Variable("period", "parameter", "s", "time between two increments", 1.0),
         Variable("counter_max", "parameter", None, "at this count the FMU stops", 10, "Integer"),
         Variable("ask_to_terminate", "parameter", None, "at counter_max, ask to end the simulation "
                  "(fmi2Terminated); false: only discard the step", True, "Boolean"),
         Variable("counter", "output", None, "1 + the time events so far", None, "Integer")),
        (("counter", (), ()),),
        experiment=(0.0, 10.0, 0.2)),
}


def with_units(kind: str, units: dict[str, str]) -> str:
    """A variant of block ``kind`` whose Real variables named in ``units`` have those units
    instead (keys of :data:`UNITS`), so that it connects to an FMU's typed connectors (a ramp
    giving a speed in m/s, a pass-through from N.m to A); it is added to :data:`BLOCKS` under
    the name returned, ``<kind>_<units>``, which is also its model identifier and file name."""
    block = BLOCKS[kind]
    names = {v.name for v in block.variables if v.type == "Real"}
    unknown = sorted(set(units) - names) + sorted(u for u in units.values() if u not in UNITS)
    if unknown:
        raise ValueError(f"{kind}: {', '.join(unknown)}: allowed variables {sorted(names)}, units {sorted(UNITS)}")
    slug = "_".join(f"{name}_{unit}" for name, unit in sorted(units.items()))
    name = kind + "_" + "".join(ch if ch.isalnum() else "_" for ch in slug)
    BLOCKS[name] = replace(block, variables=tuple(replace(v, unit=units.get(v.name, v.unit)) if v.type == "Real"
                                                  else v for v in block.variables))
    return name


class CFmuBuildError(RuntimeError):
    """gcc is missing or failed on blocks.c."""


def _c_double(value: float) -> str:
    return "INFINITY" if value == float("inf") else repr(float(value))


def _xml_double(value: float) -> str:
    return "INF" if value == float("inf") else repr(float(value))


def _c_start(v: Variable) -> str:
    if v.type == "Real":
        return _c_double(v.start or 0.0)
    if v.type == "Integer":
        return str(int(v.start or 0))
    if v.type == "Boolean":
        return "1" if v.start else "0"
    text = v.start or ""
    if not all(" " <= ch <= "~" and ch not in '"\\' for ch in text):
        raise ValueError(f"start value of {v.name}: only printable ASCII without quotes or backslashes")
    return f'"{text}"'


def _xml_start(v: Variable) -> str:
    if v.type == "Real":
        return _xml_double(v.start)
    if v.type == "Boolean":
        return "true" if v.start else "false"
    return str(v.start)


def value_references(kind: str) -> dict[str, int]:
    """Each variable's value reference: its index among the block's variables of its type."""
    counts: dict[str, int] = {}
    out = {}
    for v in BLOCKS[kind].variables:
        out[v.name] = counts.get(v.type, 0)
        counts[v.type] = out[v.name] + 1
    return out


def guid(kind: str) -> str:
    """The kind's GUID: a hash of the C source and the variable table, so it changes with either."""
    digest = hashlib.sha256(SOURCE.read_bytes() + repr(BLOCKS[kind]).encode()).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"sbw-fusion/tests/cfmu/{kind}/{digest}")) + "}"


def model_description(kind: str) -> bytes:
    """``modelDescription.xml`` of block ``kind`` (FMI 2.0, co-simulation only)."""
    block = BLOCKS[kind]
    index = {v.name: i + 1 for i, v in enumerate(block.variables)}  # ScalarVariable index, 1-based
    vrs = value_references(kind)
    outputs = [v.name for v in block.variables if v.causality == "output"]
    assert [name for name, _, _ in block.dependencies] == outputs, f"{kind}: dependencies of every output, in order"
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": kind, "guid": guid(kind), "description": block.description,
        "generationTool": "sbw-fusion tests/cfmu_builder.py", "variableNamingConvention": "flat",
        "numberOfEventIndicators": "0"})
    ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": kind, "canHandleVariableCommunicationStepSize": "true",
        "canGetAndSetFMUstate": "false", "canSerializeFMUstate": "false",
        "canNotUseMemoryManagementFunctions": "false"})
    units = ET.SubElement(root, "UnitDefinitions")
    for name in sorted({v.unit for v in block.variables if v.type == "Real"}):
        unit = ET.SubElement(units, "Unit", {"name": name})
        ET.SubElement(unit, "BaseUnit", {base: str(exp) for base, exp in UNITS[name].items()})
    categories = ET.SubElement(root, "LogCategories")
    ET.SubElement(categories, "Category", {"name": "logStatusError", "description": "errors (always logged)"})
    ET.SubElement(categories, "Category", {"name": "logStatusDiscard", "description": "discarded steps"})
    ET.SubElement(categories, "Category", {"name": "logEvents", "description": "the request to end the simulation"})
    start, stop, step = block.experiment
    ET.SubElement(root, "DefaultExperiment", {"startTime": repr(start), "stopTime": repr(stop),
                                              "stepSize": repr(step)})
    variables = ET.SubElement(root, "ModelVariables")
    for v in block.variables:
        attrs = {"name": v.name, "valueReference": str(vrs[v.name]), "description": v.description,
                 "causality": v.causality}
        continuous = "continuous" if v.type == "Real" else "discrete"
        if v.causality == "independent":
            attrs["variability"] = "continuous"
        elif v.causality == "output":
            attrs.update(variability=continuous, initial="calculated")
        elif v.causality == "input":
            attrs["variability"] = continuous
        else:
            attrs.update(variability="fixed", initial="exact")
        sv = ET.SubElement(variables, "ScalarVariable", attrs)
        typed = {"unit": v.unit} if v.type == "Real" else {}
        if v.start is not None:
            typed["start"] = _xml_start(v)
        ET.SubElement(sv, v.type, typed)
    structure = ET.SubElement(root, "ModelStructure")

    def unknowns(tag: str, which: int) -> None:
        parent = ET.SubElement(structure, tag)
        for entry in block.dependencies:
            deps = " ".join(str(i) for i in sorted(index[d] for d in entry[which]))
            ET.SubElement(parent, "Unknown", {"index": str(index[entry[0]]), "dependencies": deps})

    unknowns("Outputs", 1)
    unknowns("InitialUnknowns", 2)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def compile_command(kind: str, out: Path) -> list[str]:
    """The gcc command that compiles blocks.c into the shared library ``out`` for ``kind``."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise CFmuBuildError(f"gcc was not found on PATH: it compiles {SOURCE.name} (apt-get install gcc)")
    block = BLOCKS[kind]
    defines = [f"-DBLOCK_KIND={block.c_kind}", f'-DMODEL_GUID="{guid(kind)}"']
    for typ, prefix in C_TABLES.items():
        table = [v for v in block.variables if v.type == typ]
        if table:  # a type without variables is left to blocks.c's defaults
            defines += [f"-DN_{prefix}S={len(table)}",
                        f"-D{prefix}_KINDS={{{', '.join('V_' + v.causality.upper() for v in table)}}}",
                        f"-D{prefix}_STARTS={{{', '.join(_c_start(v) for v in table)}}}"]
    defines += [f"-DVR_{name}={vr}" for name, vr in value_references(kind).items()]
    return [gcc, "-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
            "-I", str(FMI2_HEADER_DIR), *defines, "-o", str(out), str(SOURCE), "-lm"]


def build_block_fmu(kind: str, dest_dir: Path) -> Path:
    """Build ``dest_dir/<kind>.fmu`` for a block of :data:`BLOCKS`.

    Parameters
    ----------
    kind
        A key of :data:`BLOCKS` (``"ramp"``, ``"passthrough"``, ``"gain"``, ``"first_order"``,
        ``"feedthrough"``, ``"counter"``, ``"bouncing_ball"``, ``"terminate"``).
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
