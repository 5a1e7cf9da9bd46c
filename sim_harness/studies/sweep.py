"""``sbw-fusion sweep``: batch co-simulations over a grid and Monte Carlo draws, on Dask.

A sweep file (TOML; ``sweeps/`` has examples)::

    name = "mu_speed"                               # required, [A-Za-z0-9_-]+
    scenario = "../scenarios/evaluation/dlc_mu08.toml"   # required, relative to this file
    seed = 1                                        # seed of the Monte Carlo draws (default 0)
    timeout = 300.0                                 # s of wall time per run (default 600)
    oracle = false                                  # also run the oracle (slow: a UKF per sample)
    record = "metrics"                              # time series kept: "metrics" (truth and
                                                    # estimates) or "scenario" (its record list)

    [grid]                                          # every combination of these values
    "vehicle.mu" = [0.3, 0.5, 0.8]
    "driver.target_speed" = [15.0, 20.0]

    [random]                                        # per grid point, `draws` draws of these
    draws = 4
    "vehicle.sensor_seed" = { integers = [0, 1000000] }   # [low, high), integers
    "rack.current_noise" = { uniform = [0.4, 0.8] }       # [low, high)
    "vehicle.mass" = { normal = [1500.0, 50.0] }          # mean, standard deviation

    [same]                                          # parameters that copy another's value
    "vehicle.speed_init" = "driver.target_speed"

Swept names are ``component.variable`` (FMU parameters, estimator ones included: a sweep is a
sensitivity study, not an evaluation) or the scenario's ``stop_time`` and ``step_size``. Draw
``d`` uses ``numpy.random.default_rng([seed, d])``, the same for every grid point (common random
numbers), so a run is a pure function of the sweep file and the seed. A run's identity is a hash
of the scenario file, the GUIDs of the system's FMUs and its parameters: editing the sweep adds
or drops runs without touching the others' results.

Output, in ``DIR``:

- ``runs/<run_id>.json``: one per finished run (parameters, status, metric rows or the error,
  wall time, worker), written last and atomically: its presence marks the run complete;
- ``timeseries/run_id=<run_id>/data.parquet``: the run's recorded signals with units (a Hive-
  partitioned dataset: ``pyarrow.dataset.dataset(DIR / "timeseries", partitioning="hive")``);
- ``metrics.parquet``: one row per run and method (dr, do, fusion[, oracle]) with every swept
  parameter as a column, and one row per failed run (method null, ``error`` set);
- ``report.md`` and PNG plots of the error against the swept parameters
  (:mod:`sim_harness.studies.sweep_report`).

Running the same sweep again skips runs whose ``runs/<run_id>.json`` says ``ok``; failed runs
are tried again. Every file is written to a temporary name and renamed, so an interrupted
sweep leaves no partial file (and temporary names from a killed process are removed on the next
start). A failing run (FMU error, NaN, timeout, a parameter outside its FMU's range) is recorded
with its message and the sweep goes on; the exit status says how many failed.

Checked before anything is written: every swept name is a parameter (or input) of the scenario's
FMUs and every value is of its type (a string in a number grid is refused when the file is read,
naming the file, the key and the value); no grid lists a value twice (as its variable's type);
the ends of every draw are of the type and in the declared range (see :func:`_check_types`);
the runs are counted from the grid sizes, printed, and
more than ``max_runs`` (default 10,000; ``--max-runs``) are refused without expanding one; each
run's size (record and steps) is checked against :mod:`sim_harness.cosim.limits`, which the
workers then run under. Ctrl-C cancels the unfinished runs, stops the embedded cluster's workers
(which ignore SIGINT themselves) and raises :class:`SweepInterruptedError` (exit 130): the
finished runs are kept and the next invocation resumes.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..cosim.errors import EXIT_INTERRUPTED, HarnessError, InputError
from ..cosim.limits import Limits, allowing, current, estimate, grid_text, problem
from ..cosim.results import atomic_write
from .scenario import Scenario, ScenarioError, load_scenario, read_toml

_NAME = re.compile(r"^[A-Za-z0-9_-]+$")
_SCENARIO_KEYS = ("stop_time", "step_size")
_TOP = {"name", "description", "scenario", "seed", "timeout", "oracle", "record", "grid", "random", "same"}
DISTRIBUTIONS = {"integers": "[low, high)", "uniform": "[low, high)", "normal": "[mean, std]"}
#: More runs than this are refused unless ``max_runs`` (``--max-runs``) allows them.
DEFAULT_MAX_RUNS = 10_000
_ALLOWED = {"Real": "a number", "Integer": "an integer", "Enumeration": "an integer", "Boolean": "true or false",
            "String": "a string"}


class SweepError(InputError):
    """A sweep file is invalid (the message names the file, the key and what is allowed)."""


class SweepInterruptedError(HarnessError):
    """Ctrl-C stopped the sweep: the runs finished so far are kept, the next invocation resumes."""

    exit_status = EXIT_INTERRUPTED


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file (see the module docstring)."""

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


