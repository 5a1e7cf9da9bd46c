"""``sbw-fusion check``: run scenarios and judge their ``[acceptance]`` criteria, for a CI.

:func:`run_check` loads every scenario first (a bad file is refused before anything runs), runs
the ones with criteria in parallel worker processes (a fresh interpreter each: no FMU state is
shared), each into ``OUT/runs/<scenario>/`` (``result.parquet``, swapped in whole), scores it
with :func:`sim_harness.studies.metrics.evaluate`, judges every criterion
(:func:`sim_harness.studies.acceptance.judge`) and writes ``OUT/check.md``, the table it prints.
``--junit FILE`` writes JUnit XML (junitparser): one test case per scenario and criterion, the
failure message naming the scenario, the criterion, the value, the bound and the run's folder.

Exit status: 0 every criterion holds; 1 a criterion fails or a run failed; 2 bad input (a
scenario file, a target without scenarios with criteria).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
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
                (chosen.append(s) if s.acceptance else skipped.append(s.name))
        else:
            s = load_scenario(target)
            if not s.acceptance:
                raise ScenarioError(f"{target}: no [acceptance] table: nothing to check")
            chosen.append(s)
    names = [s.name for s in chosen]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ScenarioError(f"scenarios named twice: {', '.join(twice)} (each runs into runs/<name>)")
    if not chosen:
        raise ScenarioError(f"{', '.join(map(str, targets))}: no scenario with an [acceptance] table")
    return chosen, skipped


def check_scenario(path: str, run_dir: str) -> dict[str, Any]:
    """Worker: run one scenario into ``run_dir`` and return its metrics (``rows``: estimate ->
    metrics row, ``grip``) or ``{"error": ...}``. Never raises."""
    try:
        import numpy as np

        from ..cosim.results import read_result
        from .metrics import evaluate, max_error, rmse
        from .outputs import run_folder
        from .scenario import run_scenario

        scenario = load_scenario(path)
        spec = scenario.metrics
        with run_folder(scenario.name, run_dir) as folder:  # refuses a folder that is not this run's
            run_scenario(scenario, folder.work, formats=(".parquet",))
        columns, _ = read_result(Path(run_dir) / "result.parquet")
        t = np.asarray(columns["time"])
        rows = {r["method"]: r for r in evaluate(t, columns[spec.truth], {k: columns[v] for k, v in
                                                                          spec.estimates.items()},
                                                 spec.settle_time, spec.frequency)}
        grip = None
        if spec.grip_estimate:
            g, truth = columns[spec.grip_estimate], columns[spec.grip_truth]
            grip = {"rmse": rmse(t, g, truth, spec.settle_time), "max_error": max_error(t, g, truth, spec.settle_time)}
        return {"rows": rows, "grip": grip}
    except Exception as exc:  # noqa: BLE001 - reported as the scenario's failure, the others go on
        text = str(exc) if isinstance(exc, (ScenarioError, ValueError, OSError)) else traceback.format_exc(limit=3)
        return {"error": f"{type(exc).__name__}: {text}"}


def run_check(targets: list[str | Path], out: str | Path, *, workers: int | None = None, log=print) -> CheckResult:
    """Run and judge (see the module docstring); writes ``out/runs/<scenario>/`` and ``out/check.md``."""
    start = time.perf_counter()
    scenarios, skipped = collect(targets)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ScenarioError(f"output folder {out}: exists and is not a folder")
    result = CheckResult(out, skipped=skipped)
    n = max(1, min(workers or os.cpu_count() or 1, len(scenarios)))
    context = multiprocessing.get_context("spawn")
    runs = {}
    (out / "runs").mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=n, mp_context=context) as pool:
        futures = {pool.submit(check_scenario, str(s.path), str(out / "runs" / s.name)): s for s in scenarios}
        for future in as_completed(futures):
            s = futures[future]
            try:
                runs[s.name] = future.result()
            except Exception as exc:  # noqa: BLE001 - a worker died: the scenario fails, the check goes on
                runs[s.name] = {"error": f"worker process failed: {type(exc).__name__}: {exc}"}
            log(f"  {s.name}: {runs[s.name].get('error') or 'ran'}")
    for s in scenarios:
        run = runs[s.name]
        if "error" in run:
            result.errors[s.name] = run["error"]
        else:
            result.verdicts[s.name] = judge(s.acceptance, run["rows"], run["grip"])
    result.wall_time_s = time.perf_counter() - start
    text = render(result)
    atomic_write(out / "check.md", lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return result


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
    failed = sum(not x.passed for v in result.verdicts.values() for x in v) + len(result.errors)
    lines += ["", f"{total - sum(not x.passed for v in result.verdicts.values() for x in v)} of {total} criteria "
              f"hold on {len(result.verdicts)} scenarios; {failed} failing"
              + (f"; {len(result.errors)} runs failed" if result.errors else "")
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
    xml = JUnitXml()
    xml.add_testsuite(suite)
    atomic_write(Path(path), lambda tmp: xml.write(str(tmp), pretty=True))
