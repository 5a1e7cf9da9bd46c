"""The maintenance commands of ``sbw-fusion`` that were ``python -m`` entry points of their modules:
``fmu-tables``, ``paper-docs``, ``plant-constants``, ``drivability`` and ``build --native``.

Every command line lives in ``sim_harness/cli.py``; no module of the packages has one of its own.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from fmu_src.builder.document import BEGIN, END, variable_tables
from sim_harness import cli
from sim_harness.studies.paper_report import README_END, README_START, SUMMARY_END, SUMMARY_START

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_src", "sbw_common", "sbw_estimator", "sim_harness", "vehicle_models")


def test_no_module_but_the_cli_has_a_command_line() -> None:
    found = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            if path == REPO / "sim_harness" / "cli.py":
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.Compare) and isinstance(node.left, ast.Name) and node.left.id == "__name__":
                    found.append(f"{path.relative_to(REPO)}: if __name__ == ...")
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]
                    if "argparse" in names:
                        found.append(f"{path.relative_to(REPO)}: imports argparse")
    assert found == []


def test_fmu_tables_checks_and_rewrites_the_block(plant_fmus, tmp_path, capsys) -> None:
    fmus = str(next(iter(plant_fmus.values())).parent)
    tables = variable_tables(fmus)
    page = tmp_path / "page.md"
    page.write_text(f"# P\n\n{BEGIN}\nold\n{END}\n\nafter\n", encoding="utf-8")
    assert cli.main(["fmu-tables", "--fmus", fmus, "--check", str(page)]) == 1
    stale = f"{page}: FMU variable tables are stale; run sbw-fusion fmu-tables --write {page}\n"
    assert capsys.readouterr().out == stale
    assert cli.main(["fmu-tables", "--fmus", fmus, "--write", str(page)]) == 0
    assert page.read_text(encoding="utf-8") == f"# P\n\n{BEGIN}\n{tables}{END}\n\nafter\n"
    assert cli.main(["fmu-tables", "--fmus", fmus, "--check", str(page)]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["page.md"]  # no temporary file left
    capsys.readouterr()
    assert cli.main(["fmu-tables", "--fmus", fmus]) == 0
    assert capsys.readouterr().out == tables
    page.write_text("no block\n", encoding="utf-8")
    assert cli.main(["fmu-tables", "--fmus", fmus, "--check", str(page)]) == 2
    assert f"sbw-fusion fmu-tables: error: no {BEGIN} ... {END} block" in capsys.readouterr().err


def test_paper_docs_copies_a_run_into_the_results_page_and_the_readme(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    run.mkdir()
    block = (REPO / "docs" / "results.md").read_text(encoding="utf-8").split(README_START, 1)[1].split(README_END)[0]
    # a paper run's report.json: the structure docs/results.md's block was rendered from
    (run / "report.json").write_bytes((REPO / "docs" / "results.json").read_bytes())
    results = tmp_path / "results.md"
    results.write_text(f"# R\n\n{README_START}\nold\n{README_END}\nafter\n", encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{SUMMARY_START}\nold\n{SUMMARY_END}\n", encoding="utf-8")
    assert cli.main(["paper-docs", "--readme", str(results), "--summary", str(readme), str(run)]) == 0
    assert capsys.readouterr().out == f"wrote {results}\nwrote {readme}\n"
    written = results.read_text(encoding="utf-8")
    assert f"copied here by `sbw-fusion paper-docs --readme {results.as_posix()} results/paper`." in written
    assert written.replace(results.as_posix(), "docs/results.md", 1) == f"# R\n\n{README_START}\n" \
        f"{block.lstrip(chr(10))}{README_END}\nafter\n"
    assert "| RMSE (N.m) |" in readme.read_text(encoding="utf-8")
    # the structure went beside the page; the README's summary of the page is that of the run
    assert json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))["report"] == \
        json.loads((run / "report.json").read_text(encoding="utf-8"))["report"]
    summary = readme.read_text(encoding="utf-8")
    assert cli.main(["paper-docs", "--summary", str(readme), str(results)]) == 0
    assert readme.read_text(encoding="utf-8") == summary

    assert cli.main(["paper-docs", str(run)]) == 2
    assert "sbw-fusion paper-docs: error: give --readme FILE, --summary FILE or both" in capsys.readouterr().err
    assert cli.main(["paper-docs", "--readme", str(results), str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "No such file or directory" in err and f"(run `sbw-fusion paper --out {tmp_path / 'none'}` first)" in err
    assert cli.main(["paper-docs", "--summary", str(readme), str(REPO / "pyproject.toml")]) == 2
    assert f"pyproject.toml: no {README_START} ... {README_END} block (run " in capsys.readouterr().err


def test_paper_docs_refuses_a_report_it_cannot_read_and_a_page_its_structure_does_not_match(tmp_path, capsys) -> None:
    """A report.json that is not JSON, not a paper report or of another shape is refused with what is
    wrong (the field and what is allowed); so is a page whose block is not the one the structure beside
    it was rendered to, a page with none beside it, and a --readme page named .json; nothing is written."""
    run = tmp_path / "run"
    run.mkdir()
    results = tmp_path / "results.md"
    results.write_text(f"# R\n\n{README_START}\nold\n{README_END}\n", encoding="utf-8")
    good = json.loads((REPO / "docs" / "results.json").read_text(encoding="utf-8"))
    bad_field = json.loads(json.dumps(good))
    bad_field["report"]["claims"]["by_fusion"]["fusion"][0]["holds"] = "yes"
    missing_key = json.loads(json.dumps(good))
    del missing_key["report"]["grip"]["missing"]
    cases = [("{not json", "report.json: not JSON ("),
             (json.dumps({"format": "x"}), "report.json: not a report of `sbw-fusion paper` (allowed: format "
                                           "'sbw-fusion paper report', version 1)"),
             (json.dumps(bad_field), "report.json: report.claims.by_fusion.fusion[0].holds: allowed bool, found 'yes'"),
             (json.dumps(missing_key), "report.json: report.grip: allowed the keys rows, missing, found rows")]
    for text, message in cases:
        (run / "report.json").write_text(text, encoding="utf-8")
        assert cli.main(["paper-docs", "--readme", str(results), str(run)]) == 2
        assert message in capsys.readouterr().err
    assert results.read_text(encoding="utf-8").endswith("\nold\n" + README_END + "\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.md", "run"]

    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{SUMMARY_START}\nold\n{SUMMARY_END}\n", encoding="utf-8")
    assert cli.main(["paper-docs", "--summary", str(readme), str(results)]) == 2
    assert f"results.md: no results.json beside it (`sbw-fusion paper-docs --readme {results} RUN_DIR` writes " \
           "both)" in capsys.readouterr().err
    (run / "report.json").write_text(json.dumps(good), encoding="utf-8")
    assert cli.main(["paper-docs", "--readme", str(results), str(run)]) == 0
    results.write_text(results.read_text(encoding="utf-8").replace("| holds |", "| **fails** |", 1), encoding="utf-8")
    assert cli.main(["paper-docs", "--summary", str(readme), str(results)]) == 2
    assert "results.md: its paper-results block is not the one results.json was rendered to (write both again: " \
           f"`sbw-fusion paper-docs --readme {results} RUN_DIR`)" in capsys.readouterr().err
    assert readme.read_text(encoding="utf-8") == f"# x\n\n{SUMMARY_START}\nold\n{SUMMARY_END}\n"

    page = tmp_path / "page.json"
    page.write_text(f"{README_START}\n{README_END}\n", encoding="utf-8")
    assert cli.main(["paper-docs", "--readme", str(page), str(run)]) == 2
    assert "page.json: allowed a page not named .json (the structure goes beside it, in a .json of the same " \
           "name)" in capsys.readouterr().err
    assert page.read_text(encoding="utf-8") == f"{README_START}\n{README_END}\n"


def test_plant_constants_header_is_current() -> None:
    assert cli.main(["plant-constants", "--check"]) == 0


def test_drivability_prints_the_plants_figures_as_json(capsys) -> None:
    scenario = "scenarios/evaluation/sine_40kmh.toml"
    assert cli.main(["drivability", str(REPO / scenario), "vehicle.mu=0.8"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["set"] == {"vehicle.mu": 0.8}
    assert set(figures) == {"scenario", "set", "max_yaw_rad", "max_rear_slip_rad", "peak_ay_of_mu_g", "peak_truth_nm",
                            "min_speed_of_target"}
    assert 0.9 < figures["min_speed_of_target"] <= 1.0 and figures["max_yaw_rad"] > 0.0


@pytest.mark.parametrize("item", ["vehicle.mu", "0.8"])
def test_drivability_refuses_a_setting_without_a_value(item, capsys) -> None:
    assert cli.main(["drivability", "scenarios/evaluation/sine_40kmh.toml", item]) == 2
    assert f"sbw-fusion drivability: error: {item!r}: write component.variable=VALUE" in capsys.readouterr().err
