"""The co-simulation algorithms: what one communication step does, and in which order (libcosim
calls this the algorithm: it transfers the connected values and steps the FMUs).

An algorithm orders the calls of one step as a step program (:class:`.stepping.StepProgram`),
from four verbs on an FMU ``j`` of the plan: ``take_inputs(j)`` (its connections' copies, then one
fmi2Set* per type), ``step(j)`` (fmi2DoStep), ``give_outputs(j)`` (one fmi2Get* per type), and
``sample()`` (the recording). Both steppers execute that program, so the order is decided here
only. A new algorithm is a subclass with its :meth:`Algorithm.schedule`, listed in
:data:`BY_NAME`, and its name in ``system.ALGORITHMS`` (what the inputs are checked against, before
any FMU is loaded; tests/cosim/test_steppers.py checks that the two agree).
"""

from __future__ import annotations

from typing import ClassVar

from .plan import ExecutionPlan, Grid
from .recorder import Recorder
from .stepping import StepProgram


class Algorithm:
    """A fixed-step co-simulation algorithm."""

    name: ClassVar[str]

    def records_with_outputs(self, grid: Grid) -> bool:
        """Whether the recorded variables are got with the outputs after each FMU's step (see
        :class:`.plan.ExecutionPlan`) rather than by the sample itself."""
        return False

    def schedule(self, program: StepProgram, units: range) -> None:
        """Append one communication step's operations on ``units`` to ``program``, in order."""
        raise NotImplementedError

    def program(self, plan: ExecutionPlan, recorder: Recorder) -> StepProgram:
        """The step program of ``plan``, recording into ``recorder``."""
        program = StepProgram(plan, recorder)
        self.schedule(program, range(len(plan.units)))
        return program.seal()


class GaussSeidel(Algorithm):
    """Each FMU in the stepping order takes its inputs (from what its sources have at that
    moment: a source listed earlier has stepped already), steps and gives its outputs; then the
    sample. With every step sampled, the recorded values come with the outputs' gets."""

    name = "gauss-seidel"

    def records_with_outputs(self, grid: Grid) -> bool:
        return grid.every == 1

    def schedule(self, program: StepProgram, units: range) -> None:
        for j in units:
            program.take_inputs(j)
            program.step(j)
            program.give_outputs(j)
        program.sample()


class Jacobi(Algorithm):
    """Every FMU steps on the last step's inputs, all give their outputs, the sample (the values
    the connections carry), then every FMU takes its inputs: one step of delay per connection."""

    name = "jacobi"

    def schedule(self, program: StepProgram, units: range) -> None:
        for j in units:
            program.step(j)
        for j in units:
            program.give_outputs(j)
        program.sample()
        for j in units:
            program.take_inputs(j)


#: the algorithms by their names (``simulate(algorithm=...)``, ``--algorithm``)
BY_NAME: dict[str, type[Algorithm]] = {cls.name: cls for cls in (GaussSeidel, Jacobi)}
