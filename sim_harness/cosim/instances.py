"""FMU instances: instantiated from their extracted folders, their batched value buffers, and
the pool that keeps them between runs."""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2ValueReference

from .errors import RunError
from .fmus import make_callbacks
from .system import CTYPES, FUNC, STATUS


class InstanceCallError(FMICallException, RunError):
    """An FMU call of instance ``instance`` returned ``status`` > fmi2Warning (the host's side;
    inside a Python FMU, the failure is :class:`fmu_src.runtime.values.SlaveCallError`)."""

    def __init__(self, instance: Instance, function: str, status: int) -> None:
        super().__init__(function, status)
        self.instance = instance
        instance.failed = True


# The FMI functions the master calls every step, declared with plain pointers: ctypes converts a
# c_void_p argument much faster than an array passed for a POINTER(c_double), and the arguments
# are built once per batch.
GET_SET = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)
DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


def _raw(fmu, name: str, prototype):
    """fmpy's function ``name`` of ``fmu`` called through ``prototype``."""
    return prototype(ctypes.cast(fmu._functions[name], ctypes.c_void_p).value)


class Buffer:
    """A batch of variables of one type of one FMU: value references and values, allocated once.

    ``get_fn(*args)`` and ``set_fn(*args)`` are its fmi2Get*/fmi2Set* call."""

    def __init__(self, inst: Instance, typ: str, refs: Sequence[int]) -> None:
        ctype = CTYPES[typ]
        self.n = len(refs)
        self.vr = (fmi2ValueReference * self.n)(*refs)
        self.values = (ctype * self.n)()
        self.array = np.ctypeslib.as_array(self.values)
        self.args = (inst.component_arg, ctypes.c_void_p(ctypes.addressof(self.vr)), ctypes.c_size_t(self.n),
                     ctypes.c_void_p(ctypes.addressof(self.values)))
        self.get_fn = _raw(inst.fmu, "fmi2Get" + FUNC[typ], GET_SET)
        self.set_fn = _raw(inst.fmu, "fmi2Set" + FUNC[typ], GET_SET)
        self.typ = typ
        self.inst = inst

    def get(self) -> None:
        status = self.get_fn(*self.args)
        if status > 1:
            raise InstanceCallError(self.inst, f"fmi2Get{FUNC[self.typ]}", status)

    def set(self) -> None:
        status = self.set_fn(*self.args)
        if status > 1:
            raise InstanceCallError(self.inst, f"fmi2Set{FUNC[self.typ]}", status)


class Instance:
    """An instantiated FMU (from its extracted folder)."""

    def __init__(self, comp, md, unzipdir: Path, log: list[str]) -> None:
        self.name = comp.name
        self.md = md
        self.unzipdir = unzipdir
        self.vars = {v.name: v for v in md.modelVariables}

        self.sink = log  # the run's log list (rebound when a kept instance serves another run)

        def logger(_component, instance_name, status, category, message):
            label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
            name = instance_name.decode(errors="replace") if instance_name else comp.name
            text = message.decode(errors="replace") if message else ""
            self.sink.append(f"[{label}] {name}: {text}")

        self.callbacks = make_callbacks(logger)
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=str(self.unzipdir),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=comp.name,
        )
        self.instantiated = self.failed = False
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)
        self.instantiated = True
        self.component_arg = ctypes.c_void_p(self.fmu.component)
        self.do_step = _raw(self.fmu, "fmi2DoStep", DO_STEP)

    def call(self, method: str, *args, **kwargs) -> None:
        """An fmpy call (``setupExperiment``, ...); a failure is tagged with this instance."""
        try:
            getattr(self.fmu, method)(*args, **kwargs)
        except FMICallException as exc:
            raise InstanceCallError(self, exc.function, exc.status) from None

    def set(self, v, value: Any) -> None:
        vr = [v.valueReference]
        if v.type == "String":
            self.call("setString", vr, [value])
        elif v.type == "Real":
            self.call("setReal", vr, [value])
        elif v.type == "Boolean":
            self.call("setBoolean", vr, [value])
        else:
            self.call("setInteger", vr, [value])

    def free(self) -> None:
        """Terminate (unless the FMU failed: FMI 2.0 then allows only reset or free) and free."""
        if self.instantiated:
            if not self.failed:
                try:
                    self.fmu.terminate()
                except Exception:  # noqa: BLE001 - a failing terminate must not stop the freeing
                    pass
            self.fmu.freeInstance()  # fmpy unloads the library here too
            self.instantiated = False
        else:
            self.fmu.freeLibrary()


def buffers(inst: Instance, variables: Sequence[Any]) -> list[Buffer]:
    by_type: dict[str, list[int]] = {}
    for v in variables:
        by_type.setdefault(v.type, []).append(v.valueReference)
    return [Buffer(inst, t, refs) for t, refs in by_type.items()]


class InstancePool:
    """Instances kept between runs, by (FMU SHA-256, component name).

    Off by default: a run instantiates its FMUs and frees them. After :meth:`keep`, an instance
    is kept after its run and ``fmi2Reset`` for the next run of the same FMU file and component
    name, instead of instantiated anew (fmpy's pattern for loops over many runs; sweep workers
    use it). The FMI standard's reset returns an instance to its state after instantiation,
    parameters included, so runs stay independent (``tests/studies/test_sweep.py`` compares kept
    and fresh instances). Kept instances are freed at exit or by :meth:`release`.
    """

    def __init__(self) -> None:
        self.kept: dict[tuple[str, str], Instance] | None = None
        self._atexit = False

    def keep(self) -> None:
        """Keep instances from now on."""
        if self.kept is None:
            self.kept = {}
            if not self._atexit:
                import atexit

                atexit.register(self.release)
                self._atexit = True

    def release(self) -> None:
        """Free the kept instances (and stop keeping them)."""
        kept, self.kept = self.kept, None
        for inst in (kept or {}).values():
            inst.free()

    def take(self, comp, md, folder: Path, sha256: str, log: list[str]) -> Instance:
        """A fresh or reset instance for ``comp``."""
        if self.kept is not None:
            inst = self.kept.pop((sha256, comp.name), None)
            if inst is not None:
                inst.sink = log
                try:
                    inst.fmu.reset()
                    inst.failed = False
                    return inst
                except Exception:  # noqa: BLE001 - an instance that cannot reset is replaced
                    inst.failed = True
                    inst.free()
        return Instance(comp, md, folder, log)

    def give_back(self, inst: Instance, sha256: str) -> None:
        """Keep ``inst`` for the next run (terminated unless it failed), or free it."""
        if self.kept is None or not inst.instantiated or (sha256, inst.name) in self.kept:
            inst.free()
            return
        if not inst.failed:
            try:
                inst.fmu.terminate()
            except Exception:  # noqa: BLE001 - it will be reset (allowed after an error) or replaced
                inst.failed = True
        self.kept[(sha256, inst.name)] = inst


#: The process's pool (FMUs hosted in this process share one interpreter: one pool per process).
POOL = InstancePool()


