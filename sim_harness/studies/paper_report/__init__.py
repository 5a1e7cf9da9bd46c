"""The report of ``sbw-fusion paper``: the paper's claims, its Tables 1 and 2 and Figs. 5, 12-14.

The paper's results are data: :func:`build_report` computes a :class:`PaperReport` once from a
paper run (its metric rows, grip errors, runs' checks and recorded signals), and renderers turn
that structure into Markdown: ``report.md`` (:func:`render_report`), the block of
docs/results.md (:func:`render_block`) and the README's summary (:func:`headline`). Nothing is
read back out of the Markdown: ``report.json`` of the run holds the structure, and
``sbw-fusion paper-docs`` renders the docs' blocks from it (:func:`write_readme`,
:func:`write_summary`).

Each claim is judged on ``fusion_paper`` (the paper's Kalman filter: the reproduction) and on
``fusion`` (the product's default fusion) side by side; nothing of the report is typed in by hand
but the paper's own figures, :data:`PAPER`, and the physics notes, :data:`WHY`, shown beside a
claim of the paper's filter that fails. The modules, each importing only those before it:

- :mod:`.notes`: the paper's figures, the names, the notes;
- :mod:`.model`: the structure and its JSON file;
- :mod:`.claims`: the claims and the robustness ranking, from the metric rows;
- :mod:`.signals`: the evidence, the sensitivity to R and the figures, from the recorded signals;
- :mod:`.build`: the structure of a run;
- :mod:`.markdown`: the renderers;
- :mod:`.files`: the run's report files and the docs' blocks.
"""

from __future__ import annotations

from .build import build_report
from .claims import index, paper_claims, reduction, robustness_table
from .files import (
    README_END,
    README_START,
    REPORT_JSON,
    SUMMARY_END,
    SUMMARY_START,
    write_paper_report,
    write_readme,
    write_summary,
)
from .markdown import README_COMMAND, RESULTS_DOC, evidence_line, headline, measured, render_block, render_report
from .model import Headline, PaperReport, ResultsBlockError, read_report, report_json
from .notes import FUSIONS, LABELS, PAPER, RANKED, SIGNALS, WHY, paper_figure
from .signals import evidence

__all__ = ["FUSIONS", "LABELS", "PAPER", "RANKED", "README_COMMAND", "README_END", "README_START", "REPORT_JSON",
           "RESULTS_DOC", "SIGNALS", "SUMMARY_END", "SUMMARY_START", "WHY", "Headline", "PaperReport",
           "ResultsBlockError", "build_report", "evidence", "evidence_line", "headline", "index", "measured",
           "paper_claims", "paper_figure", "read_report", "reduction", "render_block", "render_report",
           "report_json", "robustness_table", "write_paper_report", "write_readme", "write_summary"]
