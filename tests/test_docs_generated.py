"""README.md and docs/: the generated blocks are current, and the CLI commands they name exist.

The generated blocks and the commands that write them:

- docs/fmu-reference.md, the FMU variable tables: ``sbw-fusion fmu-tables --write docs/fmu-reference.md``;
- docs/results.md, the paper's reproduction, and docs/results.json, the structure it is rendered
  from: ``sbw-fusion paper-docs --readme docs/results.md results/paper``;
- README.md, its summary of that block: ``sbw-fusion paper-docs --summary README.md results/paper``;
- docs/performance.md, the ``make bench`` table: ``benchmarks/run_all.py`` (``--docs-only``: from
  ``benchmarks/results/latest.json``).

The links of README.md and docs/ and references outside the repository are checked by
``tests/test_docs.py``.
"""

from __future__ import annotations

import re
from pathlib import Path

from fmu_src.builder.document import BEGIN, END, variable_tables

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.glob("*.md"))]


def block(path: Path, start: str, end: str) -> str:
    text = path.read_text(encoding="utf-8")
    assert start in text and end in text, f"{path.name} has no {start} ... {end} block"
    return text.split(start, 1)[1].split(end, 1)[0]


def test_fmu_reference_lists_every_fmu_variable_with_its_unit(plant_fmus) -> None:
    tables = block(DOCS / "fmu-reference.md", BEGIN, END)
    fmu_dir = next(iter(plant_fmus.values())).parent
    assert tables.strip() == variable_tables(fmu_dir).strip(), (
        "stale: run sbw-fusion fmu-tables --write docs/fmu-reference.md"
    )


def test_results_page_shows_the_latest_paper_results() -> None:
    from sim_harness.studies.paper_report import README_END, README_START

    results = block(DOCS / "results.md", README_START, README_END)
    assert "| scenario | claim | paper | fusion_paper verdict |" in results and "| fusion verdict |" in results
    assert "Table 2 analogue" in results and "Table 1 analogue" in results and "| 36.58 |" in results
    assert "--readme docs/results.md" in results


def test_results_page_is_rendered_from_the_structure_beside_it() -> None:
    """docs/results.json is the paper run's report.json that docs/results.md's block was rendered
    from: the block is its rendering, byte for byte, and the hash it keeps is the block's."""
    import hashlib

    from sim_harness.studies.paper_report import README_END, README_START, read_report, render_block

    report, extra = read_report(DOCS / "results.json")
    results = block(DOCS / "results.md", README_START, README_END)
    assert results == "\n" + render_block(report, "docs/results.md"), (
        "stale: run sbw-fusion paper-docs --readme docs/results.md results/paper"
    )
    assert extra["block_sha256"] == hashlib.sha256(results.encode("utf-8")).hexdigest()


def test_readme_summary_is_rendered_from_the_results_page() -> None:
    from sim_harness.studies.paper_report import SUMMARY_END, SUMMARY_START, headline, read_report

    summary = block(README, SUMMARY_START, SUMMARY_END)
    expected = headline(read_report(DOCS / "results.json")[0])
    assert summary.strip() == expected.strip(), (
        "stale: run sbw-fusion paper-docs --summary README.md docs/results.md"
    )


