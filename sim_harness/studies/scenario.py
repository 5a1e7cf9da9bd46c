"""Scenarios: TOML files naming a system, its parameter changes, the time grid and the seeds.

A scenario file (see ``scenarios/`` for real ones)::

    name = "plant_dlc_mu08"                  # required, [A-Za-z0-9_-]+
    description = "..."
    kind = "example"                         # evaluation | calibration | example
    system = "../systems/sbw_hil.ssd"        # required, relative to this file (.ssd or .ssp)
    stop_time = 8.0                          # s, required
    step_size = 0.001                        # s, default 0.001
    output_interval = 0.01                   # s, a multiple of step_size, default step_size
    algorithm = "gauss-seidel"               # or "jacobi"
    record = ["vehicle.feedback_torque_true"]  # default: every output of every FMU

    [parameters]                             # component.variable = value
    "driver.maneuver" = "dlc"
    vehicle.mu = 0.8                         # (dotted keys and [parameters.vehicle] work too)

    "driver.csv_path" = "traces/steer.csv"   # a *_path or *_file string: relative to this file

    [seeds]                                  # component.variable = integer >= 0
    "vehicle.sensor_seed" = 1

    [metrics]                                # optional
    truth = "vehicle.feedback_torque_true"
    settle_time = 1.0                        # s, excluded from the metrics
    frequency = 1.0                          # Hz, sine tests: lag also in % of the period
    [metrics.estimates]                      # method name = component.variable
    fusion = "estimator.torque_fusion"

    [acceptance]                             # optional: what `sbw-fusion check` holds the run to
    "fusion.rmse" = 0.8                      # N.m, an upper bound (or { min = ..., max = ... })
    lowest = { estimate = "fusion", among = ["dr", "do"], metrics = ["rmse", "max_error"] }

    [regression]                             # optional: the run against a stored result
    file = "reference/run.parquet"           # relative to this file (.parquet or .csv)
    abs_tol = 1e-6                           # and rel_tol, time_tol (s): the tube of
                                             # sim_harness.studies.regression

``[metrics]`` may also name ``grip_estimate`` and ``grip_truth`` (component.variable), the pair a
``grip.rmse`` or ``grip.max_error`` criterion is judged on; :mod:`sim_harness.studies.acceptance`
has the criteria's syntax.

A string parameter whose variable name ends in ``_path`` or ``_file`` (``driver.csv_path``,
``vehicle.tire_file``) names a file: a relative one is taken relative to the scenario file's folder,
so that a scenario runs from any working directory.

Every key is checked: an unknown key or a value of the wrong type is a :class:`ScenarioError`
naming the file, the key, what is allowed and what was found. Whether the components and
variables exist is checked against the system's FMUs before anything is instantiated
(:func:`sim_harness.cosim.master.check_system`), and so are the parameters' values against the
ranges the FMUs declare, and the run's size (the record, rows x columns x 8 bytes, and the step
count) against the limits of :mod:`sim_harness.cosim.limits`: a run over them is refused with
the file, the keys, their values and how to raise the limit (``--max-record-mb``, ``--max-steps``).
"""

from __future__ import annotations

import math
import re
import shutil
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..cosim.errors import InputError
from ..cosim.master import ALGORITHMS

KINDS = ("evaluation", "calibration", "example")
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


class ScenarioError(InputError):
    """A scenario file is invalid (message names the file, the key and the allowed values)."""


