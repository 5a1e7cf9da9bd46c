"""``sbw-fusion check``: run scenarios and judge their ``[acceptance]`` criteria, for a CI.

:func:`run_check` loads every scenario first (a bad file is refused before anything runs), runs
the ones with criteria in parallel on the sweep's Dask pool (a local cluster of one-thread
worker processes: no FMU state is shared with the calling process), each into
``OUT/runs/<scenario>/`` (``result.parquet``, swapped in whole; a finished run whose inputs have
not changed, :func:`inputs_key`, is reused), scores it with
:func:`sim_harness.studies.metrics.evaluate`, judges every criterion
(:func:`sim_harness.studies.acceptance.judge`) and its ``[regression]`` against its stored
reference (:mod:`sim_harness.studies.regression`; ``update_reference`` writes the reference from
the run first), and writes ``OUT/check.md``, the table it prints. ``--junit FILE`` writes JUnit
XML (junitparser): one test case per scenario and criterion, the failure message naming the
scenario, the criterion, the value, the bound and the run's folder.

Exit status: 0 every criterion holds; 1 a criterion fails or a run failed; 2 bad input (a
scenario file, a target without scenarios with criteria)."""

from __future__ import annotations

import json
import math
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..cosim.results import atomic_write
from .acceptance import Verdict, judge
from .scenario import Scenario, ScenarioError, load_scenario


@dataclass
class CheckResult:
    """What a check found: verdicts per scenario, the runs that failed, the scenarios skipped
    (no ``[acceptance]``)."""

    out: Path
    verdicts: dict[str, list[Verdict]] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    reused: int = 0  # runs taken from the output folder (inputs unchanged)

    @property
    def passed(self) -> bool:
        return not self.errors and all(v.passed for vs in self.verdicts.values() for v in vs)


def collect(targets: list[str | Path]) -> tuple[list[Scenario], list[str]]:
    """The scenarios of ``targets`` (files, or folders whose ``*.toml`` are taken) that have
    criteria, and the names of a folder's scenarios without. A file named on its own must have
    criteria; every file is loaded (and so checked) before anything runs."""
    chosen: list[Scenario] = []
    skipped: list[str] = []
    if not targets:
        raise ScenarioError("no scenario given: name scenario files or folders of them")
    for target in map(Path, targets):
        if target.is_dir():
            files = sorted(target.glob("*.toml"))
            if not files:
                raise ScenarioError(f"{target}: a folder without scenario files (*.toml)")
            for f in files:
                s = load_scenario(f)
                (chosen.append(s) if s.acceptance or s.regression else skipped.append(s.name))
        else:
            s = load_scenario(target)
            if not s.acceptance and s.regression is None:
                raise ScenarioError(f"{target}: no [acceptance] or [regression] table: nothing to check")
            chosen.append(s)
    names = [s.name for s in chosen]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ScenarioError(f"scenarios named twice: {', '.join(twice)} (each runs into runs/<name>)")
    if not chosen:
        raise ScenarioError(f"{', '.join(map(str, targets))}: no scenario with an [acceptance] or [regression] table")
    return chosen, skipped


