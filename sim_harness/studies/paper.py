"""``sbw-fusion paper``: the paper's evaluation on the co-simulation bench.

:func:`run_paper` builds the FMUs if they are missing, makes sure the installed calibration is
that of the current inputs (:func:`sim_harness.studies.calibrate.ensure_calibrated`: it recalibrates and
rebuilds only when an input changed), then runs every evaluation scenario of
``scenarios/evaluation/`` on ``systems/sbw_hil.ssd`` (the native plant with SbwTorqueEstimator.fmu in
the loop), in parallel over worker processes, and writes into ``DIR``:

- ``runs/<scenario>/result.parquet`` (the co-simulation, every recorded signal with units and
  the run's metadata) and ``runs/<scenario>/offline.parquet`` (the bench-side methods, below);
- ``metrics.csv``: one row per scenario and method, RMSE and maximum error (N.m), lag (ms, and %
  of the period for sine tests), amplitude error (N.m); see :mod:`sim_harness.studies.paper_report`;
- ``grip.csv``: per scenario the RMSE and maximum error (unit 1) of the estimator's front-axle
  friction utilisation against the plant's true one;
- ``runs.json``: per scenario the wall time, the replay check, peak |a_y| and truth, the share of
  samples the saturation logic spent in channel 2, or the error of a failed run;
- ``report.md`` and its figures (:func:`sim_harness.studies.paper_report.write_paper_report`).

Methods: ``dr``, ``do``, ``fusion_paper`` (the paper's Kalman filter) and ``fusion`` (the product's
default fusion) are the estimator FMU's outputs in the co-simulation;
``dr_nologic`` is the same DR with the saturation logic off and ``oracle`` the UKF on the plant's
own model (:mod:`sim_harness.studies.oracle`; on the paper's scenarios only, :data:`PAPER_SCENARIOS`),
both computed by the bench on the recorded sensor signals. The logic-off DR is the estimator
package replayed on those signals with one parameter changed; the replay with the shipped
parameters is checked against the FMU's own outputs (``replay_difference``, N.m: zero when the
FMU is the package with the installed calibration).

Both estimator FMUs: each scenario also runs on its system's all-native twin, ``<system>_native.ssd``
beside it (``systems/sbw_hil_native.ssd``: SbwTorqueEstimatorNative.fmu on the same native plant),
into ``runs/<scenario>/native/``; ``native_difference`` is the largest difference of any recorded
signal at any sample between the two runs, relative with a floor of 1 (zero when the C estimator
gives the Python package's doubles). A system without such a twin, or one that is itself native,
is not compared (``native_difference`` is then absent).

An evaluation scenario must not set an estimator parameter (one tuned set serves all):
:func:`evaluation_scenarios` refuses one that does.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import multiprocessing
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..cosim.results import atomic_write
from .scenario import Scenario, ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[2]
EVALUATION_DIR = REPO / "scenarios" / "evaluation"
SYSTEM = REPO / "systems" / "sbw_hil.ssd"
ESTIMATOR = "estimator"
#: metrics.csv columns, in order (units: N.m, N.m, ms, % of the period, N.m)
COLUMNS = ("scenario", "method", "rmse", "max_error", "lag_ms", "lag_percent", "amplitude_error")
#: methods in the order of the tables
METHODS = ("dr", "dr_nologic", "do", "fusion_paper", "fusion", "oracle")
#: FMU outputs recorded per method (fusion_paper: the paper's Kalman filter, kept as a variant;
#: fusion: the product's default fusion)
FMU_METHODS = {"dr": "estimator.torque_dr", "do": "estimator.torque_do",
               "fusion_paper": "estimator.torque_fusion_paper", "fusion": "estimator.torque_fusion"}
#: the paper's tests (docs/scenarios.md); every other evaluation scenario is the robustness block, which
#: is scored without the oracle (its cost per sample would dominate the run; it is a bound, not a method)
PAPER_SCENARIOS = ("dlc_low_mu", "dlc_mu05", "dlc_mu08", "dlc_uneven", "dr_logic_low_mu", "sine_1hz", "sine_1p5hz",
                   "sine_2hz")
#: the estimator's front-axle friction utilisation (1) and the plant's true one (1)
GRIP_ESTIMATE, GRIP_TRUTH = "estimator.front_grip_utilization", "vehicle.front_grip_utilization_true"
#: grip.csv columns, in order (units: 1, 1; an empty cell where the signals were not recorded)
GRIP_COLUMNS = ("scenario", "rmse", "max_error")


def estimator_overrides(scenario: Scenario) -> list[str]:
    """The scenario's parameter and seed keys that address the estimator component."""
    return sorted(k for k in scenario.overrides if k.split(".", 1)[0] == ESTIMATOR)


