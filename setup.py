"""Build of the compiled parts (vehicle_models' kernels, the oracle's filter step, the master's
stepping loop); everything else is in pyproject.toml.

``vehicle_models/_kernels.c`` and the vehicle's equations it wraps (``vehicle_models/csrc``) must
give the same bits as the Python equations (``vehicle_models.vehicle``, ``vehicle_models.rack``), and
the oracle's model code (``sim_harness/studies/csrc/sbw_oracle.c``) those of
``sim_harness.studies.oracle``: no fused multiply-add contraction, no fast-math, and no pow(x, 2)
rewritten as x * x (glibc's pow, which Python calls, may differ).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "vehicle_models._kernels",
            # the vehicle's equations are the C of vehicle_models/csrc, shared with the native plant FMU
            # (the road's lookup is sbw_road.c's, which needs the random streams of sbw_rng.c)
            sources=["vehicle_models/_kernels.c", "vehicle_models/csrc/sbw_vehicle_kernel.c",
                     "vehicle_models/csrc/sbw_road.c", "vehicle_models/csrc/sbw_rng.c",
                     "vehicle_models/csrc/sbw_rack.c"],
            include_dirs=["vehicle_models/csrc"],
            depends=["vehicle_models/csrc/sbw_vehicle_kernel.h", "vehicle_models/csrc/sbw_plant_constants.h",
                     "vehicle_models/csrc/sbw_road.h", "vehicle_models/csrc/sbw_rng.h",
                     "vehicle_models/csrc/sbw_ziggurat.h", "vehicle_models/csrc/sbw_rack.h",
                     "vehicle_models/_kernels_api.h", "vehicle_models/_pylist.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-std=c11"],
            libraries=["m"],
        ),
        # the oracle's filter step (sim_harness/studies/oracle/compiled.py runs it when built); it calls the
        # vehicle model through _kernels' C interface (vehicle_models/_kernels_api.h)
        Extension(
            "sim_harness.studies._oracle",
            sources=["sim_harness/studies/_oracle.c", "sim_harness/studies/csrc/sbw_oracle.c"],
            include_dirs=["vehicle_models", "sim_harness/studies/csrc"],
            depends=["vehicle_models/_kernels_api.h", "vehicle_models/_pylist.h",
                     "sim_harness/studies/csrc/sbw_oracle.h"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-std=c11"],
            libraries=["m"],
        ),
        # the co-simulation master's stepping loop (sim_harness/cosim/master.py runs it when built);
        # its times t0 + k h must be the Python's: no contraction into a fused multiply-add
        Extension("sim_harness.cosim._stepper", sources=["sim_harness/cosim/_stepper.c"],
                  extra_compile_args=["-O2", "-std=c99", "-ffp-contract=off", "-fno-fast-math"]),
    ]
)
