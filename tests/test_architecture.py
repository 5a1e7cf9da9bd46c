"""docs/architecture.md lists the imports between the project's packages as the code has them."""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_src", "sbw_common", "sbw_estimator", "sim_harness", "vehicle_models")
SUBPACKAGES = ("cosim", "studies")


def _unit(dotted: str) -> str | None:
    """The architecture's unit of a module: a top-level package, or sim_harness's cosim, studies or cli."""
    parts = dotted.split(".")
    if parts[0] not in PACKAGES:
        return None
    if parts[0] == "sim_harness":
        return f"sim_harness.{parts[1]}" if len(parts) > 1 and parts[1] in SUBPACKAGES else "sim_harness.cli"
    return parts[0]


def import_graph(unit=_unit, packages=PACKAGES) -> dict[str, set[str]]:
    """Unit -> the units it imports, for every module of ``packages`` (``unit``: a module's unit)."""
    edges: dict[str, set[str]] = defaultdict(set)
    for package in packages:
        for path in (REPO / package).rglob("*.py"):
            module = ".".join(path.relative_to(REPO).with_suffix("").parts)
            source = unit(module)
            edges[source]  # every unit is listed, with or without imports
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    base = module.split(".")[:-node.level] if node.level else []
                    names = [".".join(base + ([node.module] if node.module else []))]
                else:
                    continue
                for name in names:
                    target = unit(name)
                    if target is not None and target != source:
                        edges[source].add(target)
    return edges


def listed_arrows(name: str) -> dict[str, set[str]]:
    """The arrows docs/architecture.md lists between ``<!-- name:start -->`` and its end."""
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = text.split(f"<!-- {name}:start -->", 1)[1].split(f"<!-- {name}:end -->", 1)[0]
    listed = {}
    for source, targets in re.findall(r"^- (\S+) -> (.+)$", block, re.M):
        listed[source] = set() if targets.strip() == "(none)" else {t.strip() for t in targets.split(",")}
    return listed


def test_the_architecture_page_lists_the_imports_the_code_has() -> None:
    assert listed_arrows("arrows") == dict(import_graph())


def test_the_engine_imports_nothing_of_the_project() -> None:
    assert import_graph()["sim_harness.cosim"] == set()


FMU_SRC_FOLDERS = ("runtime", "models", "native", "builder")


def _fmu_src_unit(dotted: str) -> str | None:
    """A module's unit inside fmu_src (a folder of fmu_src, or ``fmu_src`` for its __init__), or
    the project's package it is in, for a module outside fmu_src."""
    parts = dotted.split(".")
    if parts[0] != "fmu_src":
        return _unit(dotted)
    return f"fmu_src.{parts[1]}" if len(parts) > 1 and parts[1] in FMU_SRC_FOLDERS else "fmu_src"


def fmu_src_graph() -> dict[str, set[str]]:
    """The imports of fmu_src's folders: unit -> the units (of fmu_src, or the project's
    packages) it imports."""
    return import_graph(_fmu_src_unit, ("fmu_src",))


def test_fmu_src_imports_absolutely() -> None:
    """The build bundles what a model imports by reading its absolute imports."""
    for path in (REPO / "fmu_src").rglob("*.py"):
        relative = [node.lineno for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                    if isinstance(node, ast.ImportFrom) and node.level]
        assert not relative, f"{path.relative_to(REPO)}: relative imports at lines {relative}"


def test_the_architecture_page_lists_the_imports_of_fmu_srcs_folders() -> None:
    assert listed_arrows("fmu-src") == dict(fmu_src_graph())