def evaluation_scenarios(directory: Path = EVALUATION_DIR) -> list[Scenario]:
    """The evaluation scenarios, checked: kind "evaluation", the bench with the estimator, no
    estimator parameter set. Raises :class:`ScenarioError` naming the file and the key."""
    scenarios = []
    for path in sorted(Path(directory).glob("*.toml")):
        s = load_scenario(path)
        if s.kind != "evaluation":
            raise ScenarioError(f"{path}: kind must be 'evaluation' in {directory}, found {s.kind!r}")
        touched = estimator_overrides(s)
        if touched:
            raise ScenarioError(f"{path}: an evaluation scenario must not set an estimator parameter "
                                f"(one tuned set serves every scenario), found {', '.join(touched)}")
        if s.metrics is None or set(s.metrics.estimates) != set(FMU_METHODS):
            raise ScenarioError(f"{path}: [metrics.estimates] must name exactly {', '.join(FMU_METHODS)}")
        scenarios.append(s)
    if not scenarios:
        raise ScenarioError(f"{directory}: no scenario files (*.toml)")
    return scenarios


def plant_overrides(scenario: Scenario) -> tuple[float, dict[str, Any]]:
    """(mu, the other plant parameters) of a scenario, under the plant FMUs' names, for the oracle."""
    plant = {}
    for key, value in scenario.overrides.items():
        component, name = key.split(".", 1)
        if component in ("vehicle", "rack"):
            plant[name] = value
    mu = float(plant.pop("mu", 1.0))
    return mu, plant


def native_twin(system: Path) -> Path | None:
    """``<system>_native.ssd`` beside ``system`` if there is one (the same bench with every FMU
    native), else ``None``; ``None`` too for a system that is itself the native one."""
    system = Path(system)
    if system.stem.endswith("_native"):
        return None
    twin = system.with_name(f"{system.stem}_native{system.suffix}")
    return twin if twin.is_file() else None


def largest_difference(ours: dict[str, Any], reference: dict[str, Any]) -> float:
    """The largest ``|a - b| / max(1, |b|)`` over every signal and sample two runs both recorded
    (``inf`` if they recorded different signals or sample counts)."""
    import numpy as np

    if set(ours) != set(reference):
        return float("inf")
    worst = 0.0
    for name, b in reference.items():
        a, b = np.asarray(ours[name], dtype=float), np.asarray(b, dtype=float)
        if a.shape != b.shape:
            return float("inf")
        d = np.abs(a - b) / np.maximum(1.0, np.abs(b))
        if np.any(np.isnan(d) & ~(np.isnan(a) & np.isnan(b))):
            return float("inf")
        worst = max(worst, float(np.nanmax(d, initial=0.0)))
    return worst


def run_dr(columns: dict[str, Any], p: Any, step: float | None = None) -> Any:
    """The estimator's ``torque_dr`` replayed offline, N.m: what
    ``sbw_estimator.calibration.run_estimator(columns, p, step)["torque_dr"]`` gives, bit for bit,
    without the DO and the fusions (DR reads neither; ``dr_nologic`` is DR alone). The same
    samples are rejected (the output held), the saturation logic restarts after them as the
    estimator's does, and the output is 0 below ``min_speed``."""
    import numpy as np

    from sbw_estimator.calibration import SIGNALS
    from sbw_estimator.estimator import FusionEstimator

    from .replay import INPUTS

    t = np.asarray(columns["time"], dtype=float)
    n = t.size
    dts = np.diff(t, prepend=t[0]).tolist() if step is None else [float(step)] * n
    est = FusionEstimator(p)
    valid, dr = est._valid, est.dr
    torque = est.out.torque_dr
    out = [torque] if n else []
    gap = False
    inputs = (np.asarray(columns[SIGNALS[k]], dtype=float).tolist() for k in INPUTS)
    samples = zip(dts, *inputs, strict=True)
    next(samples, None)
    for dt, d, u, r, ay, cur, x in samples:
        try:
            ok = valid(dt, d, u, r, ay, cur, x)
        except TypeError:
            ok = False
        if not ok:
            gap = True
        else:
            if gap:
                dr.logic.restart()
                gap = False
            rec = dr.reconstruct(d, u, r, ay, dt)
            torque = 0.0 if rec is None else rec.torque
        out.append(torque)
    return np.array(out, dtype=float)


