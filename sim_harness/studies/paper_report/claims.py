"""The paper's claims and the robustness ranking, judged on the metric rows of a paper run
(the rows of ``metrics.csv``: ``scenario``, ``method`` and the metrics of :mod:`..metrics`).

Each claim is judged on ``fusion_paper`` (the paper's Kalman filter: the reproduction) and on
``fusion`` (the product's default fusion) in turn; :func:`robustness_table` ranks DR, DO,
fusion_paper and fusion on every evaluation scenario (the paper's eight and the robustness block).
"""

from __future__ import annotations

from typing import Any

from ..paper import PAPER_SCENARIOS
from .model import Claim, RobustnessRow
from .notes import LOGIC, LOGIC_MIN_REDUCTION, LOW_MU, RANKED, SINES


def index(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    return {(r["scenario"], r["method"]): r for r in rows}


def reduction(other: float, fusion: float) -> float:
    """100 (e_other - e_fusion) / e_other, % (scenarios.md)."""
    return 100.0 * (other - fusion) / other


def paper_claims(rows: list[dict[str, Any]], fusion: str = "fusion") -> list[Claim]:
    """The paper's claims on these rows, judged on the method ``fusion`` (``fusion_paper`` or
    ``fusion``). The saturation-logic claims concern DR only (the same for either fusion). Only
    the paper's scenarios (:data:`PAPER_SCENARIOS`) carry its claims."""
    m = index(rows)
    scenarios = [s for s in dict.fromkeys(r["scenario"] for r in rows) if s in PAPER_SCENARIOS]
    claims = []
    for s in scenarios:
        if not all((s, k) in m for k in ("dr", "do", fusion)):
            continue
        e = (m[s, "dr"]["rmse"], m[s, "do"]["rmse"], m[s, fusion]["rmse"])
        claims.append(Claim("lowest_rmse", s, e[2] < min(e[:2]), e))
        if s.startswith("dlc"):
            x = (m[s, "dr"]["max_error"], m[s, "do"]["max_error"], m[s, fusion]["max_error"])
            claims.append(Claim("lowest_max", s, x[2] < min(x[:2]), x))
    sines = [s for s in SINES if (s, "do") in m]
    if len(sines) == len(SINES):
        lags = tuple(m[s, "do"]["lag_percent"] for s in sines)
        claims.append(Claim("do_lag_grows", ", ".join(sines),
                            all(b > a for a, b in zip(lags, lags[1:], strict=False)), lags))
    for s in (LOGIC, LOW_MU):
        if (s, "dr") in m and (s, "dr_nologic") in m:
            on, off = m[s, "dr"]["max_error"], m[s, "dr_nologic"]["max_error"]
            claims.append(Claim("logic_lowers_max", s, reduction(off, on) >= LOGIC_MIN_REDUCTION,
                                (off, on, reduction(off, on))))
    return claims


def robustness_table(rows: list[dict[str, Any]]) -> list[RobustnessRow]:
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
        out.append(RobustnessRow(s, "paper" if s in PAPER_SCENARIOS else "robustness", e, x,
                                 min(RANKED, key=e.__getitem__), min(RANKED, key=x.__getitem__),
                                 e["fusion"] < min(e["dr"], e["do"]), x["fusion"] < min(x["dr"], x["do"])))
    return out
