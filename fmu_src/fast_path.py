"""The fast path of Real and Boolean values: a mirror in plain memory that the FMU's C shim serves.

Every pythonfmu call costs microseconds (a Python list per call, a method call with a format
string, the log buffer), most of a small FMU's step. So behind the project's shim
(``fmu_src/shim/fmi2_shim.c``) the Real and Boolean inputs and outputs of a slave live in a
:class:`Mirror` the shim reads and writes itself while the slave is in the FMI state
*stepComplete* and without error: the host's fmi2Get/fmi2Set of them never enter Python.
``SBW_FMU_FAST_PATH=0`` turns that off for new instances.
"""

from __future__ import annotations

import ctypes
import functools
import math
import operator
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


class MirrorBlock(ctypes.Structure):
    """``SbwMirror`` of fmu_src/shim/fmi2_shim.c (the same layout)."""

    _fields_ = [("magic", ctypes.c_uint32), ("version", ctypes.c_uint32), ("fast", ctypes.c_int32),
                ("n", ctypes.c_uint32), ("real", ctypes.POINTER(ctypes.c_double)),
                ("kind", ctypes.POINTER(ctypes.c_uint8)), ("boolean", ctypes.POINTER(ctypes.c_int32))]


FAST_PATH_ENV = "SBW_FMU_FAST_PATH"
"""Environment variable: ``0`` gives FMUs instantiated afterwards no fast path (every call goes
through pythonfmu, as before it existed: for comparisons)."""
_MIRROR_MAGIC, _MIRROR_VERSION = 0x4D574253, 2
# the shim's MIRROR_* kinds: what the fast path may do with a value reference
_KIND = {(float, "input"): 1, (float, "output"): 2, (bool, "input"): 3, (bool, "output"): 4}


def _runs(named: Sequence[tuple[str, int]]) -> tuple[tuple[int, int, tuple[str, ...]], ...]:
    """``(name, value reference)`` pairs as runs of consecutive references: ``(start, stop,
    names)`` (one slice of the shared arrays each)."""
    runs: list[tuple[int, int, list[str]]] = []
    for name, vr in sorted(named, key=lambda item: item[1]):
        if runs and runs[-1][1] == vr:
            runs[-1] = (runs[-1][0], vr + 1, [*runs[-1][2], name])
        else:
            runs.append((vr, vr + 1, [name]))
    return tuple((a, b, tuple(names)) for a, b, names in runs)


class Mirror:
    """The Real and Boolean inputs and outputs of a slave in plain memory, shared with the FMU's
    C shim.

    While ``block.fast`` is set the shim serves fmi2GetReal/fmi2GetBoolean of these inputs and
    outputs and fmi2SetReal/fmi2SetBoolean of these inputs from ``values``/``booleans`` without
    calling Python (see the top of fmi2_shim.c); then the arrays hold the inputs' latest values,
    :meth:`pull` copies them to the slave's attributes, and :meth:`push_outputs` and
    :meth:`push_inputs` write the attributes there (each run of consecutive value references as
    one slice).
    """

    def __init__(self, slave: Any) -> None:
        infos = slave._sbw_info
        refs = {name: var.value_reference for name, var in slave._sbw_by_name.items()}
        n = max(1 + max(refs.values(), default=-1), 1)
        self.values = (ctypes.c_double * n)()
        self.booleans = (ctypes.c_int32 * n)()
        self.kind = (ctypes.c_uint8 * n)()
        for name, info in infos.items():
            self.kind[refs[name]] = _KIND.get((info.kind, info.causality), 0)

        def named(kind: type, causality: str) -> tuple[tuple[str, int], ...]:
            return tuple((name, refs[name]) for name, i in infos.items()
                         if i.kind is kind and i.causality == causality)

        self.inputs, self.boolean_inputs = _runs(named(float, "input")), _runs(named(bool, "input"))
        self.outputs = tuple((a, b, fetcher(names)) for a, b, names in _runs(named(float, "output")))
        self.boolean_outputs = tuple((a, b, fetcher(names)) for a, b, names in _runs(named(bool, "output")))
        self.block = MirrorBlock(_MIRROR_MAGIC, _MIRROR_VERSION, 0, n,
                                  ctypes.cast(self.values, ctypes.POINTER(ctypes.c_double)),
                                  ctypes.cast(self.kind, ctypes.POINTER(ctypes.c_uint8)),
                                  ctypes.cast(self.booleans, ctypes.POINTER(ctypes.c_int32)))

    def pull(self, slave: Any) -> None:
        """The inputs' values (set through the shim) into the slave's attributes."""
        attributes = slave.__dict__  # inputs are plain attributes (registered by _add)
        values = self.values
        for a, b, names in self.inputs:
            attributes.update(zip(names, values[a:b], strict=True))
        booleans = self.booleans
        for a, b, names in self.boolean_inputs:
            attributes.update(zip(names, [v != 0 for v in booleans[a:b]], strict=True))

    def push_outputs(self, slave: Any) -> bool:
        """The slave's outputs into the shared values; False (and not all written) if a Real
        output is not a finite number (the caller reports it)."""
        values = self.values
        try:
            for a, b, fetch in self.outputs:
                current = fetch(slave)
                if not all(map(math.isfinite, current)):
                    return False
                values[a:b] = current
        except TypeError:  # not a number
            return False
        booleans = self.booleans
        for a, b, fetch in self.boolean_outputs:
            booleans[a:b] = [1 if v else 0 for v in fetch(slave)]
        return True

    def push_inputs(self, slave: Any) -> None:
        """The slave's inputs into the shared values."""
        attributes = slave.__dict__
        values, booleans = self.values, self.booleans
        for a, b, names in self.inputs:
            values[a:b] = [attributes[name] for name in names]
        for a, b, names in self.boolean_inputs:
            booleans[a:b] = [1 if attributes[name] else 0 for name in names]


def attach_mirror(slave: Any) -> Mirror | None:
    """Give the FMU's shim a mirror of the slave's Real inputs and outputs; None if there is no
    shim to take it (a host that loads pythonfmu's own binary, the builder, a unit test)."""
    if not slave._sbw_wrapped or not slave.resources or os.environ.get(FAST_PATH_ENV, "") == "0":
        return None
    library = Path(slave.resources).parent / "binaries" / "linux64" / f"{type(slave).__name__}.so"
    if not library.is_file():
        return None
    attach = _shim_attach(str(library))
    if attach is None:
        return None
    mirror = Mirror(slave)
    return mirror if attach(ctypes.addressof(mirror.block)) == 1 else None


@functools.lru_cache(maxsize=16)
def _shim_attach(library: str) -> Any:
    """The shim's ``sbw_shim_attach`` (the shim is loaded already: ctypes gets the same handle,
    once per library rather than once per instance); None without one."""
    try:
        attach = ctypes.CDLL(library).sbw_shim_attach
    except (OSError, AttributeError):
        return None
    attach.argtypes, attach.restype = [ctypes.c_void_p], ctypes.c_int
    return attach


def fetcher(names: Sequence[str]) -> Callable[[Any], tuple]:
    """A function that returns the attributes ``names`` of an object as a tuple."""
    if not names:
        return lambda obj: ()
    if len(names) == 1:
        one = operator.attrgetter(names[0])
        return lambda obj: (one(obj),)
    return operator.attrgetter(*names)
