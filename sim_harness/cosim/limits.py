"""Limits checked before any work: the size of a run and the ranges of its parameters.

**Size.** A run of ``n_steps = (stop_time - start_time) / step_size`` steps records ``rows =
n_steps // every + 1`` rows (``every = output_interval / step_size``) of ``columns`` float64
values (time and every recorded signal), allocated before the first step: ``rows x columns x 8``
bytes (the stepping loop holds a second copy of the signals while it runs). A run over
:attr:`Limits.max_record_mb` or over :attr:`Limits.max_steps` steps (a bound on the time it
takes, whatever it records) is refused with a :class:`RunTooLargeError` naming the values, the
estimate and how to raise the limit, before any FMU is instantiated (:func:`check_run`, called by
:func:`sim_harness.cosim.master.simulate`). The limits in force are :func:`current`; raise them
for a block of code with :func:`allowing` (the command line: ``--max-record-mb``,
``--max-steps``).

**Ranges.** :func:`check_range` (called by :func:`sim_harness.cosim.system.check_system` for
every parameter set) refuses a value outside what the FMU declares for the variable:

- FMI ``min`` / ``max`` of the variable or of its declared type (Real, Integer, Enumeration),
  and the items of an Enumeration type;
- the allowed range published at the end of the variable's description, ``"... (allowed
  (0.0, 1.5])"``, ``"(allowed [0, inf) kg)"`` or ``"(allowed one of 'dlc', 'sine')"``: the
  format of this project's FMUs (``fmu_src/runtime/variables.py``, ``add_parameters_from``), which
  declare no ``min`` / ``max``. Only that exact format is read; any other description is
  ignored. The FMU still checks its own parameters at initialisation (and the rules between
  parameters, which no modelDescription can declare).
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

from .errors import InputError

#: Default limits: a record of 4 GiB, 10^8 steps (hours of wall time for this project's FMUs).
DEFAULT_MAX_RECORD_MB = 4096.0
DEFAULT_MAX_STEPS = 100_000_000

RAISE_RECORD = ("record fewer signals or a longer output interval, or raise the limit with --max-record-mb MB "
                "(Python: sim_harness.cosim.limits.allowing)")
RAISE_STEPS = "raise the limit with --max-steps N (Python: sim_harness.cosim.limits.allowing)"


@dataclass(frozen=True)
class Limits:
    """The size a run may have: its record in MiB (2**20 bytes) and its number of steps."""

    max_record_mb: float = DEFAULT_MAX_RECORD_MB
    max_steps: int = DEFAULT_MAX_STEPS

    def __post_init__(self) -> None:
        for name, value in (("max_record_mb", self.max_record_mb), ("max_steps", self.max_steps)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                raise InputError(f"--{name.replace('_', '-')} {value!r}: allowed a number > 0")


_LIMITS: ContextVar[Limits | None] = ContextVar("sbw_limits", default=None)


def current() -> Limits:
    """The limits in force (the defaults unless inside :func:`allowing`)."""
    return _LIMITS.get() or Limits()


@contextmanager
def allowing(limits: Limits) -> Iterator[Limits]:
    """Run the block under ``limits`` (this thread / task only)."""
    token = _LIMITS.set(limits)
    try:
        yield limits
    finally:
        _LIMITS.reset(token)


class RunTooLargeError(InputError):
    """A run whose record or step count is over the limit: ``grid`` names the values, ``reason``
    the estimate and the limit, ``remedy`` how to raise it."""

    def __init__(self, head: str, grid: str, reason: str, remedy: str) -> None:
        self.grid, self.reason, self.remedy = grid, reason, remedy
        super().__init__(f"{head}{grid}: {reason}; {remedy}")


@dataclass(frozen=True)
class Estimate:
    """The size of a run, in floats (a step count may be beyond any integer worth allocating)."""

    steps: float
    rows: float
    columns: int

    @property
    def nbytes(self) -> float:
        return self.rows * self.columns * 8.0


def _number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def estimate(start_time: Any, stop_time: Any, step_size: Any, output_interval: Any, columns: int) -> Estimate | None:
    """The size of a run on this grid, or None if the grid is not numbers the master accepts
    (its own check reports those)."""
    if not (_number(start_time) and _number(stop_time) and _number(step_size)) or not step_size > 0:
        return None
    steps = (stop_time - start_time) / step_size  # inf when it overflows
    if not steps > 0:
        return None
    every = 1.0
    if _number(output_interval) and output_interval > 0:
        every = max(1.0, float(round(output_interval / step_size)))
    rows = math.floor(steps / every) + 1.0 if math.isfinite(steps) else math.inf
    return Estimate(steps, rows, columns)


def size_text(nbytes: float) -> str:
    """``nbytes`` in binary units, e.g. ``"7.28 TiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if nbytes < 1024.0:
            return f"{nbytes:.3g} {unit}"
        nbytes /= 1024.0
    return f"{nbytes:.3g} PiB"