def _check_name(path: Path, key: str, name: str) -> str:
    if not isinstance(name, str) or not (name in _SCENARIO_KEYS or re.fullmatch(r"[A-Za-z_]\w*\.\w+", name)):
        raise SweepError(f"{path}: [{key}] name {name!r}: allowed 'component.variable' or one of "
                         f"{', '.join(_SCENARIO_KEYS)}")
    return name


def _scalar(value: Any) -> bool:
    return isinstance(value, (bool, int, float, str))


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file. Raises :class:`SweepError` (or the scenario's ScenarioError)."""
    path = Path(path)
    text, raw = read_toml(path, SweepError, f"{path}: no such sweep file")
    unknown = sorted(set(raw) - _TOP)
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {', '.join(unknown)}: allowed {', '.join(sorted(_TOP))}")
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise SweepError(f"{path}: 'name' must be a string of [A-Za-z0-9_-]+, found {name!r}")
    if not isinstance(raw.get("scenario"), str):
        raise SweepError(f"{path}: 'scenario' must be the path of a scenario file, relative to the sweep file")
    scenario = load_scenario(path.parent / raw["scenario"])
    if scenario.metrics is None or not scenario.metrics.estimates:
        raise SweepError(f"{path}: scenario {scenario.path} has no [metrics.estimates]: a sweep scores estimates")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SweepError(f"{path}: 'seed' must be an integer >= 0, found {seed!r}")
    timeout = raw.get("timeout", 600.0)
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 0 < timeout < math.inf:
        raise SweepError(f"{path}: 'timeout' must be a number of seconds in (0, inf), found {timeout!r}")
    oracle = raw.get("oracle", False)
    if not isinstance(oracle, bool):
        raise SweepError(f"{path}: 'oracle' must be true or false, found {oracle!r}")
    record = raw.get("record", "metrics")
    if record not in ("metrics", "scenario"):
        raise SweepError(f"{path}: 'record' must be 'metrics' or 'scenario', found {record!r}")
    grid: dict[str, list[Any]] = {}
    for key, values in dict(raw.get("grid", {})).items():
        _check_name(path, "grid", key)
        if not isinstance(values, list) or not values or not all(_scalar(v) for v in values):
            raise SweepError(f"{path}: [grid] {key} must be a non-empty list of numbers, booleans or strings")
        for value in values if key in _SCENARIO_KEYS else ():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                raise SweepError(f"{path}: [grid] {key} = {value!r} ({type(value).__name__}): allowed a number "
                                 "of seconds in (0, inf)")
        grid[key] = values
    rand = dict(raw.get("random", {}))
    draws = rand.pop("draws", 1)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise SweepError(f"{path}: [random] draws must be an integer >= 1, found {draws!r}")
    random: dict[str, tuple[str, float, float]] = {}
    for key, spec in rand.items():
        _check_name(path, "random", key)
        ok = isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in DISTRIBUTIONS
        if ok:
            (dist, args), = spec.items()
            ok = (isinstance(args, list) and len(args) == 2
                  and all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in args))
        if not ok:
            raise SweepError(f"{path}: [random] {key} must be one of "
                             + ", ".join(f"{{ {d} = {a} }}" for d, a in DISTRIBUTIONS.items()) + f", found {spec!r}")
        lo, hi = float(args[0]), float(args[1])
        if (dist in ("integers", "uniform") and not lo < hi) or (dist == "normal" and not hi >= 0):
            raise SweepError(f"{path}: [random] {key} = {{ {dist} = {args} }}: allowed {DISTRIBUTIONS[dist]} "
                             "with low < high (normal: std >= 0)")
        if dist == "integers" and not math.ceil(lo) < math.ceil(hi):
            raise SweepError(f"{_at(path, text, 'random', key)}: [random] {key} = {{ {dist} = {args} }}: no integer "
                             "lies in [low, high): allowed [low, high) with an integer in it")
        random[key] = (dist, lo, hi)
    same = {}
    for key, source in dict(raw.get("same", {})).items():
        _check_name(path, "same", key)
        if not isinstance(source, str):
            raise SweepError(f"{path}: [same] {key} must name another parameter, found {source!r}")
        same[key] = source
    twice = sorted((set(grid) & set(random)) | (set(same) & (set(grid) | set(random))))
    if twice:
        raise SweepError(f"{path}: {', '.join(twice)} swept in more than one of [grid], [random], [same]")
    _check_types(path, text, scenario, grid, random, same)
    return Sweep(name=name, path=path, scenario=scenario, seed=seed, timeout=float(timeout), oracle=oracle,
                 record=record, grid=grid, draws=draws, random=random, same=same,
                 description=str(raw.get("description", "")))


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


