"""The benchmarks' trivial FMU: a plain pythonfmu slave, one Real input, one Real output (y = u).

No project base class (not :class:`fmu_src.runtime.slave_base.SbwSlave`), nothing bundled, and built with
pythonfmu's own :class:`pythonfmu.FmuBuilder` (no project shim): its doStep is the floor of what a
pythonfmu FMU costs, pythonfmu's C++ wrapper calling one Python method. Built afresh by the
benchmarks (``bench_estimator_fmu.build_plain_fmu``) into a temporary folder; pythonfmu's stock
Linux binary runs in the host's Python, which in fmpy is the running interpreter.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class PlainPassThrough(Fmi2Slave):
    """y = u, every step."""

    description = "plain pythonfmu pass-through, one input, one output (benchmark baseline)"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time: float, step_size: float) -> bool:
        self.y = self.u
        return True
