"""Build of the compiled vehicle kernel; everything else is in pyproject.toml.

``vehicle_models/_vehicle_kernel.c`` must give the same bits as the Python equations
(``vehicle_models.vehicle``): no fused multiply-add contraction, no fast-math.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "vehicle_models._vehicle_kernel",
            sources=["vehicle_models/_vehicle_kernel.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math", "-std=c11"],
            libraries=["m"],
        )
    ]
)
