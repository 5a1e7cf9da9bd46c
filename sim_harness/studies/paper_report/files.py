"""The files of the report: those of a paper run (``report.md``, ``summary.md``, ``report.json``)
and the generated blocks of the docs (``sbw-fusion paper-docs``).

- :func:`write_paper_report`: the run's ``report.md`` and figures, ``summary.md`` (the block
  docs/results.md gets) and ``report.json`` (:class:`.model.PaperReport`, what both are rendered
  from), written together.
- :func:`write_readme`: the paper-results block of docs/results.md, rendered from a run's
  ``report.json``, and that structure beside the page (``docs/results.json``, with a hash of the
  block it was rendered to), written together.
- :func:`write_summary`: the paper-summary block of the README, rendered from a run's
  ``report.json``, or from the structure beside a page with the paper-results block
  (docs/results.md), refused if that block is not the one the structure was rendered to.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from ...cosim.results import atomic_write, atomic_write_all
from .build import build_report
from .markdown import headline, render_block, render_report
from .model import PaperReport, ResultsBlockError, read_report, report_json
from .signals import Runs, draw_figures

README_START, README_END = "<!-- paper-results:start -->", "<!-- paper-results:end -->"
SUMMARY_START, SUMMARY_END = "<!-- paper-summary:start -->", "<!-- paper-summary:end -->"
#: the structure a paper run's report is rendered from, in its folder
REPORT_JSON = "report.json"


def write_paper_report(out: Path, scenarios, result) -> Path:
    """``out/report.md`` with the tables and figures of the paper's evaluation, and beside it
    ``summary.md`` and ``report.json``."""
    runs = Runs(out)
    report = build_report(scenarios, result, runs, draw_figures(runs, out))
    path = out / "report.md"
    atomic_write_all([(path, _text(render_report(report))), (out / "summary.md", _text(render_block(report))),
                      (out / REPORT_JSON, _text(report_json(report)))])
    return path


def _text(text: str):
    def write(tmp: Path) -> None:
        tmp.write_text(text, encoding="utf-8")

    return write


def _block(text: str, start: str, end: str, where: object) -> tuple[str, str, str]:
    if start not in text or end not in text:
        raise ResultsBlockError(f"{where}: no {start} ... {end} block")
    head, rest = text.split(start, 1)
    body, tail = rest.split(end, 1)
    return head, body, tail


def _beside(page: Path) -> Path:
    """Where the structure of a page's paper-results block goes: the page's name with ``.json``."""
    data = page.with_suffix(".json")
    if data == page:
        raise ResultsBlockError(f"{page}: allowed a page not named .json (the structure goes beside it, in a .json "
                                "of the same name)")
    return data


def _digest(block: str) -> str:
    return hashlib.sha256(block.encode("utf-8")).hexdigest()


def write_readme(readme: Path, run_dir: Path) -> None:
    """Replace the block between the paper-results markers of ``readme`` (docs/results.md) by
    the block of the paper run in ``run_dir``, naming ``readme`` in its command; the run's
    structure goes beside ``readme`` (:func:`_beside`), with the block's hash."""
    text = readme.read_text(encoding="utf-8")
    head, _, tail = _block(text, README_START, README_END, readme)
    report, _ = read_report(run_dir / REPORT_JSON)
    body = "\n" + render_block(report, readme.as_posix())
    new = f"{head}{README_START}{body}{README_END}{tail}"
    atomic_write_all([(_beside(readme), _text(report_json(report, block_sha256=_digest(body)))),
                      (readme, _text(new))])


def _report_of(source: Path) -> PaperReport:
    """The structure of ``source``: a paper run's folder, or a page with the paper-results block."""
    if source.is_dir():
        return read_report(source / REPORT_JSON)[0]
    body = _block(source.read_text(encoding="utf-8"), README_START, README_END, source)[1]
    data = _beside(source)
    if not data.is_file():
        raise ResultsBlockError(f"{source}: no {data.name} beside it (`sbw-fusion paper-docs --readme {source} "
                                "RUN_DIR` writes both)")
    report, extra = read_report(data)
    if extra.get("block_sha256") != _digest(body):
        raise ResultsBlockError(f"{source}: its paper-results block is not the one {data.name} was rendered to "
                                f"(write both again: `sbw-fusion paper-docs --readme {source} RUN_DIR`)")
    return report


def write_summary(readme: Path, source: Path) -> None:
    """Replace the block between the paper-summary markers of ``readme`` by :func:`.markdown.headline`
    of ``source`` (a run folder, or a file with the paper-results block: docs/results.md)."""
    text = readme.read_text(encoding="utf-8")
    head, _, tail = _block(text, SUMMARY_START, SUMMARY_END, readme)
    new = f"{head}{SUMMARY_START}\n{headline(_report_of(source))}{SUMMARY_END}{tail}"
    atomic_write(readme, _text(new))
