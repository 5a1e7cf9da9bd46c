"""The swept values against the FMUs' variables: every swept name is a parameter (or input) of
the scenario's FMUs and every value (grid, draws, [same] sources) is of its type and, for the
draws, in its declared range. Refused when the sweep file is read (:func:`load_sweep`: the
schema's checks, then :func:`check_types`), with the file, the key and the value, rather than in
every run or after the planning.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

from ..scenario import Scenario
from .schema import SCENARIO_KEYS, Sweep, SweepError, read_sweep, where

_ALLOWED = {"Real": "a number", "Integer": "an integer", "Enumeration": "an integer", "Boolean": "true or false",
            "String": "a string"}
#: the bounds numpy's ``Generator.integers`` draws int64 values between: [low, high)
_INT64 = (-(2**63), 2**63)


def _draw_problem(dist: str, lo: float, hi: float, seconds: bool) -> str | None:
    """What numpy cannot draw from ``{ dist = [lo, hi] }`` whatever the variable (None if it can):
    integers beyond int64, uniform draws over a width past the largest float; for ``stop_time`` /
    ``step_size`` (``seconds``), a draw that is not > 0."""
    if dist == "integers":
        low, high = math.ceil(lo), math.ceil(hi)
        if low < _INT64[0] or high > _INT64[1]:
            return (f"integers up to {high - 1:.4g}: allowed low >= -2**63 and high <= 2**63 "
                    "(the 64-bit integers numpy draws)")
    elif dist == "uniform" and not math.isfinite(hi - lo):
        return f"a width of {hi - lo:g}: allowed high - low below {sys.float_info.max:.4g} (the largest float)"
    if seconds and not lo > 0:
        return f"draws {lo:g} s or less: allowed a number of seconds in (0, inf)"
    return None


def _draw_ends(dist: str, lo: float, hi: float) -> list[tuple[str, Any]]:
    """``(which, value)``: the values a draw must be able to take: the lowest and the highest of
    integers and uniform draws (high excluded), the mean of a normal one (whose tails reach
    every value: a tail draw outside the range fails its run)."""
    if dist == "integers":
        return [("lowest", math.ceil(lo)), ("highest", math.ceil(hi) - 1)]
    if dist == "uniform":
        return [("lowest", lo), ("highest, just below high,", math.nextafter(hi, lo))]
    return [("mean", lo)]


def _a(word: str) -> str:
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def _spec_text(spec: tuple[str, float, float]) -> str:
    return f"{{ {spec[0]} = [{spec[1]:g}, {spec[2]:g}] }}"


def _variables(path: Path, scenario: Scenario) -> dict[str, tuple[Any, str]]:
    """``component.variable`` -> (fmpy variable, model name), for the scenario's system."""
    from ...cosim.fmus import read_fmu_description
    from ...cosim.ssp import load_system

    out: dict[str, tuple[Any, str]] = {}
    with load_system(scenario.system, check_fmus=False) as system:
        for c in system.components:
            md, problem_text = read_fmu_description(c.fmu)
            if md is None:
                raise SweepError(f"{path}: {problem_text} (build the FMUs: make fmus)")
            out.update({f"{c.name}.{v.name}": (v, md.modelName) for v in md.modelVariables})
    return out


