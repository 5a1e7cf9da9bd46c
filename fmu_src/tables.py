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
import re
from collections.abc import Callable
from typing import Any

from sbw_common.params import ParameterError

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
