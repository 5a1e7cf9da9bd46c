"""The compiled kernels of vehicle_models (``_kernels.c``), or the Python equations.

The vehicle model's right-hand side and RK4 step and the rack actuator's integration exist twice:
in Python (the reference, in :mod:`vehicle_models.vehicle` and :mod:`vehicle_models.rack`) and in
C, written expression for expression the same, so that both give the same bits
(``tests/test_vehicle_kernel.py``). The C module is built when the project is installed and is
bundled into the plant FMUs; where it cannot be imported (another Python version, a plain copy of
the sources) the models use the Python, which is slower and otherwise the same.
"""

from __future__ import annotations

import os
from types import ModuleType

ENV = "SBW_KERNELS"
"""Environment variable: ``python`` makes every model built afterwards use the Python equations."""


def compiled() -> ModuleType | None:
    """The compiled module, or ``None`` when it is not built or :data:`ENV` asks for Python."""
    if os.environ.get(ENV, "").strip().lower() == "python":
        return None
    try:
        from . import _kernels
    except ImportError:
        return None
    return _kernels
