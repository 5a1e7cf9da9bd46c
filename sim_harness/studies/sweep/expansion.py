"""A sweep's runs: how many and how large (counted and checked before any is made), then the
grid points times the seeded draws (:func:`expand`), each with its run id, and a seeded sample
of them (:func:`sample_runs`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...cosim.limits import Limits, estimate, grid_text, problem
from .schema import SCENARIO_KEYS, Sweep, SweepError

#: More runs than this are refused unless ``max_runs`` (``--max-runs``) allows them.
DEFAULT_MAX_RUNS = 10_000


def count_runs(sweep: Sweep) -> int:
    """How many runs the sweep has (from the grid sizes and the draws, expanding nothing)."""
    return math.prod(len(values) for values in sweep.grid.values()) * sweep.draws


def shape(sweep: Sweep) -> str:
    """The grid sizes and the draws, as ``3 vehicle.mu x 2 draws``."""
    sizes = [f"{len(values)} {key}" for key, values in sweep.grid.items()]
    return " x ".join(sizes + [f"{sweep.draws} draw{'s' if sweep.draws > 1 else ''}"])


def signals(sweep: Sweep) -> list[str]:
    """What a run records: the metrics' estimates and truth (+ the oracle's inputs, + the
    scenario's record list with ``record = "scenario"``)."""
    spec = sweep.scenario.metrics
    record = list(spec.estimates.values()) + [spec.truth]
    if sweep.oracle:
        from ..oracle import SIGNALS

        record += [s for s in SIGNALS if s not in record]
    if sweep.record == "scenario" and sweep.scenario.record is not None:
        record += [s for s in sweep.scenario.record if s not in record]
    return record


def check_size(sweep: Sweep, max_runs: int = DEFAULT_MAX_RUNS, limits: Limits | None = None) -> int:
    """The number of runs; :class:`SweepError` if it is over ``max_runs`` or if a run (each grid
    value of ``stop_time`` and ``step_size``) is over ``limits`` (default: those in force)."""
    n = count_runs(sweep)
    if n > max_runs:
        raise SweepError(f"{sweep.path}: {n} runs ({shape(sweep)}), over the limit of {max_runs} runs: "
                         "sweep fewer values or draws, or raise the limit with --max-runs N")
    sc = sweep.scenario
    columns = 1 + len(signals(sweep))
    keys = {k: f"[grid] {k}" if k in sweep.grid else f"the scenario's {k}" for k in SCENARIO_KEYS}
    keys["output_interval"] = "the scenario's output_interval"
    for stop in sweep.grid.get("stop_time", [sc.stop_time]):
        for step in sweep.grid.get("step_size", [sc.step_size]):
            est = estimate(0.0, stop, step, sc.output_interval, columns)
            found = None if est is None else problem(est, limits)
            if found is not None:
                raise SweepError(f"{sweep.path}: {grid_text(None, stop, step, sc.output_interval, keys)}: "
                                 f"{found[0]}; {found[1]}")
    return n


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


def _with_same(sweep: Sweep, params: dict[str, Any]) -> dict[str, Any]:
    """``params`` and the [same] parameters, copied from the swept ones or the scenario's."""
    for key, source in sweep.same.items():
        if source in params:
            params[key] = params[source]
        elif source in sweep.scenario.overrides:
            params[key] = sweep.scenario.overrides[source]
        else:  # (load_sweep refuses it)
            raise SweepError(f"{sweep.path}: [same] {key} = {source!r}: {source} is neither swept nor set "
                             "by the scenario")
    return params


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
            params = _with_same(sweep, dict(zip(keys, point, strict=True)) | drawn)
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
    from ...cosim.master import read_fmu_description
    from ...cosim.ssp import load_system

    with load_system(system_path, check_fmus=False) as system:
        for c in system.components:
            md, problem = read_fmu_description(c.fmu)
            if md is None:
                raise error(f"{problem} (build the FMUs: make fmus)")
            h.update(f"{c.name}:{md.guid}".encode())
