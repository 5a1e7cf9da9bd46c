"""Base class of every project FMU: a thin :class:`pythonfmu.Fmi2Slave` with the fixes we need.

A subclass registers its variables in :meth:`SbwSlave.define_variables`, builds its model in
:meth:`SbwSlave.initialize_model` and advances it in :meth:`SbwSlave.step_model`; this class does
the FMI plumbing that stock pythonfmu 0.7.0 gets wrong or leaves out:

- ``UnitDefinitions`` and a ``unit`` on every Real variable (:data:`UNITS`, :func:`unit_exponents`);
- ``ModelStructure/InitialUnknowns`` and ``dependencies`` on the outputs;
- Boolean, Integer and String variables are discrete, never continuous;
- the FMU state holds *every* instance attribute (random generators, matrices, model objects),
  deep-copied, so a restored state reproduces the run bit for bit; it serialises with pickle;
- the constructor never raises, and a bad value reference, a bad parameter, a missing package,
  bad step arguments or a NaN output become a logged error message and a failed FMI call;
- speed: a repeated batch of value references is checked once; and behind the project's C shim
  (``fmu_src/shim/fmi2_shim.c``) the Real and Boolean inputs and outputs live in a
  :class:`_Mirror` the shim reads and writes itself after initialisation, so the host's
  fmi2Get/fmi2Set of them never enter Python (``SBW_FMU_FAST_PATH=0`` turns that off for new
  instances).

How pythonfmu 0.7.0's C++ wrapper maps Python to FMI (found by experiment and disassembly of
its ``libpythonfmu-export.so``): a Python exception becomes ``fmi2Fatal`` (``handle_py_exception``
throws ``pythonfmu::fatal_error``; no Python path yields ``fmi2Error``), ``do_step`` returning
``False`` becomes ``fmi2Discard``, other return values are ignored; the log queue (fetched once
per instance, so never rebind ``self.log_queue``) is flushed to the host's logger before the
exception is reported, and only when the host enabled logging; every exception also drops one
reference each to the instance, its class and the log queue, which crashes the host after a few
failed calls unless balanced (see :meth:`SbwSlave._report`); ``fmi2Reset`` creates a new Python
instance. So every failure here is logged first (category ``logStatusError``, with a message
that names the parameter, package or output), the references are balanced, and then it raises.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import functools
import hashlib
import math
import operator
import os
import pickle
import re
import sys
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar
from xml.etree.ElementTree import Element, SubElement

import pythonfmu
from pythonfmu import (
    Boolean,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
    String,
)
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

# --------------------------------------------------------------------------------------------
# Units
# --------------------------------------------------------------------------------------------

#: The FMI 2.0 base units, in the order of the ``BaseUnit`` attributes.
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: Atomic unit symbols: exponents of the base units, and the factor to SI (and offset).
#: Compound units ("N.m/A", "m/s2", "kg.m2", "1/m") are built from these by :func:`unit_exponents`.
UNITS: dict[str, tuple[dict[str, int], float, float]] = {
    "1": ({}, 1.0, 0.0),
    "-": ({}, 1.0, 0.0),
    "kg": ({"kg": 1}, 1.0, 0.0),
    "g": ({"kg": 1}, 1e-3, 0.0),
    "m": ({"m": 1}, 1.0, 0.0),
    "mm": ({"m": 1}, 1e-3, 0.0),
    "km": ({"m": 1}, 1e3, 0.0),
    "s": ({"s": 1}, 1.0, 0.0),
    "ms": ({"s": 1}, 1e-3, 0.0),
    "h": ({"s": 1}, 3600.0, 0.0),
    "A": ({"A": 1}, 1.0, 0.0),
    "K": ({"K": 1}, 1.0, 0.0),
    "degC": ({"K": 1}, 1.0, 273.15),
    "mol": ({"mol": 1}, 1.0, 0.0),
    "cd": ({"cd": 1}, 1.0, 0.0),
    "rad": ({"rad": 1}, 1.0, 0.0),
    "deg": ({"rad": 1}, math.pi / 180.0, 0.0),
    "rev": ({"rad": 1}, 2.0 * math.pi, 0.0),
    "Hz": ({"s": -1}, 1.0, 0.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0, 0.0),
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0, 0.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0, 0.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0, 0.0),
    "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0, 0.0),
    "Ohm": ({"kg": 1, "m": 2, "s": -3, "A": -2}, 1.0, 0.0),
    "H": ({"kg": 1, "m": 2, "s": -2, "A": -2}, 1.0, 0.0),
    "C": ({"A": 1, "s": 1}, 1.0, 0.0),
}

_UNIT_TOKEN = re.compile(r"([A-Za-z]+)(-?\d+)?$")


def unit_exponents(unit: str) -> tuple[dict[str, int], float, float]:
    """Base-unit exponents, factor and offset of a unit string.

    A unit string is a product of atomic symbols from :data:`UNITS`, each with an optional
    integer exponent, joined by ``.`` (multiply) and ``/`` (divide everything after it, or a
    parenthesised product): ``"N.m/A"``, ``"m/s2"``, ``"kg.m2"``, ``"N/(m.s)"``, ``"1/m"``.

    Raises
    ------
    ValueError
        For a symbol not in :data:`UNITS` or a unit with an offset used in a product.
    """
    if unit in UNITS:
        exps, factor, offset = UNITS[unit]
        return dict(exps), factor, offset
    numerator, _, denominator = unit.partition("/")
    total: dict[str, int] = {}
    factor = 1.0
    if denominator.startswith("(") and denominator.endswith(")"):  # "N/(m.s)"
        inner, inner_factor, _ = unit_exponents(denominator[1:-1])
        total = {b: -e for b, e in inner.items()}
        factor, denominator = 1.0 / inner_factor, ""
    for sign, part in ((1, numerator), (-1, denominator)):
        if not part:
            if sign == 1:
                raise ValueError(f"unknown unit {unit!r}: write '1/{denominator}'")
            continue
        for token in part.replace("/", ".").split("."):
            if token == "1":
                continue
            match = _UNIT_TOKEN.match(token)
            if match is None or match.group(1) not in UNITS:
                raise ValueError(
                    f"unknown unit {unit!r}: symbol {token!r} is not one of {sorted(UNITS)}"
                    " (add it to fmu_src.slave_base.UNITS)"
                )
            exps, f, offset = UNITS[match.group(1)]
            if offset:
                raise ValueError(f"unit {unit!r}: {match.group(1)!r} has an offset")
            power = sign * int(match.group(2) or 1)
            factor *= f**power
            for base, e in exps.items():
                total[base] = total.get(base, 0) + e * power
    return {b: e for b, e in total.items() if e}, factor, 0.0


def unit_element(unit: str) -> Element:
    """The ``<Unit>`` element (with its ``<BaseUnit>``) of a unit string."""
    exps, factor, offset = unit_exponents(unit)
    attrib = {b: str(exps[b]) for b in BASE_UNITS if exps.get(b)}
    if factor != 1.0:
        attrib["factor"] = repr(factor)
    if offset != 0.0:
        attrib["offset"] = repr(offset)
    node = Element("Unit", {"name": unit})
    SubElement(node, "BaseUnit", attrib)
    return node


# --------------------------------------------------------------------------------------------
# The base class
# --------------------------------------------------------------------------------------------

F = TypeVar("F", bound=Callable[..., Any])
_DIMENSIONLESS = ("", "1", "-")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*$")


#: pythonfmu versions whose C++ ``handle_py_exception`` drops references it does not own.
_REFERENCE_STEALING_VERSIONS = frozenset({"0.7.0"})
_WRAPPER_STEALS_REFERENCES = pythonfmu.__version__ in _REFERENCE_STEALING_VERSIONS


class FmuCallError(RuntimeError):
    """A failed FMI call; raised through the wrapper, which reports it to the host.

    ``sticky`` errors (a model or initialisation failure) make every later call fail until the
    FMU is reset or a state is restored; others (a bad value reference) do not.
    """

    def __init__(self, message: str, sticky: bool = True) -> None:
        super().__init__(message)
        self.sticky = sticky


@dataclass
class BrokenState:
    """Stands in for an FMU state that could not be (de)serialised; restoring it fails."""

    reason: str


def _py_incref(obj: Any) -> None:
    import ctypes

    incref = ctypes.pythonapi.Py_IncRef
    incref.argtypes = [ctypes.py_object]
    incref.restype = None
    incref(obj)


class _MirrorBlock(ctypes.Structure):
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


class _Mirror:
    """The Real and Boolean inputs and outputs of a slave in plain memory, shared with the FMU's
    C shim.

    While ``block.fast`` is set the shim serves fmi2GetReal/fmi2GetBoolean of these inputs and
    outputs and fmi2SetReal/fmi2SetBoolean of these inputs from ``values``/``booleans`` without
    calling Python (see the top of fmi2_shim.c); then the arrays hold the inputs' latest values,
    :meth:`pull` copies them to the slave's attributes, and :meth:`push_outputs` and
    :meth:`push_inputs` write the attributes there (each run of consecutive value references as
    one slice).
    """

    def __init__(self, slave: SbwSlave) -> None:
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
        self.outputs = tuple((a, b, _fetcher(names)) for a, b, names in _runs(named(float, "output")))
        self.boolean_outputs = tuple((a, b, _fetcher(names)) for a, b, names in _runs(named(bool, "output")))
        self.block = _MirrorBlock(_MIRROR_MAGIC, _MIRROR_VERSION, 0, n,
                                  ctypes.cast(self.values, ctypes.POINTER(ctypes.c_double)),
                                  ctypes.cast(self.kind, ctypes.POINTER(ctypes.c_uint8)),
                                  ctypes.cast(self.booleans, ctypes.POINTER(ctypes.c_int32)))

    def pull(self, slave: SbwSlave) -> None:
        """The inputs' values (set through the shim) into the slave's attributes."""
        attributes = slave.__dict__  # inputs are plain attributes (registered by _add)
        values = self.values
        for a, b, names in self.inputs:
            attributes.update(zip(names, values[a:b], strict=True))
        booleans = self.booleans
        for a, b, names in self.boolean_inputs:
            attributes.update(zip(names, [v != 0 for v in booleans[a:b]], strict=True))

    def push_outputs(self, slave: SbwSlave) -> bool:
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

    def push_inputs(self, slave: SbwSlave) -> None:
        """The slave's inputs into the shared values."""
        attributes = slave.__dict__
        values, booleans = self.values, self.booleans
        for a, b, names in self.inputs:
            values[a:b] = [attributes[name] for name in names]
        for a, b, names in self.boolean_inputs:
            booleans[a:b] = [1 if attributes[name] else 0 for name in names]


