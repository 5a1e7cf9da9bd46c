"""Build of the compiled parts (vehicle_models' kernels, the master's stepping loop); everything
else is in pyproject.toml.

``vehicle_models/_kernels.c`` must give the same bits as the Python equations
(``vehicle_models.vehicle``, ``vehicle_models.rack``): no fused multiply-add contraction, no
fast-math, and no pow(x, 2) rewritten as x * x (glibc's pow, which Python calls, may differ).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "vehicle_models._kernels",
            sources=["vehicle_models/_kernels.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-std=c11"],
            libraries=["m"],
        ),
        # the co-simulation master's stepping loop (sim_harness/cosim/master.py runs it when built);
        # its times t0 + k h must be the Python's: no contraction into a fused multiply-add
        Extension("sim_harness.cosim._stepper", sources=["sim_harness/cosim/_stepper.c"],
                  extra_compile_args=["-O2", "-std=c99", "-ffp-contract=off", "-fno-fast-math"]),
    ]
)
