"""The bench's FMUs, by role (docs/architecture.md):

- ``runtime/``: the pythonfmu runtime every Python FMU runs on (the base class ``SbwSlave``,
  values, states, the fast path, the workarounds for pythonfmu 0.7.0 and the C shim);
- ``models/``: the four FMU classes (the plant's three and the estimator);
- ``native/``: the native FMUs, C on one FMI 2.0 layer, and the generator of their tables;
- ``builder/``: the build of every FMU and the tables of their variables.

The folder was flat before; the modules' former names (``fmu_src.slave_base``,
``fmu_src.build``, ...) still import, as the modules now in their place (:data:`MOVED`), with a
DeprecationWarning. This file is bundled into every Python FMU, so a model script written
against a former name still builds and runs.
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: former module (``fmu_src.<name>``) -> the module now in its place
MOVED = {
    **{name: f"runtime.{name}" for name in ("slave_base", "values", "variables", "units", "fmu_state",
                                            "state_schema", "fast_path", "model_description", "pythonfmu_070")},
    **{name: f"models.{name}" for name in ("vehicle_plant", "sbw_rack_actuator", "driver",
                                           "sbw_torque_estimator", "tables")},
    "build": "builder.python_fmus",
    "document": "builder.document",
}
#: former modules split in parts: where their names are now
SPLIT = {
    "native_fmu": "fmu_src.native.specs (NativeFmu, NATIVE_FMUS, the paths), fmu_src.native.variable_table, "
                  "fmu_src.native.cross_check and fmu_src.builder.native_fmus (build_native_fmu, "
                  "build_native_fmus, native_guid, CFLAGS, MINGW_GCC)",
}


def current_name(dotted: str) -> str:
    """``dotted`` (``fmu_src.<former module>[.<name>]``) with the module's current name."""
    parts = dotted.split(".")
    if len(parts) > 1 and parts[0] == __name__ and parts[1] in MOVED:
        return ".".join([__name__, MOVED[parts[1]], *parts[2:]])
    return dotted


class _FormerNames(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports a former module name as the module now in its place (the same module object);
    a former module that was split is a ModuleNotFoundError that says where its names are."""

    package = __name__

    def find_spec(self, fullname, path=None, target=None):
        package, _, former = fullname.partition(".")
        if package == self.package and (former in MOVED or former in SPLIT):
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        former = spec.name.partition(".")[2]
        if former in SPLIT:
            raise ModuleNotFoundError(f"{spec.name} was split: its names are in {SPLIT[former]}", name=spec.name)
        warnings.warn(f"{spec.name} is now {current_name(spec.name)}", DeprecationWarning, stacklevel=2)
        return importlib.import_module(current_name(spec.name))

    def exec_module(self, module):
        pass  # the module in place is imported already


# last on the path (only names no other finder has are looked up here); once per process, also
# when a second FMU imports its own copy of this package
if not any(getattr(finder, "package", None) == __name__ for finder in sys.meta_path):
    sys.meta_path.append(_FormerNames())
