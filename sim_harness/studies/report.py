"""The report of a run folder: ``report.md`` with PNG figures and ``metrics.csv``.

``sbw-fusion run SCENARIO --out DIR`` leaves ``DIR/result.parquet`` (or ``result.csv``) with the
run's metadata; :func:`write_report` reads it and writes, into the same folder:

- ``signals.png``: time histories of the recorded bench signals (truth first), units on the axes;
- with estimates in the scenario's ``[metrics]``: ``estimates.png`` (truth and every estimate)
  and ``errors.png`` (estimate minus truth), and ``metrics.csv`` (one row per method: RMSE,
  maximum error, lag, amplitude error, per ``docs/scenarios.md``);
- ``report.md``: what ran (scenario, system, grid, algorithm, seeds, FMU hashes, package
  versions), the metrics table and the figures. A run that stopped early is reported as
  INCOMPLETE at the top, with the error and the FMU's last log messages.

Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from ..cosim.errors import InputError
from ..cosim.results import atomic_write, read_result

#: signals plotted in signals.png when recorded (after the truth), in this order
BENCH_SIGNALS = (
    "vehicle.feedback_torque_true", "vehicle.rack_force", "rack.steer_angle", "driver.handwheel_angle",
    "vehicle.lateral_accel", "vehicle.yaw_rate", "rack.motor_current", "vehicle.vehicle_speed",
)
METRIC_COLUMNS = ("method", "rmse", "max_error", "lag_ms", "lag_percent", "amplitude_error")
METRIC_UNITS = {"rmse": "N.m", "max_error": "N.m", "lag_ms": "ms", "lag_percent": "%", "amplitude_error": "N.m"}


class ReportError(InputError):
    """The folder has no result file, or the result lacks what the report needs."""


def find_result(run_dir: Path) -> Path:
    for name in ("result.parquet", "result.csv"):
        if (run_dir / name).is_file():
            return run_dir / name
    raise ReportError(f"{run_dir}: no result.parquet or result.csv (run `sbw-fusion run SCENARIO --out {run_dir}`)")


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    def write(tmp: Path) -> None:
        fig.savefig(tmp, dpi=100, format="png")

    atomic_write(path, write)
    plt.close(fig)


def _label(name: str, units: dict[str, str]) -> str:
    return f"{name}\n({units.get(name, '?')})"


def _plot_signals(columns, names, units, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(names)
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.9 * n + 0.6), sharex=True, constrained_layout=True,
                             squeeze=False)
    t = columns["time"]
    for ax, name in zip(axes[:, 0], names, strict=True):
        ax.plot(t, columns[name], lw=1)
        ax.set_ylabel(_label(name, units), fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    _save(fig, path)


def _plot_estimates(columns, truth, estimates, units, settle, path_est: Path, path_err: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = columns["time"]
    unit = units.get(truth, "?")
    fig, ax = plt.subplots(figsize=(9, 4), constrained_layout=True)
    ax.plot(t, columns[truth], "k", lw=1.6, label=f"truth ({truth})")
    for method, sig in estimates.items():
        ax.plot(t, columns[sig], lw=1, label=f"{method} ({sig})")
    if settle > 0:
        ax.axvspan(t[0], settle, color="0.9", label="settling (not scored)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"steering feedback torque ({unit})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(fig, path_est)
    fig, ax = plt.subplots(figsize=(9, 3.5), constrained_layout=True)
    for method, sig in estimates.items():
        ax.plot(t, columns[sig] - columns[truth], lw=1, label=method)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"estimate - truth ({unit})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(fig, path_err)


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def compute_metrics(columns: dict[str, np.ndarray], metrics_spec: dict[str, Any]) -> list[dict[str, Any]]:
    """Metric rows (:func:`sim_harness.studies.metrics.evaluate`) of the estimates named in the spec."""
    from .metrics import evaluate

    estimates = metrics_spec.get("estimates") or {}
    missing = [s for s in (metrics_spec["truth"], *estimates.values()) if s not in columns]
    if missing:
        raise ReportError(f"the result has no column {', '.join(missing)} (record it in the scenario)")
    return evaluate(columns["time"], columns[metrics_spec["truth"]],
                    {m: columns[s] for m, s in estimates.items()},
                    settle=float(metrics_spec.get("settle_time") or 0.0),
                    frequency=metrics_spec.get("frequency"))


def write_report(run_dir: str | Path) -> Path:
    """Write ``report.md`` (and figures, ``metrics.csv``) for a run folder; return its path."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError(f"run folder {run_dir} does not exist")
    columns, meta = read_result(find_result(run_dir))
    units = dict(meta.get("units") or {})
    scen = meta.get("scenario") or {}
    spec = scen.get("metrics")
    complete = bool(meta.get("complete", False))
    lines = [f"# Run report: {scen.get('name') or meta.get('system') or run_dir.name}", ""]
    if not complete:
        lines += [f"**INCOMPLETE RUN**: {meta.get('error') or 'no completion flag in the metadata'}. "
                  f"{len(columns.get('time', []))} rows were recorded before it stopped; "
                  "the figures and metrics below cover only those.", ""]
        errors = [m for m in meta.get("log", []) if m.startswith(("[ERROR]", "[FATAL]"))]
        if errors:
            lines += ["FMU log (errors):", "", "```", *errors[-5:], "```", ""]
    if scen.get("description"):
        lines += [scen["description"], ""]
    t = columns.get("time", np.empty(0))
    info = [
        ["scenario file", scen.get("file", "-")],
        ["system", meta.get("system", "-")],
        ["algorithm", meta.get("algorithm", "-")],
        ["step size (s)", meta.get("step_size")],
        ["output interval (s)", meta.get("output_interval")],
        ["simulated (s)", f"{t[0]:.6g} to {t[-1]:.6g}" if len(t) else "-"],
        ["wall time (s)", meta.get("wall_time_s")],
        ["seeds", ", ".join(f"{k} = {v}" for k, v in (meta.get("seeds") or {}).items()) or "-"],
        ["versions", ", ".join(f"{k} {v}" for k, v in (meta.get("versions") or {}).items())],
    ]
    lines += ["## What ran", "", _table(["item", "value"], info), ""]
    comps = meta.get("components") or {}
    if comps:
        rows = [[name, Path(c["fmu"]).name, c["sha256"][:16], ", ".join(f"{k}={v}" for k, v in c["parameters"].items())
                 or "-"] for name, c in comps.items()]
        lines += ["## FMUs", "", _table(["component", "FMU", "SHA-256 (first 16)", "parameters set"], rows), ""]

    if len(t) >= 2:
        truth = spec["truth"] if spec else None
        names = ([truth] if truth in columns else []) + [s for s in BENCH_SIGNALS if s in columns and s != truth]
        if not names:
            names = [c for c in columns if c != "time"][:8]
        _plot_signals(columns, names, units, run_dir / "signals.png")
        lines += ["## Bench signals", "", "![bench signals](signals.png)", ""]
        if spec and spec.get("estimates"):
            rows = compute_metrics(columns, spec)
            _write_metrics_csv(rows, run_dir / "metrics.csv", scen.get("name", ""))
            _plot_estimates(columns, spec["truth"], spec["estimates"], units,
                            float(spec.get("settle_time") or 0.0),
                            run_dir / "estimates.png", run_dir / "errors.png")
            header = [c if c == "method" else f"{c} ({METRIC_UNITS[c]})" for c in METRIC_COLUMNS]
            lines += ["## Metrics", "",
                      f"Truth: `{spec['truth']}`; scored after {float(spec.get('settle_time') or 0):g} s "
                      "(the lag is the shift maximising the cross-correlation; positive = estimate behind).",
                      "", _table(header, [[r.get(c) for c in METRIC_COLUMNS] for r in rows]), "",
                      "![estimates](estimates.png)", "", "![errors](errors.png)", ""]
        elif spec:
            lines += ["No estimates in this system yet (the scenario's `[metrics.estimates]` is empty), "
                      "so there are no metrics.", ""]
    else:
        lines += ["Fewer than two rows were recorded: no figures.", ""]
    text = "\n".join(lines)
    path = run_dir / "report.md"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return path


def _write_metrics_csv(rows: list[dict[str, Any]], path: Path, scenario: str) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["scenario", *METRIC_COLUMNS])
    for r in rows:
        writer.writerow([scenario, *[("" if r.get(c) is None else r.get(c)) for c in METRIC_COLUMNS]])
    atomic_write(path, lambda tmp: tmp.write_text(buf.getvalue(), encoding="utf-8"))

