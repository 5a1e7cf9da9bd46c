"""The paper's results as data: :class:`PaperReport`, what ``report.md``, the block of
docs/results.md and the README's summary are rendered from (:mod:`.markdown`), and its JSON file.

Every number is as the run computed it (metric values in N.m, ms or %, as in ``metrics.csv``;
grip values in unit 1); the report formats them, nothing here does. ``report.json`` of a paper run
holds this structure (:func:`report_json`); :func:`read_report` reads it back, checking every
field's type, so that a file that is not one this version writes is refused with the field that
is wrong.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ...cosim.errors import InputError
from .notes import FUSIONS, TABLE2_METHODS

#: what the ``format`` key of a report file says
FORMAT = "sbw-fusion paper report"
#: the version of the structure in a report file; a file of another version is refused
VERSION = 1


class ResultsBlockError(InputError):
    """A file without the paper-results (or paper-summary) markers, a paper run without the
    tables the README's summary reads, or a report file that is not one this version writes."""


@dataclass
class ScenarioRow:
    """One evaluation scenario's run: what ran, and the run's checks (the values of ``runs.json``)."""

    name: str
    description: str
    seeds: dict[str, int]
    #: why the run failed (then the other values are None)
    error: str | None = None
    simulated_s: float | None = None
    peak_lateral_accel: float | None = None  # m/s2
    peak_truth: float | None = None  # N.m
    saturation_fraction: float | None = None  # share of the samples in channel 2, 0..1
    replay_difference: float | None = None  # N.m
    #: None where the system has no native twin
    native_difference: float | None = None


@dataclass
class NativeComparison:
    """The runs on the all-native twin: its system, how many scenarios, the largest difference."""

    system: str
    scenarios: int
    worst: float


@dataclass
class RunSummary:
    out: str
    wall_time_s: float  # until the report
    scenarios: list[ScenarioRow] = field(default_factory=list)
    #: None where no scenario was compared
    native: NativeComparison | None = None

    @property
    def failed(self) -> list[ScenarioRow]:
        return [s for s in self.scenarios if s.error is not None]


@dataclass
class Claim:
    """One of the paper's claims judged on one fusion. ``values``, by ``kind``: ``lowest_rmse`` and
    ``lowest_max`` DR's, the DO's and the fusion's error (N.m); ``do_lag_grows`` the DO's lag on
    each sine (% of the period); ``logic_lowers_max`` DR's maximum error with the logic off and on
    (N.m) and the reduction (%)."""

    kind: str
    scenario: str
    holds: bool
    values: tuple[float, ...]
    #: why it fails on this bench (the paper's filter's failing claims; None: not explained yet)
    note: str | None = None


@dataclass
class Evidence:
    """What the explanation of a failing claim rests on, from one run's signals
    (:func:`.signals.evidence`)."""

    time: float  # s, the sample of fusion_paper's largest error
    truth: float  # N.m there
    at_max: dict[str, float]  # each estimate there, N.m
    lateral_accel: float  # m/s2 there
    below: dict[str, float]  # each error's RMSE below the split frequency, N.m
    above: dict[str, float]  # and above it
    lags: dict[str, float | None]  # ms


@dataclass
class Claims:
    #: the claims judged on each of :data:`.notes.FUSIONS`
    by_fusion: dict[str, list[Claim]] = field(default_factory=dict)
    #: per scenario, the evidence of the paper's filter's failing claims there
    evidence: dict[str, Evidence] = field(default_factory=dict)


@dataclass
class Table2Row:
    scenario: str
    rmse: dict[str, float | None]  # by method (:data:`.notes.TABLE2_METHODS`), N.m
    max_error: dict[str, float | None]
    #: in the order of :data:`.notes.TABLE2_REDUCTIONS`, %
    reductions: tuple[float | None, ...]


@dataclass
class Reduction:
    """A headline reduction beside the paper's (%)."""

    what: str
    scenario: str
    by_fusion: dict[str, float]
    paper: float


@dataclass
class UnevenComparison:
    """On the uneven road: the DO's lag minus the fusion's (ms), the same of the amplitude error and
    DR's maximum error minus the fusion's (N.m)."""

    fusion: str
    lag_less_ms: float | None
    amplitude_less: float
    max_less_vs_dr: float


@dataclass
class Sensitivity:
    """The paper's filter replayed on one run with its R divided (:func:`.signals.r_sensitivity`)."""

    scenario: str
    shipped_r: float  # N2.m2
    divisors: tuple[int, ...]
    rmse: tuple[float, ...]  # N.m, one per divisor
    do_rmse: float


@dataclass
class Uneven:
    comparisons: list[UnevenComparison]
    #: None where the run could not be read
    sensitivity: Sensitivity | None = None


@dataclass
class Table2:
    rows: list[Table2Row] = field(default_factory=list)
    reductions: list[Reduction] = field(default_factory=list)
    #: None where the uneven road lacks a fusion's rows
    uneven: Uneven | None = None


@dataclass
class Table1Row:
    scenario: str
    frequency: float  # Hz
    do_lag_ms: float | None
    do_lag_percent: float | None
    do_max_error: float
    paper_lag_percent: float | None  # None: the paper gives none
    paper_max_error: float | None
    lag_ms: dict[str, float | None]  # by fusion
    max_error: dict[str, float | None]


