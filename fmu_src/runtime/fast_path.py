"""The slave's link to the FMU's C shim, and the fast path of Real and Boolean values: a mirror
in plain memory that the shim serves.

While pythonfmu constructs a slave, the slave hands the project's shim
(``fmu_src/runtime/shim/fmi2_shim.c``) a :class:`ShimLink` (:func:`link`): the objects the shim holds a
reference to, so that pythonfmu 0.7.0's exception handler, which drops references it does not
own, never frees them (the shim gives them back after each failed call), its variables' names
for the shim's messages, and the mirror. The slave finds the shim already loaded in the process
(``dlopen`` with ``RTLD_NOLOAD``, closed again at once): it adds no reference to the shim's
file, so the host's ``dlclose`` unloads it, as the host expects.

Every pythonfmu call costs microseconds (a Python list per call, a method call with a format
string, the log buffer), most of a small FMU's step. So behind the shim the Real and Boolean
inputs and outputs of a slave live in a :class:`Mirror` the shim reads and writes itself while
the slave is in the FMI state *stepComplete* and without error: the host's fmi2Get/fmi2Set of
them never enter Python. ``SBW_FMU_FAST_PATH=0`` turns that off for new instances (the link
stays).
"""

from __future__ import annotations

import builtins
import ctypes
import functools
import keyword
import math
import operator
import os
import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


class MirrorBlock(ctypes.Structure):
    """``SbwMirror`` of fmu_src/runtime/shim/fmi2_shim.c (the same layout)."""

    _fields_ = [("magic", ctypes.c_uint32), ("version", ctypes.c_uint32), ("fast", ctypes.c_int32),
                ("n", ctypes.c_uint32), ("real", ctypes.POINTER(ctypes.c_double)),
                ("kind", ctypes.POINTER(ctypes.c_uint8)), ("boolean", ctypes.POINTER(ctypes.c_int32))]


class LinkBlock(ctypes.Structure):
    """``SbwLink`` of fmu_src/runtime/shim/fmi2_shim.c (the same layout)."""

    _fields_ = [("magic", ctypes.c_uint32), ("version", ctypes.c_uint32), ("objects", ctypes.c_void_p * 4),
                ("mirror", ctypes.POINTER(MirrorBlock)), ("n_names", ctypes.c_uint32),
                ("names", ctypes.POINTER(ctypes.c_char_p))]


FAST_PATH_ENV = "SBW_FMU_FAST_PATH"
"""Environment variable: ``0`` gives FMUs instantiated afterwards no fast path (every call goes
through pythonfmu, as before it existed: for comparisons)."""
_MIRROR_MAGIC, _MIRROR_VERSION = 0x4D574253, 2
_LINK_MAGIC, _LINK_VERSION = 0x4C574253, 1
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

    While :attr:`on` (and ``block.fast``, the shim's copy of it) is set the shim serves
    fmi2GetReal/fmi2GetBoolean of these inputs and outputs and fmi2SetReal/fmi2SetBoolean of
    these inputs from ``values``/``booleans`` without calling Python (see the top of
    fmi2_shim.c); then the arrays hold the inputs' latest values, and the slave calls

    - ``pull(slave)``: the inputs' values (set through the shim) into the slave's attributes;
    - ``push_outputs(slave)``: the slave's outputs into the shared values; False (and not all
      written) if a Real output is not a finite number (the caller reports it);
    - :meth:`push_inputs`: the slave's inputs into the shared values.

    ``pull`` and ``push_outputs`` run in every doStep, so they are functions written for this
    slave's variables when the mirror is made (:func:`_pull_source`, :func:`_push_source`): one
    statement per variable, reading and writing its attribute by name, so that CPython's
    specialising interpreter caches each access, and one ``struct`` packer per run of
    consecutive output value references that writes the run into the shared memory at once.
    The variables must be plain instance attributes (:func:`plain_attributes` checks it), which
    they are when registered by the base class.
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

        plain_attributes(slave, [name for name, info in infos.items() if info.causality != "parameter"])
        self.inputs, self.boolean_inputs = named(float, "input"), named(bool, "input")
        self.outputs, self.boolean_outputs = named(float, "output"), named(bool, "output")
        # the same memory as the ctypes arrays, in the native formats: indexing and packing it
        # reads and writes the doubles and int32s the shim sees, bit for bit
        self._real = memoryview(self.values).cast("B").cast("d")
        self._boolean = memoryview(self.booleans).cast("B").cast("i")
        namespace: dict[str, Any] = {"real": self._real, "boolean": self._boolean}
        self.pull: Callable[[Any], None] = _define("pull", _pull_source(self.inputs, self.boolean_inputs), namespace)
        self.push_outputs: Callable[[Any], bool] = _define(
            "push_outputs", _push_source(self.outputs, self.boolean_outputs, namespace), namespace)
        #: whether the shim serves the mirrored values (the Python side of ``block.fast``)
        self.on = False
        self.block = MirrorBlock(_MIRROR_MAGIC, _MIRROR_VERSION, 0, n,
                                  ctypes.cast(self.values, ctypes.POINTER(ctypes.c_double)),
                                  ctypes.cast(self.kind, ctypes.POINTER(ctypes.c_uint8)),
                                  ctypes.cast(self.booleans, ctypes.POINTER(ctypes.c_int32)))

    def switch(self, on: bool) -> None:
        """Let the shim serve the mirrored values (``on``) or forward every call to Python."""
        self.on = bool(on)
        self.block.fast = 1 if on else 0

    def push_inputs(self, slave: Any) -> None:
        """The slave's inputs into the shared values."""
        attributes = slave.__dict__
        for name, vr in self.inputs:
            self._real[vr] = attributes[name]
        for name, vr in self.boolean_inputs:
            self._boolean[vr] = 1 if attributes[name] else 0


