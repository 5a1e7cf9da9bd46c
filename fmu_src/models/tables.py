"""The grammar of the estimator FMU's two table parameters, ``keq_table`` and ``grip_table``:
one for the Python FMU and its native twin (``fmu_src/native/sbw_core.c``), so that both accept
the same strings and refuse the others with the same message.

A table is ``x:y`` pairs separated by commas, at most :data:`MAX_PAIRS` of them, the whole at
most :data:`MAX_BYTES` bytes. A number is ASCII decimal as Python's ``float`` reads it: a sign,
digits with single underscores between them, a fraction, an exponent (``[+-] (d+ [. d*] | . d+)
([eE] [+-] d+)``), between ASCII blanks (space, tab, CR, LF, VT, FF); ``float`` alone would also
take Unicode digits and blanks, ``inf`` and numbers of any length, which the C twin does not.
What the numbers must satisfy (increasing, in range) is then ``sbw_estimator.params``' check.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sbw_common.params import ParameterError, quantity

#: Most pairs in a table (SBW_MAX_TABLE in fmu_src/native/sbw_core.h).
MAX_PAIRS = 64
#: Most bytes of a table string (SBW_MAX_STRING in sbw_core.h, without the NUL).
MAX_BYTES = 4095
#: How much of a refused value a message shows (bytes), as the native FMU does.
SHOWN_BYTES = 200

_LIMITS = f"at most {MAX_PAIRS} pairs and {MAX_BYTES} bytes; numbers in ASCII decimal"
KEQ_ALLOWED = ("'ay:k, ay:k, ...' with ay >= 0 m/s2 strictly increasing and k > 0 N/rad (at least one pair, "
               f"{_LIMITS})")
GRIP_ALLOWED = ("'util:ratio, util:ratio, ...' with utilisation in [0, 1] strictly increasing and the trail "
                f"ratio in [0, 2] strictly decreasing (at least two pairs, {_LIMITS})")

_BLANK = "[ \t\n\r\x0b\x0c]*"
_DIGITS = "[0-9](?:_?[0-9])*"
_NUMBER = f"{_BLANK}[+-]?(?:{_DIGITS}(?:\\.(?:{_DIGITS})?)?|\\.{_DIGITS})(?:[eE][+-]?{_DIGITS})?{_BLANK}"
_PAIR = re.compile(f"{_NUMBER}:{_NUMBER}", re.ASCII)


def well_formed(text: str) -> bool:
    """``text`` is a table of the grammar above (its numbers not yet checked for their values)."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_BYTES:
        return False
    items = text.split(",")
    return len(items) <= MAX_PAIRS and all(_PAIR.fullmatch(item) for item in items)


def shown(text: str) -> str:
    """A refused value as messages show it: quoted, its first SHOWN_BYTES bytes of UTF-8 with
    every byte outside printable ASCII as '?', and '...' if it is longer (as the native FMU)."""
    data = text.encode("utf-8", "surrogatepass")
    head = "".join(chr(b) if 32 <= b < 127 else "?" for b in data[:SHOWN_BYTES])
    return f"'{head}{'...' if len(data) > SHOWN_BYTES else ''}'"


def refused(name: str, text: str, allowed: str) -> ParameterError:
    """The ParameterError of a refused table, worded as the native FMU's."""
    error = ParameterError(name, text, allowed)
    error.args = (f"parameter '{name}' = {shown(text)} is invalid: allowed {allowed}",)
    return error


def _rule(parse: Callable[..., Any], allowed: str) -> Callable[[str, str], None]:
    def check(name: str, text: str) -> None:
        if not well_formed(text):
            raise refused(name, text, allowed)
        try:
            parse(text, name)
        except ParameterError:
            raise refused(name, text, allowed) from None

    check.allowed = allowed  # type: ignore[attr-defined] - the variable's description names it
    return check


@functools.cache
def table_rules() -> dict[str, Callable[[str, str], None]]:
    """The checks of the estimator FMU's tables (SbwSlave.string_rules)."""
    from sbw_estimator.params import parse_grip_table, parse_keq_table

    return {"keq_table": _rule(parse_keq_table, KEQ_ALLOWED), "grip_table": _rule(parse_grip_table, GRIP_ALLOWED)}


# --- the tables as arrays of Real parameters ------------------------------------------------
#
# For hosts that cannot set a String, or that write parameters to CSV (whose commas split a
# table): ``<table>_points`` = n > 0 makes pairs 1..n of two families of Real parameters the
# table, and the String is not read. The numbers obey the String form's rules (what
# sbw_estimator.params' parsers check); the table is then handed to the estimator as the String
# of those numbers, each written by repr (it reads back as the same double). The native twin
# checks and words them the same way (sbw_check_table_arrays in fmu_src/native/sbw_core.c).

#: Most pairs of a table held in arrays (SBW_ARRAY_PAIRS in fmu_src/native/sbw_core.h).
ARRAY_PAIRS = 32


@dataclass(frozen=True)
class TableArrays:
    """One table's array form: ``points`` Integer, families ``x_1..`` and ``y_1..``."""

    table: str  #: the String parameter it stands for
    points: str
    x: str
    y: str
    x_unit: str
    y_unit: str
    x_doc: str
    y_doc: str
    min_pairs: int
    rule: str  #: what the pairs must be, worded for the messages and descriptions

    def names(self, i: int) -> tuple[str, str]:
        """The variables of pair ``i`` (1-based)."""
        return f"{self.x}_{i}", f"{self.y}_{i}"

    @property
    def allowed(self) -> str:
        return (f"pairs i = 1..{self.points} of {self.x}_i : {self.y}_i with {self.rule} (at least "
                f"{'one pair' if self.min_pairs == 1 else 'two pairs'}, at most {ARRAY_PAIRS})")