def _at(path: Path, text: str, section: str, key: str) -> str:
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


def _a(word: str) -> str:
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def _variables(path: Path, scenario: Scenario) -> dict[str, tuple[Any, str]]:
    """``component.variable`` -> (fmpy variable, model name), for the scenario's system."""
    from ..cosim.fmus import read_fmu_description
    from ..cosim.ssp import load_system

    out: dict[str, tuple[Any, str]] = {}
    with load_system(scenario.system, check_fmus=False) as system:
        for c in system.components:
            md, problem_text = read_fmu_description(c.fmu)
            if md is None:
                raise SweepError(f"{path}: {problem_text} (build the FMUs: make fmus)")
            out.update({f"{c.name}.{v.name}": (v, md.modelName) for v in md.modelVariables})
    return out


def _check_types(path: Path, text: str, scenario: Scenario, grid: dict[str, list[Any]],
                 random: dict[str, tuple[str, float, float]], same: dict[str, str]) -> None:
    """Every swept name is a parameter of the scenario's FMUs and every value (grid, draws,
    [same] sources) is of its type; no grid lists a value twice (each would be the same run, of
    the same run id); every draw's ends (:func:`_draw_ends`) are of the type and in the range
    the FMU declares. Refused now, with the file, the key and the value, rather than in every run
    or after the planning. (A grid value of the right type outside the declared range fails its
    own run, recorded with the range; a draw's ends are checked, as which runs would fail is
    left to chance.)"""
    from ..cosim.limits import check_range
    from ..cosim.system import coerce

    variables = _variables(path, scenario)

    def variable(section: str, key: str):
        if key in _SCENARIO_KEYS:
            return None
        found = variables.get(key)
        if found is None:
            components = sorted({k.split(".", 1)[0] for k in variables})
            raise SweepError(f"{path}: [{section}] {key}: the scenario's system {scenario.system} has no such "
                             f"variable (components: {', '.join(components)})")
        v, model = found
        if v.causality not in ("parameter", "input") or v.variability == "constant":
            raise SweepError(f"{path}: [{section}] {key}: {_a(v.causality)} of {model}, not a parameter: "
                             "allowed a parameter or an input")
        return found

    def check(section: str, key: str, found, value: Any) -> None:
        if found is None:
            return
        v, model = found
        try:
            coerce(v, value)
        except ValueError as exc:
            raise SweepError(f"{path}: [{section}] {key} = {value!r}: {exc}: allowed {_ALLOWED.get(v.type, v.type)} "
                             f"({key} is {_a(v.type)} {v.causality} of {model})") from None

    def check_draws(section: str, key: str, found, spec: tuple[str, float, float], drawn: str) -> None:
        if found is None:
            return
        v, model = found
        dist = spec[0]
        if not (v.type == "Real" or (dist == "integers" and v.type in ("Integer", "Enumeration"))):
            allowed = "{ integers = [low, high) }" if v.type in ("Integer", "Enumeration") else "no distribution"
            raise SweepError(f"{path}: [{section}] {key}: {dist} draws are not values of {_a(v.type)} {v.causality} "
                             f"of {model}: allowed {allowed}")
        for which, value in _draw_ends(*spec):
            try:
                check_range(v, coerce(v, value))
            except ValueError as exc:
                raise SweepError(
                    f"{_at(path, text, section, key)}: [{section}] {key}: the {which} draw of {drawn}, {value!r}: "
                    f"{exc}{'' if 'allowed' in str(exc) else f': allowed {_ALLOWED.get(v.type, v.type)}'} "
                    f"({key} is {_a(v.type)} {v.causality} of {model})") from None

    def check_repeats(key: str, found, values: list[Any]) -> None:
        """No value twice in a grid (as the variable's type: 1 and 1.0 are one Real)."""
        first: dict[Any, int] = {}
        for i, value in enumerate(values, 1):
            same_value = float(value) if found is None else coerce(found[0], value)
            if same_value in first:
                j = first[same_value]
                twice = (f"{value!r} twice" if values[j - 1] == value and type(values[j - 1]) is type(value) else
                         f"{values[j - 1]!r} and {value!r}, one value")
                raise SweepError(f"{_at(path, text, 'grid', key)}: [grid] {key} lists {twice} (values {j} and {i} of "
                                 f"{len(values)}): every run would be made twice, with one run id; allowed: distinct "
                                 "values (remove the repeat)")
            first[same_value] = i

    for key, values in grid.items():
        found = variable("grid", key)
        for value in values:
            check("grid", key, found, value)
        check_repeats(key, found, values)
    for key, spec in random.items():
        check_draws("random", key, variable("random", key), spec, f"{{ {spec[0]} = [{spec[1]:g}, {spec[2]:g}] }}")
        problem_text = _draw_problem(*spec, key in _SCENARIO_KEYS)
        if problem_text:
            raise SweepError(f"{_at(path, text, 'random', key)}: [random] {key} = "
                             f"{{ {spec[0]} = [{spec[1]:g}, {spec[2]:g}] }}: {problem_text}")
    for key, source in same.items():
        found = variable("same", key)
        if source in grid:
            for value in grid[source]:
                check("same", key, found, value)
        elif source in random:
            spec = random[source]
            check_draws("same", key, found, spec, f"{source} ({{ {spec[0]} = [{spec[1]:g}, {spec[2]:g}] }})")
        elif source in scenario.overrides:
            check("same", key, found, scenario.overrides[source])
        else:
            raise SweepError(f"{path}: [same] {key} = {source!r}: {source} is neither swept nor set by the scenario")