#: The most values one generated statement sums or packs (a longer run is packed in pieces):
#: CPython compiles a call with more than 30 arguments into a list built item by item and a
#: call through a tuple, several times slower than a call with the arguments on the stack.
_CHUNK = 24
_DOUBLE, _INT32 = ctypes.sizeof(ctypes.c_double), ctypes.sizeof(ctypes.c_int32)


def _attribute(name: str) -> str:
    """The expression of the slave's attribute ``name`` in generated code."""
    if not name.isidentifier():
        raise ValueError(f"variable {name!r} is not an identifier: no fast path for it")
    return f"slave.__dict__[{name!r}]" if keyword.iskeyword(name) else f"slave.{name}"


def _pull_source(inputs: Sequence[tuple[str, int]], boolean_inputs: Sequence[tuple[str, int]]) -> list[str]:
    """The body of ``pull(slave)``: one assignment per input, from its slot of the shared values."""
    lines = [f"{_attribute(name)} = real[{vr}]" for name, vr in inputs]
    lines += [f"{_attribute(name)} = boolean[{vr}] != 0" for name, vr in boolean_inputs]
    return lines or ["pass"]


def _push_source(outputs: Sequence[tuple[str, int]], boolean_outputs: Sequence[tuple[str, int]],
                 namespace: dict[str, Any]) -> list[str]:
    """The body of ``push_outputs(slave)``; what it calls goes into ``namespace``.

    The Real outputs are packed into the shared memory, each run of consecutive value
    references by one ``struct`` packer (at most :data:`_CHUNK` values a call), then their
    finiteness is checked there, once per run, on the sum of the run's slots: a sum of floats
    is finite only if every term is (a NaN or an infinity stays in the sum), so a finite sum
    clears the whole run in one pass in C. A sum that is not finite (a NaN, an infinity, or
    finite values whose sum overflows) sends the run to the check slot by slot. A value
    ``struct`` cannot pack as a double (not a number) stops the push. Either way the function
    returns False and the caller's check names the value; the caller then switches the fast
    path off, so the shim never serves what was written. Then the Boolean outputs, as 1 or 0.
    """
    real = namespace["real"]
    namespace.update(isfinite=math.isfinite, struct_error=struct.error)
    lines: list[str] = []
    for i, (start, names) in enumerate(_chunks(outputs)):
        namespace[f"pack_real_{i}"] = struct.Struct(f"{len(names)}d").pack_into
        lines.append(f"pack_real_{i}(real, {start * _DOUBLE}, {', '.join(map(_attribute, names))})")
    for i, (start, stop, _) in enumerate(_runs(outputs)):
        namespace[f"run_{i}"] = real[start:stop]  # a view of the run's slots, not a copy
        lines += [f"if not isfinite(sum(run_{i})) and not all(map(isfinite, run_{i})):", "    return False"]
    for i, (start, names) in enumerate(_chunks(boolean_outputs)):
        namespace[f"pack_boolean_{i}"] = struct.Struct(f"{len(names)}i").pack_into
        values = ", ".join(f"1 if {_attribute(name)} else 0" for name in names)
        lines.append(f"pack_boolean_{i}(boolean, {start * _INT32}, {values})")
    return ["try:", *(f"    {line}" for line in lines or ["pass"]),
            "except (TypeError, struct_error):  # not a number",
            "    return False",
            "return True"]


def _chunks(named: Sequence[tuple[str, int]]) -> list[tuple[int, tuple[str, ...]]]:
    """``(name, value reference)`` pairs as runs of consecutive references, each cut into pieces
    of at most :data:`_CHUNK`: ``(first reference, names)``."""
    return [(a + k, names[k:k + _CHUNK]) for a, _, names in _runs(named) for k in range(0, len(names), _CHUNK)]