def _attach_mirror(slave: SbwSlave) -> _Mirror | None:
    """Give the FMU's shim a mirror of the slave's Real inputs and outputs; None if there is no
    shim to take it (a host that loads pythonfmu's own binary, the builder, a unit test)."""
    if not slave._sbw_wrapped or not slave.resources or os.environ.get(FAST_PATH_ENV, "") == "0":
        return None
    library = Path(slave.resources).parent / "binaries" / "linux64" / f"{type(slave).__name__}.so"
    if not library.is_file():
        return None
    try:
        attach = ctypes.CDLL(str(library)).sbw_shim_attach  # the shim is loaded: the same handle
    except (OSError, AttributeError):
        return None
    attach.argtypes, attach.restype = [ctypes.c_void_p], ctypes.c_int
    mirror = _Mirror(slave)
    return mirror if attach(ctypes.addressof(mirror.block)) == 1 else None


_BATCH_CACHE_SIZE = 256
"""Most lists of value references a slave remembers as checked (per type, get and set)."""


def _fetcher(names: Sequence[str]) -> Callable[[Any], tuple]:
    """A function that returns the attributes ``names`` of an object as a tuple."""
    if not names:
        return lambda obj: ()
    if len(names) == 1:
        one = operator.attrgetter(names[0])
        return lambda obj: (one(obj),)
    return operator.attrgetter(*names)


