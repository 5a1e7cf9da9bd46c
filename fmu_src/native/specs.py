"""The bench's native FMUs, one :class:`NativeFmu` spec each: C99 models on one FMI 2.0 layer.

A spec names what the builder (:mod:`fmu_src.builder.native_fmus`) needs to know of one native
FMU: the model's C sources (its equations and its adapter to the layer, see
``fmu_src/native/fmi/sbw_fmu.h``), the C data struct its variables live in, its Python twin in
``fmu_src/models/`` (whose interface it takes) and the twin's parameter dataclasses (the ranges
its variable table checks, :mod:`fmu_src.native.variable_table`). :data:`NATIVE_FMUS` lists them.
A new native FMU is one spec here, its C adapter and its entry in :data:`NATIVE_FMUS`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path

from fmu_src.native.cross_check import ESTIMATOR_INPUTS, estimator_cross_check_files

REPO_ROOT = Path(__file__).resolve().parents[2]
NATIVE_DIR = REPO_ROOT / "fmu_src" / "native"
#: the FMI layer every native FMU shares
LAYER_DIR = NATIVE_DIR / "fmi"
LAYER_SOURCES = ("sbw_fmi2.c", "sbw_state.c", "sbw_repr.c", "sbw_live.c")
LAYER_HEADERS = ("sbw_fmu.h", "sbw_state.h", "sbw_repr.h", "sbw_live.h")
#: the plant's C models, shared with their ctypes tests
CSRC_DIR = REPO_ROOT / "vehicle_models" / "csrc"
#: the FMI 2.0 C types, shared with the pythonfmu FMUs' shim
FMI2_TYPES = REPO_ROOT / "fmu_src" / "runtime" / "shim" / "fmi2_types.h"


class NativeBuildError(RuntimeError):
    """A native FMU could not be built (the message says what is missing or failed)."""


@dataclasses.dataclass(frozen=True)
class NativeFmu:
    """What the builder needs to know of one native FMU.

    ``places`` maps a causality (``input``, ``output``, ``parameter``) to the member path of its
    variables in ``data_type`` (``"in."``: the variable ``x`` is ``in.x``). ``parameter_sets``
    are the twin's parameter dataclasses with their variable-name prefixes, in the order the
    twin builds (and so checks) them; a parameter in none of them is not range-checked.
    ``extra_files(model_description)`` returns files to write next to the FMU (relative path ->
    text).
    """

    identifier: str
    twin: str  #: the model identifier of the Python twin FMU
    twin_class: str  #: "module:Class" of the twin's SbwSlave (its outputs' starting values)
    folder: Path  #: where the model's sources and headers are
    sources: tuple[str, ...]
    headers: tuple[str, ...]
    data_type: str
    places: Mapping[str, str]
    parameter_sets: tuple[tuple[str, str], ...]
    csrc: tuple[str, ...] = ()  #: files of vehicle_models/csrc (C files and headers)
    max_step_size: float = 1.0  #: s, the twin's SbwSlave.max_step_size
    extra_files: Callable[[bytes], dict[str, str]] | None = None
    #: False: the model's init checks every parameter itself, in the twin's order (the table
    #: still carries each range and its wording, but the layer checks none)
    layer_checks: bool = True
    #: families of variables ``<base>_1`` .. ``<base>_N`` held in one C array member ``<base>[N]``
    #: (the variable ``<base>_i`` is ``<base>[i - 1]``), by base name
    arrays: tuple[str, ...] = ()

    def files(self) -> list[Path]:
        """Every hand-written file shipped in ``sources/``, in the order of ``<SourceFiles>``
        (C files first: the layer's, the model's, then those of vehicle_models/csrc)."""
        c = [LAYER_DIR / n for n in LAYER_SOURCES] + [self.folder / n for n in self.sources] + \
            [CSRC_DIR / n for n in self.csrc if n.endswith(".c")]
        h = [LAYER_DIR / n for n in LAYER_HEADERS] + [self.folder / n for n in self.headers] + \
            [CSRC_DIR / n for n in self.csrc if not n.endswith(".c")] + [FMI2_TYPES]
        return c + h


# --- the native FMUs -----------------------------------------------------------------------------

#: the estimator: sbw_core.c, a port of sbw_estimator
ESTIMATOR = NativeFmu(
    identifier="SbwTorqueEstimatorNative",
    twin="SbwTorqueEstimator",
    twin_class="fmu_src.models.sbw_torque_estimator:SbwTorqueEstimator",
    folder=NATIVE_DIR,
    sources=("sbw_core.c", "sbw_estimator_fmu.c"),
    headers=("sbw_core.h", "sbw_estimator_fmu.h"),
    data_type="sbw_estimator_model",
    places={"input": "in.", "output": "est.out.", "parameter": "p."},
    # the tables' points first: the twin checks them, and the tables held in arrays, before
    # EstimatorParameters (fmu_src/models/sbw_torque_estimator.py)
    parameter_sets=(("fmu_src.models.tables:TablePoints", ""), ("sbw_estimator.params:EstimatorParameters", "")),
    max_step_size=1.0,
    extra_files=estimator_cross_check_files,
    arrays=("keq_table_lateral_accel", "keq_table_keq", "grip_table_utilization", "grip_table_trail_ratio"),
)
MODEL_IDENTIFIER = ESTIMATOR.identifier
INPUTS = ESTIMATOR_INPUTS

PLANTS_DIR = NATIVE_DIR / "plants"

#: the rack actuator: vehicle_models/csrc/sbw_rack.c
RACK = NativeFmu(
    identifier="SbwRackActuatorNative",
    twin="SbwRackActuator",
    twin_class="fmu_src.models.sbw_rack_actuator:SbwRackActuator",
    folder=PLANTS_DIR,
    sources=("sbw_python_errors.c", "sbw_rack_fmu.c"),
    headers=("sbw_python_errors.h", "sbw_rack_fmu.h"),
    data_type="sbw_rack_model",
    places={"input": "in.", "output": "out.", "parameter": "p."},
    parameter_sets=(("vehicle_models.rack:RackParameters", ""), ("vehicle_models.rack:CurrentSensorParameters", ""),
                    ("vehicle_models.steering:SteeringLinkage", "")),
    csrc=("sbw_rack.c", "sbw_rng.c", "sbw_rack.h", "sbw_rng.h", "sbw_ziggurat.h"),
)

#: the driver: vehicle_models/csrc/sbw_driver.c
DRIVER = NativeFmu(
    identifier="DriverNative",
    twin="Driver",
    twin_class="fmu_src.models.driver:Driver",
    folder=PLANTS_DIR,
    sources=("sbw_python_errors.c", "sbw_driver_fmu.c"),
    headers=("sbw_python_errors.h", "sbw_driver_fmu.h"),
    data_type="sbw_driver_model",
    places={"input": "in.", "output": "out.", "parameter": "p."},
    parameter_sets=(("vehicle_models.driver:DriverParameters", ""),),
    csrc=("sbw_driver.c", "sbw_driver.h"),
)

#: the vehicle: vehicle_models/csrc/sbw_vehicle_plant.c (its kernel, road and sensors' generator)
VEHICLE = NativeFmu(
    identifier="VehiclePlantNative",
    twin="VehiclePlant",
    twin_class="fmu_src.models.vehicle_plant:VehiclePlant",
    folder=PLANTS_DIR,
    sources=("sbw_python_errors.c", "sbw_vehicle_fmu.c"),
    headers=("sbw_python_errors.h", "sbw_vehicle_fmu.h"),
    data_type="sbw_vehicle_model",
    places={"input": "in.", "output": "out.", "parameter": "p."},
    parameter_sets=(("vehicle_models.tire:MagicFormulaTire", "tire_"), ("vehicle_models.vehicle:VehicleParameters", ""),
                    ("vehicle_models.steering:SteeringLinkage", ""), ("vehicle_models.steering:KingpinGeometry", ""),
                    ("vehicle_models.road:RoadParameters", ""), ("vehicle_models.sensors:VehicleSensorParameters", ""),
                    ("vehicle_models.plant:PlantSettings", "")),
    csrc=("sbw_vehicle_plant.c", "sbw_vehicle_kernel.c", "sbw_road.c", "sbw_rng.c", "sbw_vehicle_plant.h",
          "sbw_vehicle_kernel.h", "sbw_plant_constants.h", "sbw_road.h", "sbw_rng.h", "sbw_ziggurat.h"),
    layer_checks=False,
)

#: every native FMU, by model identifier
NATIVE_FMUS: dict[str, NativeFmu] = {spec.identifier: spec for spec in (ESTIMATOR, RACK, DRIVER, VEHICLE)}