class _Variables:
    """The checks of one sweep file's values against its scenario's variables."""

    def __init__(self, path: Path, text: str, scenario: Scenario) -> None:
        self.path, self.text, self.scenario = path, text, scenario
        self.variables = _variables(path, scenario)

    def variable(self, section: str, key: str):
        """(fmpy variable, model name) of a swept parameter (None for a scenario key)."""
        if key in SCENARIO_KEYS:
            return None
        found = self.variables.get(key)
        if found is None:
            components = sorted({k.split(".", 1)[0] for k in self.variables})
            raise SweepError(f"{self.path}: [{section}] {key}: the scenario's system {self.scenario.system} has no "
                             f"such variable (components: {', '.join(components)})")
        v, model = found
        if v.causality not in ("parameter", "input") or v.variability == "constant":
            raise SweepError(f"{self.path}: [{section}] {key}: {_a(v.causality)} of {model}, not a parameter: "
                             "allowed a parameter or an input")
        return found

    def value(self, section: str, key: str, found, value: Any) -> None:
        """``value`` is of the variable's type."""
        from ...cosim.system import coerce

        if found is None:
            return
        v, model = found
        try:
            coerce(v, value)
        except ValueError as exc:
            raise SweepError(f"{self.path}: [{section}] {key} = {value!r}: {exc}: allowed "
                             f"{_ALLOWED.get(v.type, v.type)} ({key} is {_a(v.type)} {v.causality} of {model})"
                             ) from None

    def draws(self, section: str, key: str, found, spec: tuple[str, float, float], drawn: str) -> None:
        """The draws of ``spec`` are values of the variable's type, their ends in its declared range."""
        from ...cosim.limits import check_range
        from ...cosim.system import coerce

        if found is None:
            return
        v, model = found
        dist = spec[0]
        if not (v.type == "Real" or (dist == "integers" and v.type in ("Integer", "Enumeration"))):
            allowed = "{ integers = [low, high) }" if v.type in ("Integer", "Enumeration") else "no distribution"
            raise SweepError(f"{self.path}: [{section}] {key}: {dist} draws are not values of {_a(v.type)} "
                             f"{v.causality} of {model}: allowed {allowed}")
        for which, value in _draw_ends(*spec):
            try:
                check_range(v, coerce(v, value))
            except ValueError as exc:
                raise SweepError(
                    f"{where(self.path, self.text, section, key)}: [{section}] {key}: the {which} draw of {drawn}, "
                    f"{value!r}: {exc}{'' if 'allowed' in str(exc) else f': allowed {_ALLOWED.get(v.type, v.type)}'} "
                    f"({key} is {_a(v.type)} {v.causality} of {model})") from None

    def repeats(self, key: str, found, values: list[Any]) -> None:
        """No value twice in a grid (as the variable's type: 1 and 1.0 are one Real)."""
        from ...cosim.system import coerce

        first: dict[Any, int] = {}
        for i, value in enumerate(values, 1):
            same_value = float(value) if found is None else coerce(found[0], value)
            if same_value in first:
                j = first[same_value]
                twice = (f"{value!r} twice" if values[j - 1] == value and type(values[j - 1]) is type(value) else
                         f"{values[j - 1]!r} and {value!r}, one value")
                raise SweepError(f"{where(self.path, self.text, 'grid', key)}: [grid] {key} lists {twice} (values "
                                 f"{j} and {i} of {len(values)}): every run would be made twice, with one run id; "
                                 "allowed: distinct values (remove the repeat)")
            first[same_value] = i


def check_types(path: Path, text: str, scenario: Scenario, grid: dict[str, list[Any]],
                random: dict[str, tuple[str, float, float]], same: dict[str, str]) -> None:
    """Every swept name is a parameter of the scenario's FMUs and every value (grid, draws,
    [same] sources) is of its type; no grid lists a value twice (each would be the same run, of
    the same run id); every draw's ends (:func:`_draw_ends`) are of the type and in the range
    the FMU declares. (A grid value of the right type outside the declared range fails its own
    run, recorded with the range; a draw's ends are checked, as which runs would fail is left to
    chance.)"""
    check = _Variables(path, text, scenario)
    for key, values in grid.items():
        found = check.variable("grid", key)
        for value in values:
            check.value("grid", key, found, value)
        check.repeats(key, found, values)
    for key, spec in random.items():
        check.draws("random", key, check.variable("random", key), spec, _spec_text(spec))
        problem_text = _draw_problem(*spec, key in SCENARIO_KEYS)
        if problem_text:
            raise SweepError(f"{where(path, text, 'random', key)}: [random] {key} = {_spec_text(spec)}: "
                             f"{problem_text}")
    for key, source in same.items():
        found = check.variable("same", key)
        if source in grid:
            for value in grid[source]:
                check.value("same", key, found, value)
        elif source in random:
            spec = random[source]
            check.draws("same", key, found, spec, f"{source} ({_spec_text(spec)})")
        elif source in scenario.overrides:
            check.value("same", key, found, scenario.overrides[source])
        else:
            raise SweepError(f"{path}: [same] {key} = {source!r}: {source} is neither swept nor set by the scenario")


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file: its keys and sections (:func:`.schema.read_sweep`), then its
    values against the FMUs' variables (:func:`check_types`). Raises :class:`SweepError` (or the
    scenario's ScenarioError)."""
    sweep, text = read_sweep(path)
    check_types(sweep.path, text, sweep.scenario, sweep.grid, sweep.random, sweep.same)
    return sweep