def _fmi_call(where: str) -> Callable[[F], F]:
    """Decorate a method the C++ wrapper calls: every failure is logged, then raised."""

    def decorate(method: F) -> F:
        @functools.wraps(method)
        def call(self: SbwSlave, *args: Any) -> Any:
            try:
                return method(self, *args)
            except FmuCallError as exc:
                raise self._report(where, exc) from None
            except Exception as exc:  # noqa: BLE001 - a bug here must not take the host down
                raise self._report(where, FmuCallError(describe_exception(exc))) from None

        return call  # type: ignore[return-value]

    return decorate


@dataclass
class VariableInfo:
    """What the base class knows about one registered variable beyond pythonfmu's record."""

    name: str
    kind: type  # float, int, bool or str
    causality: str  # "parameter", "input" or "output"
    unit: str
    depends_on: tuple[str, ...] = ()


#: Attributes that are FMI plumbing, not model state: never saved in, or restored from, a state.
PLUMBING = frozenset(
    {
        "vars", "log_queue", "instance_name", "resources", "visible", "guid",
        "author", "license", "version", "copyright", "modelName", "description",
        "default_experiment", "_sbw_info", "_sbw_by_name", "_sbw_define_error", "_sbw_fresh",
        "_sbw_wrapped", "_sbw_cache", "_sbw_mirror",
    }
)