def count_runs(sweep: Sweep) -> int:
    """How many runs the sweep has (from the grid sizes and the draws, expanding nothing)."""
    return math.prod(len(values) for values in sweep.grid.values()) * sweep.draws


def _shape(sweep: Sweep) -> str:
    sizes = [f"{len(values)} {key}" for key, values in sweep.grid.items()]
    return " x ".join(sizes + [f"{sweep.draws} draw{'s' if sweep.draws > 1 else ''}"])


def _signals(sweep: Sweep) -> list[str]:
    """What a run records: the metrics' estimates and truth (+ the oracle's inputs, + the
    scenario's record list with ``record = "scenario"``)."""
    spec = sweep.scenario.metrics
    record = list(spec.estimates.values()) + [spec.truth]
    if sweep.oracle:
        from .oracle import SIGNALS

        record += [s for s in SIGNALS if s not in record]
    if sweep.record == "scenario" and sweep.scenario.record is not None:
        record += [s for s in sweep.scenario.record if s not in record]
    return record


def check_size(sweep: Sweep, max_runs: int = DEFAULT_MAX_RUNS, limits: Limits | None = None) -> int:
    """The number of runs; :class:`SweepError` if it is over ``max_runs`` or if a run (each grid
    value of ``stop_time`` and ``step_size``) is over ``limits`` (default: those in force)."""
    n = count_runs(sweep)
    if n > max_runs:
        raise SweepError(f"{sweep.path}: {n} runs ({_shape(sweep)}), over the limit of {max_runs} runs: "
                         "sweep fewer values or draws, or raise the limit with --max-runs N")
    sc = sweep.scenario
    columns = 1 + len(_signals(sweep))
    keys = {k: f"[grid] {k}" if k in sweep.grid else f"the scenario's {k}" for k in _SCENARIO_KEYS}
    keys["output_interval"] = "the scenario's output_interval"
    for stop in sweep.grid.get("stop_time", [sc.stop_time]):
        for step in sweep.grid.get("step_size", [sc.step_size]):
            est = estimate(0.0, stop, step, sc.output_interval, columns)
            found = None if est is None else problem(est, limits)
            if found is not None:
                raise SweepError(f"{sweep.path}: {grid_text(None, stop, step, sc.output_interval, keys)}: "
                                 f"{found[0]}; {found[1]}")
    return n


# ------------------------------------------------------------------ expansion into runs


@dataclass(frozen=True)
class Run:
    """One co-simulation of a sweep."""

    run_id: str
    index: int
    params: dict[str, Any]


def _draw(rng, dist: str, lo: float, hi: float) -> Any:
    if dist == "integers":
        return int(rng.integers(math.ceil(lo), math.ceil(hi)))
    if dist == "uniform":
        return float(rng.uniform(lo, hi))
    return float(rng.normal(lo, hi))


