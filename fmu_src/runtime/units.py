"""Units of the bench's FMUs: unit strings, their FMI 2.0 base-unit exponents and ``<Unit>`` elements.

Every Real variable of an :class:`~fmu_src.runtime.slave_base.SbwSlave` declares a unit; the
modelDescription gets one ``UnitDefinitions/Unit`` per unit used, built here.
"""

from __future__ import annotations

import math
import re
from xml.etree.ElementTree import Element, SubElement

#: The FMI 2.0 base units, in the order of the ``BaseUnit`` attributes.
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: Atomic unit symbols: exponents of the base units, and the factor to SI (and offset).
#: Compound units ("N.m/A", "m/s2", "kg.m2", "1/m") are built from these by :func:`unit_exponents`.
UNITS: dict[str, tuple[dict[str, int], float, float]] = {
    "1": ({}, 1.0, 0.0),
    "-": ({}, 1.0, 0.0),
    "kg": ({"kg": 1}, 1.0, 0.0),
    "g": ({"kg": 1}, 1e-3, 0.0),
    "m": ({"m": 1}, 1.0, 0.0),
    "mm": ({"m": 1}, 1e-3, 0.0),
    "km": ({"m": 1}, 1e3, 0.0),
    "s": ({"s": 1}, 1.0, 0.0),
    "ms": ({"s": 1}, 1e-3, 0.0),
    "h": ({"s": 1}, 3600.0, 0.0),
    "A": ({"A": 1}, 1.0, 0.0),
    "K": ({"K": 1}, 1.0, 0.0),
    "degC": ({"K": 1}, 1.0, 273.15),
    "mol": ({"mol": 1}, 1.0, 0.0),
    "cd": ({"cd": 1}, 1.0, 0.0),
    "rad": ({"rad": 1}, 1.0, 0.0),
    "deg": ({"rad": 1}, math.pi / 180.0, 0.0),
    "rev": ({"rad": 1}, 2.0 * math.pi, 0.0),
    "Hz": ({"s": -1}, 1.0, 0.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0, 0.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0, 0.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0, 0.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0, 0.0),
    "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0, 0.0),
    "Ohm": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0, 0.0),
    "H": ({"kg": 1, "m": 2, "s": -2, "A": -2}, 1.0, 0.0),
    "C": ({"A": 1, "s": 1}, 1.0, 0.0),
}

_UNIT_TOKEN = re.compile(r"([A-Za-z]+)(-?\d+)?$")


def unit_exponents(unit: str) -> tuple[dict[str, int], float, float]:
    """Base-unit exponents, factor and offset of a unit string.

    A unit string is a product of atomic symbols from :data:`UNITS`, each with an optional
    integer exponent, joined by ``.`` (multiply) and ``/`` (divide everything after it, or a
    parenthesised product): ``"N.m/A"``, ``"m/s2"``, ``"kg.m2"``, ``"N/(m.s)"``, ``"1/m"``.

    Raises
    ------
    ValueError
        For a symbol not in :data:`UNITS` or a unit with an offset used in a product.
    """
    if unit in UNITS:
        exps, factor, offset = UNITS[unit]
        return dict(exps), factor, offset
    numerator, _, denominator = unit.partition("/")
    total: dict[str, int] = {}
    factor = 1.0
    if denominator.startswith("(") and denominator.endswith(")"):  # "N/(m.s)"
        inner, inner_factor, _ = unit_exponents(denominator[1:-1])
        total = {b: -e for b, e in inner.items()}
        factor, denominator = 1.0 / inner_factor, ""
    for sign, part in ((1, numerator), (-1, denominator)):
        if not part:
            if sign == 1:
                raise ValueError(f"unknown unit {unit!r}: write '1/{denominator}'")
            continue
        for token in part.replace("/", ".").split("."):
            if token == "1":
                continue
            match = _UNIT_TOKEN.match(token)
            if match is None or match.group(1) not in UNITS:
                raise ValueError(
                    f"unknown unit {unit!r}: symbol {token!r} is not one of {sorted(UNITS)}"
                    " (add it to fmu_src.runtime.units.UNITS)"
                )
            exps, f, offset = UNITS[match.group(1)]
            if offset:
                raise ValueError(f"unit {unit!r}: {match.group(1)!r} has an offset")
            power = sign * int(match.group(2) or 1)
            factor *= f**power
            for base, e in exps.items():
                total[base] = total.get(base, 0) + e * power
    return {b: e for b, e in total.items() if e}, factor, 0.0


def unit_element(unit: str) -> Element:
    """The ``<Unit>`` element (with its ``<BaseUnit>``) of a unit string."""
    exps, factor, offset = unit_exponents(unit)
    attrib = {b: str(exps[b]) for b in BASE_UNITS if exps.get(b)}
    if factor != 1.0:
        attrib["factor"] = repr(factor)
    if offset != 0.0:
        attrib["offset"] = repr(offset)
    node = Element("Unit", {"name": unit})
    SubElement(node, "BaseUnit", attrib)
    return node