@dataclass(frozen=True)
class MetricsSpec:
    """Which recorded signal is the truth, which are estimates, and the evaluation window."""

    truth: str
    estimates: dict[str, str] = field(default_factory=dict)
    settle_time: float = 0.0
    frequency: float | None = None
    grip_estimate: str | None = None
    grip_truth: str | None = None


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file (see the module docstring for the keys and their units)."""

    name: str
    path: Path
    system: Path
    stop_time: float
    step_size: float = 1e-3
    output_interval: float | None = None
    algorithm: str = "gauss-seidel"
    description: str = ""
    kind: str = "example"
    record: tuple[str, ...] | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    seeds: dict[str, int] = field(default_factory=dict)
    metrics: MetricsSpec | None = None
    acceptance: tuple = ()  # of sim_harness.studies.acceptance.Criterion
    regression: Any = None  # sim_harness.studies.regression.RegressionSpec

    @property
    def overrides(self) -> dict[str, Any]:
        """Parameters and seeds together, as the master takes them."""
        return {**self.parameters, **self.seeds}


_TOP = {
    "name": "a name of letters, digits, '_' and '-'",
    "description": "a string",
    "kind": f"one of {', '.join(KINDS)}",
    "system": "a path to an .ssd or .ssp file, relative to the scenario file",
    "stop_time": "a number of seconds > 0",
    "step_size": "a number of seconds > 0",
    "output_interval": "a number of seconds > 0 (a multiple of step_size)",
    "algorithm": f"one of {', '.join(ALGORITHMS)}",
    "record": "a list of 'component.variable' strings",
    "parameters": "a table of component.variable = number, boolean or string",
    "seeds": "a table of component.variable = integer >= 0",
    "metrics": "a table with truth, estimates, settle_time, frequency, grip_estimate, grip_truth",
    "acceptance": "a table of criteria: 'estimate.metric' = bound, and lowest = { ... }",
    "regression": "a table with file, signals, abs_tol, rel_tol, time_tol",
}
_REGRESSION = {
    "file": "a path to a .parquet or .csv result file, relative to the scenario file",
    "signals": "a list of 'component.variable' strings",
    "abs_tol": "a number >= 0 (in each signal's unit)",
    "rel_tol": "a number >= 0",
    "time_tol": "a number of seconds >= 0",
}
_METRICS = {
    "truth": "a 'component.variable' string",
    "estimates": "a table of method = 'component.variable'",
    "settle_time": "a number of seconds >= 0",
    "frequency": "a number of hertz > 0",
    "grip_estimate": "a 'component.variable' string (the grip output)",
    "grip_truth": "a 'component.variable' string (the grip output's truth)",
}


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _file_parameter(path: Path, key: str, value: Any) -> Any:
    """A ``*_path``/``*_file`` string parameter resolved against the scenario's folder (others as they are)."""
    if isinstance(value, str) and value and key.endswith(("_path", "_file")) and not Path(value).is_absolute():
        return str((path.parent / value).resolve())
    return value


