"""The report's structure rendered to Markdown: ``report.md`` (:func:`render_report`), the
block of docs/results.md (:func:`render_block`: the claims and tables, headings one level down)
and the README's summary (:func:`headline`). These format the numbers; they compute none."""

from __future__ import annotations

from typing import Any

from ..report import _table
from .model import Claim, Evidence, PaperReport, ResultsBlockError, RunSummary, Table2, Uneven
from .notes import (
    CLAIM_TEXT,
    EVIDENCE,
    FUSION_KINDS,
    FUSIONS,
    LABELS,
    NO_NOTE,
    PAPER,
    PRODUCT_NOT_ANALYSED,
    RANKED,
    SPLIT_HZ,
    TABLE2_METHODS,
    paper_figure,
)

#: where the full block lives: the summary links to it (a path relative to the README)
RESULTS_DOC = "docs/results.md"
#: the command that copies a run's block into docs/results.md (``sbw-fusion paper-docs``), as the block names it
README_COMMAND = "sbw-fusion paper-docs --readme"


def _f(v: Any, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def render_report(report: PaperReport) -> str:
    """``report.md``: what ran, the claims and tables, and the figures."""
    lines = _run_section(report.run) + _results(report, 0) + ["## Figures", ""]
    for fig in report.figures:
        lines += [f"### {fig.title}", "", f"![{fig.title}]({fig.file})", ""]
    return "\n".join(lines)


def render_block(report: PaperReport, readme: str = RESULTS_DOC) -> str:
    """The paper-results block of docs/results.md: the report's claims and tables (not its
    scenario list and figures), headings one level down; its command names ``readme``."""
    return (f"Latest run: `sbw-fusion paper --out results/paper` ({report.run.wall_time_s:.0f} s wall time on "
            "this 2-core machine, FMUs built, calibration current), copied here by "
            f"`{README_COMMAND} {readme} results/paper`.\n\n"
            + "\n".join(_results(report, 1)).rstrip() + "\n")


def headline(report: PaperReport, link: str = RESULTS_DOC) -> str:
    """The README's summary (:meth:`.model.PaperReport.headline`), linking to ``link``."""
    h = report.headline()
    if not h.scenarios or not h.claims:
        raise ResultsBlockError("the paper-results block has no Table 2 analogue or no claims")
    return "\n".join([
        f"The paper's evaluation on the bench, latest run ({report.run.wall_time_s:.0f} s wall time; every table "
        f"in [{link}]({link})):",
        "",
        f"| mean over the paper's {h.scenarios} scenarios | " + " | ".join(LABELS[k] for k in TABLE2_METHODS)
        + " |",
        "|---|" + "---|" * len(TABLE2_METHODS),
        "| RMSE (N.m) | " + " | ".join(_f(h.rmse[k]) for k in TABLE2_METHODS) + " |",
        "| maximum error (N.m) | " + " | ".join(_f(h.max_error[k]) for k in TABLE2_METHODS) + " |",
        "",
        f"The paper's {h.claims} claims hold for fusion_paper (the paper's filter) in {h.holds['fusion_paper']}, "
        f"for fusion (the product's) in {h.holds['fusion']}.",
    ]) + "\n"


def _results(report: PaperReport, depth: int) -> list[str]:
    """The claims and tables, as lines; ``depth`` more levels under each heading."""
    def h(level: int) -> str:
        return "#" * (level + depth)

    return (_claims_section(report, h) + _table2_section(report.table2, h) + _table1_section(report, h)
            + _logic_section(report, h) + _robustness_section(report, h) + _grip_section(report, h))


def _run_section(run: RunSummary) -> list[str]:
    lines = ["# The paper on the co-simulation bench", "",
             "Produced by `sbw-fusion paper --out " + run.out + "` (`make demo`) in "
             f"{run.wall_time_s:.1f} s wall time (until this report). Every number below is computed "
             "from the runs in `runs/`; "
             "`metrics.csv` has them all (RMSE, max error, amplitude error in N.m; lag in ms and in % of "
             "the period).", ""]
    if run.failed:
        lines += ["**INCOMPLETE**: these scenarios failed and are missing from the tables: "
                  + "; ".join(f"`{s.name}`: {s.error}" for s in run.failed), ""]
    lines += ["## Scenarios", "",
              "System `systems/sbw_hil.ssd` (the native driver, SBW rack actuator and vehicle FMUs, "
              "SbwTorqueEstimator.fmu), 1 ms step, "
              "Gauss-Seidel. The estimator runs with its shipped calibration in every scenario (none sets an "
              "estimator parameter). DR, DO and fusion are the FMU's outputs; `DR, logic off` and the oracle "
              "(a UKF on the plant's own model with the true mu) are computed by the bench on the recorded "
              "sensor signals. Scored after the settling time of each file (0.5 s). "
              + _native_sentence(run), ""]
    srows = []
    for s in run.scenarios:
        seeds = ", ".join(f"{k.split('.')[-1]} {v}" for k, v in s.seeds.items())
        if s.error is not None:
            srows.append([s.name, s.description, "FAILED", "-", "-", "-", "-", seeds])
            continue
        srows.append([s.name, s.description, f"{s.simulated_s:.1f}", f"{s.peak_lateral_accel:.2f}",
                      f"{s.peak_truth:.2f}", f"{100 * s.saturation_fraction:.1f}", f"{s.replay_difference:.1e}",
                      "-" if s.native_difference is None else f"{s.native_difference:.1e}", seeds])
    return lines + [_table(["id", "manoeuvre", "simulated (s)", "peak abs a_y (m/s2)", "peak abs truth (N.m)",
                            "logic on channel 2 (% of samples)", "replay - FMU (N.m)", "native - pythonfmu (rel.)",
                            "seeds"], srows), ""]


def _native_sentence(run: RunSummary) -> str:
    """What the report says of the second estimator FMU (paper.native_twin)."""
    native = run.native
    if native is None:
        return "The native estimator FMU was not compared (the system has no `_native` twin beside it)."
    verdict = ("the two estimator FMUs agree" if native.worst <= 1e-9
               else "MORE THAN 1e-9: the two estimator FMUs DISAGREE")
    return (f"Every scenario also ran on `{native.system}` (every FMU native, SbwTorqueEstimatorNative.fmu): "
            f"column `native - pythonfmu` is the largest difference of any recorded signal at any sample, "
            f"relative with a floor of 1; the largest over {native.scenarios} scenarios is {native.worst:.1e} "
            f"({verdict}).")


def measured(c: Claim, fusion: str) -> str:
    """A claim's measured values, as its kind reads them (:class:`.model.Claim`)."""
    if c.kind in FUSION_KINDS:
        dr, do, fu = c.values
        return f"DR {dr:.3f}, DO {do:.3f}, {fusion} {fu:.3f} N.m"
    if c.kind == "do_lag_grows":
        return " -> ".join(f"{v:.2f} %" for v in c.values)
    off, on, red = c.values
    return f"logic off {off:.3f} -> on {on:.3f} N.m ({red:.1f} %)"


def evidence_line(ev: Evidence) -> str:
    at = ", ".join(f"{LABELS[k]} {v:.2f}" for k, v in ev.at_max.items())
    split = "; ".join(f"{LABELS[k]} {ev.below[k]:.3f} / {ev.above[k]:.3f}" for k in EVIDENCE)
    lags = ", ".join(f"{LABELS[k]} {'-' if v is None else f'{v:.0f}'}" for k, v in ev.lags.items())
    return (f"Evidence (this run): fusion_paper's largest error at t = {ev.time:.3f} s, truth "
            f"{ev.truth:.2f} N.m, {at} N.m, a_y {ev.lateral_accel:.2f} m/s2; error RMSE below / above "
            f"{SPLIT_HZ:g} Hz (N.m): {split}; lag (ms, > 0 late): {lags}.")


def _claims_section(report: PaperReport, h) -> list[str]:
    """The claims table on both fusions, then the failing claims of each, with their notes."""
    lines = [f"{h(2)} The paper's claims: the reproduction (fusion_paper) and the product (fusion)", "",
             "The paper: the fusion beats both methods it fuses. Each claim is judged on `fusion_paper` (the "
             "paper's Kalman filter, `estimator.torque_fusion_paper`: the reproduction) and on `fusion` (the "
             "product's default fusion, `estimator.torque_fusion`), each verdict computed from `metrics.csv`; the "
             "paper's own figure beside them (reductions: 100 (e_fusion - e_other) / e_other). Errors in N.m, "
             "lags in % of the period.", ""]
    by_fusion = report.claims.by_fusion
    product = {(c.kind, c.scenario): c for c in by_fusion.get("fusion", [])}
    crow = []
    for c in by_fusion.get("fusion_paper", []):
        q = product.get((c.kind, c.scenario))
        crow.append([c.scenario, CLAIM_TEXT[c.kind], paper_figure(c.kind, c.scenario), _verdict(c),
                     measured(c, "fusion_paper"), "-" if q is None else _verdict(q),
                     "-" if q is None else measured(q, "fusion")])
    lines += [_table(["scenario", "claim", "paper", "fusion_paper verdict", "fusion_paper measured (N.m or %)",
                      "fusion verdict", "fusion measured (N.m or %)"], crow), ""]
    for variant in FUSIONS:
        failing = [c for c in by_fusion.get(variant, []) if not c.holds]
        if variant == "fusion":  # the DR-only claims are listed once, under fusion_paper
            failing = [c for c in failing if c.kind in FUSION_KINDS]
        if not failing:
            continue
        lines += [f"{h(3)} Where it fails on {variant}, and why", ""]
        for c in failing:
            if variant == "fusion_paper":
                why = NO_NOTE if c.note is None else c.note
                ev = report.claims.evidence.get(c.scenario)
                if c.kind in FUSION_KINDS and ev is not None:
                    why += " " + evidence_line(ev)
            else:
                why = PRODUCT_NOT_ANALYSED
            lines += [f"- `{c.scenario}`, {CLAIM_TEXT[c.kind]} ({measured(c, variant)}): {why}"]
        lines += [""]
    return lines


def _verdict(c: Claim) -> str:
    return "holds" if c.holds else "**fails**"


def _table2_section(table: Table2, h) -> list[str]:
    lines = [f"{h(2)} Table 2 analogue: RMSE and maximum error (N.m)", "",
             "The paper's scenarios; the robustness block's are in the robustness section below.", ""]
    cols = TABLE2_METHODS
    header = ["scenario"] + [f"{LABELS[k]} RMSE (N.m)" for k in cols] + [f"{LABELS[k]} max (N.m)" for k in cols] + \
             [f"{v} vs {o} {what} (%)" for v in FUSIONS for what in ("RMSE", "max") for o in ("DR", "DO")]
    t2 = [[r.scenario, *[_f(r.rmse[k]) for k in cols], *[_f(r.max_error[k]) for k in cols],
           *[_f(x, 1) for x in r.reductions]] for r in table.rows]
    lines += [_table(header, t2), ""]
    lines += [f"{h(3)} Headline reductions beside the paper's", "",
              "Reduction = 100 (e_other - e_fusion) / e_other, %.", ""]
    hl = [[r.what, r.scenario, *[_f(r.by_fusion[v], 2) for v in FUSIONS], f"{r.paper:.2f}"] for r in table.reductions]
    lines += [_table(["claim", "scenario", "fusion_paper (%)", "fusion (%)", "paper (%)"], hl), ""]
    if table.uneven is not None:
        lines += _uneven_lines(table.uneven)
    return lines


def _uneven_lines(uneven: Uneven) -> list[str]:
    lines = []
    for u in uneven.comparisons:
        v = u.fusion
        lines += [f"Uneven road, DO minus {v}: lag {_f(u.lag_less_ms, 1)} ms (paper: "
                  f"{PAPER['uneven_lag_ms_less']:.0f} ms less for the fusion), amplitude error "
                  f"{u.amplitude_less:.2f} N.m "
                  f"(paper: {PAPER['uneven_amplitude_less']:.2f} "
                  f"N.m less). DR minus {v}, max error: {u.max_less_vs_dr:.2f} N.m "
                  f"(paper: {PAPER['uneven_max_less_vs_dr']:.2f} N.m).", ""]
    s = uneven.sensitivity
    if s is None:
        return lines + [""]
    cells = ", ".join(f"R/{d}: {v:.3f}" for d, v in zip(s.divisors, s.rmse, strict=True))
    return lines + [f"Sensitivity on `{s.scenario}` (replayed, not used for tuning; R = {s.shipped_r:.4g} N2.m2 "
                    f"shipped): fusion_paper RMSE {cells} N.m, against the DO's {s.do_rmse:.3f} N.m.\n"]


def _table1_section(report: PaperReport, h) -> list[str]:
    lines = [f"{h(2)} Table 1 analogue: the DO alone under sine steer", "",
             "Lag: the shift maximising the cross-correlation of estimate and truth (positive = behind).", ""]
    t1 = [[r.scenario, f"{r.frequency:g}", _f(r.do_lag_ms, 1), _f(r.do_lag_percent, 2), _f(r.paper_lag_percent, 1),
           _f(r.do_max_error), _f(r.paper_max_error, 2),
           *[x for v in FUSIONS for x in (_f(r.lag_ms[v], 1), _f(r.max_error[v], 3))]] for r in report.table1]
    return lines + [_table(["scenario", "frequency (Hz)", "DO lag (ms)", "DO lag (% of period)", "paper lag (%)",
                            "DO max error (N.m)", "paper max error (N.m)", "fusion_paper lag (ms)",
                            "fusion_paper max error (N.m)", "fusion lag (ms)", "fusion max error (N.m)"], t1),
                    "", "The paper gives 1 and 2 Hz only (6.7 % and 16 %, 2.07 and 2.74 N.m); `-` where it gives "
                    "none.", ""]


def _logic_section(report: PaperReport, h) -> list[str]:
    lines = [f"{h(2)} The saturation logic on and off (DR, N.m)", ""]
    lg = [[r.scenario, _f(r.rmse_off), _f(r.rmse_on), _f(r.max_off), _f(r.max_on), _f(r.reduction, 1)]
          for r in report.logic.rows]
    lines += [_table(["scenario", "RMSE off", "RMSE on", "max off", "max on", "max error reduction (%)"], lg),
              "",
              f"The paper: {PAPER['logic_max_off']} -> {PAPER['logic_max_on']} N.m on a low-friction road "
              "(printed as 28.47 %; the numbers give 24.2 %).", ""]
    if report.logic.worse:
        lines += ["The logic raises DR's maximum error by more than 5 % on "
                  + ", ".join(f"`{n}`" for n in report.logic.worse)
                  + ": there a_y trails a fast steering input for longer than the dwell, which the paper's test "
                  "(steer rate and lateral jerk of opposite sign) takes for saturation, and channel 2 then holds "
                  "an angle the tire has already passed. The fusion does not use the logic (its measurement "
                  "equation takes the measured angle), so these runs leave it untouched.", ""]
    return lines


def _robustness_section(report: PaperReport, h) -> list[str]:
    """Every evaluation scenario: RMSE and maximum error of DR, DO, fusion_paper and fusion, the
    winner of each, and whether fusion beats DR and DO on both everywhere."""
    table = report.robustness
    lines = [f"{h(2)} Robustness: DR, DO, fusion_paper and fusion on every evaluation scenario", "",
             "Every evaluation scenario (the paper's eight and the robustness block: rough roads, friction, a "
             "banked road, a loaded car, worn tires, a worn rack, sensor biases; each file says what it tests and "
             "why its settings), the estimator with its shipped parameters throughout. Best: the lowest of DR, DO, "
             "fusion_paper and fusion. Computed from `metrics.csv`.", ""]
    if not table:
        return lines + ["No scenario has rows of all of DR, DO, fusion_paper and fusion: not analysed.", ""]
    trow = [[t.scenario, t.block, *[_f(t.rmse[k]) for k in RANKED], LABELS[t.rmse_winner],
             *[_f(t.max_error[k]) for k in RANKED], LABELS[t.max_winner],
             "yes" if t.fusion_lowest_rmse else "**no**", "yes" if t.fusion_lowest_max else "**no**"] for t in table]
    lines += [_table(["scenario", "block", *[f"{LABELS[k]} RMSE (N.m)" for k in RANKED], "best RMSE",
                      *[f"{LABELS[k]} max (N.m)" for k in RANKED], "best max",
                      "fusion lowest RMSE of DR, DO, fusion", "fusion lowest max of DR, DO, fusion"], trow), ""]
    n = len(table)
    lose_rmse = [t.scenario for t in table if not t.fusion_lowest_rmse]
    lose_max = [t.scenario for t in table if not t.fusion_lowest_max]
    wins = {k: sum(t.rmse_winner == k for t in table) for k in RANKED}
    wins_max = {k: sum(t.max_winner == k for t in table) for k in RANKED}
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
    return lines + [verdict, "",
                    "Best of the four, scenarios won: RMSE " + ", ".join(f"{LABELS[k]} {wins[k]}" for k in RANKED)
                    + "; maximum error " + ", ".join(f"{LABELS[k]} {wins_max[k]}" for k in RANKED) + ".", "",
                    "Why a method loses on a robustness scenario: not analysed (the files say what each one "
                    "changes; the analysis of the paper's scenarios is in the claims above).", ""]


def _grip_section(report: PaperReport, h) -> list[str]:
    """estimator.front_grip_utilization against vehicle.front_grip_utilization_true, per scenario."""
    lines = [f"{h(2)} Front-axle grip utilisation (estimator.front_grip_utilization)", "",
             "Error of the estimator's front-axle friction utilisation (0..1) against the plant's true one "
             "(`vehicle.front_grip_utilization_true`) after the settling time; `grip.csv` has the numbers.", ""]
    grows = [[g.scenario, _f(g.peak_truth), _f(g.rmse), _f(g.max_error)] for g in report.grip.rows]
    if grows:
        lines += [_table(["scenario", "peak true utilisation (1)", "RMSE (1)", "max error (1)"], grows), ""]
    if report.grip.missing:
        lines += ["Not recorded (the run lacks one of the two signals, or failed), not analysed: "
                  + ", ".join(f"`{n}`" for n in report.grip.missing) + ".", ""]
    return lines