@dataclass
class LogicRow:
    """DR with the saturation logic off and on (N.m), and the reduction of its maximum error (%)."""

    scenario: str
    rmse_off: float
    rmse_on: float
    max_off: float
    max_on: float
    reduction: float


@dataclass
class Logic:
    rows: list[LogicRow] = field(default_factory=list)
    #: the scenarios where the logic raises DR's maximum error by more than 5 %
    worse: list[str] = field(default_factory=list)


@dataclass
class RobustnessRow:
    """One evaluation scenario ranked (:func:`.claims.robustness_table`)."""

    scenario: str
    block: str  # "paper" or "robustness"
    rmse: dict[str, float]  # by method (:data:`.notes.RANKED`), N.m
    max_error: dict[str, float]
    rmse_winner: str
    max_winner: str
    fusion_lowest_rmse: bool
    fusion_lowest_max: bool


@dataclass
class GripRow:
    scenario: str
    peak_truth: float  # unit 1
    rmse: float
    max_error: float


@dataclass
class Grip:
    rows: list[GripRow] = field(default_factory=list)
    #: the scenarios that did not record both signals, or failed
    missing: list[str] = field(default_factory=list)


@dataclass
class Figure:
    file: str  # beside report.md
    title: str


@dataclass
class Headline:
    """The README's summary: per method the mean RMSE and maximum error over the Table 2
    analogue's scenarios (N.m; None: no value), and how many of the claims hold per fusion."""

    scenarios: int
    rmse: dict[str, float | None]
    max_error: dict[str, float | None]
    claims: int
    holds: dict[str, int]


@dataclass
class PaperReport:
    """The paper's evaluation on the bench, as :func:`.build.build_report` computes it from a run."""

    run: RunSummary
    claims: Claims = field(default_factory=Claims)
    table2: Table2 = field(default_factory=Table2)
    table1: list[Table1Row] = field(default_factory=list)
    logic: Logic = field(default_factory=Logic)
    robustness: list[RobustnessRow] = field(default_factory=list)
    grip: Grip = field(default_factory=Grip)
    #: the figures drawn
    figures: list[Figure] = field(default_factory=list)

    def headline(self) -> Headline:
        """The means are of the values as the Table 2 analogue prints them (three decimals), so
        that the summary agrees with the table a reader sees."""
        rows = self.table2.rows

        def mean(values) -> float | None:
            shown = [float(f"{v:.3f}") for v in values if v is not None]
            return sum(shown) / len(shown) if shown else None

        paper = self.claims.by_fusion.get(FUSIONS[0], [])
        product = {(c.kind, c.scenario): c for c in self.claims.by_fusion.get(FUSIONS[1], [])}
        return Headline(
            scenarios=len(rows),
            rmse={k: mean(r.rmse[k] for r in rows) for k in TABLE2_METHODS},
            max_error={k: mean(r.max_error[k] for r in rows) for k in TABLE2_METHODS},
            claims=len(paper),
            holds={FUSIONS[0]: sum(c.holds for c in paper),
                   FUSIONS[1]: sum(q is not None and q.holds for q in (product.get((c.kind, c.scenario))
                                                                      for c in paper))})


def report_json(report: PaperReport, **extra: Any) -> str:
    """The text of a report file: the structure, its format and version, and ``extra`` keys."""
    return json.dumps({"format": FORMAT, "version": VERSION, **extra, "report": dataclasses.asdict(report)},
                      indent=1, ensure_ascii=False) + "\n"


def read_report(path: Path) -> tuple[PaperReport, dict[str, Any]]:
    """The structure of the report file ``path`` and its other keys; ResultsBlockError if it is
    not one this version writes (naming the field that is wrong)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ResultsBlockError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION:
        raise ResultsBlockError(f"{path}: not a report of `sbw-fusion paper` (allowed: format {FORMAT!r}, "
                                f"version {VERSION})")
    try:
        report = _typed(PaperReport, data.get("report"), "report")
    except _MismatchError as exc:
        raise ResultsBlockError(f"{path}: {exc}") from None
    return report, {k: v for k, v in data.items() if k not in ("format", "version", "report")}


class _MismatchError(Exception):
    """A value of a report file that is not of its field's type (the message names the field)."""


def _typed(tp: Any, value: Any, where: str) -> Any:
    """``value`` (read from JSON) as the type ``tp`` of a field of the structure, checked."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = (a for a in args if a is not type(None))
        return _typed(inner, value, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise _MismatchError(f"{where}: allowed an object, found {type(value).__name__}")
        hints = typing.get_type_hints(tp)
        names = [f.name for f in dataclasses.fields(tp)]
        if set(value) != set(names):
            raise _MismatchError(f"{where}: allowed the keys {', '.join(names)}, found {', '.join(value)}")
        return tp(**{n: _typed(hints[n], value[n], f"{where}.{n}") for n in names})
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise _MismatchError(f"{where}: allowed a list, found {type(value).__name__}")
        items = [_typed(args[0], v, f"{where}[{i}]") for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if origin is dict:
        if not isinstance(value, dict):
            raise _MismatchError(f"{where}: allowed an object, found {type(value).__name__}")
        return {k: _typed(args[1], v, f"{where}.{k}") for k, v in value.items()}
    allowed = {float: (int, float), int: (int,), bool: (bool,), str: (str,)}[tp]
    if isinstance(value, bool) is not (tp is bool) or not isinstance(value, allowed):
        raise _MismatchError(f"{where}: allowed {tp.__name__}, found {value!r}")
    return value
