"""pytest plugin (entry point ``pytest11``): scenario files with ``[acceptance]`` as test items.

``pytest scenarios/evaluation`` collects every ``*.toml`` scenario file that has an
``[acceptance]`` or ``[regression]`` table (others are left alone) as one item per criterion (and
one for the regression against the stored reference), judged as
``sbw-fusion check`` judges it (:mod:`sim_harness.studies.check`): the scenario runs once, in a
fresh worker process, into pytest's temporary folder, when its first item runs. Each item is
marked with the scenario's kind (``evaluation``, ``calibration``, ``example``), so
``-m evaluation`` selects by kind. A file that does not load fails at collection with the
loader's message.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from .cosim.errors import HarnessError
from .studies.scenario import KINDS, ScenarioError, load_scenario


def pytest_configure(config) -> None:
    for kind in KINDS:
        config.addinivalue_line("markers", f"{kind}: a scenario of kind '{kind}' (sbw-fusion's pytest plugin)")


def pytest_collect_file(file_path: Path, parent):
    if file_path.suffix != ".toml":
        return None
    try:
        raw = tomllib.loads(file_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # not a scenario file
    if not isinstance(raw, dict) or not ({"acceptance", "regression"} & set(raw)) or "system" not in raw:
        return None
    return ScenarioFile.from_parent(parent, path=file_path)


class ScenarioFile(pytest.File):
    """A scenario file: its criteria are the items; the run is shared by them."""

    def collect(self):
        try:
            scenario = load_scenario(self.path)
        except ScenarioError as exc:
            raise self.CollectError(str(exc)) from None
        self.scenario = scenario
        self._run = None
        for criterion in scenario.acceptance:
            item = CriterionItem.from_parent(self, name=criterion.text, criterion=criterion)
            item.add_marker(getattr(pytest.mark, scenario.kind))
            yield item
        if scenario.regression is not None:
            item = RegressionItem.from_parent(self, name="the run within its reference's tubes")
            item.add_marker(getattr(pytest.mark, scenario.kind))
            yield item

    def run(self, tmp_root: Path) -> dict:
        if self._run is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            from .studies.check import check_scenario

            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                self._run = pool.submit(check_scenario, str(self.path), str(tmp_root / self.scenario.name)).result()
        return self._run


class _ScenarioItem(pytest.Item):
    """An item judged on its file's run (shared by the file's items), its failure told in one line."""

    def scenario_run(self) -> dict:
        run = self.parent.run(self.config._tmp_path_factory.getbasetemp() / "sbw-check")
        if "error" in run:
            raise CriterionFailedError(f"the run failed: {run['error']}")
        return run

    def repr_failure(self, excinfo):
        if isinstance(excinfo.value, CriterionFailedError):
            return str(excinfo.value)
        return super().repr_failure(excinfo)


class CriterionItem(_ScenarioItem):
    def __init__(self, *, criterion, **kwargs) -> None:
        super().__init__(**kwargs)
        self.criterion = criterion

    def runtest(self) -> None:
        from .studies.acceptance import judge

        run = self.scenario_run()
        (verdict,) = judge([self.criterion], run["rows"], run["grip"])
        if not verdict.passed:
            raise CriterionFailedError(f"{self.parent.scenario.name}: {self.criterion.text}: "
                                       f"measured {verdict.measured}, bound {verdict.bound}")

    def reportinfo(self):
        return self.path, self.criterion.line - 1 if self.criterion.line else None, \
            f"{self.parent.scenario.name}: {self.criterion.text}"


class RegressionItem(_ScenarioItem):
    """Every signal of the scenario's [regression] inside its tube (sim_harness.studies.regression)."""

    def runtest(self) -> None:
        out = [r for r in self.scenario_run()["tubes"] if not r.passed]
        if out:
            raise CriterionFailedError("; ".join(
                f"{r.signal}: {r.missing}" if r.missing else
                f"{r.signal} first out of its tube at t = {r.first_time:.6g} s by {r.excess:.4g} (worst {r.worst:.4g})"
                for r in out))

    def reportinfo(self):
        return self.path, None, f"{self.parent.scenario.name}: {self.name}"


class CriterionFailedError(HarnessError):
    """A criterion that does not hold (reported without a traceback)."""
