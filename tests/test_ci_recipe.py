"""The CI recipes of docs/ci.md: read from the page, their commands checked against the Makefile
(`make -n`) and the command line's own parser, their artifacts against what the command writes."""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def _recipes() -> list[dict]:
    text = (REPO / "docs" / "ci.md").read_text(encoding="utf-8")
    return [yaml.safe_load(block) for block in re.findall(r"```yaml\n(.*?)```", text, re.S)]


def _check_command() -> list[str]:
    """The sbw-fusion command `make check` runs (make -n: printed, not run)."""
    done = subprocess.run(["make", "-n", "check"], cwd=REPO, capture_output=True,
                          text=True, check=True)
    lines = [shlex.split(x) for x in done.stdout.splitlines() if "sbw-fusion check" in x]
    assert len(lines) == 1, done.stdout
    return lines[0]


def test_the_recipes_run_make_check_and_keep_what_it_writes() -> None:
    github, gitlab = _recipes()
    steps = github["jobs"]["check"]["steps"]
    assert [s["run"] for s in steps if "run" in s] == ["make check"]
    assert gitlab["sbw-fusion-check"]["script"] == ["make check"]
    argv = _check_command()
    out, junit = argv[argv.index("--out") + 1], argv[argv.index("--junit") + 1]
    upload = next(s for s in steps if s.get("uses", "").startswith("actions/upload-artifact"))
    kept = upload["with"]["path"].split()
    assert kept == gitlab["sbw-fusion-check"]["artifacts"]["paths"]
    assert set(kept) == {f"{out}/check.md", f"{out}/runs/", junit}
    assert gitlab["sbw-fusion-check"]["artifacts"]["reports"]["junit"] == junit
    assert next(s for s in steps if "junit-report" in s.get("uses", ""))["with"]["report_paths"] == junit
    assert all(s.get("if") == "always()" for s in steps if "upload-artifact" in s.get("uses", "")
               or "junit-report" in s.get("uses", ""))  # a failing check keeps its reports


def test_make_check_runs_a_command_the_cli_accepts_on_the_shipped_scenarios() -> None:
    from sim_harness.cli import build_parser

    argv = _check_command()
    assert Path(argv[0]).name == "sbw-fusion" and argv[1] == "check"
    args = build_parser().parse_args(argv[1:])
    assert args.targets == ["scenarios/evaluation"] and (REPO / args.targets[0]).is_dir()
    assert args.junit.endswith(".xml")