def expand(sweep: Sweep, identity: str = "") -> list[Run]:
    """The sweep's runs, in order: grid points (the last key fastest), then draws per point.

    ``identity`` (the scenario and FMU fingerprint, :func:`fingerprint`) enters each run id.
    Every run id is distinct: a grid lists no value twice (:func:`load_sweep`), and two draws
    that give the same values (integers from a small range) are both kept, as a Monte Carlo
    sample counts each draw, the later one's id also hashing how many came before it.
    """
    import numpy as np

    draws = []
    for d in range(sweep.draws):
        rng = np.random.default_rng([sweep.seed, d])
        draws.append({k: _draw(rng, *spec) for k, spec in sweep.random.items()})
    runs = []
    repeats: dict[str, int] = {}
    keys = list(sweep.grid)
    for point in itertools.product(*(sweep.grid[k] for k in keys)):
        for drawn in draws:
            params = dict(zip(keys, point, strict=True)) | drawn
            for key, source in sweep.same.items():
                if source in params:
                    params[key] = params[source]
                elif source in sweep.scenario.overrides:
                    params[key] = sweep.scenario.overrides[source]
                else:  # (load_sweep refuses it)
                    raise SweepError(f"{sweep.path}: [same] {key} = {source!r}: {source} is neither swept nor set "
                                     "by the scenario")
            text = json.dumps({"identity": identity, "params": params}, sort_keys=True)
            repeat = repeats[text] = repeats.get(text, -1) + 1
            if repeat:  # (the first keeps the id it always had)
                text = json.dumps({"identity": identity, "params": params, "repeat": repeat}, sort_keys=True)
            runs.append(Run(hashlib.sha256(text.encode()).hexdigest()[:16], len(runs), params))
    ids = {r.run_id for r in runs}
    if len(ids) != len(runs):  # (16 hex digits of SHA-256: never seen; refused rather than miscounted)
        raise SweepError(f"{sweep.path}: {len(runs) - len(ids)} run ids are given twice; allowed: distinct runs")
    return runs


def sample_runs(sweep: Sweep, runs: list[Run], n: int) -> list[Run]:
    """``n`` of ``runs`` (all of them if there are no more), drawn without replacement by
    ``numpy.random.default_rng([sweep.seed, 2**32 - 1])``, in their order. Raises :class:`SweepError` for
    ``n`` < 1."""
    import numpy as np

    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"{sweep.path}: a sample of {n!r} runs: allowed an integer >= 1")
    if n >= len(runs):
        return list(runs)
    picked = np.random.default_rng([sweep.seed, 2**32 - 1]).choice(len(runs), size=n, replace=False)
    return [runs[i] for i in sorted(int(i) for i in picked)]


def fingerprint(sweep: Sweep) -> str:
    """SHA-256 of the scenario file and the GUIDs of its system's FMUs (what a result depends on
    beyond the run's parameters)."""
    h = hashlib.sha256(sweep.scenario.path.read_bytes())
    hash_fmu_guids(h, sweep.scenario.system, lambda problem: SweepError(f"{sweep.path}: {problem}"))
    return h.hexdigest()


def hash_fmu_guids(h, system_path: Path, error) -> None:
    """Add ``component:GUID`` of each FMU of the system to the hash ``h`` (a GUID is a hash of
    the FMU's bundled sources and data); an FMU that cannot be read raises ``error(problem)``."""
    from ..cosim.master import read_fmu_description
    from ..cosim.ssp import load_system

    with load_system(system_path, check_fmus=False) as system:
        for c in system.components:
            md, problem = read_fmu_description(c.fmu)
            if md is None:
                raise error(f"{problem} (build the FMUs: make fmus)")
            h.update(f"{c.name}:{md.guid}".encode())


# ------------------------------------------------------------------ one run, on a worker


def run_one(sweep_file: str, run: Run, out_dir: str, limits: Limits | None = None) -> dict[str, Any]:
    """Worker task: co-simulate and score one run (under the client's ``limits``); write its time
    series and record. Never raises for a failing run: the record carries ``status = "error"``
    and the message."""
    from ..cosim.instances import POOL

    POOL.keep()  # each worker process: extract once, instantiate once, reset per run
    start = time.perf_counter()
    record: dict[str, Any] = {"run_id": run.run_id, "index": run.index, "params": run.params,
                              "worker": f"{socket.gethostname()}:{os.getpid()}"}
    out = Path(out_dir)
    try:
        with allowing(limits or current()):
            record.update(_simulate_and_score(load_sweep(sweep_file), run, out))
    except Exception as exc:  # noqa: BLE001 - the sweep records it and goes on
        record.update(status="error", error=f"{type(exc).__name__}: {exc}")
    record["wall_time_s"] = time.perf_counter() - start
    _write_record(out, record)
    return record


