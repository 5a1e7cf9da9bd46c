"""Write ``csrc/sbw_plant_constants.h``: the numbers and layouts the plant's C code takes from Python.

The vehicle plant exists in Python (the reference) and in C (``vehicle_models/csrc``: the
compiled kernel of the Python plant and the native plant FMU). So that the C code never retypes
a number the Python declares, this module writes them into a generated header:

- the module constants of the equations (``MIN_SLIP_SPEED``, ``_EPS_FORCE``, ``2 / pi``, the road's
  point-count limits, ...), as the shortest decimal that reads back as the same double;
- the layouts of the state vector (:data:`vehicle_models.vehicle.STATE_NAMES`) and of the tire's
  constant vector (:data:`vehicle_models.tire.TIRE_K_NAMES`) as named index macros;
- the parameters of ``VehiclePlant.fmu`` (every field of the parameter dataclasses, in the FMU's
  order, with its type and allowed range as the Python words it) as X-macros, from which
  ``sbw_vehicle_plant.h`` declares its parameter struct and ``sbw_vehicle_plant.c`` checks ranges;
- the tire coefficients with what ``read_tir`` does when a TIR file omits one, and the units a
  TIR file may declare.

The header is committed (pip's isolated build of the extension cannot import numpy, which these
modules need); ``tests/test_native_vehicle.py`` checks that it is current. After changing a
declaration, rewrite it with::

    sbw-fusion plant-constants

(The header's own comment still names ``python -m vehicle_models.csrc_gen``: that text is part
of the native plant FMU's sources, and so of its GUID and of the calibration's inputs key; it
changes with the next recalibration.)
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

HEADER = Path(__file__).resolve().parent / "csrc" / "sbw_plant_constants.h"


def _c_double(value: float) -> str:
    """A C literal of the double ``value``: Python's repr, the shortest decimal that reads back
    as the same double (C's strtod and the compiler round decimals correctly)."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{value!r} has no C literal here (no infinite or NaN constants)")
    text = repr(value)
    return text if any(c in text for c in ".en") else text + ".0"


def _c_string(text: str) -> str:
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= ord(ch) < 127:
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def _macro(name: str) -> str:
    return name.upper()


def _parameter_sets() -> list[tuple[str, type, str]]:
    """(group, dataclass, name prefix) of VehiclePlant.fmu's parameters, in the FMU's order
    (fmu_src/models/vehicle_plant.py: VehiclePlant.define_variables)."""
    from vehicle_models.plant import PlantSettings
    from vehicle_models.road import RoadParameters
    from vehicle_models.sensors import VehicleSensorParameters
    from vehicle_models.steering import KingpinGeometry, SteeringLinkage
    from vehicle_models.tire import MagicFormulaTire
    from vehicle_models.vehicle import VehicleParameters

    return [("VEHICLE", VehicleParameters, ""), ("LINKAGE", SteeringLinkage, ""),
            ("KINGPIN", KingpinGeometry, ""), ("ROAD", RoadParameters, ""),
            ("SENSORS", VehicleSensorParameters, ""), ("SETTINGS", PlantSettings, ""),
            ("TIRE", MagicFormulaTire, "tire_")]


def _range(field: dataclasses.Field) -> tuple[str, str]:
    """(X-macro kind, the range arguments) of a parameter field:
    ``has_low, low, low_open, has_high, high, high_open, "allowed"``."""
    from sbw_common.params import allowed_range

    meta = field.metadata
    kind = {"float": "REAL", "int": "INTEGER", "str": "STRING"}.get(
        field.type if isinstance(field.type, str) else field.type.__name__)
    if kind is None:
        raise TypeError(f"parameter {field.name}: type {field.type!r} has no C form here")
    low, high, low_open, high_open = meta["low"], meta["high"], meta["low_open"], meta["high_open"]
    choices = meta.get("choices")
    if choices is not None:
        # a discrete parameter: C checks the interval, which must then hold exactly the choices
        if kind != "INTEGER" or list(choices) != list(range(min(choices), max(choices) + 1)):
            raise ValueError(f"parameter {field.name}: choices {choices!r} are not consecutive integers")
        low, high, low_open, high_open = min(choices), max(choices), False, False
    args = (f"{int(low is not None)}, {_c_double(0.0 if low is None else low)}, {int(bool(low_open))}, "
            f"{int(high is not None)}, {_c_double(0.0 if high is None else high)}, {int(bool(high_open))}, "
            f"{_c_string(allowed_range(meta))}")
    return kind, args


def _x_macro(name: str, params: str, rows: list[str], doc: str) -> list[str]:
    lines = [f"/* {doc} */", f"#define {name}({params}) \\"]
    lines += [f"    {row} \\" for row in rows[:-1]] + [f"    {rows[-1]}", ""]
    return lines


def generate() -> str:
    """The text of ``sbw_plant_constants.h``."""
    from sbw_common.params import parameter_fields
    from vehicle_models import plant, road, tire, vehicle

    out = [
        "/* Generated by vehicle_models/csrc_gen.py from the Python declarations: do not edit.",
        " * Rewrite it with `python -m vehicle_models.csrc_gen` after changing one of them",
        " * (tests/test_native_vehicle.py checks that it is current). */",
        "#ifndef SBW_PLANT_CONSTANTS_H",
        "#define SBW_PLANT_CONSTANTS_H",
        "",
        "/* --- module constants of the equations */",
    ]
    constants = [
        ("SBW_MIN_SLIP_SPEED", vehicle.MIN_SLIP_SPEED, "vehicle.MIN_SLIP_SPEED, m/s"),
        ("SBW_MIN_RELAXATION_LENGTH", vehicle.MIN_RELAXATION_LENGTH, "vehicle.MIN_RELAXATION_LENGTH, m"),
        ("SBW_BRAKE_SHARE_FRONT", vehicle.BRAKE_SHARE_FRONT, "vehicle.BRAKE_SHARE_FRONT"),
        ("SBW_EPS_FORCE", tire._EPS_FORCE, "tire._EPS_FORCE, N"),
        ("SBW_EPS_STIFF", tire._EPS_STIFF, "tire._EPS_STIFF, N/rad"),
        ("SBW_TWO_OVER_PI", tire._TWO_OVER_PI, "tire._TWO_OVER_PI = 2 / pi"),
        ("SBW_STEP_COUNT_SLACK", plant.STEP_COUNT_SLACK, "plant.STEP_COUNT_SLACK"),
    ]
    out += [f"#define {name} {_c_double(value)} /* {doc} */" for name, value, doc in constants]
    out += [f"#define SBW_ROAD_MIN_POINTS {road._MIN_POINTS}L /* road._MIN_POINTS */",
            f"#define SBW_ROAD_MAX_POINTS {road._MAX_POINTS}L /* road._MAX_POINTS */", ""]

    out += ["/* --- the state vector: vehicle.STATE_NAMES */",
            f"#define SBW_VEHICLE_N_STATES {len(vehicle.STATE_NAMES)}"]
    out += [f"#define SBW_X_{_macro(name)} {i}" for i, name in enumerate(vehicle.STATE_NAMES)]
    out += ["", "/* --- MagicFormulaTire._k: tire.TIRE_K_NAMES */",
            f"#define SBW_TIRE_K_COUNT {len(tire.TIRE_K_NAMES)}"]
    out += [f"#define SBW_TIRE_K_{_macro(name)} {i}" for i, name in enumerate(tire.TIRE_K_NAMES)]
    out.append("")

    # the parameters of VehiclePlant.fmu, one X-macro per dataclass (its checks run in this order)
    groups = []
    for group, cls, prefix in _parameter_sets():
        rows = []
        for f in parameter_fields(cls):
            kind, args = _range(f)
            rows.append(f"{kind}({prefix}{f.name}, {args})")
        macro = f"SBW_PARAMS_{group}"
        groups.append(macro)
        what = f"{prefix + '* ' if prefix else ''}fields of {cls.__module__}.{cls.__name__}"
        out += _x_macro(macro, "REAL, INTEGER", rows,
                        f"{what}: KIND(name, has_low, low, low_open, has_high, high, high_open, allowed)")
    out += ["/* every parameter of VehiclePlant.fmu, in its order; tire_file last (a String) */",
            "#define SBW_VEHICLE_PLANT_PARAMETERS(REAL, INTEGER, STRING) \\"]
    out += [f"    {macro}(REAL, INTEGER) \\" for macro in groups] + ["    STRING(tire_file)", ""]

    # read_tir: what a missing coefficient becomes, and the accepted units
    rows = []
    for f in parameter_fields(tire.MagicFormulaTire):
        if f.name in tire._DEFAULT_ONE:
            missing = "1, 1.0"
        elif f.name in tire._DEFAULT_ZERO:
            missing = "1, 0.0"
        elif f.name in tire._DEFAULT_OTHER:
            missing = f"1, {_c_double(tire._DEFAULT_OTHER[f.name])}"
        else:
            missing = "0, 0.0"
        rows.append(f"X({f.name}, {_c_string(f.name.upper())}, {missing}, {_range(f)[1]})")
    out += _x_macro("SBW_TIR_COEFFICIENTS", "X", rows,
                    "the coefficients of MagicFormulaTire and read_tir: X(field, TIR key, has_default, "
                    "default when the file omits it, has_low, low, low_open, has_high, high, high_open, allowed)")
    rows = [f"X({_c_string(key)}, {_c_string('|'.join(sorted(accepted)))})"
            for key, accepted in tire._SI_UNITS.items()]
    out += _x_macro("SBW_TIR_UNITS", "X", rows,
                    "read_tir: X([UNITS] key, the accepted values, lower case, separated by |)")
    out += ["#endif /* SBW_PLANT_CONSTANTS_H */", ""]
    return "\n".join(out)
