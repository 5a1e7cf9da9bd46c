"""Typed, validated parameter sets with units (shared by the plant models and the estimator).

Every physical constant of the bench lives in a frozen dataclass whose fields are
declared with :func:`quantity`: a default, an SI unit, a one-line meaning and the
allowed range. Validation happens in one place, :func:`validate`, which every
dataclass calls from ``__post_init__``; the FMUs register one FMI parameter per
field (same name, same unit, same default), so a sweep can vary any of them.

This module uses the standard library only, so that an FMU can describe its
variables before numpy is imported (a missing package then becomes a logged
error, never a crash of the host).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ParameterError(ValueError):
    """A parameter value outside its allowed range (or of the wrong type).

    Parameters
    ----------
    name
        The parameter's public name (the FMU variable name).
    value
        The offending value.
    allowed
        Human-readable allowed range, for example ``"(0, inf) kg"``.
    """

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"parameter '{name}' = {value!r} is invalid: allowed {allowed}")


def quantity(
    default: Any,
    unit: str,
    doc: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    choices: tuple[Any, ...] | None = None,
) -> Any:
    """Declare a dataclass field with a unit, a meaning and an allowed range.

    Parameters
    ----------
    default
        Default value (float, int, bool or str).
    unit
        SI unit string as used in FMI ``UnitDefinitions`` (``"1"`` or ``"-"`` for
        dimensionless).
    doc
        One-line meaning, used as the FMU variable description.
    low, high
        Bounds of the allowed range; ``None`` means unbounded.
    low_open, high_open
        Whether the bound itself is excluded.
    choices
        For discrete parameters, the allowed values.
    """
    meta = dict(
        unit=unit,
        doc=doc,
        low=low,
        high=high,
        low_open=low_open,
        high_open=high_open,
        choices=choices,
    )
    return dataclasses.field(default=default, metadata=meta)


def allowed_range(meta: Mapping[str, Any]) -> str:
    """Format the allowed range of a field's metadata, e.g. ``"(0, inf) kg"``."""
    if meta.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo = "-inf" if meta["low"] is None else repr(meta["low"])
    hi = "inf" if meta["high"] is None else repr(meta["high"])
    left = "(" if meta["low"] is None or meta["low_open"] else "["
    right = ")" if meta["high"] is None or meta["high_open"] else "]"
    unit = meta["unit"]
    return f"{left}{lo}, {hi}{right}" + ("" if unit in ("1", "-", "") else f" {unit}")


def check_value(name: str, value: Any, meta: Mapping[str, Any]) -> None:
    """Raise :class:`ParameterError` if ``value`` violates the field's metadata."""
    allowed = allowed_range(meta)
    if meta.get("choices") is not None:
        if value not in meta["choices"]:
            raise ParameterError(name, value, allowed)
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, str):
            return
        raise ParameterError(name, value, allowed)
    if not math.isfinite(value):
        raise ParameterError(name, value, "a finite number in " + allowed)
    lo, hi = meta["low"], meta["high"]
    if lo is not None and (value < lo or (meta["low_open"] and value == lo)):
        raise ParameterError(name, value, allowed)
    if hi is not None and (value > hi or (meta["high_open"] and value == hi)):
        raise ParameterError(name, value, allowed)


def validate(obj: Any, prefix: str = "") -> None:
    """Validate every field of a :func:`quantity` dataclass instance.

    Parameters
    ----------
    obj
        A dataclass instance whose fields were declared with :func:`quantity`.
    prefix
        Prepended to field names in error messages (the FMU's name for them).
    """
    for f in dataclasses.fields(obj):
        if "unit" in f.metadata:
            check_value(prefix + f.name, getattr(obj, f.name), f.metadata)


def parameter_fields(cls: type) -> list[dataclasses.Field]:
    """The :func:`quantity` fields of a parameter dataclass, in declaration order."""
    return [f for f in dataclasses.fields(cls) if "unit" in f.metadata]


def from_mapping(cls: type[T], values: Mapping[str, Any], prefix: str = "") -> T:
    """Build ``cls`` from a mapping; unknown keys and bad types raise ParameterError.

    Integer values are accepted for float fields. ``prefix`` is stripped from the keys
    that carry it and used in error messages.
    """
    known = {f.name: f for f in parameter_fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        name = key[len(prefix):] if prefix and key.startswith(prefix) else key
        if name not in known:
            raise ParameterError(
                prefix + name, value, "a known parameter: " + ", ".join(prefix + k for k in known)
            )
        f = known[name]
        if isinstance(f.default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not type(f.default):
            raise ParameterError(prefix + name, value, f"a {type(f.default).__name__}")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ParameterError as err:
        if prefix and not err.name.startswith(prefix):
            raise ParameterError(prefix + err.name, err.value, err.allowed) from None
        raise


def load_toml(cls: type[T], path: str | Path, table: str | None = None) -> T:
    """Read a parameter set from a TOML file (optionally one table of it)."""
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    if table is not None:
        data = data[table]
    data = {k: v for k, v in data.items() if not isinstance(v, dict)}
    return from_mapping(cls, data)