def _write_record(out: Path, record: dict[str, Any]) -> None:
    """``out/runs/<run_id>.json``, atomically: its presence marks the run finished."""
    text = json.dumps(record, indent=1, default=float)
    atomic_write(out / "runs" / f"{record['run_id']}.json", lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _simulate_and_score(sweep: Sweep, run: Run, out: Path) -> dict[str, Any]:
    import numpy as np

    from ..cosim.results import write_result
    from .metrics import evaluate
    from .scenario import simulate_scenario

    scenario = sweep.scenario
    top = {k: v for k, v in run.params.items() if k in _SCENARIO_KEYS}
    params = {k: v for k, v in run.params.items() if k not in _SCENARIO_KEYS}
    scenario = replace(scenario, **{k: float(v) for k, v in top.items()},
                       parameters={**scenario.parameters, **params})
    spec = scenario.metrics
    record = _signals(sweep)
    meta = {"sweep": {"name": sweep.name, "file": str(sweep.path), "run_id": run.run_id, "params": run.params}}
    result = simulate_scenario(scenario, record, metadata=meta, timeout=sweep.timeout)
    if not result.complete:
        raise RuntimeError(result.error)
    c = result.columns
    estimates = {m: c[s] for m, s in spec.estimates.items()}
    for m, values in estimates.items():
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(f"estimate {m} ({spec.estimates[m]}) has non-finite samples")
    if sweep.oracle:
        from .oracle import run_oracle
        from .paper import plant_overrides

        mu, plant = plant_overrides(scenario)
        estimates["oracle"] = run_oracle(c, mu, **plant)
        c = {**c, "oracle.torque": estimates["oracle"]}
        result.columns = c
        result.metadata["units"]["oracle.torque"] = "N.m"
    rows = evaluate(c["time"], c[spec.truth], estimates, settle=spec.settle_time, frequency=spec.frequency)
    folder = out / "timeseries" / f"run_id={run.run_id}"
    folder.mkdir(parents=True, exist_ok=True)
    write_result(result, folder / "data.parquet")
    return {"status": "ok", "rows": rows, "simulated_s": float(c["time"][-1]),
            "cosim_wall_time_s": float(result.metadata["wall_time_s"])}


# ------------------------------------------------------------------ the sweep, on a client


@dataclass
class SweepResult:
    out: Path
    runs: list[Run]
    records: dict[str, dict[str, Any]]
    skipped: int
    wall_time_s: float
    compute_time_s: float = 0.0  # from the first submission to the last result (no cluster start-up)
    finished_at: list[float] = field(default_factory=list)  # s after the first submission, per result

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.records.values() if r.get("status") != "ok"]


def _completed(out: Path, runs: list[Run]) -> dict[str, dict[str, Any]]:
    """The records of ``runs`` complete in ``out``: ``runs/<run_id>.json`` says ``ok``, is the
    record of this run (its id and parameters, not another file copied there) and the run's time
    series is there. Counted per distinct run id (every run has its own, :func:`expand`)."""
    done = {}
    for run in runs:
        path = out / "runs" / f"{run.run_id}.json"
        if path.is_file():
            try:
                rec = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if (isinstance(rec, dict) and rec.get("status") == "ok" and rec.get("run_id") == run.run_id
                    and rec.get("params") == run.params
                    and (out / "timeseries" / f"run_id={run.run_id}" / "data.parquet").is_file()):
                done[run.run_id] = rec
    return done


def _remove_partials(out: Path) -> None:
    """Temporary files of an interrupted sweep (``.<name>.<pid>.part``, see atomic_write)."""
    for path in out.rglob(".*.part"):
        path.unlink(missing_ok=True)