def _count(x: float) -> str:
    return str(int(x)) if x < 1e12 else f"{x:.4g}"  # exact while readable


def problem(est: Estimate, limits: Limits | None = None) -> tuple[str, str] | None:
    """``(reason, remedy)`` if ``est`` is over ``limits`` (default: :func:`current`), else None."""
    limits = limits or current()
    if not est.steps <= limits.max_steps:
        return (f"{_count(est.steps)} steps, over the limit of {_count(limits.max_steps)} steps", RAISE_STEPS)
    if not est.nbytes <= limits.max_record_mb * 2.0**20:
        return (f"a record of {_count(est.rows)} rows x {est.columns} columns x 8 bytes = {size_text(est.nbytes)}, "
                f"over the limit of {limits.max_record_mb:g} MiB", RAISE_RECORD)
    return None


def grid_text(start_time: Any, stop_time: Any, step_size: Any, output_interval: Any,
              keys: Mapping[str, str] | None = None) -> str:
    """The values of a grid, each followed by where it came from (``keys``: name -> text)."""
    keys = keys or {}
    parts = []
    for name, value in (("start_time", start_time), ("stop_time", stop_time), ("step_size", step_size),
                        ("output_interval", output_interval)):
        if value is None or (name == "start_time" and value == 0):
            continue
        parts.append(f"{name} = {value!r} s" + (f" ({keys[name]})" if name in keys else ""))
    return ", ".join(parts)


def check_record(start_time: Any, stop_time: Any, step_size: Any, output_interval: Any, columns: int,
                 where: str = "", keys: Mapping[str, str] | None = None) -> None:
    """Raise :class:`RunTooLargeError` if the run is over the limits in force."""
    est = estimate(start_time, stop_time, step_size, output_interval, columns)
    found = None if est is None else problem(est)
    if found is not None:
        head = f"{where}: " if where else ""
        raise RunTooLargeError(head, grid_text(start_time, stop_time, step_size, output_interval, keys), *found)


_RECORDED = ("Real", "Integer", "Enumeration", "Boolean")  # what record=None records (system.CTYPES)


def check_run(components: Sequence[Any], record: Sequence[str] | None, start_time: Any, stop_time: Any,
              step_size: Any, output_interval: Any, where: str = "") -> None:
    """:func:`check_record` for :func:`sim_harness.cosim.master.simulate`'s arguments, before its
    grid is resolved: ``record=None`` counts every output of every component's FMU."""
    from .fmus import read_fmu_description

    if record is not None:
        columns = 1 + len(record)
    else:
        columns = 1
        for comp in components:
            md, _ = read_fmu_description(comp.fmu)
            if md is not None:
                columns += sum(v.causality == "output" and v.type in _RECORDED for v in md.modelVariables)
    check_record(start_time, stop_time, step_size, output_interval, columns, where)


# ------------------------------------------------------------------ parameter ranges

