"""The pythonfmu runtime every Python FMU of the bench runs on, bundled into each FMU.

- ``slave_base.py``: :class:`~fmu_src.runtime.slave_base.SbwSlave`, the base class (the FMI
  state chart, the time checks, the FMU states);
- ``variables.py``, ``units.py``: the registration of the variables, with their units and ranges;
- ``values.py``: getting and setting values, all or nothing;
- ``fmu_state.py``, ``state_schema.py``: the serialized state's format (never unpickled) and the
  dynamic state a class declares;
- ``fast_path.py``: the slave's link to the C shim and the mirror of its Real and Boolean values;
- ``model_description.py``: the modelDescription pythonfmu writes, completed (units, structure,
  a GUID from the sources);
- ``pythonfmu_070.py``: every workaround for pythonfmu 0.7.0's wrapper on the Python side, in
  one module to delete (with its few call sites) when pythonfmu fixes what it lists;
- ``shim/``: the C shim in front of pythonfmu's binary (``fmi2_shim.c``: what pythonfmu gets
  wrong for a host, fixed at the C boundary, listed at the top of the file; the GUID and state
  checks; the fast path) and the FMI 2.0 C types (``fmi2_types.h``, also the native FMUs').

It imports nothing else of ``fmu_src``: the FMU classes (``fmu_src/models/``) build on it.
"""
