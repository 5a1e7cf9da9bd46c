"""The report of ``sbw-fusion paper``: the paper's claims, its Tables 1 and 2 and Figs. 5, 12-14.

:func:`paper_claims` turns the metric rows into the paper's claims, each with a verdict computed
from the rows (nothing here is typed in by hand but the paper's own figures, :data:`PAPER`, and
the physics notes, :data:`WHY`, shown beside a claim of the paper's filter that fails). Each claim
is judged on ``fusion_paper`` (the paper's Kalman filter: the reproduction) and on ``fusion`` (the
product's default fusion) side by side. :func:`robustness_table` ranks DR, DO, fusion_paper and
fusion on every evaluation scenario (the paper's eight and the robustness block).
:func:`write_paper_report` writes ``report.md`` and the PNG figures next to ``metrics.csv``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from ..cosim.errors import InputError
from ..cosim.results import atomic_write, read_result
from .paper import PAPER_SCENARIOS
from .report import _save, _table

#: the paper's figures (docs/method.md, "The paper's results")
PAPER = {
    "flat_rmse_vs_dr": 36.58, "flat_max_vs_dr": 52.20, "flat_rmse_vs_do": 32.94, "flat_max_vs_do": 40.77,
    "uneven_rmse_vs_dr": 78.24, "uneven_rmse_vs_do": 39.11, "uneven_lag_ms_less": 40.0,
    "uneven_amplitude_less": 6.05, "uneven_max_less_vs_dr": 12.15, "low_mu_max_vs_dr": 45.5,
    "logic_max_off": 2.64, "logic_max_on": 2.0,
    "sine_lag_percent": {1.0: 6.7, 2.0: 16.0}, "sine_max_error": {1.0: 2.07, 2.0: 2.74},
}
FLAT = ("dlc_mu05", "dlc_mu08")
UNEVEN = "dlc_uneven"
LOW_MU = "dlc_low_mu"
LOGIC = "dr_logic_low_mu"
SINES = ("sine_1hz", "sine_1p5hz", "sine_2hz")
#: the two fusions the claims are judged on: the paper's filter (the reproduction) and the product's
FUSIONS = ("fusion_paper", "fusion")
#: the estimators ranked in the robustness section
RANKED = ("dr", "do", "fusion_paper", "fusion")
LABELS = {"dr": "DR", "dr_nologic": "DR, logic off", "do": "DO", "fusion_paper": "fusion_paper",
          "fusion": "fusion", "oracle": "oracle"}
COLORS = {"dr": "tab:blue", "dr_nologic": "tab:cyan", "do": "tab:orange", "fusion_paper": "tab:olive",
          "fusion": "tab:green", "oracle": "tab:purple"}
#: the FMU output of each method drawn from the co-simulation
SIGNALS = {"dr": "estimator.torque_dr", "do": "estimator.torque_do", "fusion_paper": "estimator.torque_fusion_paper",
           "fusion": "estimator.torque_fusion"}

#: a claimed reduction of DR's maximum error by the saturation logic must be at least this, %
LOGIC_MIN_REDUCTION = 5.0

_ROAD = (
    "The error above 3 Hz decides it (the evidence line: the error's RMSE below and above 3 Hz). Below 3 Hz "
    "fusion_paper has the lowest error of the three; above 3 Hz it has not. There the road's unevenness moves "
    "the wheels' vertical loads, and so the tires' forces and aligning moments, at the road's wavelengths: that "
    "torque is in the rack force, which the DO observes through the motor current up to its bandwidth, but not "
    "in the bicycle model (states v and r, no road input) the filter predicts with, and the filter's gain "
    "passes only part of the DO's content. Trusting the DO more does not cure it: the sensitivity line under "
    "the headline table replays the filter on this run with R divided by 4, 16 and 64 (an analysis, not a "
    "tuning).")
_UNEVEN_MAX = (
    "At the sample of the largest error (the evidence line) the truth has a narrow peak that all three "
    "estimates miss by several N.m; the DO, which carries the road's content furthest, misses it least.")
_ICE_MODEL = (
    "Nothing in the estimator knows mu. Its k_eq(|a_y|) table comes from the dry-road circle test, so at the "
    "|a_y| of about 2 m/s2 that ice allows it gives the linear stiffness, while on ice the front tires are at "
    "their limit there: the model's torque is several times the truth (see DR's error, the same model). ")
#: why a claim fails on this bench: shown beside a failing claim (keyed by claim kind, scenario)
WHY = {
    ("lowest_rmse", UNEVEN): _ROAD,
    ("lowest_max", UNEVEN): _UNEVEN_MAX,
    ("lowest_rmse", LOW_MU): _ICE_MODEL + (
        "The error below 3 Hz decides it (the evidence line). In the samples where DR is off by more than 2 N.m "
        "(the tire past its limit on ice, about half of the run) the filter's error follows DR's and is above "
        "the DO's; in the others it is below the DO's. The DO, whose friction is read on a slow velocity since "
        "the product's fusion was reworked, lost enough error here to fall below the filter, which predicts "
        "with the ice-blind model (tests/studies/test_paper.py recomputes the split on this run)."),
    ("lowest_rmse", LOGIC): _ICE_MODEL + (
        "Past the limit for a large share of the run, the fusion's prediction uses that model and the DO "
        "measurement only pulls it back by the gain that R, tuned on the mu = 0.8 and 0.5 manoeuvres, allows; "
        "in the shorter saturation episodes of the 40 km/h lane change on ice the fusion still wins. The "
        "paper's own future work, estimating the cornering stiffness online, is the fix; retuning R on this "
        "scenario would be tuning to the evaluation."),
    ("logic_lowers_max", LOGIC): _ICE_MODEL + (
        "DR's error is already large when the logic detects saturation, and holding δ_e holds that error; the "
        "largest errors occur where DR's front-force bound (m b / L times the table's largest a_y) clips both "
        "variants alike. The logic does act (the scenario table gives the share of samples in channel 2); "
        "on the dry-road manoeuvres it raises DR's maximum error (the logic on/off table below): a_y that "
        "trails a fast "
        "steering input for longer than the dwell is taken for saturation."),
    ("logic_lowers_max", LOW_MU): _ICE_MODEL + (
        "DR overestimates from the first steering input of the lane change on, before any saturation the "
        "logic could detect, and its largest error is where it reaches its front-force bound (m b / L times "
        "the table's largest a_y), in both variants alike. In the lane change the steering reverses every "
        "second or so, and a_y trailing each reversal must last the 0.3 s dwell before channel 2: the logic "
        "holds little (the scenario table gives the share of samples in channel 2). On the ramp past the "
        "limit (dr_logic_low_mu) it does what Fig. 5 shows."),
}


#: the corner of the error split of the evidence lines, Hz
SPLIT_HZ = 3.0
#: the estimates the evidence lines compare
EVIDENCE = ("dr", "do", "fusion_paper")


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


def evidence_line(ev: dict[str, Any]) -> str:
    at = ", ".join(f"{LABELS[k]} {v:.2f}" for k, v in ev["at_max"].items())
    split = "; ".join(f"{LABELS[k]} {ev['below'][k]:.3f} / {ev['above'][k]:.3f}" for k in EVIDENCE)
    lags = ", ".join(f"{LABELS[k]} {'-' if v is None else f'{v:.0f}'}" for k, v in ev["lags"].items())
    return (f"Evidence (this run): fusion_paper's largest error at t = {ev['time']:.3f} s, truth "
            f"{ev['truth']:.2f} N.m, {at} N.m, a_y {ev['lateral_accel']:.2f} m/s2; error RMSE below / above "
            f"{SPLIT_HZ:g} Hz (N.m): {split}; lag (ms, > 0 late): {lags}.")


def index(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    return {(r["scenario"], r["method"]): r for r in rows}


def reduction(other: float, fusion: float) -> float:
    """100 (e_other - e_fusion) / e_other, % (scenarios.md)."""
    return 100.0 * (other - fusion) / other


def paper_claims(rows: list[dict[str, Any]], fusion: str = "fusion") -> list[dict[str, Any]]:
    """The paper's claims on these rows, judged on the method ``fusion`` (``fusion_paper`` or
    ``fusion``): ``kind``, ``scenario``, ``claim``, ``holds``, ``measured``. The saturation-logic
    claims concern DR only (the same for either fusion). Only the paper's scenarios
    (:data:`PAPER_SCENARIOS`) carry its claims."""
    m = index(rows)
    scenarios = [s for s in dict.fromkeys(r["scenario"] for r in rows) if s in PAPER_SCENARIOS]
    claims = []
    for s in scenarios:
        if not all((s, k) in m for k in ("dr", "do", fusion)):
            continue
        e = {k: m[s, k]["rmse"] for k in ("dr", "do", fusion)}
        claims.append({"kind": "lowest_rmse", "scenario": s,
                       "claim": "the fusion has the lowest RMSE of DR, DO, fusion",
                       "holds": e[fusion] < min(e["dr"], e["do"]),
                       "measured": f"DR {e['dr']:.3f}, DO {e['do']:.3f}, {fusion} {e[fusion]:.3f} N.m"})
        if s.startswith("dlc"):
            x = {k: m[s, k]["max_error"] for k in ("dr", "do", fusion)}
            claims.append({"kind": "lowest_max", "scenario": s,
                           "claim": "the fusion has the lowest maximum error of DR, DO, fusion",
                           "holds": x[fusion] < min(x["dr"], x["do"]),
                           "measured": f"DR {x['dr']:.3f}, DO {x['do']:.3f}, {fusion} {x[fusion]:.3f} N.m"})
    sines = [s for s in SINES if (s, "do") in m]
    if len(sines) == len(SINES):
        lags = [m[s, "do"]["lag_percent"] for s in sines]
        claims.append({"kind": "do_lag_grows", "scenario": ", ".join(sines),
                       "claim": "the DO's lag (% of the period) grows with the sine frequency",
                       "holds": all(b > a for a, b in zip(lags, lags[1:], strict=False)),
                       "measured": " -> ".join(f"{v:.2f} %" for v in lags)})
    for s in (LOGIC, LOW_MU):
        if (s, "dr") in m and (s, "dr_nologic") in m:
            on, off = m[s, "dr"]["max_error"], m[s, "dr_nologic"]["max_error"]
            claims.append({"kind": "logic_lowers_max", "scenario": s,
                           "claim": "the saturation logic lowers DR's maximum error by "
                                    f">= {LOGIC_MIN_REDUCTION:g} %",
                           "holds": reduction(off, on) >= LOGIC_MIN_REDUCTION,
                           "measured": f"logic off {off:.3f} -> on {on:.3f} N.m ({reduction(off, on):.1f} %)"})
    return claims


def paper_figure(kind: str, scenario: str) -> str:
    """What the paper reports for a claim (its own figures, :data:`PAPER`), or "claimed"."""
    if kind == "lowest_rmse" and scenario in FLAT:
        return f"-{PAPER['flat_rmse_vs_dr']:.2f} % vs DR, -{PAPER['flat_rmse_vs_do']:.2f} % vs DO"
    if kind == "lowest_max" and scenario in FLAT:
        return f"-{PAPER['flat_max_vs_dr']:.2f} % vs DR, -{PAPER['flat_max_vs_do']:.2f} % vs DO"
    if kind == "lowest_rmse" and scenario == UNEVEN:
        return f"-{PAPER['uneven_rmse_vs_dr']:.2f} % vs DR, -{PAPER['uneven_rmse_vs_do']:.2f} % vs DO"
    if kind == "lowest_max" and scenario == UNEVEN:
        return f"{PAPER['uneven_max_less_vs_dr']:.2f} N.m less than DR"
    if kind == "lowest_max" and scenario == LOW_MU:
        return f"-{PAPER['low_mu_max_vs_dr']:.2f} % vs DR"
    if kind == "do_lag_grows":
        return " -> ".join(f"{v:g} %" for v in PAPER["sine_lag_percent"].values()) + " (1, 2 Hz)"
    if kind == "logic_lowers_max":
        return f"{PAPER['logic_max_off']} -> {PAPER['logic_max_on']} N.m"
    return "claimed"


def robustness_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per evaluation scenario with rows of all of :data:`RANKED`: the RMSE and maximum error of
    each (N.m), the method with the lowest of each among :data:`RANKED`, and whether ``fusion``
    has the lowest RMSE and the lowest maximum error of DR, DO and fusion (ties do not win)."""
    m = index(rows)
    out = []
    for s in dict.fromkeys(r["scenario"] for r in rows):
        if not all((s, k) in m for k in RANKED):
            continue
        e = {k: m[s, k]["rmse"] for k in RANKED}
        x = {k: m[s, k]["max_error"] for k in RANKED}
        out.append({"scenario": s, "block": "paper" if s in PAPER_SCENARIOS else "robustness", "rmse": e,
                    "max_error": x, "rmse_winner": min(RANKED, key=e.__getitem__),
                    "max_winner": min(RANKED, key=x.__getitem__),
                    "fusion_lowest_rmse": e["fusion"] < min(e["dr"], e["do"]),
                    "fusion_lowest_max": x["fusion"] < min(x["dr"], x["do"])})
    return out