_INTERVAL = re.compile(r"\(allowed ([\[(])([^\s,()\[\]]+), ([^\s,()\[\]]+)([\])])( \S+)?\)(?: \[[^\]\s]*\])?$")
_CHOICES = re.compile(r"\(allowed one of (.+)\)(?: \[[^\]\s]*\])?$")
#: a String's length, the one part of its allowed form checked before the run (a table's grammar
#: is the FMU's to check): "(allowed a string of at most N bytes)", or "at most N bytes" within
#: the allowed form of a String
_STRING = re.compile(r"\(allowed (?:a string of |.*\W)at most (?:[0-9]+ [a-z]+ and )?([0-9]{1,9}) bytes\b")


def _parse_min_max(text: Any, integer: bool) -> float | None:
    if text is None:
        return None
    try:
        return float(int(text)) if integer else float(text)
    except (TypeError, ValueError):
        return None


def declared_ranges(v) -> list[tuple[str, Any]]:
    """What the FMU declares for the fmpy variable ``v``: ``(allowed text, predicate)`` pairs."""
    out: list[tuple[str, Any]] = []
    dt = getattr(v, "declaredType", None)
    if v.type in ("Real", "Integer", "Enumeration"):
        integer = v.type != "Real"
        lo = _parse_min_max(v.min if v.min is not None else getattr(dt, "min", None), integer)
        hi = _parse_min_max(v.max if v.max is not None else getattr(dt, "max", None), integer)
        if lo is not None or hi is not None:
            text = (f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}] "
                    "(min/max in the modelDescription)")
            out.append((text, lambda x, lo=lo, hi=hi: (lo is None or x >= lo) and (hi is None or x <= hi)))
    if v.type == "Enumeration" and dt is not None and getattr(dt, "items", None):
        values = []
        for item in dt.items:
            try:
                values.append(int(item.value))
            except (TypeError, ValueError):
                continue
        if values:
            out.append((f"one of {', '.join(map(str, values))} (the items of {dt.name})",
                        lambda x, values=tuple(values): x in values))
    description = (getattr(v, "description", None) or "").strip()
    if "(allowed " in description and len(description) < 4000:
        m = _INTERVAL.search(description)
        if m:
            left, lo_text, hi_text, right, unit = m.groups()
            try:
                lo, hi = float(lo_text), float(hi_text)
            except ValueError:
                lo = hi = math.nan
            if not (math.isnan(lo) or math.isnan(hi)):
                text = f"{left}{lo_text}, {hi_text}{right}{unit or ''}"

                def inside(x, lo=lo, hi=hi, lo_open=left == "(", hi_open=right == ")") -> bool:
                    if isinstance(x, str):  # not a number: the type check is not this
                        return True
                    return (math.isfinite(x) and (x > lo if lo_open else x >= lo)
                            and (x < hi if hi_open else x <= hi))

                out.append((text, inside))
        elif v.type == "String" and (m := _STRING.search(description)):
            most = int(m.group(1))
            out.append((f"a string of at most {most} bytes",
                        lambda x, most=most: not isinstance(x, str) or len(x.encode("utf-8", "surrogatepass")) <= most))
        else:
            m = _CHOICES.search(description)
            if m:
                try:
                    choices = ast.literal_eval("[" + m.group(1) + "]")
                except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
                    choices = None
                if isinstance(choices, list) and choices and all(
                        isinstance(c, (bool, int, float, str)) for c in choices):
                    out.append((f"one of {m.group(1)}", lambda x, choices=tuple(choices): x in choices))
    return out


def check_range(v, value: Any) -> Any:
    """``value`` (already of ``v``'s type, :func:`sim_harness.cosim.system.coerce`) if it is in
    every range the FMU declares for ``v``; else InputError (a ValueError) naming the value and the range."""
    for allowed, ok in declared_ranges(v):
        if not ok(value):
            raise InputError(f"{value!r} is outside the range the FMU declares for it: allowed {allowed}")
    return value