def check_scenario(path: str, run_dir: str, update_reference: bool = False) -> dict[str, Any]:
    """Worker: run one scenario into ``run_dir`` and return its metrics (``rows``: estimate ->
    metrics row, ``grip``), its regression against its reference (``tubes``; with
    ``update_reference`` the reference is written from the run instead) or ``{"error": ...}``.
    Never raises."""
    try:
        import numpy as np

        from ..cosim.results import atomic_write, read_result
        from .metrics import evaluate, max_error, rmse
        from .outputs import run_folder
        from .scenario import run_scenario

        scenario = load_scenario(path)
        spec = scenario.metrics
        key = inputs_key(scenario)
        stamp = Path(run_dir) / "check.json"
        reused = _stamp(stamp) == key and (Path(run_dir) / "result.parquet").is_file()
        if not reused:
            with run_folder(scenario.name, run_dir) as folder:  # refuses a folder that is not this run's
                run_scenario(scenario, folder.work, formats=(".parquet",))
            atomic_write(stamp, lambda tmp: tmp.write_text(json.dumps({"inputs_key": key}), encoding="utf-8"))
        columns, _ = read_result(Path(run_dir) / "result.parquet")
        t = np.asarray(columns["time"])
        rows, grip, tubes = {}, None, []
        if spec is not None and spec.estimates:
            rows = {r["method"]: r for r in evaluate(t, columns[spec.truth], {k: columns[v] for k, v in
                                                                              spec.estimates.items()},
                                                     spec.settle_time, spec.frequency)}
        if spec is not None and spec.grip_estimate:
            g, truth = columns[spec.grip_estimate], columns[spec.grip_truth]
            grip = {"rmse": rmse(t, g, truth, spec.settle_time), "max_error": max_error(t, g, truth, spec.settle_time)}
        if scenario.regression is not None:
            from .regression import compare, read_reference, write_reference

            if update_reference:
                write_reference(columns, scenario.regression)
            tubes = compare(columns, read_reference(scenario.regression), scenario.regression)
        return {"rows": rows, "grip": grip, "tubes": tubes, "reused": reused}
    except Exception as exc:  # noqa: BLE001 - reported as the scenario's failure, the others go on
        text = str(exc) if isinstance(exc, (ScenarioError, ValueError, OSError)) else traceback.format_exc(limit=3)
        return {"error": f"{type(exc).__name__}: {text}"}


def inputs_key(scenario: Scenario) -> str:
    """SHA-256 of what a run depends on: the scenario file, its system file, the GUIDs of the
    system's FMUs (hashes of their bundled sources and data) and the files its ``*_path`` /
    ``*_file`` parameters name. A finished run with the same key is reused."""
    import hashlib

    from .sweep import hash_fmu_guids

    h = hashlib.sha256(scenario.path.read_bytes())
    h.update(scenario.system.read_bytes())
    hash_fmu_guids(h, scenario.system, lambda problem: ScenarioError(f"{scenario.path}: {problem}"))
    for key, value in sorted(scenario.parameters.items()):
        if key.endswith(("_path", "_file")) and isinstance(value, str) and Path(value).is_file():
            h.update(key.encode() + Path(value).read_bytes())
    return h.hexdigest()


def _stamp(path: Path) -> str | None:
    try:
        value = json.loads(path.read_text(encoding="utf-8")).get("inputs_key")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, str) else None


