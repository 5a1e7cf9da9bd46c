"""The engine stands alone: sim_harness/cosim imports nothing from the studies or the models."""

from __future__ import annotations

import ast
from pathlib import Path

COSIM = Path(__file__).resolve().parents[2] / "sim_harness" / "cosim"
FORBIDDEN = ("sim_harness.studies", "sim_harness.cli", "vehicle_models", "sbw_estimator", "fmu_src")


def imported_modules(path: Path) -> set[str]:
    """Absolute names of every module a file imports (relative imports resolved, lazy ones too)."""
    package = "sim_harness.cosim"
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


def test_the_engine_imports_no_study_and_no_model() -> None:
    offenders = {
        path.name: sorted(n for n in imported_modules(path) if n.startswith(FORBIDDEN))
        for path in sorted(COSIM.glob("*.py"))
    }
    assert not {k: v for k, v in offenders.items() if v}, offenders


def test_the_resolver_sees_relative_imports(tmp_path) -> None:
    """The check itself: a relative import of the studies is caught."""
    probe = tmp_path / "probe.py"
    probe.write_text("from ..studies.paper import x\nfrom .master import y\n", encoding="utf-8")
    names = imported_modules(probe)
    assert "sim_harness.studies.paper" in names and "sim_harness.cosim.master" in names
