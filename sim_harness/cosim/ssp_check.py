"""A component read from an ``.ssd`` against its FMU's modelDescription: every connector and
parameter binding the FMU does not have, or declares with another causality, type or unit."""

from __future__ import annotations

import math

from .fmus import read_fmu_description, variable_unit
from .ssp_model import KIND_CAUSALITY, ComponentSpec


def _check_against_fmu(comp: ComponentSpec, label: str) -> list[str]:
    problems: list[str] = []
    md, problem = read_fmu_description(comp.fmu)
    if problem:
        return [f"{label}:{comp.line}: component '{comp.name}': {problem}"]
    variables = {v.name: v for v in md.modelVariables}
    for c in comp.connectors.values():
        at = f"{label}:{c.line}: connector {comp.name}.{c.name}"
        v = variables.get(c.name)
        if v is None:
            problems.append(f"{at}: {comp.fmu.name} has no variable '{c.name}'")
            continue
        want = KIND_CAUSALITY.get(c.kind)
        if want is None:
            problems.append(f"{at}: kind '{c.kind}' is not supported for an FMU "
                            f"(allowed: {', '.join(KIND_CAUSALITY)})")
        elif v.causality != want:
            problems.append(f"{at}: kind '{c.kind}' but the FMU declares causality '{v.causality}'")
        if c.type is not None and c.type != v.type:
            problems.append(f"{at}: type {c.type} but the FMU declares {v.type}")
        fmu_unit = variable_unit(v)
        if c.unit is not None and c.unit != fmu_unit:
            problems.append(f"{at}: unit '{c.unit}' but the FMU declares '{fmu_unit}'")
    for name, pv in comp.parameters.items():
        at = f"{pv.where}: parameter {comp.name}.{name}"
        v = variables.get(name)
        if v is None:
            problems.append(f"{at}: {comp.fmu.name} has no variable '{name}'")
            continue
        if v.causality not in ("parameter", "input") or v.variability == "constant":
            problems.append(f"{at}: causality '{v.causality}', variability '{v.variability}' "
                            "cannot be set")
        if pv.type != v.type:
            problems.append(f"{at}: type {pv.type} but the FMU declares {v.type}")
        elif pv.type == "Real" and not math.isfinite(pv.value):
            problems.append(f"{at}: value {pv.value} is not finite")
        if pv.unit is not None and pv.unit != variable_unit(v):
            problems.append(f"{at}: unit '{pv.unit}' but the FMU declares '{variable_unit(v)}'")
    return problems
