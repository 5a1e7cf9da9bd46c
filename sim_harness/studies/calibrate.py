"""``sbw-fusion calibrate``: run the calibration manoeuvres on the bench and fit the estimator.

The calibration set of docs/scenarios.md, as scenario files in
``scenarios/calibration/`` (kind = "calibration", never evaluated on):

- ``steady_circle.toml``: ISO 4138 constant-speed circular test -> the k_eq(|a_y|) table and the
  total trail (:func:`sbw_estimator.calibration.circle_parameters`), from the measured signals;
- the tuning manoeuvres (:data:`TUNING`: slaloms on mu 0.8, 0.5 and 0.3 and on rough roads, steps
  into the limit and in the linear range, swept sines, a weave, a low-speed lane change, a loaded
  car, sensor clusters off their calibration, and the circle) -> the DO's bandwidth and friction
  velocities, the product fusion's model branch and its corrections from the DO, and the paper's
  Q and R (:func:`sbw_estimator.calibration.tune`), with the tables and trail of the first step.

The result is ``DIR/calibration.toml`` (and ``DIR/calibration.md``, what was found); with
``--install`` it also replaces ``sbw_estimator/data/calibration.toml``, the estimator's (and so
the FMU's) defaults, which a rebuild of the FMUs then ships. A run is cached in
``DIR/cache/<key>.toml`` under the SHA-256 of its inputs (scenario files, the plant system, the
GUIDs of its FMUs, which are hashes of their bundled sources and so do not change from one build
to the next, the estimator's sources and nominal data): the same inputs give the cached result
without simulating. The installed file records its key too, so :func:`ensure_calibrated`
(``sbw-fusion paper``) recalibrates only when an input changed.

A new key runs the manoeuvres again (a minute or two), but the tuning (most of an hour) is
reused when the recorded runs are bit for bit those of a cached calibration: the cache also keeps
each result under :func:`runs_key`, the SHA-256 of the same files and of every recorded value.
So a rebuilt FMU whose outputs did not change (a new GUID from an edited comment, a safer error
path) costs the runs, not the tuning; the log says which was reused.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Any

from ..cosim.results import atomic_write

REPO = Path(__file__).resolve().parents[2]
CALIBRATION_DIR = REPO / "scenarios" / "calibration"
CIRCLE = "steady_circle"
TUNING = ("slalom_mu08", "slalom_mu05", "step_mu05", "slalom_rough_c", "slalom_mu03", "chirp_mu09", "chirp_100kmh",
          "weave_90kmh", "dlc_35kmh", "step_3ms2_110kmh", "step_limit_90kmh", "loaded_sine_90kmh",
          "sensor_bias_slalom_70kmh", "rough_b_weave_110kmh", "rough_d_slalom_45kmh", "sensor_bias_step_90kmh", CIRCLE)


SYSTEM = REPO / "systems" / "sbw_plant.ssd"
_KEY_LINE = re.compile(r"^# inputs key \(sha256\): ([0-9a-f]{64})$", re.MULTILINE)


def _hash_files(h) -> None:
    """The files the calibration depends on besides the FMUs, into ``h``."""
    files = sorted(CALIBRATION_DIR.glob("*.toml")) + sorted((REPO / "sbw_estimator").glob("*.py"))
    files += [REPO / "sbw_estimator" / "data" / "vehicle.toml", SYSTEM]
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes())


def inputs_key(fmu_files: list[Path]) -> str:
    """SHA-256 over everything the calibration result depends on (FMUs by their GUIDs)."""
    from ..cosim.master import read_fmu_description

    h = hashlib.sha256()
    _hash_files(h)
    for f in sorted(fmu_files, key=lambda f: f.name):
        md, problem = read_fmu_description(f)
        if md is None:
            raise FileNotFoundError(f"calibration: {problem} (build the FMUs: make fmus)")
        h.update(f.name.encode() + b"\0" + md.guid.encode())
    return h.hexdigest()


def runs_key(runs: dict[str, dict[str, Any]]) -> str:
    """SHA-256 over the files of :func:`inputs_key` and the recorded runs themselves (each run's
    name, and each column's name, dtype, shape and bytes, in order): what the tuning reads."""
    import numpy as np

    h = hashlib.sha256()
    _hash_files(h)
    for name, columns in runs.items():
        h.update(b"run\0" + name.encode() + b"\0")
        for column, values in columns.items():
            a = np.ascontiguousarray(values)
            h.update(f"{column}\0{a.dtype.str}\0{a.shape}\0".encode() + a.tobytes())
    return h.hexdigest()


def current_key() -> str:
    """:func:`inputs_key` of the plant system's FMUs as built now."""
    from ..cosim.ssp import load_system

    with load_system(SYSTEM) as system:
        return inputs_key([c.fmu for c in system.components])


def installed_key() -> str | None:
    """The inputs key recorded in the installed ``sbw_estimator/data/calibration.toml``."""
    from sbw_estimator.params import CALIBRATION_FILE

    found = _KEY_LINE.search(CALIBRATION_FILE.read_text(encoding="utf-8"))
    return found.group(1) if found else None


def ensure_calibrated(out_dir: str | Path, *, log=print) -> bool:
    """Recalibrate and install when the installed calibration's key is not the inputs' key.

    Returns True when a new calibration was installed (the estimator FMU must be rebuilt).
    """
    key = current_key()
    if installed_key() == key:
        log(f"calibration: installed sbw_estimator/data/calibration.toml matches the inputs (key {key[:16]})")
        return False
    log("calibration: inputs changed since the installed calibration; recalibrating")
    calibrate(out_dir, install=True, log=log)
    return True


def calibrate(out_dir: str | Path, *, install: bool = False, log=print) -> Path:
    """Run (or reuse) the calibration; return the path of ``calibration.toml`` in ``out_dir``."""
    from sbw_estimator.params import CALIBRATION_FILE

    out = Path(out_dir)
    (out / "cache").mkdir(parents=True, exist_ok=True)
    key = current_key()
    cached = out / "cache" / f"{key[:32]}.toml"
    target = out / "calibration.toml"
    if cached.is_file():
        log(f"calibration inputs unchanged (key {key[:16]}): reusing {cached}")
        text = cached.read_text(encoding="utf-8")
    else:
        runs = _record_runs(out, log)
        by_runs = out / "cache" / f"runs-{runs_key(runs)[:32]}.toml"
        if by_runs.is_file():
            log(f"the recorded runs are bit for bit those of a cached calibration: reusing its tuning ({by_runs.name})")
            text = _KEY_LINE.sub(f"# inputs key (sha256): {key}", by_runs.read_text(encoding="utf-8"), count=1)
        else:
            text = _tune(runs, key, out, log)
            atomic_write(by_runs, lambda tmp: tmp.write_text(text, encoding="utf-8"))
        atomic_write(cached, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    atomic_write(target, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    if install:
        atomic_write(CALIBRATION_FILE, lambda tmp: tmp.write_text(text, encoding="utf-8"))
        log(f"installed {CALIBRATION_FILE} (rebuild the FMUs to ship it: make fmus)")
    return target


def _record_runs(out: Path, log) -> dict[str, dict[str, Any]]:
    """The circle and the tuning manoeuvres on the plant system: name -> recorded columns."""
    from .scenario import load_scenario, run_scenario

    runs = {}
    for name in dict.fromkeys((CIRCLE, *TUNING)):
        scenario = load_scenario(CALIBRATION_DIR / f"{name}.toml")
        result = run_scenario(scenario, out / "runs" / name, formats=(".parquet",))
        if not result.complete:
            raise RuntimeError(f"calibration run {name} stopped early: {result.error}")
        runs[name] = result.columns
        log(f"ran {name}: {len(result.columns['time'])} rows")
    return runs


def _tune(runs: dict[str, dict[str, Any]], key: str, out: Path, log) -> str:
    """The circle's tables and trail, then the tuning: the text of ``calibration.toml`` (and
    ``out/calibration.md``, what was found)."""
    import os

    from sbw_estimator.calibration import calibration_toml, circle_parameters, tune
    from sbw_estimator.params import EstimatorParameters

    # the nominal data sheet values; the calibrated ones start from the shipped file's
    base = EstimatorParameters()
    p, points = circle_parameters(runs[CIRCLE], base)
    log(f"circle test: {len(points)} steady points, |a_y| up to {points[-1].lateral_accel:.2f} m/s2, "
        f"total trail {p.total_trail * 1e3:.2f} mm, k_eq {points[0].keq:.0f} -> {points[-1].keq:.0f} N/rad")
    tuned, info = tune([runs[n] for n in TUNING], p, workers=min(2, os.cpu_count() or 1), log=log)
    provenance = {"inputs key (sha256)": key, "circle points": len(points),
                  "DO mean RMSE on the tuning manoeuvres (N.m)": f"{info['do_rmse']:.4f}",
                  "fusion mean RMSE on the tuning manoeuvres (N.m)": f"{info['fusion_rmse']:.4f}",
                  "fusion tuning objective": f"{info['fusion_objective']:.4f}",
                  "paper's fusion mean RMSE on the tuning manoeuvres (N.m)": f"{info['fusion_paper_rmse']:.4f}",
                  "tuning evaluations": info["evaluations"]}
    text = calibration_toml(tuned, provenance)
    rows = "\n".join(f"| {pt.lateral_accel:.2f} | {pt.steer_angle:.4f} | {pt.yaw_rate:.4f} | {pt.keq:.0f} | "
                     f"{pt.torque:.3f} |" for pt in points)
    report = (f"# Calibration\n\nInputs key `{key}`.\n\n## Steady-state circular test\n\n"
              "| a_y (m/s2) | steer angle (rad) | yaw rate (rad/s) | k_eq (N/rad) | torque (N.m) |\n"
              f"|---|---|---|---|---|\n{rows}\n\nTotal trail: {p.total_trail * 1e3:.2f} mm.\n\n"
              f"## Tuning\n\n```\n{text}```\n")
    atomic_write(out / "calibration.md", lambda tmp: tmp.write_text(report, encoding="utf-8"))
    return text