class _Runs:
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


def _figure(runs: _Runs, name: str, methods: tuple[str, ...], path: Path, title: str, *, errors: bool = False,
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


def _r_sensitivity(runs: _Runs) -> str:
    """The uneven road's RMSE of the paper's filter (fusion_paper) replayed with smaller R (more
    trust in the DO): an analysis of why it loses there, never fed back into the tuning."""
    import dataclasses

    from sbw_estimator.calibration import run_estimator
    from sbw_estimator.params import EstimatorParameters

    from .metrics import rmse

    try:
        c, _ = runs(UNEVEN)
    except (OSError, ValueError):
        return ""
    p = EstimatorParameters()
    step = float(c["time"][1] - c["time"][0])
    cells = []
    for divisor in (1, 4, 16, 64):
        q = dataclasses.replace(p, measurement_noise=p.measurement_noise / divisor)
        est = run_estimator(c, q, step=step)
        # the paper's filter: torque_fusion_paper once the package has it, torque_fusion before
        value = rmse(c["time"], est.get("torque_fusion_paper", est["torque_fusion"]),
                     c["vehicle.feedback_torque_true"], 0.5)
        cells.append(f"R/{divisor}: {value:.3f}")
    do = rmse(c["time"], c["estimator.torque_do"], c["vehicle.feedback_torque_true"], 0.5)
    return (f"Sensitivity on `{UNEVEN}` (replayed, not used for tuning; R = {p.measurement_noise:.4g} N2.m2 shipped): "
            f"fusion_paper RMSE {', '.join(cells)} N.m, against the DO's {do:.3f} N.m.\n")


def _robustness_section(rows: list[dict[str, Any]]) -> list[str]:
    """Every evaluation scenario: RMSE and maximum error of DR, DO, fusion_paper and fusion, the
    winner of each, and whether fusion beats DR and DO on both everywhere."""
    table = robustness_table(rows)
    lines = ["## Robustness: DR, DO, fusion_paper and fusion on every evaluation scenario", "",
             "Every evaluation scenario (the paper's eight and the robustness block: rough roads, friction, a "
             "banked road, a loaded car, worn tires, a worn rack, sensor biases; each file says what it tests and "
             "why its settings), the estimator with its shipped parameters throughout. Best: the lowest of DR, DO, "
             "fusion_paper and fusion. Computed from `metrics.csv`.", ""]
    if not table:
        return lines + ["No scenario has rows of all of DR, DO, fusion_paper and fusion: not analysed.", ""]
    trow = []
    for t in table:
        e, x = t["rmse"], t["max_error"]
        trow.append([t["scenario"], t["block"], *[_f(e[k]) for k in RANKED], LABELS[t["rmse_winner"]],
                     *[_f(x[k]) for k in RANKED], LABELS[t["max_winner"]],
                     "yes" if t["fusion_lowest_rmse"] else "**no**", "yes" if t["fusion_lowest_max"] else "**no**"])
    lines += [_table(["scenario", "block", *[f"{LABELS[k]} RMSE (N.m)" for k in RANKED], "best RMSE",
                      *[f"{LABELS[k]} max (N.m)" for k in RANKED], "best max",
                      "fusion lowest RMSE of DR, DO, fusion", "fusion lowest max of DR, DO, fusion"], trow), ""]
    n = len(table)
    lose_rmse = [t["scenario"] for t in table if not t["fusion_lowest_rmse"]]
    lose_max = [t["scenario"] for t in table if not t["fusion_lowest_max"]]
    wins = {k: sum(t["rmse_winner"] == k for t in table) for k in RANKED}
    wins_max = {k: sum(t["max_winner"] == k for t in table) for k in RANKED}
    if not lose_rmse and not lose_max:
        verdict = (f"**fusion has the lowest RMSE and the lowest maximum error of DR, DO and fusion on every one of "
                   f"the {n} evaluation scenarios.**")
    else:
        verdict = (f"**fusion does not have the lowest RMSE and the lowest maximum error of DR, DO and fusion on every "
                   f"evaluation scenario**: lowest RMSE on {n - len(lose_rmse)} of {n}, lowest maximum error on "
                   f"{n - len(lose_max)} of {n}.")
        if lose_rmse:
            verdict += " Not the lowest RMSE on " + ", ".join(f"`{s}`" for s in lose_rmse) + "."
        if lose_max:
            verdict += " Not the lowest maximum error on " + ", ".join(f"`{s}`" for s in lose_max) + "."
    lines += [verdict, "",
              "Best of the four, scenarios won: RMSE " + ", ".join(f"{LABELS[k]} {wins[k]}" for k in RANKED)
              + "; maximum error " + ", ".join(f"{LABELS[k]} {wins_max[k]}" for k in RANKED) + ".", "",
              "Why a method loses on a robustness scenario: not analysed (the files say what each one changes; "
              "the analysis of the paper's scenarios is in the claims above).", ""]
    return lines


def _grip_section(result) -> list[str]:
    """estimator.front_grip_utilization against vehicle.front_grip_utilization_true, per scenario."""
    lines = ["## Front-axle grip utilisation (estimator.front_grip_utilization)", "",
             "Error of the estimator's front-axle friction utilisation (0..1) against the plant's true one "
             "(`vehicle.front_grip_utilization_true`) after the settling time; `grip.csv` has the numbers.", ""]
    grows, missing = [], []
    for name, run in result.runs.items():
        grip = run.get("grip")
        if grip is None:
            missing.append(name)
            continue
        grows.append([name, _f(grip["peak_truth"]), _f(grip["rmse"]), _f(grip["max_error"])])
    if grows:
        lines += [_table(["scenario", "peak true utilisation (1)", "RMSE (1)", "max error (1)"], grows), ""]
    if missing:
        lines += ["Not recorded (the run lacks one of the two signals, or failed), not analysed: "
                  + ", ".join(f"`{n}`" for n in missing) + ".", ""]
    return lines


def _f(v: Any, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _native_sentence(runs: dict[str, dict]) -> str:
    """What the report says of the second estimator FMU (paper.native_twin)."""
    compared = {n: r["native_difference"] for n, r in runs.items() if r.get("native_difference") is not None}
    if not compared:
        return "The native estimator FMU was not compared (the system has no `_native` twin beside it)."
    system = next(r["native_system"] for r in runs.values() if "native_system" in r)
    worst = max(compared.values())
    verdict = "the two estimator FMUs agree" if worst <= 1e-9 else "MORE THAN 1e-9: the two estimator FMUs DISAGREE"
    return (f"Every scenario also ran on `{system}` (every FMU native, SbwTorqueEstimatorNative.fmu): "
            f"column `native - pythonfmu` is the largest difference of any recorded signal at any sample, "
            f"relative with a floor of 1; the largest over {len(compared)} scenarios is {worst:.1e} "
            f"({verdict}).")


def write_paper_report(out: Path, scenarios, result) -> Path:
    """``out/report.md`` with the tables and figures of the paper's evaluation."""
    rows = [r for run in result.runs.values() for r in run.get("rows", [])]
    m = index(rows)
    runs = _Runs(out)
    by_name = {s.name: s for s in scenarios}
    lines = ["# The paper on the co-simulation bench", "",
             "Produced by `sbw-fusion paper --out " + str(result.out) + "` (`make demo`) in "
             f"{result.wall_time_s:.1f} s wall time (until this report). Every number below is computed "
             "from the runs in `runs/`; "
             "`metrics.csv` has them all (RMSE, max error, amplitude error in N.m; lag in ms and in % of "
             "the period).", ""]
    if result.failed:
        lines += ["**INCOMPLETE**: these scenarios failed and are missing from the tables: "
                  + "; ".join(f"`{n}`: {result.runs[n]['error']}" for n in result.failed), ""]
    lines += ["## Scenarios", "",
              "System `systems/sbw_hil.ssd` (the native driver, SBW rack actuator and vehicle FMUs, "
              "SbwTorqueEstimator.fmu), 1 ms step, "
              "Gauss-Seidel. The estimator runs with its shipped calibration in every scenario (none sets an "
              "estimator parameter). DR, DO and fusion are the FMU's outputs; `DR, logic off` and the oracle "
              "(a UKF on the plant's own model with the true mu) are computed by the bench on the recorded "
              "sensor signals. Scored after the settling time of each file (0.5 s). "
              + _native_sentence(result.runs), ""]
    srows = []
    for name, run in result.runs.items():
        s = by_name[name]
        seeds = ", ".join(f"{k.split('.')[-1]} {v}" for k, v in s.seeds.items())
        if "error" in run:
            srows.append([name, s.description, "FAILED", "-", "-", "-", "-", seeds])
            continue
        srows.append([name, s.description, f"{run['simulated_s']:.1f}", f"{run['peak_lateral_accel']:.2f}",
                      f"{run['peak_truth']:.2f}", f"{100 * run['saturation_fraction']:.1f}",
                      f"{run['replay_difference']:.1e}",
                      f"{run['native_difference']:.1e}" if "native_difference" in run else "-", seeds])
    lines += [_table(["id", "manoeuvre", "simulated (s)", "peak abs a_y (m/s2)", "peak abs truth (N.m)",
                      "logic on channel 2 (% of samples)", "replay - FMU (N.m)", "native - pythonfmu (rel.)",
                      "seeds"], srows), ""]

    lines += ["## The paper's claims: the reproduction (fusion_paper) and the product (fusion)", "",
              "The paper: the fusion beats both methods it fuses. Each claim is judged on `fusion_paper` (the "
              "paper's Kalman filter, `estimator.torque_fusion_paper`: the reproduction) and on `fusion` (the "
              "product's default fusion, `estimator.torque_fusion`), each verdict computed from `metrics.csv`; the "
              "paper's own figure beside them (reductions: 100 (e_fusion - e_other) / e_other). Errors in N.m, "
              "lags in % of the period.", ""]
    by_variant = {v: paper_claims(rows, v) for v in FUSIONS}
    product = {(c["kind"], c["scenario"]): c for c in by_variant["fusion"]}
    crow = []
    for c in by_variant["fusion_paper"]:
        q = product.get((c["kind"], c["scenario"]))
        q_verdict = "-" if q is None else ("holds" if q["holds"] else "**fails**")
        crow.append([c["scenario"], c["claim"], paper_figure(c["kind"], c["scenario"]),
                     "holds" if c["holds"] else "**fails**", c["measured"], q_verdict,
                     "-" if q is None else q["measured"]])
    lines += [_table(["scenario", "claim", "paper", "fusion_paper verdict", "fusion_paper measured (N.m or %)",
                      "fusion verdict", "fusion measured (N.m or %)"], crow), ""]
    evidence_lines: dict[str, str] = {}
    for variant in FUSIONS:
        failing = [c for c in by_variant[variant] if not c["holds"]]
        if variant == "fusion":  # the DR-only claims are listed once, under fusion_paper
            failing = [c for c in failing if c["kind"] in ("lowest_rmse", "lowest_max")]
        if not failing:
            continue
        lines += [f"### Where it fails on {variant}, and why", ""]
        for c in failing:
            if variant == "fusion_paper":
                why = WHY.get((c["kind"], c["scenario"]), "No explanation recorded yet: this is new, investigate it.")
                name = c["scenario"]
                if c["kind"] in ("lowest_rmse", "lowest_max") and name in result.runs \
                        and "error" not in result.runs[name]:
                    if name not in evidence_lines:  # (an RMSE and a max claim share one run's evidence)
                        lags = {k: m.get((name, k), {}).get("lag_ms") for k in EVIDENCE}
                        ev = evidence(runs(name)[0], by_name[name].metrics.settle_time, lags)
                        evidence_lines[name] = evidence_line(ev)
                    why += " " + evidence_lines[name]
            else:
                why = ("not analysed (the notes under fusion_paper explain the paper's filter; the product's "
                       "fusion has not been analysed on this run).")
            lines += [f"- `{c['scenario']}`, {c['claim']} ({c['measured']}): {why}"]
        lines += [""]

    lines += ["## Table 2 analogue: RMSE and maximum error (N.m)", "",
              "The paper's scenarios; the robustness block's are in the robustness section below.", ""]
    cols = ("dr", "do", "fusion_paper", "fusion", "oracle")
    header = ["scenario"] + [f"{LABELS[k]} RMSE (N.m)" for k in cols] + [f"{LABELS[k]} max (N.m)" for k in cols] + \
             [f"{v} vs {o} {what} (%)" for v in FUSIONS for what in ("RMSE", "max") for o in ("DR", "DO")]
    t2 = []
    for name in result.runs:
        if name not in PAPER_SCENARIOS or (name, "fusion_paper") not in m:
            continue
        def g(k: str, col: str, name: str = name) -> Any:
            return m.get((name, k), {}).get(col)

        red = [None if g(v, col) is None else reduction(g(o, col), g(v, col))
               for v in FUSIONS for col in ("rmse", "max_error") for o in ("dr", "do")]
        t2.append([name, *[_f(g(k, "rmse")) for k in cols], *[_f(g(k, "max_error")) for k in cols],
                   *[_f(r, 1) for r in red]])
    lines += [_table(header, t2), ""]

    lines += ["### Headline reductions beside the paper's", "",
              "Reduction = 100 (e_other - e_fusion) / e_other, %.", ""]
    hl = []

    def head(what: str, name: str, other: str, col: str, paper: float) -> None:
        if (name, other) in m and all((name, v) in m for v in FUSIONS):
            hl.append([what, name, *[_f(reduction(m[name, other][col], m[name, v][col]), 2) for v in FUSIONS],
                       f"{paper:.2f}"])

    for name in FLAT:
        head("flat road, fusion vs DR, RMSE", name, "dr", "rmse", PAPER["flat_rmse_vs_dr"])
        head("flat road, fusion vs DR, max error", name, "dr", "max_error", PAPER["flat_max_vs_dr"])
        head("flat road, fusion vs DO, RMSE", name, "do", "rmse", PAPER["flat_rmse_vs_do"])
        head("flat road, fusion vs DO, max error", name, "do", "max_error", PAPER["flat_max_vs_do"])
    head("uneven road, fusion vs DO, RMSE", UNEVEN, "do", "rmse", PAPER["uneven_rmse_vs_do"])
    head("uneven road, fusion vs DR, RMSE", UNEVEN, "dr", "rmse", PAPER["uneven_rmse_vs_dr"])
    head("low friction, fusion vs DR, max error", LOW_MU, "dr", "max_error", PAPER["low_mu_max_vs_dr"])
    lines += [_table(["claim", "scenario", "fusion_paper (%)", "fusion (%)", "paper (%)"], hl), ""]
    if all((UNEVEN, v) in m for v in FUSIONS):
        do = m[UNEVEN, "do"]
        for v in FUSIONS:
            fu = m[UNEVEN, v]
            lag_less = "-" if None in (do["lag_ms"], fu["lag_ms"]) else f"{do['lag_ms'] - fu['lag_ms']:.1f}"
            lines += [f"Uneven road, DO minus {v}: lag {lag_less} ms (paper: "
                      f"{PAPER['uneven_lag_ms_less']:.0f} ms less for the fusion), amplitude error "
                      f"{do['amplitude_error'] - fu['amplitude_error']:.2f} N.m "
                      f"(paper: {PAPER['uneven_amplitude_less']:.2f} "
                      f"N.m less). DR minus {v}, max error: {m[UNEVEN, 'dr']['max_error'] - fu['max_error']:.2f} N.m "
                      f"(paper: {PAPER['uneven_max_less_vs_dr']:.2f} N.m).", ""]
        lines += [_r_sensitivity(runs)]

    lines += ["## Table 1 analogue: the DO alone under sine steer", "",
              "Lag: the shift maximising the cross-correlation of estimate and truth (positive = behind).", ""]
    t1 = []
    for name in SINES:
        if (name, "do") not in m:
            continue
        f = by_name[name].metrics.frequency
        r = m[name, "do"]
        t1.append([name, f"{f:g}", _f(r["lag_ms"], 1), _f(r["lag_percent"], 2),
                   _f(PAPER["sine_lag_percent"].get(f), 1), _f(r["max_error"]), _f(PAPER["sine_max_error"].get(f), 2),
                   *[_f(m.get((name, v), {}).get(col), d) for v in FUSIONS
                     for col, d in (("lag_ms", 1), ("max_error", 3))]])
    lines += [_table(["scenario", "frequency (Hz)", "DO lag (ms)", "DO lag (% of period)", "paper lag (%)",
                      "DO max error (N.m)", "paper max error (N.m)", "fusion_paper lag (ms)",
                      "fusion_paper max error (N.m)", "fusion lag (ms)", "fusion max error (N.m)"], t1),
              "", "The paper gives 1 and 2 Hz only (6.7 % and 16 %, 2.07 and 2.74 N.m); `-` where it gives none.", ""]

    lines += ["## The saturation logic on and off (DR, N.m)", ""]
    lg = []
    for name in result.runs:
        if (name, "dr_nologic") in m:
            on, off = m[name, "dr"], m[name, "dr_nologic"]
            lg.append([name, _f(off["rmse"]), _f(on["rmse"]), _f(off["max_error"]), _f(on["max_error"]),
                       _f(reduction(off["max_error"], on["max_error"]), 1)])
    lines += [_table(["scenario", "RMSE off", "RMSE on", "max off", "max on", "max error reduction (%)"], lg),
              "",
              f"The paper: {PAPER['logic_max_off']} -> {PAPER['logic_max_on']} N.m on a low-friction road "
              "(printed as 28.47 %; the numbers give 24.2 %).", ""]
    worse = [name for name in result.runs if (name, "dr_nologic") in m
             and m[name, "dr"]["max_error"] > m[name, "dr_nologic"]["max_error"] * 1.05]
    if worse:
        lines += ["The logic raises DR's maximum error by more than 5 % on " + ", ".join(f"`{n}`" for n in worse)
                  + ": there a_y trails a fast steering input for longer than the dwell, which the paper's test "
                  "(steer rate and lateral jerk of opposite sign) takes for saturation, and channel 2 then holds "
                  "an angle the tire has already passed. The fusion does not use the logic (its measurement "
                  "equation takes the measured angle), so these runs leave it untouched.", ""]

    lines += _robustness_section(rows)
    lines += _grip_section(result)

    lines += ["## Figures", ""]
    every = ("dr", "do", "fusion", "oracle")
    figs = [
        ("fig5_saturation_logic.png", LOGIC, ("dr", "dr_nologic"),
         "Fig. 5 analogue: DR with and without the saturation logic, mu = 0.2", False, True),
        ("fig12_low_mu_dlc.png", LOW_MU, every, "Fig. 12 analogue: double lane change at mu = 0.2", False, True),
        ("fig13_uneven_dlc.png", UNEVEN, every,
         "Fig. 13 analogue: double lane change on an ISO 8608 class C road", False, False),
        ("fig14_uneven_errors.png", UNEVEN, ("dr", "do", "fusion"),
         "Fig. 14 analogue: estimation errors on the uneven road", True, False),
    ]
    for fname, name, methods, title, errors, shade in figs:
        if _figure(runs, name, methods, out / fname, title, errors=errors, shade_saturation=shade):
            lines += [f"### {title}", "", f"![{title}]({fname})", ""]
    text = "\n".join(lines)
    path = out / "report.md"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    summary = readme_summary(text, result.wall_time_s)
    atomic_write(out / "summary.md", lambda tmp: tmp.write_text(summary, encoding="utf-8"))
    return path


README_START, README_END = "<!-- paper-results:start -->", "<!-- paper-results:end -->"
SUMMARY_START, SUMMARY_END = "<!-- paper-summary:start -->", "<!-- paper-summary:end -->"
#: where the full block lives: the summary links to it (a path relative to the README)
RESULTS_DOC = "docs/results.md"
#: the methods the summary averages, as the Table 2 analogue names them
SUMMARY_METHODS = ("DR", "DO", "fusion_paper", "fusion", "oracle")
#: the command that copies a run's block into docs/results.md (``sbw-fusion paper-docs``), as the block names it
README_COMMAND = "sbw-fusion paper-docs --readme"


class ResultsBlockError(InputError):
    """A file without the paper-results (or paper-summary) markers, or a paper-results block
    without the tables the README's summary reads."""


def readme_summary(report: str, wall_time_s: float) -> str:
    """The report's claims and tables (not its scenario list and figures), headings one level
    down: the block of docs/results.md."""
    body = report[report.index("## The paper's claim"):report.index("## Figures")]
    body = re.sub(r"^(#+) ", lambda mo: "#" + mo.group(1) + " ", body, flags=re.MULTILINE)
    return (f"Latest run: `sbw-fusion paper --out results/paper` ({wall_time_s:.0f} s wall time on this "
            "2-core machine, FMUs built, calibration current), copied here by "
            f"`{README_COMMAND} {RESULTS_DOC} results/paper`.\n\n"
            + body.rstrip() + "\n")


def _block(text: str, start: str, end: str, where: object) -> tuple[str, str, str]:
    if start not in text or end not in text:
        raise ResultsBlockError(f"{where}: no {start} ... {end} block")
    head, rest = text.split(start, 1)
    body, tail = rest.split(end, 1)
    return head, body, tail


def _markdown_table(text: str, first_header: str) -> list[dict[str, str]]:
    """The rows of the first Markdown table whose header starts with ``| first_header``."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(f"| {first_header} |"):
            header = [c.strip() for c in line.strip("|").split("|")]
            rows = []
            for row in lines[i + 2:]:
                if not row.startswith("|"):
                    break
                rows.append(dict(zip(header, (c.strip() for c in row.strip("|").split("|")), strict=True)))
            return rows
    raise ResultsBlockError(f"no table with the header '| {first_header} |'")


def headline(block: str, link: str = RESULTS_DOC) -> str:
    """The README's summary of the paper-results block (the text between its markers): per method
    the mean RMSE and mean maximum error over the Table 2 analogue's scenarios, the claims that
    hold, and the wall time, each read from the block itself."""
    wall = re.search(r"\((\d+) s wall time", block)
    if "Table 2 analogue" not in block:
        raise ResultsBlockError("the paper-results block has no Table 2 analogue or no claims")
    table2 = block[block.index("Table 2 analogue"):]
    rows = _markdown_table(table2, "scenario")
    claims = _markdown_table(block, "scenario")
    if not rows or not claims:
        raise ResultsBlockError("the paper-results block has no Table 2 analogue or no claims")

    def mean(method: str, what: str) -> str:
        values = [float(r[f"{method} {what} (N.m)"]) for r in rows if r[f"{method} {what} (N.m)"] != "-"]
        return f"{sum(values) / len(values):.3f}" if values else "-"

    def holds(variant: str) -> int:
        return sum(r[f"{variant} verdict"] == "holds" for r in claims)

    time = f"{wall.group(1)} s wall time" if wall else "wall time not recorded"
    return "\n".join([
        f"The paper's evaluation on the bench, latest run ({time}; every table in [{link}]({link})):",
        "",
        f"| mean over the paper's {len(rows)} scenarios | " + " | ".join(SUMMARY_METHODS) + " |",
        "|---|" + "---|" * len(SUMMARY_METHODS),
        "| RMSE (N.m) | " + " | ".join(mean(k, "RMSE") for k in SUMMARY_METHODS) + " |",
        "| maximum error (N.m) | " + " | ".join(mean(k, "max") for k in SUMMARY_METHODS) + " |",
        "",
        f"The paper's {len(claims)} claims hold for fusion_paper (the paper's filter) in {holds('fusion_paper')}, "
        f"for fusion (the product's) in {holds('fusion')}.",
    ]) + "\n"


def _results_block(source: Path) -> str:
    """The paper-results block: ``source/summary.md`` of a run, or the block of a Markdown file."""
    if source.is_dir():
        return (source / "summary.md").read_text(encoding="utf-8")
    return _block(source.read_text(encoding="utf-8"), README_START, README_END, source)[1]


def write_readme(readme: Path, run_dir: Path) -> None:
    """Replace the block between the paper-results markers of ``readme`` (docs/results.md) by
    ``run_dir/summary.md``, naming ``readme`` in its command."""
    text = readme.read_text(encoding="utf-8")
    head, _, tail = _block(text, README_START, README_END, readme)
    summary = (run_dir / "summary.md").read_text(encoding="utf-8")
    summary = re.sub(f"({re.escape(README_COMMAND)} )\\S+", lambda mo: mo.group(1) + readme.as_posix(), summary,
                     count=1)
    new = f"{head}{README_START}\n{summary}{README_END}{tail}"
    atomic_write(readme, lambda tmp: tmp.write_text(new, encoding="utf-8"))


def write_summary(readme: Path, source: Path) -> None:
    """Replace the block between the paper-summary markers of ``readme`` by :func:`headline` of
    ``source`` (a run folder, or a file with the paper-results block: docs/results.md)."""
    text = readme.read_text(encoding="utf-8")
    head, _, tail = _block(text, SUMMARY_START, SUMMARY_END, readme)
    new = f"{head}{SUMMARY_START}\n{headline(_results_block(source))}{SUMMARY_END}{tail}"
    atomic_write(readme, lambda tmp: tmp.write_text(new, encoding="utf-8"))

