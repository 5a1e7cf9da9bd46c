"""What an SSP system is once read: its components, their connectors and parameter values, and
the SSP 1.0 names the reader looks for (namespaces, types, connector kinds).
:mod:`sim_harness.cosim.ssp` re-exports these names."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .system import Connection

NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
#: the MIME type of an SSP parameter set (.ssv), the one kind of parameter binding read
SSV_TYPE = "application/x-ssp-parameter-set"
#: SSP connector kind -> the FMI 2.0 causality it must match
KIND_CAUSALITY = {
    "input": "input",
    "output": "output",
    "parameter": "parameter",
    "calculatedParameter": "calculatedParameter",
}


@dataclass(frozen=True)
class Connector:
    """A component connector: ``kind`` is input/output/parameter/calculatedParameter."""

    name: str
    kind: str
    type: str | None
    unit: str | None
    line: int | None = None


@dataclass(frozen=True)
class ComponentSpec:
    """One FMU component of a system, its connectors and parameter values."""

    name: str
    fmu: Path
    connectors: dict[str, Connector]
    parameters: dict[str, Any]
    line: int | None = None


@dataclass
class System:
    """A checked SSP system: components in stepping order and the connections between them."""

    name: str
    path: Path
    components: list[ComponentSpec]
    connections: list[Connection]
    start_time: float | None = None
    stop_time: float | None = None
    _tmpdir: Any = field(default=None, repr=False)  # keeps an extracted .ssp alive

    def component(self, name: str) -> ComponentSpec:
        for comp in self.components:
            if comp.name == name:
                return comp
        raise KeyError(f"{self.path}: no component '{name}' (have {', '.join(self.names)})")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.components]

    def close(self) -> None:
        """Remove the folder an ``.ssp`` archive was extracted to (no-op for an ``.ssd``)."""
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    def __enter__(self) -> System:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class _ParameterValue:
    type: str
    value: Any
    unit: str | None
    where: str


def parameter_values(comp: ComponentSpec) -> dict[str, Any]:
    """``name -> value`` of a component's parameter bindings."""
    return {name: pv.value for name, pv in comp.parameters.items()}