def _define(name: str, body: list[str], namespace: dict[str, Any]) -> Callable[..., Any]:
    """The function ``name(slave)`` with the generated ``body``, its globals ``namespace``."""
    source = f"def {name}(slave):\n" + "".join(f"    {line}\n" for line in body)
    scope: dict[str, Any] = {}
    exec(compile(source, f"<fast path: {name}>", "exec"), dict(namespace, __builtins__=builtins), scope)  # noqa: S102 - our own variable names only
    function = scope[name]
    function.source = source  # for a reader (and the tests)
    return function


def plain_attributes(slave: Any, names: Sequence[str]) -> None:
    """Check that every name is a plain attribute of ``slave`` (in its ``__dict__``, not shadowed
    by a property or other data descriptor of its class), as the mirror reads and writes them;
    ValueError naming the first that is not."""
    cls = type(slave)
    for name in names:
        shadow = type(getattr(cls, name, None))
        if name not in slave.__dict__ or hasattr(shadow, "__set__") or hasattr(shadow, "__delete__"):
            raise ValueError(f"variable {name!r} is not a plain attribute of the {cls.__name__} instance")


class ShimLink:
    """What a slave hands the shim (:class:`LinkBlock`), and the memory the block points to.

    The shim holds a reference to this object (and to the slave, its class and its log queue)
    from the link until the instance is freed or reset, so the names and the mirror stay
    valid as long as it may read them.
    """

    def __init__(self, slave: Any, mirror: Mirror | None) -> None:
        self.mirror = mirror
        refs = {name: var.value_reference for name, var in slave._sbw_by_name.items()}
        n = 1 + max(refs.values(), default=-1)
        self.names = (ctypes.c_char_p * max(n, 1))()
        for name, vr in refs.items():
            self.names[vr] = name.encode("utf-8", "backslashreplace")
        held = (ctypes.c_void_p * 4)(id(slave), id(type(slave)), id(slave._get_log_queue()), id(self))
        self.block = LinkBlock(_LINK_MAGIC, _LINK_VERSION, held,
                               ctypes.pointer(mirror.block) if mirror is not None else None, n,
                               ctypes.cast(self.names, ctypes.POINTER(ctypes.c_char_p)))


def link(slave: Any, warn: Callable[[Exception], None], fast: bool = True) -> ShimLink | None:
    """Link the slave to the FMU's shim, with a mirror if ``fast`` unless ``SBW_FMU_FAST_PATH=0``
    or the slave cannot have one (``warn`` gets the reason); None if there is no shim to take it (a host that
    loads pythonfmu's own binary, or another copy of the FMU, the builder, a unit test)."""
    if not slave._sbw_wrapped or not slave.resources:
        return None
    library = Path(slave.resources).parent / "binaries" / "linux64" / f"{type(slave).__name__}.so"
    if not library.is_file():
        return None
    dl = _dl()
    handle = dl.dlopen(os.fsencode(library), os.RTLD_NOW | os.RTLD_NOLOAD)  # only if loaded
    if not handle:
        return None
    try:
        address = dl.dlsym(handle, b"sbw_shim_link")
        if not address:
            return None
        mirror = None
        if fast and os.environ.get(FAST_PATH_ENV, "") != "0":
            try:
                mirror = Mirror(slave)
            except Exception as exc:  # noqa: BLE001 - no fast path then, never a failure
                warn(exc)
        shim_link = ShimLink(slave, mirror)
        # PYFUNCTYPE: called holding the GIL (the shim takes references)
        taken = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p)(address)(ctypes.addressof(shim_link.block))
        return shim_link if taken == 1 else None
    finally:
        dl.dlclose(handle)


@functools.cache
def _dl() -> Any:
    """The process's ``dlopen``, ``dlsym`` and ``dlclose`` (ctypes' own loading would keep a
    handle of every library it opens for good)."""
    dl = ctypes.CDLL(None)
    dl.dlopen.argtypes, dl.dlopen.restype = [ctypes.c_char_p, ctypes.c_int], ctypes.c_void_p
    dl.dlsym.argtypes, dl.dlsym.restype = [ctypes.c_void_p, ctypes.c_char_p], ctypes.c_void_p
    dl.dlclose.argtypes, dl.dlclose.restype = [ctypes.c_void_p], ctypes.c_int
    return dl


def fetcher(names: Sequence[str]) -> Callable[[Any], tuple]:
    """A function that returns the attributes ``names`` of an object as a tuple."""
    if not names:
        return lambda obj: ()
    if len(names) == 1:
        one = operator.attrgetter(names[0])
        return lambda obj: (one(obj),)
    return operator.attrgetter(*names)

