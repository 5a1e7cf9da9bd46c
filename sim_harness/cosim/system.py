"""The system model and its check: components, connections, parameters and records, all checked
against the FMUs' modelDescriptions before anything is instantiated (every problem reported
together in one :class:`SystemDefinitionError`). The SSP reader and the API use this one check."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real

from .errors import InputError
from .fmus import read_fmu_description, variable_unit
from .limits import check_range

ALGORITHMS = ("gauss-seidel", "jacobi")
#: FMI 2.0 types the master exchanges through connections and records
CTYPES = {"Real": fmi2Real, "Integer": fmi2Integer, "Enumeration": fmi2Integer, "Boolean": fmi2Boolean}
FUNC = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean"}
STATUS = ("OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING")


class SystemDefinitionError(InputError):
    """A system (components, connections, parameters, records) is invalid; ``problems`` lists
    every problem found, each naming the element (and the file it came from, if any)."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        super().__init__("invalid system:\n  " + "\n  ".join(self.problems))


@dataclass(frozen=True)
class Component:
    """One FMU instance of a system: its name, FMU file and start values of parameters."""

    name: str
    fmu: Path
    parameters: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """``source.variable -> target.variable``, both by instance and variable name."""

    source: str
    source_variable: str
    target: str
    target_variable: str

    def __str__(self) -> str:
        return f"{self.source}.{self.source_variable} -> {self.target}.{self.target_variable}"


@dataclass
class Plan:
    """What :func:`simulate` checked: model descriptions and resolved variables."""

    mds: dict[str, Any]
    links: list[tuple[str, Any, str, Any]]  # (source name, source var, target name, target var)
    records: list[tuple[str, str, Any]]  # (column, component name, var)
    parameters: dict[str, dict[str, tuple[Any, Any]]]  # comp -> name -> (var, value)
    #: outputs the default recording leaves out (their type cannot be recorded): column -> type
    not_recorded: dict[str, str] = field(default_factory=dict)


def coerce(v, value: Any) -> Any:
    """``value`` as the Python type of variable ``v``; InputError (a ValueError) naming the allowed values."""
    t = v.type
    if t == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{value!r} is not a number")
        value = float(value)
        if math.isnan(value):
            raise InputError("NaN is not a value")
        return value
    if t in ("Integer", "Enumeration"):
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise InputError(f"{value!r} is not an integer")
        value = int(value)
        if not -(2**31) <= value < 2**31:
            raise InputError(f"{value} is outside the 32-bit range of an FMI Integer")
        return value
    if t == "Boolean":
        if not isinstance(value, (bool, int)) or value not in (0, 1):
            raise InputError(f"{value!r} is not a Boolean (true/false)")
        return bool(value)
    if t == "String":
        if not isinstance(value, str):
            raise InputError(f"{value!r} is not a string")
        return value
    raise InputError(f"type {t} cannot be set")


def link_problems(source: tuple[str, str | None, str | None],
                  target: tuple[str, str | None, str | None]) -> list[str]:
    """What is wrong with a connection from ``source`` to ``target``, each ``(causality, type,
    unit)``: the one rule set of the SSP reader (on the connectors) and :func:`check_system` (on
    the FMUs' variables). A type of None (an SSP connector that declares none) is not checked."""
    (s_causality, s_type, s_unit), (t_causality, t_type, t_unit) = source, target
    problems = []
    if s_causality not in ("output", "calculatedParameter"):
        problems.append(f"source has causality '{s_causality}', not output")
    if t_causality != "input":
        problems.append(f"target has causality '{t_causality}', not input")
    if s_type != t_type:
        problems.append(f"types differ ({s_type} -> {t_type})")
    elif s_type is not None and s_type not in CTYPES:
        problems.append(f"type {s_type} cannot be connected (Real, Integer, Boolean)")
    elif s_unit != t_unit:
        problems.append(f"units differ ('{s_unit}' -> '{t_unit}'); no unit conversion is done")
    return problems