class SbwSlave(Fmi2Slave):
    """Base class of the bench's FMUs; see the module docstring.

    Class attributes a subclass may set: ``description``, ``author``, ``license``, ``version``,
    ``copyright`` and ``default_experiment``.
    """

    author = "SBW test bench"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        # Never raise from here: a failing constructor can take the host down. Remember the
        # failure instead; every later call then logs it and fails.
        self._sbw_define_error: str | None = None
        self._sbw_info: dict[str, VariableInfo] = {}
        self._sbw_by_name: dict[str, Any] = {}
        self._sbw_fresh: dict[str, Any] | None = None
        # The C++ wrapper passes a 'logger' argument; the builder and unit tests do not.
        self._sbw_wrapped = "logger" in kwargs
        try:
            super().__init__(**kwargs)
        except Exception as exc:  # noqa: BLE001 - anything at all must be caught here
            self.vars = {}
            self.log_queue = []
            self.instance_name = str(kwargs.get("instance_name", "?"))
            self.resources = kwargs.get("resources")
            self._sbw_define_error = f"pythonfmu initialisation failed: {exc!r}"
        self._sbw_time = 0.0
        self._sbw_initialized = False
        self._sbw_error: str | None = None
        if self._sbw_define_error is None:
            try:
                self.define_variables()
            except Exception as exc:  # noqa: BLE001
                self._sbw_define_error = f"define_variables failed: {describe_exception(exc)}"
        if self._sbw_define_error is not None:
            self.log(f"{self.instance_name}: {self._sbw_define_error}", Fmi2Status.error)
        self._dedupe_sys_path()
        try:
            self._sbw_fresh = self._snapshot()
        except Exception as exc:  # noqa: BLE001
            self._sbw_define_error = f"cannot copy the fresh state: {describe_exception(exc)}"
        self._sbw_mirror: _Mirror | None = None
        if self._sbw_define_error is None:
            try:
                self._sbw_mirror = _attach_mirror(self)
            except Exception as exc:  # noqa: BLE001 - no fast path then, never a failure
                self.log(f"{self.instance_name}: no fast path for Real values: {describe_exception(exc)}",
                         Fmi2Status.warning)

    # --- hooks for subclasses --------------------------------------------------------------

    def define_variables(self) -> None:
        """Register every variable (``add_parameter``, ``add_input``, ``add_output``).

        Runs in the constructor, so it must not need numpy or other third-party packages.
        """

    def initialize_model(self) -> None:
        """Build parameters (:meth:`collect`) and model state; called at exitInitializationMode.

        May raise ParameterError, ValueError or ImportError: the call then fails with a logged
        message. Initial output values are computed from parameters only (see ``depends_on``).
        """

    def step_model(self, current_time: float, step_size: float) -> None:
        """Advance the model from ``current_time`` by ``step_size``; set the output attributes."""
        raise NotImplementedError(f"{type(self).__name__} must implement step_model")

    # --- registration ----------------------------------------------------------------------

    def add_parameter(self, name: str, default: Any, unit: str, description: str) -> None:
        """Register a fixed parameter, stored as attribute ``self.<name>``.

        The FMI type follows ``type(default)``: float -> Real, int -> Integer, bool -> Boolean,
        str -> String.
        """
        self._add(name, default, unit, description, "parameter")

    def add_input(self, name: str, start: Any, unit: str, description: str) -> None:
        """Register an input (Real: continuous; Integer, Boolean, String: discrete)."""
        self._add(name, start, unit, description, "input")

    def add_output(
        self,
        name: str,
        start: Any,
        unit: str,
        description: str,
        depends_on: Sequence[str] = (),
    ) -> None:
        """Register an output (``initial="calculated"``), worth ``start`` until the first step.

        Outputs are computed in ``do_step`` only, so by default they have no direct feedthrough
        (``dependencies=""``). Name the inputs in ``depends_on`` if an output depends on them
        within the same communication point.
        """
        self._add(name, start, unit, description, "output", tuple(depends_on))

    def add_parameters_from(self, cls: type, prefix: str = "") -> None:
        """Register one parameter per :func:`sbw_common.params.quantity` field of ``cls``.

        Names are ``prefix + field``; default, unit and meaning come from the field; the allowed
        range is appended to the description.
        """
        from sbw_common.params import allowed_range, parameter_fields

        for field in parameter_fields(cls):
            default = field.default
            if field.type in (float, "float") and type(default) is int:
                default = float(default)
            meta = field.metadata
            doc = f"{meta['doc']} (allowed {allowed_range(meta)})"
            self.add_parameter(prefix + field.name, default, meta["unit"], doc)

    def collect(self, cls: type, prefix: str = "") -> Any:
        """Build ``cls`` from the current parameter values ``self.<prefix + field>``.

        Raises ParameterError naming ``prefix + field`` and its allowed range.
        """
        from sbw_common.params import from_mapping, parameter_fields

        values = {prefix + f.name: getattr(self, prefix + f.name) for f in parameter_fields(cls)}
        return from_mapping(cls, values, prefix)

    def _add(
        self,
        name: str,
        value: Any,
        unit: str,
        description: str,
        causality: str,
        depends_on: tuple[str, ...] = (),
    ) -> None:
        if not _NAME.match(name):
            raise ValueError(f"variable name {name!r} must be a Python identifier (snake_case)")
        if name in self._sbw_info or name in PLUMBING or name.startswith("_"):
            raise ValueError(f"variable name {name!r} is already used or reserved")
        kind = _kind_of(value, name)
        unit = unit or ""
        if kind is float and unit not in ("", "-"):
            unit_exponents(unit)  # unknown unit -> ValueError now, i.e. at build time
        discrete = Fmi2Variability.discrete
        variability = {
            "parameter": Fmi2Variability.fixed,
            "input": Fmi2Variability.continuous if kind is float else discrete,
            "output": Fmi2Variability.continuous if kind is float else discrete,
        }[causality]
        initial = Fmi2Initial.calculated if causality == "output" else None
        var_cls = {float: Real, int: Integer, bool: Boolean, str: String}[kind]
        if kind is int and unit not in _DIMENSIONLESS:
            description = f"{description} [{unit}]"  # FMI 2.0 Integer has no unit attribute
        setattr(self, name, kind(value))
        var = var_cls(
            name,
            causality=Fmi2Causality[causality],
            description=description,
            variability=variability,
            initial=initial,
        )
        self.register_variable(var, nested=False)
        self._sbw_info[name] = VariableInfo(name, kind, causality, unit, depends_on)
        self._sbw_by_name[name] = var

    # --- FMI calls -------------------------------------------------------------------------

    @_fmi_call("fmi2SetupExperiment")
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self._check_usable()
        if not math.isfinite(start_time):
            raise FmuCallError(f"start time {start_time!r} is not finite")
        self._sbw_time = float(start_time)

    @_fmi_call("fmi2EnterInitializationMode")
    def enter_initialization_mode(self) -> None:
        self._check_usable()

    @_fmi_call("fmi2ExitInitializationMode")
    def exit_initialization_mode(self) -> None:
        self._check_usable()
        try:
            self.initialize_model()
        except Exception as exc:  # noqa: BLE001
            raise FmuCallError(f"initialization failed: {describe_exception(exc)}") from None
        self._check_outputs()
        self._sbw_initialized = True
        self._mirror_on()

    @_fmi_call("fmi2DoStep")
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._sbw_error is not None or self._sbw_define_error is not None:
            self._check_usable()
        mirror = self._sbw_mirror
        if mirror is not None and mirror.block.fast:
            mirror.pull(self)
        if not self._sbw_initialized:
            raise FmuCallError("called before fmi2ExitInitializationMode succeeded", sticky=False)
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise FmuCallError(f"communication step size {step_size!r} must be finite and > 0")
        expected = self._sbw_time
        if not math.isfinite(current_time) or abs(current_time - expected) > 1e-9 * max(
            1.0, abs(expected)
        ):
            raise FmuCallError(
                f"communication point {current_time!r} does not match the end of the last "
                f"step {expected!r} (restore an FMU state to go back in time)"
            )
        try:
            self.step_model(current_time, step_size)
        except Exception as exc:  # noqa: BLE001
            message = f"step at t={current_time!r} failed: {describe_exception(exc)}"
            raise FmuCallError(message) from None
        # the outputs checked (finite) and, with the fast path on, shared in one pass
        if mirror is None or not mirror.block.fast or not mirror.push_outputs(self):
            self._check_outputs(current_time)
        self._sbw_time = current_time + step_size
        return True

    @_fmi_call("fmi2Terminate")
    def terminate(self) -> None:
        pass

    @_fmi_call("fmi2Reset")
    def reset(self) -> None:
        """Back to the freshly instantiated state (pythonfmu 0.7.0's C++ re-creates us instead)."""
        self._check_usable(after_error=True)
        self._restore(self._sbw_fresh)

    # --- getters and setters ---------------------------------------------------------------

    @_fmi_call("fmi2GetReal")
    def get_real(self, vrs: list[int]) -> list[float]:
        return self._get(vrs, float)

    @_fmi_call("fmi2GetInteger")
    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get(vrs, int)

    @_fmi_call("fmi2GetBoolean")
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, bool)

    @_fmi_call("fmi2GetString")
    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, str)

    @_fmi_call("fmi2SetReal")
    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set(vrs, values, float)

    @_fmi_call("fmi2SetInteger")
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, values, int)

    @_fmi_call("fmi2SetBoolean")
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, values, bool)

    @_fmi_call("fmi2SetString")
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set(vrs, values, str)

    def _variable(self, vr: Any, kind: type) -> Any:
        var = self.vars.get(vr) if isinstance(vr, int) else None
        if var is None:
            raise FmuCallError(
                f"unknown value reference {vr!r} (valid: 0..{len(self.vars) - 1})", sticky=False
            )
        info = self._sbw_info[var.name]
        if info.kind is not kind:
            raise FmuCallError(
                f"value reference {vr} ({var.name!r}) is a {info.kind.__name__}, "
                f"not a {kind.__name__}",
                sticky=False,
            )
        return var

    def _lookups(self) -> dict[str, Any]:
        """Per-instance caches of what never changes after the variables are registered: the
        names behind checked (value reference, type) pairs and the Real outputs (every get, set
        and step used to walk the variable tables)."""
        cache = self.__dict__.get("_sbw_cache")
        if cache is None:
            outputs = tuple(n for n, i in self._sbw_info.items() if i.causality == "output" and i.kind is float)
            cache = self.__dict__["_sbw_cache"] = {
                "outputs": outputs, "fetch_outputs": _fetcher(outputs), "names": {}, "get": {}, "set": {},
            }
        return cache

    def _name(self, vr: Any, kind: type) -> str:
        names = self._lookups()["names"]
        try:
            return names[vr, kind]
        except (KeyError, TypeError):
            name = self._variable(vr, kind).name  # raises for an unknown reference or a wrong type
            if type(vr) is int:
                names[vr, kind] = name
            return name

    def _get(self, vrs: Iterable[int], kind: type) -> list[Any]:
        # The C++ wrapper reads exactly nvr items from the returned list without checking them
        # (a short list or a wrong type leaves garbage and a pending Python error): always
        # return a full list of the right type, or raise.
        self._check_usable(after_error=True)  # FMI allows getting values after an error
        self._mirror_pull()
        # Fast path: a list of references seen before (a master asks for the same batch every
        # step) has its names checked once and fetched by one operator.attrgetter.
        gets = self._lookups()["get"]
        try:
            key = (kind, *vrs)
            fetch = gets.get(key)
        except TypeError:  # an unhashable reference: the slow path names it
            fetch = key = None
        if fetch is not None:
            try:
                return list(map(kind, fetch(self)))
            except Exception:  # noqa: BLE001, S110 - the slow path below says which variable
                pass
        values = self._get_each(vrs, kind)
        if key is not None and all(type(vr) is int for vr in vrs):
            if len(gets) >= _BATCH_CACHE_SIZE:
                gets.clear()
            gets[key] = _fetcher([self._name(vr, kind) for vr in vrs])
        return values

    def _get_each(self, vrs: Iterable[int], kind: type) -> list[Any]:
        values = []
        for vr in vrs:
            name = self._name(vr, kind)
            try:
                values.append(kind(getattr(self, name)))
            except Exception as exc:  # noqa: BLE001
                raise FmuCallError(f"cannot read {name!r}: {describe_exception(exc)}") from None
        return values

    def _set(self, vrs: Sequence[int], values: Sequence[Any], kind: type) -> None:
        self._check_usable()
        if len(vrs) != len(values):
            raise FmuCallError(f"{len(vrs)} references but {len(values)} values", sticky=False)
        mirror = self._sbw_mirror
        if mirror is not None and mirror.block.fast:  # the other inputs' latest values first
            mirror.pull(self)
        try:
            self._set_checked(vrs, values, kind)
        finally:
            if mirror is not None and mirror.block.fast:
                mirror.push_inputs(self)

    def _set_checked(self, vrs: Sequence[int], values: Sequence[Any], kind: type) -> None:
        # Fast path: a list of references already checked in this phase (before or after
        # initialisation: parameters become fixed) is set without checking it again.
        sets = self._lookups()["set"]
        try:
            key = (kind, self._sbw_initialized, *vrs)
            names = sets.get(key)
        except TypeError:
            names = key = None
        if names is not None:
            for name, value in zip(names, map(kind, values), strict=True):
                setattr(self, name, value)
            return
        self._set_each(vrs, values, kind)
        if key is not None and all(type(vr) is int for vr in vrs):
            if len(sets) >= _BATCH_CACHE_SIZE:
                sets.clear()
            sets[key] = tuple(self._name(vr, kind) for vr in vrs)

    def _set_each(self, vrs: Sequence[int], values: Sequence[Any], kind: type) -> None:
        for vr, value in zip(vrs, values, strict=True):
            name = self._name(vr, kind)
            causality = self._sbw_info[name].causality
            if causality == "output":
                raise FmuCallError(f"{name!r} is an output and cannot be set", sticky=False)
            if causality == "parameter" and self._sbw_initialized:
                raise FmuCallError(f"parameter {name!r} is fixed after initialization",
                                   sticky=False)
            setattr(self, name, kind(value))

    # --- FMU state -------------------------------------------------------------------------

    def _memo(self) -> dict[int, Any]:
        # Keep references to the slave itself and its plumbing as they are: a model object that
        # holds self.log, say, must not drag a copy of the whole slave into the state.
        memo: dict[int, Any] = {id(self): self}
        for name in PLUMBING:
            if name in self.__dict__:
                memo[id(self.__dict__[name])] = self.__dict__[name]
        return memo

    def _snapshot(self) -> dict[str, Any]:
        self._mirror_pull()
        state = {k: v for k, v in self.__dict__.items() if k not in PLUMBING}
        return copy.deepcopy(state, self._memo())

    def _restore(self, state: Any) -> None:
        if isinstance(state, BrokenState):
            raise FmuCallError(f"this FMU state could not be serialized: {state.reason}",
                               sticky=False)
        if not isinstance(state, dict) or "_sbw_time" not in state:
            raise FmuCallError(f"not an FMU state of this model: {type(state).__name__}",
                               sticky=False)
        restored = copy.deepcopy(state, self._memo())  # the saved state stays reusable
        for name in [k for k in self.__dict__ if k not in PLUMBING and k not in restored]:
            del self.__dict__[name]
        self.__dict__.update(restored)
        self._mirror_on()

    @_fmi_call("fmi2GetFMUstate")
    def _get_fmu_state(self) -> dict[str, Any]:
        self._check_usable(after_error=True)
        try:
            return self._snapshot()
        except Exception as exc:  # noqa: BLE001
            raise FmuCallError(f"cannot copy the state: {describe_exception(exc)}",
                               sticky=False) from None

    @_fmi_call("fmi2SetFMUstate")
    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        self._check_usable(after_error=True)  # restoring a good state clears an error
        try:
            self._restore(state)
        except FmuCallError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise FmuCallError(f"cannot restore the state: {describe_exception(exc)}") from None

    # The wrapper calls these two on the class, so they cannot log or balance references (see
    # _fmi_call): they never raise. A state that cannot be pickled becomes a BrokenState whose
    # reason is logged when it is restored. The host is trusted: it runs this code anyway.
    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        try:
            return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001
            return pickle.dumps(BrokenState(f"pickling failed: {describe_exception(exc)}"))

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> Any:
        try:
            return pickle.loads(state)  # noqa: S301 - bytes made by _fmu_state_to_bytes
        except Exception as exc:  # noqa: BLE001
            return BrokenState(f"unpickling failed: {describe_exception(exc)}")

    # --- errors ----------------------------------------------------------------------------

    def _report(self, where: str, error: FmuCallError) -> FmuCallError:
        """Log a failed call at fmi2Error and prepare the wrapper for the exception."""
        text = f"{self.instance_name}: {where}: {error}"
        if error.sticky:
            self._sbw_error = text
            self._mirror_on()  # off: every later call takes the checked path
        self.log(text, Fmi2Status.error)
        if self._sbw_wrapped and _WRAPPER_STEALS_REFERENCES:
            # pythonfmu 0.7.0's handle_py_exception drops one reference each to the instance,
            # its class and its log queue without owning them; after a couple of failed calls
            # they are freed while in use and the host dies (SIGSEGV). Give it the references.
            for obj in (self, type(self), self.log_queue):
                _py_incref(obj)
        return FmuCallError(text, sticky=error.sticky)

    def _check_usable(self, after_error: bool = False) -> None:
        if self._sbw_define_error is not None:
            raise FmuCallError(f"this FMU could not be instantiated: {self._sbw_define_error}",
                               sticky=False)
        if self._sbw_error is not None and not after_error:
            raise FmuCallError(f"an earlier call failed ({self._sbw_error}); reset the FMU",
                               sticky=False)

    def _mirror_pull(self) -> None:
        """The inputs the shim has set into the attributes (if the fast path is on)."""
        mirror = self.__dict__.get("_sbw_mirror")
        if mirror is not None and mirror.block.fast:
            mirror.pull(self)

    def _mirror_on(self) -> None:
        """Switch the shim's fast path on when this slave is initialised and without error
        (its values written there first), off otherwise."""
        mirror = self.__dict__.get("_sbw_mirror")
        if mirror is None:
            return
        on = self._sbw_initialized and self._sbw_error is None and self._sbw_define_error is None
        on = on and mirror.push_outputs(self)  # a non-finite output: the checked path reports it
        if on:
            mirror.push_inputs(self)
        mirror.block.fast = 1 if on else 0

    def _check_outputs(self, step_time: float | None = None) -> None:
        """Every Real output is a finite number, or FmuCallError naming the first that is not
        (``step_time``: the step it came from, for the message)."""
        try:
            if all(map(math.isfinite, self._lookups()["fetch_outputs"](self))):
                return
        except TypeError:  # not a number: named below
            pass
        when = "" if step_time is None else f" after the step at t={step_time!r}"
        for name in self._lookups()["outputs"]:
            value = getattr(self, name)
            try:
                finite = math.isfinite(value)
            except TypeError:
                finite = False
            if not finite:
                raise FmuCallError(f"output {name!r} is {value!r}{when}")

    def _dedupe_sys_path(self) -> None:
        # The wrapper inserts the resources folder into sys.path on every instantiation.
        if not self.resources or sys.path.count(self.resources) < 2:
            return
        first = sys.path.index(self.resources)
        sys.path[first + 1:] = [p for p in sys.path[first + 1:] if p != self.resources]

    # --- model description -----------------------------------------------------------------

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """The modelDescription, with units, InitialUnknowns, dependencies and a stable GUID."""
        if self._sbw_define_error is not None:
            raise RuntimeError(f"{type(self).__name__}: {self._sbw_define_error}")
        options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
        options.update(model_options or {})
        root = super().to_xml(options)
        root.set("guid", self._stable_guid())
        epoch = os.environ.get("SOURCE_DATE_EPOCH")
        if epoch is not None:
            import datetime

            date = datetime.datetime.fromtimestamp(int(epoch), datetime.UTC)
            root.set("generationDateAndTime", date.isoformat(timespec="seconds"))

        units = sorted({i.unit for i in self._sbw_info.values() if i.kind is float and i.unit})
        if units:
            unit_defs = Element("UnitDefinitions")
            for unit in units:
                unit_defs.append(unit_element(unit))
            position = list(root).index(root.find("CoSimulation")) + 1
            root.insert(position, unit_defs)

        index = {}
        for i, node in enumerate(root.find("ModelVariables"), start=1):
            name = node.get("name")
            index[name] = i
            info = self._sbw_info[name]
            real = node.find("Real")
            if info.kind is float and info.unit:
                real.set("unit", info.unit)
            if real is not None and real.get("start") is not None:
                # pythonfmu writes '{:.16g}', which does not round-trip every double
                real.set("start", repr(float(getattr(self, name))))

        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [i for i in self._sbw_info.values() if i.causality == "output"]
        parameters = [index[i.name] for i in self._sbw_info.values() if i.causality == "parameter"]
        if outputs:
            outputs_node = SubElement(structure, "Outputs")
            initial_node = Element("InitialUnknowns")
            for info in outputs:
                inputs = []
                for dep in info.depends_on:
                    if dep not in self._sbw_info or self._sbw_info[dep].causality != "input":
                        raise ValueError(f"output {info.name!r} depends_on {dep!r}, not an input")
                    inputs.append(index[dep])
                SubElement(outputs_node, "Unknown", index=str(index[info.name]),
                           dependencies=" ".join(map(str, sorted(inputs))))
                # Initial values come from the parameters (and the declared inputs).
                deps = sorted(parameters + inputs)
                SubElement(initial_node, "Unknown", index=str(index[info.name]),
                           dependencies=" ".join(map(str, deps)))
            structure.append(initial_node)
        return root

    def _stable_guid(self) -> str:
        """A GUID from the model's sources, so an unchanged FMU keeps its GUID across builds."""
        digest = hashlib.sha256(type(self).__name__.encode())
        root = Path(self.resources) if self.resources else None
        if root is not None and root.is_dir():
            for path in sorted(root.rglob("*")):
                # compiled extensions are left out: their sources (.c) are bundled and hashed,
                # and the binaries' bytes change with the build directory (debug info)
                if (path.is_file() and "__pycache__" not in path.parts
                        and path.suffix not in (".pyc", ".so", ".pyd")):
                    digest.update(path.relative_to(root).as_posix().encode())
                    digest.update(path.read_bytes())
        else:
            import inspect

            digest.update(inspect.getsource(type(self)).encode())
        for info in self._sbw_info.values():
            digest.update(repr(dataclasses.astuple(info)).encode())
        return str(uuid.UUID(bytes=digest.digest()[:16], version=4))


def _kind_of(value: Any, name: str) -> type:
    for kind in (bool, int, float, str):  # bool first: bool is an int
        if isinstance(value, kind):
            return kind
    raise TypeError(f"variable {name!r}: default {value!r} is not a float, int, bool or str")


def describe_exception(exc: BaseException) -> str:
    """A one-line message for the FMI log; names the package of an ImportError."""
    if isinstance(exc, ImportError):
        package = (getattr(exc, "name", None) or "?").split(".")[0]
        return f"missing Python package '{package}': {exc}"
    return f"{type(exc).__name__}: {exc}"
