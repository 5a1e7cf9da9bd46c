"""The plan of a run: what the master steps, resolved and checked once, before the first FMU call.

It is built from the checked system (:class:`.system.Plan`: the model descriptions, and the
connections, parameters and records resolved to the FMUs' variables) and the instantiated FMUs.
Per FMU in the stepping order (:class:`Unit`): its instance, its parameters, the batches of value
references and values it sets (its connected inputs) and gets (the outputs its connections take),
its recorded variables, and its connections as copies of one value from an output batch into an
input batch. Then the time grid (:class:`Grid`) and where each recorded column is found
(:class:`Take`). Every array the run uses is allocated here, once: the algorithms order their
calls (:mod:`.algorithms`), both steppers make those calls on these arrays (:mod:`.stepping`)
and the recorder reads them (:mod:`.recorder`).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .instances import Buffer, Instance, buffers
from .system import Plan


@dataclass(frozen=True)
class Grid:
    """The time grid: communication points ``t_n = t0 + n h`` for ``n = 0 .. n_steps``, a sample
    at ``t0``, after every ``every`` steps and at the stop time."""

    t0: float
    h: float
    n_steps: int
    every: int

    @property
    def rows(self) -> int:
        """The samples of a complete run: ``t0``, every ``every`` steps, and the stop time."""
        return -(-self.n_steps // self.every) + 1

    def time(self, k: int) -> float:
        """``t_k``, from the step counter (no drift)."""
        return self.t0 + k * self.h


@dataclass(frozen=True)
class Copy:
    """One connection: the value ``source.values[source_index]`` copied into
    ``target.values[target_index]`` (batches of the same type, so values of the same size)."""

    target: Buffer
    target_index: int
    source: Buffer
    source_index: int

    def addresses(self) -> tuple[int, int, int]:
        """``(destination, source, bytes)`` of the copy."""
        size = ctypes.sizeof(self.target.values._type_)
        return (ctypes.addressof(self.target.values) + self.target_index * size,
                ctypes.addressof(self.source.values) + self.source_index * size, size)

    def make(self) -> None:
        ctypes.memmove(*self.addresses())


@dataclass(frozen=True)
class Unit:
    """One FMU of the plan, in the stepping order."""

    name: str
    inst: Instance
    parameters: tuple[tuple[Any, Any], ...]  # (variable, value), set before initialisation
    copies: tuple[Copy, ...]  # the connections into its inputs, in the order of the connections
    inputs: tuple[Buffer, ...]  # one fmi2Set* batch per type of its connected inputs
    outputs: tuple[Buffer, ...]  # one fmi2Get* batch per type: outputs connections take (+ merged records)
    records: tuple[Buffer, ...]  # one batch per type of its recorded variables alone
    sources: tuple[int, ...]  # the units its connections come from, in the stepping order


@dataclass(frozen=True)
class Take:
    """Recorded columns found in one batch: the batch, the indices of their values in it, and
    their rows in the record (the order of :attr:`ExecutionPlan.columns`)."""

    batch: Buffer
    index: np.ndarray
    rows: np.ndarray


@dataclass(frozen=True)
class ExecutionPlan:
    """Everything a run steps: its FMUs in order, their batches and copies, the grid and the
    recording. ``records_with_outputs`` (Gauss-Seidel recording every step): each FMU's
    recorded variables join the batch of outputs got right after its step (nothing changes them
    before the sample at the end of the step) instead of a second fmi2Get* per FMU and type."""

    units: tuple[Unit, ...]
    grid: Grid
    columns: tuple[str, ...]
    records_with_outputs: bool
    first_takes: tuple[Take, ...]  # the first sample's: from the units' record batches
    sample_takes: tuple[Take, ...]  # every later sample's: from the outputs' batches if merged

    def record_gets(self) -> list[tuple[int, Buffer]]:
        """``(unit, batch)`` of every fmi2Get* a sample makes itself (none when merged)."""
        if self.records_with_outputs:
            return []
        return [(j, b) for j, unit in enumerate(self.units) for b in unit.records]


def build_plan(components: Sequence[Any], instances: dict[str, Instance], system: Plan, grid: Grid,
               records_with_outputs: bool) -> ExecutionPlan:
    """The plan of ``components`` (the stepping order) on their ``instances``, from the checked
    ``system``. Allocates every batch; an inconsistency is a bug (the system was checked), so it
    raises AssertionError."""
    names = [c.name for c in components]
    out_vars, in_vars, records_of = _variables(names, system, records_with_outputs)
    outputs = {n: buffers(instances[n], out_vars[n]) for n in names}
    inputs = {n: buffers(instances[n], in_vars[n]) for n in names}
    records = {n: buffers(instances[n], [v for _, v in records_of[n]]) for n in names}
    copies: dict[str, list[Copy]] = {n: [] for n in names}
    for src, sv, dst, tv in system.links:
        copies[dst].append(Copy(*_position(inputs[dst], tv), *_position(outputs[src], sv)))
    for cs in copies.values():
        for c in cs:
            assert c.target.typ == c.source.typ, f"a connection from {c.source.typ} into {c.target.typ}"
    units = tuple(
        Unit(n, instances[n], tuple(system.parameters[n].values()), tuple(copies[n]), tuple(inputs[n]),
             tuple(outputs[n]), tuple(records[n]),
             tuple(sorted({names.index(src) for src, _, dst, _ in system.links if dst == n})))
        for n in names)
    first = _takes(records_of, records)
    return ExecutionPlan(units, grid, tuple(r for r, _, _ in system.records), records_with_outputs, first,
                         _takes(records_of, outputs) if records_with_outputs else first)


def _variables(names: list[str], system: Plan, records_with_outputs: bool):
    """Per FMU: the outputs its connections take (each once; with its recorded variables when
    ``records_with_outputs``), the inputs they drive, and its recorded ``(column row, variable)``."""
    out_vars: dict[str, list] = {n: [] for n in names}
    in_vars: dict[str, list] = {n: [] for n in names}
    for src, sv, dst, tv in system.links:
        if sv not in out_vars[src]:
            out_vars[src].append(sv)
        in_vars[dst].append(tv)
    records_of: dict[str, list] = {n: [] for n in names}
    for j, (_, comp, v) in enumerate(system.records):
        records_of[comp].append((j, v))
    if records_with_outputs:
        for n in names:
            out_vars[n] += [v for _, v in records_of[n] if all(v is not w for w in out_vars[n])]
    return out_vars, in_vars, records_of


def _position(batches: Sequence[Buffer], v) -> tuple[Buffer, int]:
    """The batch that holds variable ``v``, and its index in it."""
    for b in batches:
        if b.typ == v.type:
            refs = list(b.vr)
            if v.valueReference in refs:
                return b, refs.index(v.valueReference)
    raise AssertionError(f"{v.name} is in none of its FMU's batches")


def _takes(records_of: dict[str, list], batches_of: dict[str, list[Buffer]]) -> tuple[Take, ...]:
    """Where every recorded column is found in ``batches_of``."""
    out = []
    for comp, items in records_of.items():
        for b in batches_of[comp]:
            refs = list(b.vr)
            mine = [(j, refs.index(v.valueReference)) for j, v in items if v.type == b.typ]
            if mine:
                rows, idx = zip(*mine, strict=True)
                out.append(Take(b, np.array(idx, dtype=np.intp), np.array(rows, dtype=np.intp)))
    return tuple(out)