KEQ_ARRAYS = TableArrays(
    "keq_table", "keq_table_points", "keq_table_lateral_accel", "keq_table_keq", "m/s2", "N/rad",
    "|a_y| of pair {i} of the keq table", "k_eq of pair {i} of the keq table", 1,
    "keq_table_lateral_accel_i >= 0 m/s2 strictly increasing and keq_table_keq_i > 0 N/rad, finite")
GRIP_ARRAYS = TableArrays(
    "grip_table", "grip_table_points", "grip_table_utilization", "grip_table_trail_ratio", "1", "1",
    "front-axle utilisation of pair {i} of the grip table", "trail ratio t/t0 of pair {i} of the grip table", 2,
    "grip_table_utilization_i in [0, 1] strictly increasing and grip_table_trail_ratio_i in [0, 2] strictly "
    "decreasing, finite")
TABLE_ARRAYS = (KEQ_ARRAYS, GRIP_ARRAYS)


def _points_doc(spec: TableArrays) -> str:
    return (f"pairs of {spec.x}_i : {spec.y}_i, i = 1..n, that hold the table {spec.table} (0: the String "
            f"{spec.table} holds it; n > 0: the String is not read, pairs beyond n are ignored, and the pairs "
            f"obey the String's rules: {spec.allowed})")


@dataclass(frozen=True)
class TablePoints:
    """The two Integer parameters that switch a table to its array form (the FMU's, not the
    estimator's: sbw_estimator.params stays as calibrated)."""

    keq_table_points: int = quantity(0, "1", _points_doc(KEQ_ARRAYS), low=0, high=ARRAY_PAIRS)
    grip_table_points: int = quantity(0, "1", _points_doc(GRIP_ARRAYS), low=0, high=ARRAY_PAIRS)


def array_parameters() -> list[tuple[str, str, str]]:
    """(name, unit, description) of every Real parameter of the array form, in registration order."""
    out = []
    for spec in TABLE_ARRAYS:
        for base, unit, doc in ((spec.x, spec.x_unit, spec.x_doc), (spec.y, spec.y_unit, spec.y_doc)):
            for i in range(1, ARRAY_PAIRS + 1):
                doc_i = f"{doc.format(i=i)}, read if {spec.points} >= {i} (see {spec.points})"
                out.append((f"{base}_{i}", unit, doc_i))
    return out


def _refused_pair(spec: TableArrays, name: str, value: float, i: int, n: int) -> ParameterError:
    error = ParameterError(name, value, spec.allowed)
    error.args = (f"parameter '{name}' = {value!r} (pair {i} of {spec.points} = {n}) is invalid: allowed "
                  f"{spec.allowed}",)
    return error


def _pair_ok(spec: TableArrays, i: int, x: float, y: float, xs: list[float], ys: list[float]) -> tuple[bool, bool]:
    """Whether x_i and y_i obey the rule, given the pairs before them (checked already)."""
    if spec is KEQ_ARRAYS:
        x_ok = math.isfinite(x) and x >= 0.0 and (i == 1 or x > xs[-1])
        y_ok = math.isfinite(y) and y > 0.0
    else:
        x_ok = math.isfinite(x) and 0.0 <= x <= 1.0 and (i == 1 or x > xs[-1])
        y_ok = math.isfinite(y) and 0.0 <= y <= 2.0 and (i == 1 or y < ys[-1])
    return x_ok, y_ok


def array_table(spec: TableArrays, n: int, value: Callable[[str], float]) -> str:
    """The table of pairs 1..n (``n`` in [1, ARRAY_PAIRS]: the range is checked before) as the
    String the estimator reads, each number by repr; ``value(name)`` gives a parameter's value.

    Raises ParameterError naming the points (n below the table's least pairs) or the first
    offending variable and its pair, with the allowed form."""
    if n < spec.min_pairs:
        error = ParameterError(spec.points, n, spec.allowed)
        error.args = (f"parameter '{spec.points}' = {n!r} is invalid: allowed 0 (the String {spec.table} holds "
                      f"the table) or {spec.min_pairs} to {ARRAY_PAIRS} {spec.allowed}",)
        raise error
    xs: list[float] = []
    ys: list[float] = []
    for i in range(1, n + 1):
        x_name, y_name = spec.names(i)
        x, y = float(value(x_name)), float(value(y_name))
        x_ok, y_ok = _pair_ok(spec, i, x, y, xs, ys)
        if not x_ok:
            raise _refused_pair(spec, x_name, x, i, n)
        if not y_ok:
            raise _refused_pair(spec, y_name, y, i, n)
        xs.append(x)
        ys.append(y)
    return ", ".join(f"{x!r}:{y!r}" for x, y in zip(xs, ys, strict=True))


def array_tables(points: TablePoints, value: Callable[[str], float]) -> dict[str, str]:
    """The tables held in arrays (those whose points are > 0), as Strings by parameter name."""
    out = {}
    for spec in TABLE_ARRAYS:
        n = getattr(points, spec.points)
        if n > 0:
            out[spec.table] = array_table(spec, n, value)
    return out
