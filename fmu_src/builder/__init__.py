"""The build of every FMU of the bench (``sbw-fusion build``) and the tables of their variables.

- ``python_fmus.py``: the pythonfmu FMUs from ``fmu_src/models/``, with the runtime they import
  bundled and the C shim (``fmu_src/runtime/shim/``) compiled in front of pythonfmu's binary;
  ``build_all`` builds them, then the native FMUs;
- ``native_fmus.py``: the native FMUs of ``fmu_src/native/``, each from its spec and its twin's
  built modelDescription;
- ``document.py``: the Markdown tables of every FMU variable (``sbw-fusion fmu-tables``).

Nothing here is bundled into an FMU.
"""
