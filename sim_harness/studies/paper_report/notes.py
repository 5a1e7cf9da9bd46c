"""The paper's own figures, the names the report uses, and the physics notes beside the claims
of the paper's filter that fail on this bench: everything of the report that is typed in by hand.

Nothing else of the report is: its numbers are computed from the run (:mod:`.build`).
"""

from __future__ import annotations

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
#: the methods of the Table 2 analogue, in its column order
TABLE2_METHODS = ("dr", "do", "fusion_paper", "fusion", "oracle")
#: the reductions of the Table 2 analogue, in its column order: (fusion, metric, the other method)
TABLE2_REDUCTIONS = tuple((v, col, o) for v in FUSIONS for col in ("rmse", "max_error") for o in ("dr", "do"))
#: the claim kinds that compare the fusion with DR and DO (the others concern DR or the DO alone)
FUSION_KINDS = ("lowest_rmse", "lowest_max")
#: the sentence of each claim kind
CLAIM_TEXT = {
    "lowest_rmse": "the fusion has the lowest RMSE of DR, DO, fusion",
    "lowest_max": "the fusion has the lowest maximum error of DR, DO, fusion",
    "do_lag_grows": "the DO's lag (% of the period) grows with the sine frequency",
    "logic_lowers_max": f"the saturation logic lowers DR's maximum error by >= {LOGIC_MIN_REDUCTION:g} %",
}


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


#: beside a failing claim of the paper's filter that has no note in :data:`WHY`
NO_NOTE = "No explanation recorded yet: this is new, investigate it."
#: beside a failing claim of the product's fusion
PRODUCT_NOT_ANALYSED = ("not analysed (the notes under fusion_paper explain the paper's filter; the product's "
                        "fusion has not been analysed on this run).")

_EVERY = ("dr", "do", "fusion", "oracle")
#: the figures: file, scenario, methods drawn, title, errors (estimate - truth) or not, saturation shaded or not
FIGURES = (
    ("fig5_saturation_logic.png", LOGIC, ("dr", "dr_nologic"),
     "Fig. 5 analogue: DR with and without the saturation logic, mu = 0.2", False, True),
    ("fig12_low_mu_dlc.png", LOW_MU, _EVERY, "Fig. 12 analogue: double lane change at mu = 0.2", False, True),
    ("fig13_uneven_dlc.png", UNEVEN, _EVERY,
     "Fig. 13 analogue: double lane change on an ISO 8608 class C road", False, False),
    ("fig14_uneven_errors.png", UNEVEN, ("dr", "do", "fusion"),
     "Fig. 14 analogue: estimation errors on the uneven road", True, False),
)
