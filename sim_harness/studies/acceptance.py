"""Acceptance criteria of a scenario: what must hold for its estimates, judged on a run.

A scenario's ``[acceptance]`` table (see :mod:`sim_harness.studies.scenario`)::

    [acceptance]
    "fusion.rmse" = 0.8                         # an upper bound, in the metric's unit (N.m)
    "fusion.max_error" = 3.0
    "fusion.lag_ms" = { min = -20.0, max = 40.0 }   # a range (either end may be left out)
    "grip.max_error" = 0.25                     # the grip output against its truth (unit 1)
    lowest = { estimate = "fusion", among = ["dr", "do"], metrics = ["rmse", "max_error"] }

A bound names ``estimate.metric``: the estimate one of ``[metrics.estimates]`` (or ``grip``, the
pair ``[metrics] grip_estimate`` / ``grip_truth``), the metric one of :data:`METRICS` (``grip``:
:data:`GRIP_METRICS`); a bound holds when ``min <= value <= max``. ``lowest`` holds when the
estimate's metric is strictly below each of the others' in every metric listed. Every name and
value is checked when the file is loaded: a mistake is a :class:`ScenarioError` naming the file,
the line and what is allowed. :func:`judge` turns a run's metrics into one :class:`Verdict` per
criterion and metric; a metric the run could not compute (an undefined lag) fails its bound.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: metrics of :func:`sim_harness.studies.metrics.evaluate` a bound may name, with their units
METRICS = {"rmse": "N.m", "max_error": "N.m", "amplitude_error": "N.m", "lag_ms": "ms", "lag_percent": "%"}
#: metrics of the grip output against its truth (unit 1)
GRIP_METRICS = {"rmse": "1", "max_error": "1"}
#: the metrics a ``lowest`` relation may compare (where lower is better)
RANKED_METRICS = ("rmse", "max_error", "amplitude_error")
GRIP = "grip"


@dataclass(frozen=True)
class Criterion:
    """One criterion: a bound (``low <= estimate.metric <= high``) or a relation (``estimate``
    lowest of ``among`` in ``metric``); ``line`` is its line in the scenario file."""

    kind: str  # "bound", "lowest" or "tube" (a recorded signal against its stored reference)
    estimate: str
    metric: str
    line: int
    low: float = -math.inf
    high: float = math.inf
    among: tuple[str, ...] = ()

    @property
    def text(self) -> str:
        if self.kind == "tube":
            return f"{self.estimate} within the reference's tube"
        if self.kind == "lowest":
            return f"{self.estimate} lowest {self.metric} of {', '.join((self.estimate, *self.among))}"
        unit = (GRIP_METRICS if self.estimate == GRIP else METRICS)[self.metric]
        unit = "" if unit == "1" else f" {unit}"  # (the grip's unit is 1)
        if math.isinf(self.low):
            return f"{self.estimate}.{self.metric} <= {self.high:g}{unit}"
        if math.isinf(self.high):
            return f"{self.estimate}.{self.metric} >= {self.low:g}{unit}"
        return f"{self.low:g} <= {self.estimate}.{self.metric} <= {self.high:g}{unit}"


@dataclass(frozen=True)
class Verdict:
    """A criterion judged on a run: ``measured`` is the value (for ``lowest``: the estimate's),
    ``bound`` what it was held to, in words."""

    criterion: Criterion
    passed: bool
    measured: float | None
    bound: str


def _line_of(text: str, key: str) -> int:
    """The line (1-based) of ``key`` inside the file's ``[acceptance]`` table (0 if not found)."""
    inside = False
    pattern = re.compile(rf'^\s*("{re.escape(key)}"|\'{re.escape(key)}\'|{re.escape(key)})\s*=')
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("["):
            inside = stripped.split("#", 1)[0].strip() == "[acceptance]"
            continue
        if inside and pattern.match(line):
            return number
    return 0


def _number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def parse_acceptance(path: Path, text: str, table: Any, estimates: Sequence[str], *, grip: bool,
                     frequency: bool, error) -> tuple[Criterion, ...]:
    """The criteria of an ``[acceptance]`` table; ``estimates`` are the scenario's estimate names,
    ``grip`` whether it names a grip estimate and truth, ``frequency`` whether it has a sine
    frequency (``lag_percent``). ``error(message)`` makes the exception raised."""
    if not isinstance(table, dict) or not table:
        raise error(f"{path}: [acceptance] must be a table of criteria (see the scenario docs), got {table!r}")
    names = [*estimates, *([GRIP] if grip else [])]
    criteria: list[Criterion] = []
    for key, value in table.items():
        line = _line_of(text, key)
        where = f"{path}:{line}: [acceptance] '{key}'" if line else f"{path}: [acceptance] '{key}'"
        if key == "lowest":
            criteria += _lowest(where, line, value, estimates, error)
            continue
        estimate, dot, metric = key.partition(".")
        if not dot or estimate not in names:
            allowed = ", ".join(names) if names else "none: the scenario has no [metrics.estimates]"
            raise error(f"{where}: the estimate must be one of {allowed} (as 'estimate.metric'), or the "
                        "key 'lowest'")
        allowed_metrics = GRIP_METRICS if estimate == GRIP else METRICS
        if metric not in allowed_metrics:
            raise error(f"{where}: the metric must be one of {', '.join(allowed_metrics)}, got {metric!r}")
        if metric == "lag_percent" and not frequency:
            raise error(f"{where}: lag_percent needs [metrics] frequency (a sine test)")
        if _number(value):
            low, high = -math.inf, float(value)
        elif isinstance(value, dict) and value and set(value) <= {"min", "max"} \
                and all(_number(v) for v in value.values()):
            low, high = float(value.get("min", -math.inf)), float(value.get("max", math.inf))
            if low > high:
                raise error(f"{where}: min = {low:g} is above max = {high:g}")
        else:
            raise error(f"{where}: the bound must be a finite number (an upper bound, "
                        f"{allowed_metrics[metric]}) or a table {{ min = ..., max = ... }}, got {value!r}")
        criteria.append(Criterion("bound", estimate, metric, line, low, high))
    return tuple(criteria)


def _lowest(where: str, line: int, value: Any, estimates: Sequence[str], error) -> list[Criterion]:
    keys = {"estimate", "among", "metrics"}
    if not isinstance(value, dict) or set(value) != keys:
        raise error(f"{where}: must be a table {{ estimate = \"...\", among = [...], metrics = [...] }} "
                    f"with exactly the keys {', '.join(sorted(keys))}, got {value!r}")
    estimate, among, metrics = value["estimate"], value["among"], value["metrics"]
    for name in [estimate, *(among if isinstance(among, list) else [among])]:
        if not isinstance(name, str) or name not in estimates:
            raise error(f"{where}: {name!r} is not an estimate of [metrics.estimates] "
                        f"(allowed: {', '.join(estimates)})")
    if not isinstance(among, list) or not among or estimate in among or len(set(among)) != len(among):
        raise error(f"{where}: among must be a list of other estimates, each once, got {among!r}")
    if not isinstance(metrics, list) or not metrics or not all(m in RANKED_METRICS for m in metrics) \
            or len(set(metrics)) != len(metrics):
        raise error(f"{where}: metrics must be a list of {', '.join(RANKED_METRICS)}, each once, got {metrics!r}")
    return [Criterion("lowest", estimate, m, line, among=tuple(among)) for m in metrics]


def judge(criteria: Sequence[Criterion], rows: Mapping[str, Mapping[str, Any]],
          grip: Mapping[str, float] | None = None) -> list[Verdict]:
    """Each criterion on a run's metrics: ``rows`` maps an estimate to its metrics row
    (:func:`sim_harness.studies.metrics.evaluate`), ``grip`` the grip metrics."""
    verdicts = []
    for c in criteria:
        source = (grip or {}) if c.estimate == GRIP else rows.get(c.estimate, {})
        value = source.get(c.metric)
        value = None if value is None or not math.isfinite(float(value)) else float(value)
        if c.kind == "bound":
            ok = value is not None and c.low <= value <= c.high
            bound = c.text.replace(f"{c.estimate}.{c.metric}", "value")
        else:
            others = {o: rows.get(o, {}).get(c.metric) for o in c.among}
            ok = value is not None and all(v is not None and value < float(v) for v in others.values())
            bound = "below " + ", ".join(f"{o} {float(v):.4g}" if v is not None else f"{o} -"
                                         for o, v in others.items())
        verdicts.append(Verdict(c, ok, value, bound))
    return verdicts
