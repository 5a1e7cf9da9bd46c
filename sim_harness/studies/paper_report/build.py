"""The report's structure (:class:`.model.PaperReport`), built once from a paper run: its
metric rows (those of ``metrics.csv``), its grip errors (``grip.csv``), its runs' checks
(``runs.json``) and, for the evidence and the sensitivity, its recorded signals (``runs/``)."""

from __future__ import annotations

from typing import Any

from ..paper import PAPER_SCENARIOS
from .claims import index, paper_claims, reduction, robustness_table
from .model import (
    Claims,
    Evidence,
    Figure,
    Grip,
    GripRow,
    Logic,
    LogicRow,
    NativeComparison,
    PaperReport,
    Reduction,
    RunSummary,
    ScenarioRow,
    Table1Row,
    Table2,
    Table2Row,
    Uneven,
    UnevenComparison,
)
from .notes import (
    EVIDENCE,
    FLAT,
    FUSION_KINDS,
    FUSIONS,
    LOW_MU,
    PAPER,
    SINES,
    TABLE2_METHODS,
    TABLE2_REDUCTIONS,
    UNEVEN,
    WHY,
)
from .signals import Runs, evidence, r_sensitivity

Metrics = dict[tuple[str, str], dict[str, Any]]


def build_report(scenarios, result, runs: Runs, figures: list[Figure]) -> PaperReport:
    """The report of ``result`` (a :class:`..paper.PaperResult`) of ``scenarios``, with the
    ``figures`` drawn (:func:`.signals.draw_figures`); ``runs`` reads its signals."""
    rows = [r for run in result.runs.values() for r in run.get("rows", [])]
    m = index(rows)
    by_name = {s.name: s for s in scenarios}
    return PaperReport(
        run=RunSummary(str(result.out), result.wall_time_s, [_scenario_row(by_name[n], r) for n, r in
                                                             result.runs.items()], _native(result.runs)),
        claims=_claims(rows, m, result.runs, runs, by_name),
        table2=Table2(_table2(m, result.runs), _reductions(m), _uneven(m, runs)),
        table1=_table1(m, by_name),
        logic=_logic(m, result.runs),
        robustness=robustness_table(rows),
        grip=_grip(result.runs),
        figures=figures)


def _scenario_row(s, run: dict[str, Any]) -> ScenarioRow:
    if "error" in run:
        return ScenarioRow(s.name, s.description, dict(s.seeds), error=run["error"])
    return ScenarioRow(s.name, s.description, dict(s.seeds), None, run["simulated_s"], run["peak_lateral_accel"],
                       run["peak_truth"], run["saturation_fraction"], run["replay_difference"],
                       run.get("native_difference"))


def _native(runs: dict[str, dict]) -> NativeComparison | None:
    """The second estimator FMU's comparison (paper.native_twin), or None if none ran."""
    compared = {n: r["native_difference"] for n, r in runs.items() if r.get("native_difference") is not None}
    if not compared:
        return None
    system = next(r["native_system"] for r in runs.values() if "native_system" in r)
    return NativeComparison(system, len(compared), max(compared.values()))


def _claims(rows: list[dict[str, Any]], m: Metrics, results: dict[str, dict], runs: Runs, by_name) -> Claims:
    """The claims on each fusion; beside each failing claim of the paper's filter its note, and
    for those comparing the fusion with DR and DO, its run's evidence (one per scenario)."""
    by_fusion = {v: paper_claims(rows, v) for v in FUSIONS}
    found: dict[str, Evidence] = {}
    for c in by_fusion[FUSIONS[0]]:
        if c.holds:
            continue
        c.note = WHY.get((c.kind, c.scenario))
        name = c.scenario
        if c.kind in FUSION_KINDS and name in results and "error" not in results[name] and name not in found:
            lags = {k: m.get((name, k), {}).get("lag_ms") for k in EVIDENCE}
            found[name] = Evidence(**evidence(runs(name)[0], by_name[name].metrics.settle_time, lags))
    return Claims(by_fusion, found)