def test_fmu_srcs_folders_import_only_downwards() -> None:
    """The runtime knows no model and no physics (its parameter ranges come from sbw_common);
    the FMU classes and the native FMUs build on the runtime only; the builder may use them all."""
    graph = fmu_src_graph()
    inside = {unit for unit in graph if unit.startswith("fmu_src")}
    allowed = {
        "fmu_src": set(),
        "fmu_src.runtime": {"sbw_common"},
        "fmu_src.models": {"fmu_src.runtime", "sbw_common", "sbw_estimator", "vehicle_models"},
        "fmu_src.native": {"fmu_src.runtime", "sbw_common", "sbw_estimator", "vehicle_models"},
        "fmu_src.builder": inside | {"sbw_common", "sbw_estimator", "vehicle_models"},
    }
    assert set(graph) == set(allowed)
    for unit, targets in graph.items():
        assert targets <= allowed[unit] - {unit}, f"{unit} imports {sorted(targets - allowed[unit])}"


SWEEP = REPO / "sim_harness" / "studies" / "sweep"


def _listed_in_order(marker: str, package: Path, max_lines: int) -> None:
    """The modules of ``package`` are those docs/architecture.md lists between its ``marker``
    comments; each imports only the modules listed before it (imports under ``if TYPE_CHECKING:``,
    for annotations, aside) and stays under ``max_lines`` lines."""
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = text.split(f"<!-- {marker}:start -->", 1)[1].split(f"<!-- {marker}:end -->", 1)[0]
    listed = [name.removesuffix(".py") for name in re.findall(r"^- `(\w+\.py)`", block, re.M)]
    assert sorted(listed) == sorted(p.stem for p in package.glob("*.py") if p.stem != "__init__")
    for i, name in enumerate(listed):
        path = package / f"{name}.py"
        tree = ast.parse(path.read_text(encoding="utf-8"))
        typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                       and ast.unparse(node.test) == "TYPE_CHECKING" for n in ast.walk(node)}
        siblings = {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                    and node.level == 1 and node.module and id(node) not in typing_only}
        assert siblings <= set(listed[:i]), f"{name}.py imports {sorted(siblings - set(listed[:i]))}, listed after it"
        assert len(path.read_text(encoding="utf-8").splitlines()) < max_lines, f"{name}.py is over {max_lines} lines"


def test_the_sweep_packages_modules_are_the_architecture_pages_list_in_order() -> None:
    """docs/architecture.md lists the sweep package's modules, a job each; each imports only the
    modules listed before it and stays under 300 lines."""
    _listed_in_order("sweep", SWEEP, 300)


PAPER_REPORT = REPO / "sim_harness" / "studies" / "paper_report"


def test_the_paper_reports_modules_are_the_architecture_pages_list_in_order() -> None:
    """The paper's report: the structure, its parts and renderers, a module each (listed in
    docs/architecture.md, each importing only those before it, under 400 lines), no function over
    80 lines, and none imports ``re`` (nothing is read back out of the Markdown; the docs' markers
    are found with ``str.split``)."""
    _listed_in_order("paper-report", PAPER_REPORT, 400)
    for path in PAPER_REPORT.glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                assert node.end_lineno - node.lineno < 80, f"{path.name}: {node.name} is over 80 lines"
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) else [])
                assert "re" not in names, f"{path.name} imports re"


ORACLE = REPO / "sim_harness" / "studies" / "oracle"


def test_the_oracles_modules_are_the_architecture_pages_list_in_order() -> None:
    """The oracle: its settings, process model, filter, compiled twin and runner, a module each
    (listed in docs/architecture.md, each importing only those before it, under 300 lines), and
    no function over 80 lines."""
    _listed_in_order("oracle", ORACLE, 300)
    for path in ORACLE.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                assert node.end_lineno - node.lineno < 80, f"{path.name}: {node.name} is over 80 lines"


def test_the_run_loop_modules_import_only_those_listed_before_them() -> None:
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    block = text.split("<!-- run-loop:start -->", 1)[1].split("<!-- run-loop:end -->", 1)[0]
    listed = [name.removesuffix(".py") for name in re.findall(r"^- `(\w+)\.py`", block, re.M)]
    assert listed == ["plan", "recorder", "stepping", "algorithms", "execution"]
    for i, name in enumerate(listed):
        path = REPO / "sim_harness" / "cosim" / f"{name}.py"
        imported = {node.module for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                    if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module}
        assert imported & set(listed) <= set(listed[:i]), (name, sorted(imported & set(listed[i:])))
