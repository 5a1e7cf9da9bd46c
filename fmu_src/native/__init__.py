"""The native FMUs: C99 models on one FMI 2.0 layer, no Python at run time, each with the
interface of its Python twin (``fmu_src/models/``).

- ``fmi/``: the FMI 2.0 layer they share (the state chart, values, states);
- ``sbw_core.c``, ``sbw_estimator_fmu.c``: the estimator's port and its adapter to the layer;
  ``plants/``: the plants' adapters (their models are in ``vehicle_models/csrc/``);
- ``specs.py``: one spec per native FMU (its sources, its data, its twin), ``NATIVE_FMUS``;
- ``variable_table.py``: the generator of each FMU's table of variables (``sbw_variables.c``);
- ``cross_check.py``: the estimator's FMI cross-check files.

They are built by ``fmu_src/builder/native_fmus.py``. Their C comments still name the Python
files by the flat folder's paths (``fmu_src/slave_base.py`` for ``fmu_src/runtime/slave_base.py``,
``fmu_src/tables.py`` for ``fmu_src/models/tables.py``, ``fmu_src/native_fmu.py`` for this
folder's Python modules: ``fmu_src.MOVED`` and ``fmu_src.SPLIT``): a native FMU's GUID hashes the bytes of its C
sources, and the calibration's key the plant FMUs' GUIDs, so the comments follow with the next
change that gives these FMUs new GUIDs anyway.
"""