def _terminal_progress(total: int):
    """A progress bar on stderr: redrawn in place on a terminal, a line per tenth otherwise."""
    tty = sys.stderr.isatty()
    shown = [-1]

    def show(done: int, total: int, failed: int, elapsed: float) -> None:
        width = 30
        filled = width * done // max(total, 1)
        text = (f"sweep [{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs, {failed} failed, "
                f"{elapsed:.0f} s")
        if tty:
            print("\r" + text, end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif 10 * done // max(total, 1) > shown[0] or done == total:
            shown[0] = 10 * done // max(total, 1)
            print(text, file=sys.stderr, flush=True)

    return show


def run_sweep(sweep_file: str | Path, out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, connect_timeout: float = 20.0, progress=None,
              log=print, max_runs: int = DEFAULT_MAX_RUNS, limits: Limits | None = None,
              sample: int | None = None) -> SweepResult:
    """Run a sweep into ``out_dir`` on an embedded LocalCluster (``workers`` processes, default one
    per core) or on the Dask scheduler at ``scheduler`` (``tcp://host:port``, reached within
    ``connect_timeout`` s or a :class:`SweepError`).

    Before anything is written the sweep file is checked (:func:`load_sweep`), its runs counted
    from the grid sizes (more than ``max_runs``: refused, before any run is expanded) and each run's
    size checked against ``limits`` (default: those in force, :func:`sim_harness.cosim.limits.current`;
    the workers run under the same). At most a few runs per worker are submitted at a time.

    ``sample``: run only that many of the runs, drawn without replacement by
    ``numpy.random.default_rng([seed, 2**32 - 1])`` with the sweep's seed (:func:`sample_runs`): the same runs
    every time, with the run ids (and so the files) of the whole sweep's, which a later full run reuses.

    Ctrl-C (KeyboardInterrupt) cancels the runs not finished, stops the embedded cluster's workers
    (a run under way is lost: its files are temporary ones, removed on the next start) and raises
    :class:`SweepInterruptedError`; the runs finished are kept and the next invocation skips them.
    """
    start = time.perf_counter()
    sweep = load_sweep(sweep_file)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out}: exists and is not a folder")
    limits = limits or current()
    n_runs = check_size(sweep, max_runs, limits)
    log(f"sweep {sweep.name}: {n_runs} runs ({_shape(sweep)})")
    runs = expand(sweep, fingerprint(sweep))
    if sample is not None:
        runs = sample_runs(sweep, runs, sample)
        log(f"sweep {sweep.name}: a seeded sample of {len(runs)} of the runs")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "timeseries").mkdir(exist_ok=True)
    _remove_partials(out)
    records = _completed(out, runs)
    todo = [r for r in runs if r.run_id not in records]
    skipped = len(records)
    log(f"sweep {sweep.name}: {skipped} already complete, {len(todo)} to run")
    if progress is None:
        progress = _terminal_progress(len(todo))
    compute = 0.0
    finished: list[float] = []
    if todo:
        try:
            compute = _compute(sweep, todo, out, records, finished, workers=workers, scheduler=scheduler,
                               connect_timeout=connect_timeout, progress=progress, limits=limits, start=start)
        except KeyboardInterrupt as exc:
            kept = len(_completed(out, runs))
            how = "terminated (SIGTERM)" if getattr(exc, "signum", None) == signal.SIGTERM else "interrupted (Ctrl-C)"
            raise SweepInterruptedError(
                f"{sweep.path}: {how}: {kept} of {len(runs)} runs complete, kept in {out}; the "
                "workers are stopped. Run the same command again to resume (complete runs are skipped)") from None
    ordered = {r.run_id: records[r.run_id] for r in runs}
    result = SweepResult(out, runs, ordered, skipped, time.perf_counter() - start, compute, finished)
    write_metrics(sweep, result)
    from .sweep_report import write_sweep_report

    write_sweep_report(sweep, result)
    result.wall_time_s = time.perf_counter() - start
    return result


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def local_cluster(n: int):
    """A LocalCluster of ``n`` one-thread worker processes that ignore SIGINT: Ctrl-C at a terminal
    reaches the whole process group, and the client, not each worker, stops the sweep. (They
    inherit SIG_IGN when spawned; meanwhile, a few seconds, Ctrl-C is ignored.)"""
    from dask.distributed import LocalCluster

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _in_main_thread() else None
    try:
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _compute(sweep: Sweep, todo: list[Run], out: Path, records: dict[str, dict[str, Any]], finished: list[float],
             *, workers, scheduler, connect_timeout, progress, limits: Limits, start: float) -> float:
    """Run ``todo`` on the cluster, filling ``records`` and ``finished``; the compute time. On
    KeyboardInterrupt the cluster is shut down (at once for the embedded one) and it propagates."""
    from dask.distributed import Client, as_completed

    cluster = client = None
    in_flight: dict[str, tuple[Any, Run]] = {}
    interrupted = False
    try:
        if scheduler is None:
            cluster = local_cluster(max(1, workers or os.cpu_count() or 1))
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout=f"{connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc} "
                             "(allowed: the address of a running scheduler, tcp://HOST:PORT)") from None
        sweep_path, out_path = str(sweep.path.resolve()), str(out.resolve())
        window = max(32, 4 * sum(client.nthreads().values()))  # runs submitted ahead: memory stays bounded
        pending = iter(todo)
        done = as_completed()

        def submit_next() -> None:
            run = next(pending, None)
            if run is not None:
                future = client.submit(run_one, sweep_path, run, out_path, limits, key=f"{sweep.name}-{run.run_id}",
                                       pure=False, retries=0)
                in_flight[future.key] = (future, run)
                done.add(future)

        submitted = time.perf_counter()
        for _ in range(window):
            submit_next()
        failed = 0
        for i, future in enumerate(done, 1):
            _, run = in_flight.pop(future.key)
            try:
                rec = future.result()
            except Exception as exc:  # noqa: BLE001 - a worker died under the run
                rec = {"run_id": run.run_id, "index": run.index, "params": run.params,
                       "status": "error", "error": f"worker lost: {type(exc).__name__}: {exc}"}
                _write_record(out, rec)
            future.release()
            records[rec["run_id"]] = rec
            finished.append(time.perf_counter() - submitted)
            failed += rec.get("status") != "ok"
            progress(i, len(todo), failed, time.perf_counter() - start)
            submit_next()
        return time.perf_counter() - submitted
    except KeyboardInterrupt:
        interrupted = True
        if _in_main_thread():  # a second Ctrl-C must not cut the shut-down short
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise
    finally:
        try:
            _shut_down(client, cluster, [f for f, _ in in_flight.values()], interrupted)
        finally:
            if interrupted and _in_main_thread():
                signal.signal(signal.SIGINT, signal.default_int_handler)