def _table2(m: Metrics, results: dict[str, dict]) -> list[Table2Row]:
    out = []
    for name in results:
        if name not in PAPER_SCENARIOS or (name, "fusion_paper") not in m:
            continue

        def g(k: str, col: str, name: str = name) -> Any:
            return m.get((name, k), {}).get(col)

        out.append(Table2Row(name, {k: g(k, "rmse") for k in TABLE2_METHODS},
                             {k: g(k, "max_error") for k in TABLE2_METHODS},
                             tuple(None if g(v, col) is None else reduction(g(o, col), g(v, col))
                                   for v, col, o in TABLE2_REDUCTIONS)))
    return out


def _reductions(m: Metrics) -> list[Reduction]:
    """The headline reductions of the fusions, beside the paper's."""
    out = []

    def head(what: str, name: str, other: str, col: str, paper: float) -> None:
        if (name, other) in m and all((name, v) in m for v in FUSIONS):
            out.append(Reduction(what, name, {v: reduction(m[name, other][col], m[name, v][col]) for v in FUSIONS},
                                 paper))

    for name in FLAT:
        head("flat road, fusion vs DR, RMSE", name, "dr", "rmse", PAPER["flat_rmse_vs_dr"])
        head("flat road, fusion vs DR, max error", name, "dr", "max_error", PAPER["flat_max_vs_dr"])
        head("flat road, fusion vs DO, RMSE", name, "do", "rmse", PAPER["flat_rmse_vs_do"])
        head("flat road, fusion vs DO, max error", name, "do", "max_error", PAPER["flat_max_vs_do"])
    head("uneven road, fusion vs DO, RMSE", UNEVEN, "do", "rmse", PAPER["uneven_rmse_vs_do"])
    head("uneven road, fusion vs DR, RMSE", UNEVEN, "dr", "rmse", PAPER["uneven_rmse_vs_dr"])
    head("low friction, fusion vs DR, max error", LOW_MU, "dr", "max_error", PAPER["low_mu_max_vs_dr"])
    return out


def _uneven(m: Metrics, runs: Runs) -> Uneven | None:
    """The uneven road's lag, amplitude and maximum error against the paper's, and the
    sensitivity to R; None unless both fusions have rows there."""
    if not all((UNEVEN, v) in m for v in FUSIONS):
        return None
    do, dr = m[UNEVEN, "do"], m[UNEVEN, "dr"]
    comparisons = []
    for v in FUSIONS:
        fu = m[UNEVEN, v]
        lag_less = None if None in (do["lag_ms"], fu["lag_ms"]) else do["lag_ms"] - fu["lag_ms"]
        comparisons.append(UnevenComparison(v, lag_less, do["amplitude_error"] - fu["amplitude_error"],
                                            dr["max_error"] - fu["max_error"]))
    return Uneven(comparisons, r_sensitivity(runs))


def _table1(m: Metrics, by_name) -> list[Table1Row]:
    out = []
    for name in SINES:
        if (name, "do") not in m:
            continue
        f = by_name[name].metrics.frequency
        r = m[name, "do"]
        out.append(Table1Row(name, f, r["lag_ms"], r["lag_percent"], r["max_error"],
                             PAPER["sine_lag_percent"].get(f), PAPER["sine_max_error"].get(f),
                             {v: m.get((name, v), {}).get("lag_ms") for v in FUSIONS},
                             {v: m.get((name, v), {}).get("max_error") for v in FUSIONS}))
    return out


def _logic(m: Metrics, results: dict[str, dict]) -> Logic:
    names = [name for name in results if (name, "dr_nologic") in m]
    rows = []
    for name in names:
        on, off = m[name, "dr"], m[name, "dr_nologic"]
        rows.append(LogicRow(name, off["rmse"], on["rmse"], off["max_error"], on["max_error"],
                             reduction(off["max_error"], on["max_error"])))
    worse = [name for name in names if m[name, "dr"]["max_error"] > m[name, "dr_nologic"]["max_error"] * 1.05]
    return Logic(rows, worse)


def _grip(results: dict[str, dict]) -> Grip:
    """estimator.front_grip_utilization against vehicle.front_grip_utilization_true, per scenario."""
    grip = Grip()
    for name, run in results.items():
        g = run.get("grip")
        if g is None:
            grip.missing.append(name)
        else:
            grip.rows.append(GripRow(name, g["peak_truth"], g["rmse"], g["max_error"]))
    return grip
