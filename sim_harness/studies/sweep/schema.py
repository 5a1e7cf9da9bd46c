"""The sweep file's schema: its keys and sections, the type and allowed values of each, declared
once (:data:`KEYS`, :data:`SECTIONS`, :data:`DISTRIBUTIONS`) and checked in the order declared, the
first problem raised as a :class:`SweepError` that names the file (and the line, :func:`where`),
the key, the value found and what is allowed. :func:`read_sweep` reads a file into a
:class:`Sweep`; :func:`.variables.load_sweep` then checks the swept values against the FMUs'
variables.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...cosim.errors import InputError
from ..scenario import Scenario, load_scenario, read_toml

SCENARIO_KEYS = ("stop_time", "step_size")
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


class SweepError(InputError):
    """A sweep file is invalid (the message names the file, the key and what is allowed)."""


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file (see :mod:`sim_harness.studies.sweep`)."""

    name: str
    path: Path
    scenario: Scenario
    seed: int = 0
    timeout: float = 600.0
    oracle: bool = False
    record: str = "metrics"
    grid: dict[str, list[Any]] = field(default_factory=dict)
    draws: int = 1
    random: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    same: dict[str, str] = field(default_factory=dict)
    description: str = ""

    @property
    def swept(self) -> list[str]:
        """Every parameter a run sets beyond the scenario (columns of metrics.parquet)."""
        return [*self.grid, *self.random, *self.same]


# ------------------------------------------------------------------ the types of values


@dataclass(frozen=True)
class Value:
    """A type of value: what is allowed, in the words of the messages, and its test."""

    allowed: str
    test: Callable[[Any], Any]


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _integer(low: int) -> Callable[[Any], bool]:
    return lambda value: isinstance(value, int) and not isinstance(value, bool) and value >= low


def _scalar(value: Any) -> bool:
    return isinstance(value, (bool, int, float, str))


SECONDS = Value("a number of seconds in (0, inf)", lambda v: _number(v) and 0 < v < math.inf)


@dataclass(frozen=True)
class Key:
    """A key of the file (or of a section's own, as ``[random] draws``): its type, its default
    and how its value is read (``read(sweep_path, value)``)."""

    name: str
    value: Value
    default: Any = None  # (None: required, as no test passes it)
    read: Callable[[Path, Any], Any] = lambda _path, value: value
    found: bool = True  # the message quotes the value found

    def parse(self, path: Path, table: dict[str, Any], section: str | None = None) -> Any:
        value = table.get(self.name, self.default)
        if not self.value.test(value):
            label = f"'{self.name}'" if section is None else f"[{section}] {self.name}"
            found = f", found {value!r}" if self.found else ""
            raise SweepError(f"{path}: {label} must be {self.value.allowed}{found}")
        return self.read(path, value)


def _scenario(path: Path, relative: str) -> Scenario:
    """The scenario the sweep runs, relative to the sweep file; it must score estimates."""
    scenario = load_scenario(path.parent / relative)
    if scenario.metrics is None or not scenario.metrics.estimates:
        raise SweepError(f"{path}: scenario {scenario.path} has no [metrics.estimates]: a sweep scores estimates")
    return scenario


#: The top-level keys, checked in this order (the scenario is read when its key is).
KEYS = (
    Key("name", Value("a string of [A-Za-z0-9_-]+", lambda v: isinstance(v, str) and _NAME.match(v))),
    Key("scenario", Value("the path of a scenario file, relative to the sweep file", lambda v: isinstance(v, str)),
        read=_scenario, found=False),
    Key("seed", Value("an integer >= 0", _integer(0)), default=0),
    Key("timeout", SECONDS, default=600.0, read=lambda _path, v: float(v)),
    Key("oracle", Value("true or false", lambda v: isinstance(v, bool)), default=False),
    Key("record", Value("'metrics' or 'scenario'", lambda v: v in ("metrics", "scenario")), default="metrics"),
    Key("description", Value("text", lambda v: True), default="", read=lambda _path, v: str(v)),
)

# ------------------------------------------------------------------ the sections


#: ``{ distribution = [a, b] }``: what ``a`` and ``b`` are, and the test of them.
DISTRIBUTIONS = {"integers": "[low, high)", "uniform": "[low, high)", "normal": "[mean, std]"}
_VALID_ARGS = {"integers": lambda lo, hi: lo < hi, "uniform": lambda lo, hi: lo < hi,
               "normal": lambda lo, hi: hi >= 0}


@dataclass(frozen=True)
class Entry:
    """Where an entry ``name = value`` of a section is: the file, its text (for the line) and the section."""

    path: Path
    text: str
    section: str
    key: str


def where(path: Path, text: str, section: str, key: str) -> str:
    """``path:line`` of ``key`` in the TOML table ``[section]`` of ``text`` (``path`` if not found)."""
    table = None
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("[") and not stripped.startswith("[["):
            table = stripped[1:stripped.find("]")].strip()
            continue
        if table == section:
            m = re.match(r"""\s*("[^"]*"|'[^']*'|[A-Za-z0-9_.-]+)\s*=""", line)
            if m and m.group(1).strip("\"'") == key:
                return f"{path}:{number}"
    return str(path)


