"""The bench's four pythonfmu FMU classes, one module each, on the runtime (``fmu_src/runtime/``).

- ``vehicle_plant.py``: ``VehiclePlant.fmu``, the vehicle (``vehicle_models``);
- ``sbw_rack_actuator.py``: ``SbwRackActuator.fmu``, the steering machine;
- ``driver.py``: ``Driver.fmu``, the manoeuvres;
- ``sbw_torque_estimator.py``: ``SbwTorqueEstimator.fmu``, the estimator (``sbw_estimator``),
  with ``tables.py``, the grammar of its two table parameters (shared with its native twin).

Each class only translates between FMI variables and its Python model; the build
(``fmu_src/builder/``) bundles the module with what it imports.
"""