def _shut_down(client, cluster, futures: list, interrupted: bool) -> None:
    """Close the client and the embedded cluster. Interrupted: cancel the unfinished runs first
    (an external cluster's workers drop them) and kill the embedded cluster's workers, whose
    running runs no one waits for."""
    if client is not None:
        if interrupted and futures:
            try:
                client.cancel(futures, force=True)
            except Exception:  # noqa: BLE001 - shutting down anyway
                pass
        try:
            client.close(timeout=5 if interrupted else None)
        except Exception:  # noqa: BLE001
            pass
    if cluster is None:
        return
    procs = []
    if interrupted:
        import psutil

        for worker in list(cluster.workers.values()):
            try:
                procs.append(psutil.Process(worker.pid))  # (psutil checks it is the same process at kill)
            except (psutil.Error, TypeError, ValueError):
                continue
    try:
        cluster.close(timeout=10 if interrupted else None)
    finally:
        for proc in procs:  # still there after the close: killed
            try:
                proc.kill()
            except Exception:  # noqa: BLE001 - gone already
                pass


def metrics_table(sweep: Sweep, result: SweepResult):
    """metrics.parquet's table: run_id, status, error, the swept parameters, method and metrics."""
    import pyarrow as pa

    columns: dict[str, list] = {k: [] for k in ("run_id", "index", "status", "error", *sweep.swept, "method",
                                                 "rmse", "max_error", "lag_ms", "lag_percent", "amplitude_error",
                                                 "wall_time_s")}
    for run in result.runs:
        rec = result.records[run.run_id]
        rows = rec.get("rows") if rec.get("status") == "ok" else [None]
        for row in rows:
            columns["run_id"].append(run.run_id)
            columns["index"].append(run.index)
            columns["status"].append(rec.get("status"))
            columns["error"].append(rec.get("error"))
            for k in sweep.swept:
                columns[k].append(run.params.get(k))
            columns["method"].append(None if row is None else row["method"])
            for m in ("rmse", "max_error", "lag_ms", "lag_percent", "amplitude_error"):
                columns[m].append(None if row is None else row.get(m))
            columns["wall_time_s"].append(rec.get("wall_time_s"))
    units = {"rmse": "N.m", "max_error": "N.m", "lag_ms": "ms", "lag_percent": "%", "amplitude_error": "N.m",
             "wall_time_s": "s"}
    table = pa.table(columns)
    return table.replace_schema_metadata({"units": json.dumps(units), "sweep": sweep.name})


def write_metrics(sweep: Sweep, result: SweepResult) -> Path:
    import pyarrow.parquet as pq

    table = metrics_table(sweep, result)
    path = result.out / "metrics.parquet"
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))
    return path


__all__ = ["DEFAULT_MAX_RUNS", "Run", "Sweep", "SweepError", "SweepInterruptedError", "SweepResult", "check_size",
           "count_runs", "expand", "load_sweep", "run_one", "run_sweep", "ScenarioError"]
