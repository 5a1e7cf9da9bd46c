"""What the report computes from the recorded signals of a paper run (``runs/<scenario>/``): the
evidence beside a failing claim, the sensitivity of the paper's filter to R, and the figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ...cosim.results import read_result
from ..report import _save
from .model import Figure, Sensitivity
from .notes import COLORS, EVIDENCE, FIGURES, LABELS, SIGNALS, SPLIT_HZ, UNEVEN


class Runs:
    """The recorded and the bench-side columns of each run of ``out/runs``, each read once."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self._read: dict[str, tuple[dict[str, np.ndarray], dict[str, np.ndarray]]] = {}

    def __call__(self, name: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        if name not in self._read:
            import pyarrow.parquet as pq

            columns, _ = read_result(self.out / "runs" / name / "result.parquet")
            offline = pq.read_table(self.out / "runs" / name / "offline.parquet").to_pydict()
            self._read[name] = columns, {k: np.asarray(v) for k, v in offline.items()}
        return self._read[name]


def evidence(columns: dict[str, np.ndarray], settle: float, lags: dict[str, float | None]) -> dict[str, Any]:
    """What the explanations of a failing claim rest on, computed from one run's signals: the sample
    of fusion_paper's largest error (time, truth and each estimate, N.m; the measured a_y, m/s2), the
    RMSE of each estimate's error below and above :data:`SPLIT_HZ` (zero-phase second-order
    Butterworth on the error, N.m) and the metrics' lags (ms)."""
    from scipy.signal import butter, filtfilt

    t = np.asarray(columns["time"], dtype=float)
    truth = np.asarray(columns["vehicle.feedback_torque_true"], dtype=float)
    sel = t - t[0] >= settle
    est = {k: np.asarray(columns[SIGNALS[k]], dtype=float) for k in EVIDENCE}
    i = int(np.argmax(np.where(sel, np.abs(est["fusion_paper"] - truth), -1.0)))
    fs = 1.0 / float(np.median(np.diff(t)))
    b, a = butter(2, SPLIT_HZ / (0.5 * fs))
    below, above = {}, {}
    for k, e in est.items():
        err = e - truth
        low = filtfilt(b, a, err)
        below[k] = float(np.sqrt(np.mean(low[sel] ** 2)))
        above[k] = float(np.sqrt(np.mean((err - low)[sel] ** 2)))
    return {"time": float(t[i]), "truth": float(truth[i]), "at_max": {k: float(e[i]) for k, e in est.items()},
            "lateral_accel": float(columns["vehicle.lateral_accel"][i]), "below": below, "above": above,
            "lags": dict(lags)}


def r_sensitivity(runs: Runs) -> Sensitivity | None:
    """The uneven road's RMSE of the paper's filter (fusion_paper) replayed with smaller R (more
    trust in the DO): an analysis of why it loses there, never fed back into the tuning. None if
    the run cannot be read."""
    import dataclasses

    from sbw_estimator.calibration import run_estimator
    from sbw_estimator.params import EstimatorParameters

    from ..metrics import rmse

    try:
        c, _ = runs(UNEVEN)
    except (OSError, ValueError):
        return None
    p = EstimatorParameters()
    step = float(c["time"][1] - c["time"][0])
    divisors, values = (1, 4, 16, 64), []
    for divisor in divisors:
        q = dataclasses.replace(p, measurement_noise=p.measurement_noise / divisor)
        est = run_estimator(c, q, step=step)
        # the paper's filter: torque_fusion_paper once the package has it, torque_fusion before
        values.append(rmse(c["time"], est.get("torque_fusion_paper", est["torque_fusion"]),
                           c["vehicle.feedback_torque_true"], 0.5))
    do = rmse(c["time"], c["estimator.torque_do"], c["vehicle.feedback_torque_true"], 0.5)
    return Sensitivity(UNEVEN, p.measurement_noise, divisors, tuple(values), do)


def draw_figures(runs: Runs, out: Path) -> list[Figure]:
    """The figures of :data:`.notes.FIGURES` into ``out``: those drawn (a run that cannot be read has none)."""
    drawn = []
    for fname, name, methods, title, errors, shade in FIGURES:
        if _figure(runs, name, methods, out / fname, title, errors=errors, shade_saturation=shade):
            drawn.append(Figure(fname, title))
    return drawn


def _figure(runs: Runs, name: str, methods: tuple[str, ...], path: Path, title: str, *, errors: bool = False,
            shade_saturation: bool = False) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        c, off = runs(name)
    except (OSError, ValueError):
        return False
    t, truth = c["time"], c["vehicle.feedback_torque_true"]
    series = {k: c[sig] for k, sig in SIGNALS.items() if sig in c}
    series.update({k: off[k] for k in ("dr_nologic", "oracle") if k in off})
    fig, ax = plt.subplots(figsize=(9, 4), constrained_layout=True)
    if not errors:
        ax.plot(t, truth, "k", lw=1.8, label="truth (vehicle.feedback_torque_true)")
    for k in methods:
        if k in series:
            ax.plot(t, series[k] - truth if errors else series[k], lw=1, color=COLORS[k], label=LABELS[k],
                    ls="--" if k == "oracle" else "-")
    if shade_saturation:
        sat = np.asarray(c["estimator.saturation_active"], dtype=float) > 0.5
        ax.fill_between(t, 0, 1, where=sat, transform=ax.get_xaxis_transform(), color="0.85", lw=0,
                        label="saturation logic on channel 2")
    if errors:
        ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("estimate - truth (N.m)" if errors else "steering feedback torque (N.m)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, ncol=3)
    ax.grid(alpha=0.3)
    _save(fig, path)
    return True
