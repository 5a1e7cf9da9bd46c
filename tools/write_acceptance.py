"""Write the ``[acceptance]`` table of every evaluation scenario from a paper run.

    .venv/bin/python tools/write_acceptance.py results/paper

Each scenario gets the claims the product makes on it: ``fusion`` lowest of ``dr``, ``do`` and
``fusion`` in RMSE and maximum error (where the run shows it; tests/studies/test_paper.py keeps
the list of exceptions), and bounds on the fusion's RMSE and maximum error at the run's values
times :data:`MARGIN`. The margins are the spread of the fusion's errors in the robustness sweep
(``make sweeps``): over the 8 draws of plant mismatch and noise at each of its 27 operating
points, the 95th percentile of a run's error above the operating point's median was +19.5 % in
RMSE and +25.4 % in maximum error. A change to the estimator that moves a scenario by more than
another car of the same data sheet would is a regression; a bound is rounded up to 3 significant
digits. Rerun this after a change that is meant to change results (and say so in the commit).
"""

from __future__ import annotations

import csv
import math
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EVALUATION = REPO / "scenarios" / "evaluation"
#: bound = measured x margin (see the module docstring)
MARGIN = {"rmse": 1.2, "max_error": 1.25}
HEADER = ("# What `sbw-fusion check` holds this scenario to (tools/write_acceptance.py, from a paper run: bounds\n"
          "# at the run's errors x 1.2 (RMSE) and x 1.25 (maximum error), the spread of the robustness sweep).\n")


def round_up(value: float, digits: int = 3) -> float:
    exponent = math.floor(math.log10(abs(value))) - digits + 1
    return math.ceil(value / 10.0 ** exponent) * 10.0 ** exponent


def block(metrics: dict[tuple[str, str], dict[str, float]], scenario: str) -> str:
    fusion = metrics[scenario, "fusion"]
    lines = [HEADER + "[acceptance]"]
    for metric, margin in MARGIN.items():
        lines.append(f'"fusion.{metric}" = {round_up(fusion[metric] * margin):.4g}   # N.m')
    lowest = [m for m in MARGIN if fusion[m] < min(metrics[scenario, "dr"][m], metrics[scenario, "do"][m])]
    if lowest:
        names = ", ".join(f'"{m}"' for m in lowest)
        lines.append(f'lowest = {{ estimate = "fusion", among = ["dr", "do"], metrics = [{names}] }}')
    return "\n".join(lines) + "\n"


def main(run_dir: str) -> None:
    with open(Path(run_dir) / "metrics.csv", newline="", encoding="utf-8") as fh:
        metrics = {(r["scenario"], r["method"]): {k: float(r[k]) for k in MARGIN} for r in csv.DictReader(fh)}
    for path in sorted(EVALUATION.glob("*.toml")):
        text = path.read_text(encoding="utf-8")
        text = re.sub(r"\n*" + re.escape(HEADER) + r"\[acceptance\]\n(?:[^\[].*\n?)*", "\n", text).rstrip("\n")
        path.write_text(text + "\n\n" + block(metrics, path.stem), encoding="utf-8")
        print(f"wrote the [acceptance] of {path.relative_to(REPO)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(REPO / "results" / "paper"))