def _grid_values(at: Entry, values: Any) -> list[Any]:
    """``name = [values]``: a non-empty list of scalars (of seconds for stop_time, step_size)."""
    if not isinstance(values, list) or not values or not all(_scalar(v) for v in values):
        raise SweepError(f"{at.path}: [grid] {at.key} must be a non-empty list of numbers, booleans or strings")
    for value in values if at.key in SCENARIO_KEYS else ():
        if not SECONDS.test(value):
            raise SweepError(f"{at.path}: [grid] {at.key} = {value!r} ({type(value).__name__}): allowed "
                             f"{SECONDS.allowed}")
    return values


def _draw(at: Entry, spec: Any) -> tuple[str, float, float]:
    """``name = { distribution = [a, b] }``: one of :data:`DISTRIBUTIONS`, two finite numbers in
    its order; an integers draw must have an integer to draw."""
    ok = isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in DISTRIBUTIONS
    if ok:
        (dist, args), = spec.items()
        ok = isinstance(args, list) and len(args) == 2 and all(_number(a) and math.isfinite(a) for a in args)
    if not ok:
        raise SweepError(f"{at.path}: [random] {at.key} must be one of "
                         + ", ".join(f"{{ {d} = {a} }}" for d, a in DISTRIBUTIONS.items()) + f", found {spec!r}")
    lo, hi = float(args[0]), float(args[1])
    if not _VALID_ARGS[dist](lo, hi):
        raise SweepError(f"{at.path}: [random] {at.key} = {{ {dist} = {args} }}: allowed {DISTRIBUTIONS[dist]} "
                         "with low < high (normal: std >= 0)")
    if dist == "integers" and not math.ceil(lo) < math.ceil(hi):
        raise SweepError(f"{where(at.path, at.text, 'random', at.key)}: [random] {at.key} = {{ {dist} = {args} }}: "
                         "no integer lies in [low, high): allowed [low, high) with an integer in it")
    return dist, lo, hi


def _source(at: Entry, source: Any) -> str:
    """``name = "another.parameter"``."""
    if not isinstance(source, str):
        raise SweepError(f"{at.path}: [same] {at.key} must name another parameter, found {source!r}")
    return source


@dataclass(frozen=True)
class Section:
    """A table of the file: its own keys, then entries ``component.variable = value`` (or a
    scenario key) each read by ``entry``."""

    name: str
    allowed: str
    entry: Callable[[Entry, Any], Any]
    keys: tuple[Key, ...] = ()

    def parse(self, path: Path, text: str, raw: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """(its own keys' values, its entries') of the file's table ``raw``."""
        table = raw.get(self.name, {})
        if not isinstance(table, dict):
            raise SweepError(f"{path}: '{self.name}' must be a table of {self.allowed}, found {table!r}")
        entries = {k: v for k, v in table.items() if k not in {key.name for key in self.keys}}
        own = {key.name: key.parse(path, table, self.name) for key in self.keys}
        for name in entries:
            if not isinstance(name, str) or not (name in SCENARIO_KEYS or re.fullmatch(r"[A-Za-z_]\w*\.\w+", name)):
                raise SweepError(f"{path}: [{self.name}] name {name!r}: allowed 'component.variable' or one of "
                                 f"{', '.join(SCENARIO_KEYS)}")
            entries[name] = self.entry(Entry(path, text, self.name, name), entries[name])
        return own, entries


#: The sections, checked in this order after the keys.
SECTIONS = (
    Section("grid", "'component.variable' = [values]", _grid_values),
    Section("random", "draws = N and 'component.variable' = { distribution = [a, b] }", _draw,
            keys=(Key("draws", Value("an integer >= 1", _integer(1)), default=1),)),
    Section("same", "'component.variable' = 'another.parameter'", _source),
)
_ALLOWED_KEYS = {key.name for key in KEYS} | {section.name for section in SECTIONS}


def read_sweep(path: str | Path) -> tuple[Sweep, str]:
    """The sweep file ``path`` read and checked against this schema, and its text (for the lines
    of later messages); :func:`.variables.load_sweep` then checks its values against the FMUs.
    Raises :class:`SweepError` (or the scenario's ScenarioError)."""
    path = Path(path)
    text, raw = read_toml(path, SweepError, f"{path}: no such sweep file")
    unknown = sorted(set(raw) - _ALLOWED_KEYS)
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {', '.join(unknown)}: allowed {', '.join(sorted(_ALLOWED_KEYS))}")
    values = {key.name: key.parse(path, raw) for key in KEYS}
    sections = {section.name: section.parse(path, text, raw) for section in SECTIONS}
    (_, grid), (own, random), (_, same) = sections["grid"], sections["random"], sections["same"]
    twice = sorted((set(grid) & set(random)) | (set(same) & (set(grid) | set(random))))
    if twice:
        raise SweepError(f"{path}: {', '.join(twice)} swept in more than one of "
                         + ", ".join(f"[{section.name}]" for section in SECTIONS))
    return Sweep(path=path, grid=grid, random=random, same=same, draws=own["draws"], **values), text