def run_check(targets: list[str | Path], out: str | Path, *, workers: int | None = None,
              update_reference: bool = False, log=print) -> CheckResult:
    """Run and judge (see the module docstring); writes ``out/runs/<scenario>/`` and ``out/check.md``."""
    start = time.perf_counter()
    scenarios, skipped = collect(targets)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"output folder {out}: exists and is not a folder")
    result = CheckResult(out, skipped=skipped)
    from dask.distributed import Client, as_completed

    from .sweep import local_cluster

    n = max(1, min(workers or os.cpu_count() or 1, len(scenarios)))
    runs = {}
    (out / "runs").mkdir(parents=True, exist_ok=True)
    # the sweep's Dask pool: one-thread worker processes (a fresh interpreter each, no FMU state
    # shared with this process)
    with local_cluster(n) as cluster, Client(cluster) as client:
        futures = {client.submit(check_scenario, str(s.path), str(out / "runs" / s.name), update_reference,
                                 key=f"check-{s.name}", pure=False, retries=0): s for s in scenarios}
        for future in as_completed(list(futures)):
            s = futures[future]
            try:
                runs[s.name] = future.result()
            except Exception as exc:  # noqa: BLE001 - a worker died: the scenario fails, the check goes on
                runs[s.name] = {"error": f"worker process failed: {type(exc).__name__}: {exc}"}
            run = runs[s.name]
            log(f"  {s.name}: {run.get('error') or ('reused (inputs unchanged)' if run.get('reused') else 'ran')}")
    for s in scenarios:
        run = runs[s.name]
        if "error" in run:
            result.errors[s.name] = run["error"]
        else:
            result.reused += bool(run.get("reused"))
            result.verdicts[s.name] = judge(s.acceptance, run["rows"], run["grip"]) + _tube_verdicts(run["tubes"])
    result.wall_time_s = time.perf_counter() - start
    text = render(result)
    atomic_write(out / "check.md", lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return result


def _tube_verdicts(tubes) -> list[Verdict]:
    """A verdict per regressed signal: measured is how far outside its tube it first is."""
    from .acceptance import Criterion

    verdicts = []
    for r in tubes:
        if r.missing:
            bound = f"inside its tube ({r.missing})"
        elif r.passed:
            bound = "inside its tube"
        else:
            bound = (f"inside its tube: first out at t = {r.first_time:.6g} s by {r.excess:.4g}, "
                     f"worst {r.worst:.4g}")
        verdicts.append(Verdict(Criterion("tube", r.signal, "tube", 0), r.passed,
                                0.0 if r.passed else (None if r.missing else r.excess), bound))
    return verdicts


def _value(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.4g}"


def render(result: CheckResult) -> str:
    """The table of every criterion: scenario, criterion, measured, bound, verdict."""
    lines = ["| scenario | criterion | measured | bound | verdict |", "|---|---|---|---|---|"]
    for name, verdicts in result.verdicts.items():
        for v in verdicts:
            lines.append(f"| {name} | {v.criterion.text} | {_value(v.measured)} | {v.bound} | "
                         f"{'pass' if v.passed else '**FAIL**'} |")
    for name, error in result.errors.items():
        lines.append(f"| {name} | (the run) | - | completes | **FAIL**: {error.splitlines()[0]} |")
    total = sum(len(v) for v in result.verdicts.values())
    not_held = sum(not x.passed for v in result.verdicts.values() for x in v)
    lines += ["", f"{total - not_held} of {total} criteria "
              f"hold on {len(result.verdicts)} scenarios; {not_held + len(result.errors)} failing"
              + (f"; {len(result.errors)} runs failed" if result.errors else "")
              + (f"; {result.reused} runs reused (inputs unchanged)" if result.reused else "")
              + (f"; without [acceptance], not run: {', '.join(result.skipped)}" if result.skipped else "")
              + f" ({result.wall_time_s:.1f} s wall time).", ""]
    return "\n".join(lines)


def write_junit(result: CheckResult, path: str | Path) -> None:
    """JUnit XML of the check (junitparser): a suite, one case per scenario and criterion."""
    from junitparser import Error, Failure, JUnitXml, TestCase, TestSuite

    suite = TestSuite("sbw-fusion check")
    for name, verdicts in result.verdicts.items():
        run_dir = result.out / "runs" / name
        for v in verdicts:
            case = TestCase(v.criterion.text, classname=name)
            if not v.passed:
                case.result = [Failure(f"{name}: {v.criterion.text}: measured {_value(v.measured)}, bound {v.bound}; "
                                       f"run folder {run_dir}")]
            suite.add_testcase(case)
    for name, error in result.errors.items():
        case = TestCase("the run completes", classname=name)
        case.result = [Error(f"{name}: the run failed: {error.splitlines()[0]}; run folder "
                             f"{result.out / 'runs' / name}")]
        suite.add_testcase(case)
    suite.time = result.wall_time_s
    # the attributes the Jenkins JUnit schema (junit-10.xsd, what CI servers read) requires of a suite
    suite.timestamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    suite.hostname = socket.gethostname() or "localhost"
    xml = JUnitXml()
    xml.add_testsuite(suite)
    atomic_write(Path(path), lambda tmp: xml.write(str(tmp), pretty=True))
