"""Build of the compiled parts (vehicle_models' kernels, the oracle's filter step, the master's
stepping loop); everything else is in pyproject.toml.

``vehicle_models/_kernels.c`` must give the same bits as the Python equations
(``vehicle_models.vehicle``, ``vehicle_models.rack``), and the oracle's model code
(``sim_harness/studies/csrc/sbw_oracle.c``) those of ``sim_harness.studies.oracle``: no fused
multiply-add contraction, no fast-math, and no pow(x, 2) rewritten as x * x (glibc's pow, which
Python calls, may differ).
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
        # the oracle's filter step (sim_harness/studies/oracle.py runs it when built); it calls the
        # vehicle model through _kernels' C interface (vehicle_models/_kernels_api.h)
        Extension(
            "sim_harness.studies._oracle",
            sources=["sim_harness/studies/_oracle.c", "sim_harness/studies/csrc/sbw_oracle.c"],
            include_dirs=["vehicle_models", "sim_harness/studies/csrc"],
            depends=["vehicle_models/_kernels_api.h", "sim_harness/studies/csrc/sbw_oracle.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-std=c11"],
            libraries=["m"],
        ),
        # the co-simulation master's stepping loop (sim_harness/cosim/master.py runs it when built)
        Extension("sim_harness.cosim._stepper", sources=["sim_harness/cosim/_stepper.c"],
                  extra_compile_args=["-O2", "-std=c11"]),
    ]
)