def run_evaluation(path: str, out_dir: str, oracle: bool = True, system: str | None = None) -> dict[str, Any]:
    """Worker: one evaluation scenario, co-simulated and scored (on ``system`` instead of the
    scenario's own if given). Never raises: a failure is returned as ``{"scenario", "error"}``,
    with the rows of what completed."""
    start = time.perf_counter()
    name = Path(path).stem
    try:
        import numpy as np
        import pyarrow as pa
        import pyarrow.parquet as pq

        from sbw_estimator.calibration import run_estimator
        from sbw_estimator.params import EstimatorParameters

        from .metrics import evaluate
        from .oracle import run_oracle
        from .scenario import run_scenario

        scenario = load_scenario(path)
        if system is not None:
            scenario = dataclasses.replace(scenario, system=Path(system))
        name = scenario.name
        run_dir = Path(out_dir) / "runs" / name
        result = run_scenario(scenario, run_dir, formats=(".parquet",))
        if not result.complete:
            return {"scenario": name, "error": f"the co-simulation stopped early: {result.error}",
                    "wall_time_s": time.perf_counter() - start}
        c = result.columns
        twin = native_twin(scenario.system)
        native_difference = None
        if twin is not None:
            other = run_scenario(dataclasses.replace(scenario, system=twin), run_dir / "native", formats=(".parquet",))
            if not other.complete:
                return {"scenario": name, "error": f"the run on {twin.name} stopped early: {other.error}",
                        "wall_time_s": time.perf_counter() - start}
            native_difference = largest_difference(other.columns, c)
        shipped = EstimatorParameters()
        replay = run_estimator(c, shipped, step=scenario.step_size)
        # the replay is checked on every FMU output the package's replay also computes
        compared = [m for m in FMU_METHODS if f"torque_{m}" in replay]
        difference = max((float(np.max(np.abs(replay[f"torque_{m}"] - c[FMU_METHODS[m]]))) for m in compared),
                         default=float("nan"))
        offline = {"time": np.asarray(c["time"]),
                   "dr_nologic": run_dr(c, dataclasses.replace(shipped, saturation_logic=False),
                                        step=scenario.step_size)}
        if oracle and name in PAPER_SCENARIOS:
            mu, plant = plant_overrides(scenario)
            offline["oracle"] = run_oracle(c, mu, **plant)
        table = pa.table({k: pa.array(v, type=pa.float64()) for k, v in offline.items()})
        table = table.replace_schema_metadata({"units": "time: s, others: N.m"})
        atomic_write(run_dir / "offline.parquet", lambda tmp: pq.write_table(table, tmp))
        spec = scenario.metrics
        estimates = {m: c[sig] for m, sig in FMU_METHODS.items()}
        estimates.update({m: offline[m] for m in ("dr_nologic", "oracle") if m in offline})
        rows = evaluate(c["time"], c[spec.truth], {m: estimates[m] for m in METHODS if m in estimates},
                        settle=spec.settle_time, frequency=spec.frequency)
        for row in rows:
            row["scenario"] = name
        grip = None
        if GRIP_ESTIMATE in c and GRIP_TRUTH in c:
            from .metrics import max_error, rmse

            args = (c["time"], c[GRIP_ESTIMATE], c[GRIP_TRUTH], spec.settle_time)
            grip = {"rmse": rmse(*args), "max_error": max_error(*args),
                    "peak_truth": float(np.max(np.abs(c[GRIP_TRUTH])))}
        return {"scenario": name, "rows": rows, "replay_difference": difference, "replay_compared": compared,
                **({} if twin is None else {"native_difference": native_difference, "native_system": twin.name}),
                "grip": grip,
                "saturation_fraction": float(np.mean(np.asarray(c["estimator.saturation_active"], dtype=float))),
                "input_faults": int(np.sum(np.asarray(c["estimator.input_fault"], dtype=float) > 0.5)),
                "peak_lateral_accel": float(np.max(np.abs(c["vehicle.lateral_accel"]))),
                "peak_truth": float(np.max(np.abs(c[spec.truth]))),
                "simulated_s": float(c["time"][-1]),
                "cosim_wall_time_s": float(result.metadata.get("wall_time_s", 0.0)),
                "wall_time_s": time.perf_counter() - start}
    except Exception as exc:  # noqa: BLE001 - reported per scenario; the others go on
        return {"scenario": name, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "wall_time_s": time.perf_counter() - start}