def read_toml(path: Path, error: type[InputError], missing: str) -> tuple[str, dict[str, Any]]:
    """The text and the table of the TOML file ``path``; ``error(missing)`` if it does not exist,
    ``error`` naming the file and the parser's message if it is not valid TOML, not UTF-8 (what
    TOML allows) or cannot be read."""
    try:
        text = path.read_text(encoding="utf-8")
        return text, tomllib.loads(text)
    except FileNotFoundError:
        raise error(missing) from None
    except UnicodeDecodeError as exc:
        line = exc.object[:exc.start].count(b"\n") + 1
        raise error(f"{path}:{line}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start}): "
                    "allowed a TOML file in UTF-8") from None
    except OSError as exc:
        raise error(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file.

    Raises
    ------
    ScenarioError
        Unreadable TOML, a missing required key, an unknown key or a value of the wrong type.
    """
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {path} does not exist")
    text, raw = read_toml(path, ScenarioError, f"scenario file {path} does not exist")

    def fail(key: str, allowed: str, value: Any = None, what: str = "") -> ScenarioError:
        found = f", got {type(value).__name__} {value!r}" if value is not None else ""
        return ScenarioError(f"{path}: {what or 'key'} '{key}' must be {allowed}{found}")

    for key in raw:
        if key not in _TOP:
            raise ScenarioError(f"{path}: unknown key '{key}'; allowed keys: {', '.join(_TOP)}")
    for key in ("name", "system", "stop_time"):
        if key not in raw:
            raise ScenarioError(f"{path}: required key '{key}' is missing ({_TOP[key]})")

    def string(key: str, table=raw, spec=_TOP) -> str:
        value = table[key]
        if not isinstance(value, str):
            raise fail(key, spec[key], value)
        return value

    def number(key: str, low: float, inclusive: bool, table=raw, spec=_TOP) -> float:
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or value < low or (value == low and not inclusive):
            raise fail(key, spec[key], value)
        return float(value)

    def table_of(name: str, spec: dict[str, str], required: str) -> dict[str, Any]:
        """The sub-table ``name``: a table, only the keys of ``spec``, ``required`` among them."""
        table = raw[name]
        if not isinstance(table, dict):
            raise fail(name, _TOP[name], table)
        for key in table:
            if key not in spec:
                raise ScenarioError(f"{path}: unknown key '{name}.{key}'; allowed keys: {', '.join(spec)}")
        if required not in table:
            raise ScenarioError(f"{path}: required key '{name}.{required}' is missing ({spec[required]})")
        return table

    name = string("name")
    if not _NAME.match(name):
        raise fail("name", _TOP["name"], name)
    system = (path.parent / string("system")).resolve()
    if system.suffix.lower() not in (".ssd", ".ssp"):
        raise fail("system", _TOP["system"], raw["system"])
    kw: dict[str, Any] = {"name": name, "path": path.resolve(), "system": system,
                          "stop_time": number("stop_time", 0.0, False)}
    if "step_size" in raw:
        kw["step_size"] = number("step_size", 0.0, False)
    if "output_interval" in raw:
        kw["output_interval"] = number("output_interval", 0.0, False)
    if "description" in raw:
        kw["description"] = string("description")
    for key, allowed in (("kind", KINDS), ("algorithm", ALGORITHMS)):
        if key in raw:
            if string(key) not in allowed:
                raise fail(key, _TOP[key], raw[key])
            kw[key] = raw[key]
    if "record" in raw:
        rec = raw["record"]
        if not isinstance(rec, list) or not all(isinstance(r, str) and "." in r for r in rec):
            raise fail("record", _TOP["record"], rec)
        kw["record"] = tuple(rec)
    for key in ("parameters", "seeds"):
        if key not in raw:
            continue
        if not isinstance(raw[key], dict):
            raise fail(key, _TOP[key], raw[key])
        table = _flatten(raw[key])
        for k, v in table.items():
            if "." not in k:
                raise fail(f"{key}.{k}", "named component.variable", what="key")
            if key == "seeds":
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise fail(f"{key}.{k}", "an integer >= 0", v)
            elif isinstance(v, (list, dict)) or (isinstance(v, float) and not math.isfinite(v)):
                raise fail(f"{key}.{k}", "a finite number, a boolean or a string", v)
            elif not isinstance(v, (int, float, bool, str)):
                raise fail(f"{key}.{k}", "a finite number, a boolean or a string", v)
        if key == "parameters":
            table = {k: _file_parameter(path, k, v) for k, v in table.items()}
        kw[key] = table
    both = set(kw.get("parameters", {})) & set(kw.get("seeds", {}))
    if both:
        raise ScenarioError(f"{path}: {', '.join(sorted(both))} set both in [parameters] and [seeds]")
    if "metrics" in raw:
        m = table_of("metrics", _METRICS, "truth")
        mk: dict[str, Any] = {"truth": string("truth", m, _METRICS)}
        if "estimates" in m:
            est = m["estimates"]
            if not isinstance(est, dict) or not all(isinstance(v, str) and "." in v for v in est.values()):
                raise fail("metrics.estimates", _METRICS["estimates"], est)
            mk["estimates"] = dict(est)
        if "settle_time" in m:
            mk["settle_time"] = number("settle_time", 0.0, True, m, _METRICS)
            if mk["settle_time"] >= kw["stop_time"]:
                raise fail("metrics.settle_time", f"below stop_time = {kw['stop_time']} s", m["settle_time"])
        if "frequency" in m:
            mk["frequency"] = number("frequency", 0.0, False, m, _METRICS)
        for key in ("grip_estimate", "grip_truth"):
            if key in m:
                mk[key] = string(key, m, _METRICS)
                if "." not in mk[key]:
                    raise fail(f"metrics.{key}", _METRICS[key], m[key])
        if ("grip_estimate" in mk) != ("grip_truth" in mk):
            raise ScenarioError(f"{path}: [metrics] grip_estimate and grip_truth go together")
        kw["metrics"] = MetricsSpec(**mk)
    if "regression" in raw:
        from .regression import RegressionSpec

        r = table_of("regression", _REGRESSION, "file")
        file = (path.parent / string("file", r, _REGRESSION)).resolve()
        if file.suffix.lower() not in (".parquet", ".csv"):
            raise fail("regression.file", _REGRESSION["file"], r["file"])
        rk: dict[str, Any] = {"file": file}
        if "signals" in r:
            sig = r["signals"]
            if not isinstance(sig, list) or not sig or not all(isinstance(x, str) and "." in x for x in sig):
                raise fail("regression.signals", _REGRESSION["signals"], sig)
            rk["signals"] = tuple(sig)
        for key in ("abs_tol", "rel_tol", "time_tol"):
            if key in r:
                rk[key] = number(key, 0.0, True, r, _REGRESSION)
        kw["regression"] = RegressionSpec(**rk)
    if "acceptance" in raw:
        from .acceptance import parse_acceptance

        spec = kw.get("metrics")
        kw["acceptance"] = parse_acceptance(
            path, text, raw["acceptance"], list(spec.estimates) if spec else [],
            grip=bool(spec and spec.grip_estimate), frequency=bool(spec and spec.frequency), error=ScenarioError)
    return Scenario(**kw)


def simulate_scenario(scenario: Scenario, record: list[str] | None, *, metadata: dict[str, Any] | None = None,
                      timeout: float | None = None):
    """Co-simulate ``scenario`` on its system (its grid, algorithm, parameters and seeds),
    recording ``record`` (None: every output); returns the RunResult, writes nothing."""
    from ..cosim.limits import RunTooLargeError, grid_text
    from ..cosim.master import SystemDefinitionError, simulate_system
    from ..cosim.ssp import load_system

    try:
        with load_system(scenario.system) as system:
            return simulate_system(system, scenario.stop_time, scenario.step_size, record=record,
                                   algorithm=scenario.algorithm, output_interval=scenario.output_interval,
                                   parameters=scenario.overrides, metadata=metadata, timeout=timeout)
    except RunTooLargeError as exc:  # name the scenario's file and keys, not only the system
        keys = {k: f"key '{k}'" for k in ("stop_time", "step_size", "output_interval")}
        grid = grid_text(None, scenario.stop_time, scenario.step_size, scenario.output_interval, keys)
        raise ScenarioError(f"{scenario.path}: {grid}: {exc.reason}; {exc.remedy}") from None
    except SystemDefinitionError as exc:  # e.g. a parameter of [parameters] outside its range
        raise SystemDefinitionError([f"{scenario.path}: {p}" for p in exc.problems]) from None


def run_scenario(scenario: Scenario, out_dir: str | Path, *, formats: tuple[str, ...] = (".parquet", ".csv")):
    """Run a scenario; write ``out_dir/result.parquet``, ``result.csv`` (+ ``result.meta.json``)
    and a copy of the scenario file as ``out_dir/scenario.toml``. Returns the RunResult.

    The record list always includes the metrics' truth and estimates. Bad input (a parameter
    outside the range its FMU declares, a run over the size limits of
    :mod:`sim_harness.cosim.limits`) raises before anything is written, ``out_dir`` included.
    """
    from ..cosim.results import write_result

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"output folder {out}: exists and is not a folder")
    record = list(scenario.record) if scenario.record is not None else None
    if record is not None and scenario.metrics is not None:
        grip = [g for g in (scenario.metrics.grip_estimate, scenario.metrics.grip_truth) if g]
        for sig in (scenario.metrics.truth, *scenario.metrics.estimates.values(), *grip):
            if sig not in record:
                record.append(sig)
    meta = {"scenario": {"name": scenario.name, "file": str(scenario.path), "kind": scenario.kind,
                         "description": scenario.description,
                         "metrics": None if scenario.metrics is None else {
                             "truth": scenario.metrics.truth, "estimates": scenario.metrics.estimates,
                             "settle_time": scenario.metrics.settle_time,
                             "frequency": scenario.metrics.frequency}}}
    result = simulate_scenario(scenario, record, metadata=meta)  # every check before the folder exists
    out.mkdir(parents=True, exist_ok=True)
    for fmt in formats:
        write_result(result, out / f"result{fmt}")
    shutil.copyfile(scenario.path, out / "scenario.toml")
    return result