def check_system(components: Sequence[Component], connections: Sequence[Connection],
                 record: Sequence[str] | None, where: str = "") -> Plan:
    """Check components, connections, parameters and records without instantiating anything.

    ``record=None`` means every output of every component whose type can be recorded (Real,
    Integer, Enumeration, Boolean); the others (String) are skipped and listed in
    :attr:`Plan.not_recorded`. A String named in ``record`` is a problem, as is any other
    signal that cannot be recorded. ``where`` prefixes messages (a file name). Raises
    :class:`SystemDefinitionError` listing every problem.
    """
    head = f"{where}: " if where else ""
    problems: list[str] = []
    mds: dict[str, Any] = {}
    variables: dict[str, dict[str, Any]] = {}
    seen_names: set[str] = set()
    for comp in components:
        if comp.name in seen_names:
            problems.append(f"{head}component name '{comp.name}' is used twice")
            continue
        seen_names.add(comp.name)
        if "." in comp.name or not comp.name:
            problems.append(f"{head}component name '{comp.name}' must be non-empty without dots")
        md, problem = read_fmu_description(comp.fmu)
        if problem:
            problems.append(f"{head}component '{comp.name}': {problem}")
            continue
        mds[comp.name] = md
        variables[comp.name] = {v.name: v for v in md.modelVariables}

    def lookup(comp: str, var: str, what: str):
        if comp not in variables:
            if comp not in [c.name for c in components]:
                problems.append(f"{head}{what}: unknown component '{comp}' (have "
                                f"{', '.join(c.name for c in components) or 'none'})")
            return None
        v = variables[comp].get(var)
        if v is None:
            problems.append(f"{head}{what}: component '{comp}' ({mds[comp].modelName}) has no variable '{var}'")
        return v

    links = _links(connections, lookup, head, problems)
    parameters = _parameters(components, lookup, head, problems)
    records, not_recorded = _records(components, record, mds, lookup, head, problems)
    if problems:
        raise SystemDefinitionError(problems)
    return Plan(mds, links, records, parameters, not_recorded)


def _links(connections: Sequence[Connection], lookup, head: str, problems: list[str]) -> list[tuple]:
    """The connections resolved to ``(source, variable, target, variable)``; problems appended."""
    links = []
    driven: dict[tuple[str, str], Connection] = {}
    for c in connections:
        what = f"connection {c}"
        sv = lookup(c.source, c.source_variable, what)
        tv = lookup(c.target, c.target_variable, what)
        key = (c.target, c.target_variable)
        if key in driven:
            problems.append(f"{head}{what}: input {c.target}.{c.target_variable} is already driven by "
                            f"{driven[key]}")
        driven[key] = c
        if sv is None or tv is None:
            continue
        problems.extend(f"{head}{what}: {p}" for p in link_problems(
            (sv.causality, sv.type, variable_unit(sv)), (tv.causality, tv.type, variable_unit(tv))))
        links.append((c.source, sv, c.target, tv))
    return links


def _parameters(components: Sequence[Component], lookup, head: str,
                problems: list[str]) -> dict[str, dict[str, tuple[Any, Any]]]:
    """Per component, its parameters resolved to ``(variable, checked value)``; problems appended."""
    parameters: dict[str, dict[str, tuple[Any, Any]]] = {}
    for comp in components:
        parameters[comp.name] = {}
        for name, value in dict(comp.parameters).items():
            v = lookup(comp.name, name, f"parameter {comp.name}.{name}")
            if v is None:
                continue
            if v.causality not in ("parameter", "input") or v.variability == "constant":
                problems.append(f"{head}parameter {comp.name}.{name}: causality '{v.causality}', "
                                f"variability '{v.variability}': cannot be set")
                continue
            try:
                parameters[comp.name][name] = (v, check_range(v, coerce(v, value)))
            except ValueError as exc:
                problems.append(f"{head}parameter {comp.name}.{name} ({v.type}): {exc}")
    return parameters


def _records(components: Sequence[Component], record: Sequence[str] | None, mds: dict[str, Any], lookup,
             head: str, problems: list[str]) -> tuple[list[tuple[str, str, Any]], dict[str, str]]:
    """The recorded signals resolved to ``(column, component, variable)`` (``record`` None: every
    output that can be recorded), and the outputs left out; problems appended."""
    records = []
    not_recorded: dict[str, str] = {}
    if record is None:
        outputs = [(f"{comp.name}.{v.name}", v) for comp in components if comp.name in mds
                   for v in mds[comp.name].modelVariables if v.causality == "output"]
        record = [r for r, v in outputs if v.type in CTYPES]
        not_recorded = {r: v.type for r, v in outputs if v.type not in CTYPES}
    seen = set()
    for r in record:
        comp_name, dot, var = r.partition(".")
        if not dot or r in seen:
            problems.append(f"{head}record '{r}': " + ("listed twice" if dot else "not of the form component.variable"))
            continue
        seen.add(r)
        v = lookup(comp_name, var, f"record '{r}'")
        if v is None:
            continue
        if v.type not in CTYPES:
            problems.append(f"{head}record '{r}': type {v.type} cannot be recorded (Real, Integer, Boolean)")
            continue
        records.append((r, comp_name, v))
    return records, not_recorded