@dataclass
class PaperResult:
    """What :func:`run_paper` produced."""

    out: Path
    runs: dict[str, dict[str, Any]] = field(default_factory=dict)
    wall_time_s: float = 0.0

    @property
    def failed(self) -> list[str]:
        return [n for n, r in self.runs.items() if "error" in r]


def build_fmus(dest: Path, log) -> None:
    """``sbw-fusion build --dest DEST`` in a child process (as ``make fmus`` does): a build after
    FMUs were loaded in this process would see pythonfmu's state from the loaded ones."""
    import subprocess
    import sys

    log(f"paper: building the FMUs into {dest}")
    done = subprocess.run([sys.executable, "-m", "sim_harness.cli", "build", "--dest", str(dest)], cwd=REPO,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"building the FMUs into {dest} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    (dest / ".built").touch()


#: what the FMUs are built from (the Makefile's FMU_INPUTS)
FMU_SOURCES = ("fmu_src", "vehicle_models", "sbw_estimator", "sbw_common")


def _newest_source() -> float:
    newest = 0.0
    for folder in FMU_SOURCES:
        for path in (REPO / folder).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                newest = max(newest, path.stat().st_mtime)
    return newest


def _ensure_fmus(scenarios: list[Scenario], log) -> None:
    """Build the FMUs of the repository's build folder when one is missing or older than a
    source (as ``make fmus`` would); FMUs elsewhere (a user's, a test's) are only required."""
    from ..cosim.ssp import load_system

    fmus = set()
    systems = {s.system for s in scenarios}
    systems |= {twin for twin in map(native_twin, systems) if twin is not None}  # each scenario runs on it too
    for path in systems:
        with load_system(path, check_fmus=False) as system:
            fmus |= {Path(c.fmu).resolve() for c in system.components}
    ours = REPO / "build" / "fmus"
    missing = [f for f in fmus if not f.is_file()]
    stale = [f for f in fmus if f.is_file() and f.parent == ours and f.stat().st_mtime < _newest_source()]
    outside = [f for f in missing if f.parent != ours]
    if outside:
        raise FileNotFoundError(f"FMU(s) missing: {', '.join(map(str, sorted(outside)))} (only {ours} "
                                "is built by sbw-fusion paper)")
    if missing or stale:
        log(f"paper: {len(missing)} FMU(s) missing, {len(stale)} older than their sources")
        build_fmus(ours, log)


def write_metrics_csv(rows: list[dict[str, Any]], path: Path) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    for r in rows:
        writer.writerow(["" if r.get(c) is None else r.get(c) for c in COLUMNS])
    atomic_write(path, lambda tmp: tmp.write_text(buf.getvalue(), encoding="utf-8"))


def write_grip_csv(runs: dict[str, dict[str, Any]], path: Path) -> None:
    """grip.csv: per scenario the error of estimator.front_grip_utilization against
    vehicle.front_grip_utilization_true (RMSE and maximum, unit 1); empty cells where a run did not
    record both (or failed)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(GRIP_COLUMNS)
    for name, run in runs.items():
        grip = run.get("grip") or {}
        writer.writerow([name, *("" if grip.get(c) is None else grip[c] for c in GRIP_COLUMNS[1:])])
    atomic_write(path, lambda tmp: tmp.write_text(buf.getvalue(), encoding="utf-8"))


def run_paper(out_dir: str | Path, *, workers: int | None = None, oracle: bool = True,
              scenario_dir: Path = EVALUATION_DIR, calibration_dir: str | Path | None = None,
              calibrate: bool = True, force: bool = False, system: str | Path | None = None,
              log=print) -> PaperResult:
    """Run the paper's evaluation into ``out_dir`` (see the module docstring).

    ``system``: an ``.ssd``/``.ssp`` every scenario runs on instead of its own (the same bench
    with another build of the estimator, such as ``systems/sbw_hil_native.ssd``); its components
    and connections are checked as the scenarios' own are.

    ``out_dir`` is checked (writable, no file in the way) and locked before anything runs, and
    refused if it holds something other than a previous paper evaluation unless ``force``
    (:func:`sim_harness.studies.outputs.paper_folder`). ``calibrate=False`` skips the check of
    the installed calibration (tests, which must not rewrite the repository, check it on their own).
    """
    from .calibrate import ensure_calibrated
    from .outputs import paper_folder

    start = time.perf_counter()
    out = Path(out_dir)
    scenarios = evaluation_scenarios(scenario_dir)
    if system is not None:
        system = Path(system).resolve()
        if system.suffix.lower() not in (".ssd", ".ssp") or not system.is_file():
            raise ScenarioError(f"--system {system}: allowed an existing .ssd or .ssp file")
        scenarios = [dataclasses.replace(s, system=system) for s in scenarios]
    # Everything is written into a fresh sibling folder and swapped in at the end: DIR holds either
    # the previous complete run or this one, never a mix, and an interrupted run leaves DIR as it was.
    with paper_folder(out, force=force) as folder:
        _ensure_fmus(scenarios, log)
        if calibrate and ensure_calibrated(calibration_dir or REPO / "results" / "calibration", log=log):
            from ..cosim.ssp import load_system

            with load_system(SYSTEM, check_fmus=False) as system:
                estimator = next(c.fmu for c in system.components if c.name == ESTIMATOR)
            build_fmus(estimator.parent, log)  # the estimator FMU ships the new calibration
        result = _run_into(folder.work, out, scenarios, workers, oracle, start, log,
                           None if system is None else str(system))
    result.out = out
    result.wall_time_s = time.perf_counter() - start  # the report's figures included
    return result


def _run_into(out: Path, final: Path, scenarios: list[Scenario], workers: int | None, oracle: bool,
              start: float, log, system: str | None = None) -> PaperResult:
    """Run into ``out``; the result (and the report) names ``final``, where it will be."""
    # the longest first, so two workers finish together
    order = sorted(scenarios, key=lambda s: -s.stop_time)
    n = max(1, min(workers or os.cpu_count() or 1, len(order)))
    log(f"paper: {len(order)} evaluation scenarios on {n} worker process{'es' if n > 1 else ''}")
    result = PaperResult(final)
    context = multiprocessing.get_context("spawn")  # a clean interpreter per worker: no FMU state forked
    with ProcessPoolExecutor(max_workers=n, mp_context=context) as pool:
        futures = {pool.submit(run_evaluation, str(s.path), str(out), oracle, system): s.name for s in order}
        for future in as_completed(futures):
            name = futures[future]
            try:
                run = future.result()
            except Exception as exc:  # noqa: BLE001 - a worker died (BrokenProcessPool): report it
                run = {"scenario": name, "error": f"worker process failed: {type(exc).__name__}: {exc}"}
            result.runs[name] = run
            status = run.get("error") or f"{run['simulated_s']:.1f} s simulated in {run['wall_time_s']:.1f} s"
            log(f"  {name}: {status}")
    result.runs = {s.name: result.runs[s.name] for s in scenarios}
    rows = [row for run in result.runs.values() for row in run.get("rows", [])]
    result.wall_time_s = time.perf_counter() - start
    from .paper_report import write_paper_report

    write_metrics_csv(rows, out / "metrics.csv")
    write_grip_csv(result.runs, out / "grip.csv")
    summary = {"wall_time_s": result.wall_time_s, "workers": n, "oracle": oracle,
               "system": None if system is None else Path(system).name,
               "runs": {k: {f: v for f, v in r.items() if f != "rows"} for k, r in result.runs.items()}}
    atomic_write(out / "runs.json", lambda tmp: tmp.write_text(json.dumps(summary, indent=1), encoding="utf-8"))
    write_paper_report(out, scenarios, result)
    return result
