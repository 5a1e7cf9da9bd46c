"""The plant's parameter tools: :mod:`sbw_common.params` plus the default data file.

The generic part (``quantity``, ``validate``, ``from_mapping``, ``ParameterError``, ...) lives
in :mod:`sbw_common.params`, which the estimator uses too without importing the plant.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from sbw_common.params import (  # noqa: F401 - re-exported for the plant modules
    ParameterError,
    T,
    allowed_range,
    check_value,
    from_mapping,
    load_toml,
    parameter_fields,
    quantity,
    validate,
)

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_VEHICLE_FILE = DATA_DIR / "vehicle_cr2.toml"


def default_set(section: str, path: str | Path = DEFAULT_VEHICLE_FILE) -> dict[str, Any]:
    """One table of a parameter data file (the default set unless ``path`` is given).

    The dataclasses take their field defaults from the default file, so each number
    is written once, beside its source.
    """
    with open(path, "rb") as fh:
        return dict(tomllib.load(fh)[section])