def test_headline_reads_the_tables_of_the_structure() -> None:
    """Per method the mean of the Table 2 analogue's values as it prints them (three decimals;
    a method without values: -), the claims that hold on each fusion, the wall time."""
    from sim_harness.studies.paper_report import headline
    from sim_harness.studies.paper_report.model import Claim, Claims, PaperReport, RunSummary, Table2, Table2Row

    def row(name: str, rmse: list, peak: list) -> Table2Row:
        methods = ("dr", "do", "fusion_paper", "fusion", "oracle")
        return Table2Row(name, dict(zip(methods, rmse, strict=True)), dict(zip(methods, peak, strict=True)), ())

    claims = {"fusion_paper": [Claim("lowest_rmse", "a", True, ()), Claim("lowest_max", "a", False, ())],
              "fusion": [Claim("lowest_rmse", "a", True, ()), Claim("lowest_max", "a", True, ())]}
    report = PaperReport(RunSummary("x", 12.4), Claims(claims),
                         Table2([row("s1", [1.0, 2.0, 3.0, 4.0, None], [10.0, 20.0, 30.0, 40.0, None]),
                                 row("s2", [3.0, 4.0, 5.0, 6.0004, None], [30.0, 40.0, 50.0, 60.0, None])]))
    text = headline(report)
    assert "12 s wall time" in text and "paper's 2 scenarios" in text
    assert "| RMSE (N.m) | 2.000 | 3.000 | 4.000 | 5.000 | - |" in text
    assert "| maximum error (N.m) | 20.000 | 30.000 | 40.000 | 50.000 | - |" in text
    assert "hold for fusion_paper (the paper's filter) in 1, for fusion (the product's) in 2" in text


def test_summary_command_writes_the_readme_block(tmp_path) -> None:
    from sim_harness.cli import main
    from sim_harness.studies.paper_report import SUMMARY_END, SUMMARY_START, headline, read_report

    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{SUMMARY_START}\nold\n{SUMMARY_END}\n\nrest\n", encoding="utf-8")
    assert main(["paper-docs", "--summary", str(readme), str(DOCS / "results.md")]) == 0
    expected = headline(read_report(DOCS / "results.json")[0])
    assert block(readme, SUMMARY_START, SUMMARY_END).strip() == expected.strip()
    assert readme.read_text(encoding="utf-8").endswith("\n\nrest\n")


def test_performance_page_has_the_bench_table_with_its_machine_and_date() -> None:
    bench = block(DOCS / "performance.md", "<!-- bench:start -->", "<!-- bench:end -->")
    assert re.search(r"^\d{4}-\d\d-\d\d \d\d:\d\d UTC; .+, \d+ cores, .+, Python \d+\.\d+", bench, re.MULTILINE), (
        "the bench block has no date and machine line: run .venv/bin/python benchmarks/run_all.py --docs-only"
    )
    assert "Load averages" in bench and "| what | figure | goal |" in bench and "SbwTorqueEstimatorNative.fmu" in bench


def test_bench_block_is_what_run_all_writes(tmp_path) -> None:
    import json
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import run_all
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    results = {"machine": {"date": "2026-01-02 03:04 UTC", "cpu": "CPU", "cores": "2", "system": "Linux 6",
                           "python": "3.11.7", "load_at_start": "0.10, 0.20, 0.30"},
               "paper": {"wall_s": 12.5, "exit": 0, "recalibrated": False}}
    page = tmp_path / "performance.md"
    page.write_text(f"# P\n\n{run_all.DOCS_START}\nold\n{run_all.DOCS_END}\n\nafter\n", encoding="utf-8")
    run_all.write_docs(json.loads(json.dumps(results)), page)
    written = block(page, run_all.DOCS_START, run_all.DOCS_END)
    assert written.startswith("\n2026-01-02 03:04 UTC; CPU, 2 cores, Linux 6, Python 3.11.7.")
    assert "| paper reproduction (`sbw-fusion paper`) | 12.5 s | < 60 s |" in written
    assert "# Benchmarks" not in written and page.read_text(encoding="utf-8").endswith("\n\nafter\n")


def test_readme_names_the_two_commands() -> None:
    text = README.read_text(encoding="utf-8")
    assert "make demo" in text and "make test" in text


def test_readme_and_docs_name_only_real_cli_commands() -> None:
    from sim_harness.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for page in PAGES:
        used = set(re.findall(r"sbw-fusion ([a-z][a-z-]*)", page.read_text(encoding="utf-8")))
        assert used <= set(sub.choices), f"{page.name}: {sorted(used - set(sub.choices))}"
