"""The recorder: the observer of a run's samples (libcosim's time-series observer), and the
record it keeps.

It is told of two events: the end of the initialisation (:meth:`Recorder.simulation_initialized`:
the first sample, at the start time, whose values it gets itself) and a complete communication
step that ends with a sample (:meth:`Recorder.step_complete`: every recorded batch copied whole
into its row of a history array, the batches having been got by the step's calls). The compiled
stepper writes the same rows itself, from the same arrays (:meth:`Recorder.histories`), so both
steppers record the same bytes. At the end (:meth:`Recorder.result`) the recorded columns are
picked out of the histories; a run that stopped early keeps the rows it recorded.

The rows are counted from the grid before the run (``limits.check_run`` has bounded their size);
a sample that finds none left is a bug in that count.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .plan import ExecutionPlan
from .results import RunResult


class Recorder:
    """The record of a run on ``plan``: one time and one value per column per sample."""

    def __init__(self, plan: ExecutionPlan) -> None:
        rows = plan.grid.rows
        self.columns = plan.columns
        self.times = np.full(rows, np.nan)
        self.data = np.full((len(plan.columns), rows), np.nan)
        self.row = 0  # rows recorded
        self._first_gets = [b for unit in plan.units for b in unit.records]
        self._first_takes = plan.first_takes
        # every sample after the first copies each recorded batch whole into its history (one row
        # per sample); the recorded columns are picked out at the end
        self._histories = [(np.empty((rows, take.batch.array.size), take.batch.array.dtype), take)
                           for take in plan.sample_takes]
        self._batches = [(history, take.batch.array) for history, take in self._histories]

    def simulation_initialized(self, t0: float) -> None:
        """The first sample, at ``t0``, after the initialisation's transfers (which change
        recorded inputs): the recorder gets the recorded values itself and picks them out."""
        for b in self._first_gets:
            b.get()
        for take in self._first_takes:
            self.data[take.rows, self.row] = take.batch.array[take.index]
        self.times[self.row] = t0
        self.row += 1

    def step_complete(self, t: float) -> bool:
        """A sample at ``t``: each recorded batch (got by the step's calls) into its row. False,
        and nothing recorded, if the rows are full."""
        row = self.row
        if row >= len(self.times):
            return False
        for history, values in self._batches:
            history[row] = values
        self.times[row] = t
        self.row = row + 1
        return True

    def histories(self) -> list[tuple[np.ndarray, Any]]:
        """``(history, batch values)`` of every recorded batch, for the compiled stepper, which
        copies the values into the history's row at each sample as :meth:`step_complete` does."""
        return [(history, take.batch.values) for history, take in self._histories]

    def result(self, log: list[str], error: str | None, stopped: dict | None) -> RunResult:
        """The recorded rows as columns (``time`` first), complete if there is no ``error``."""
        row = self.row
        for history, take in self._histories:
            if row > 1:
                self.data[take.rows, 1:row] = history[1:row, take.index].T
        columns = {"time": self.times[:row].copy()}
        for j, column in enumerate(self.columns):
            columns[column] = self.data[j, :row].copy()
        return RunResult(columns=columns, complete=error is None, log=log, error=error,
                         metadata={"stopped": stopped})
