"""Base class of every project FMU: a :class:`pythonfmu.Fmi2Slave` that a host cannot break.

A subclass registers its variables in :meth:`SbwSlave.define_variables`, builds its model in
:meth:`SbwSlave.initialize_model` and advances it in :meth:`SbwSlave.step_model`. This class
does the FMI plumbing:

- **The FMI 2.0 call sequence.** Every call checks that the co-simulation state chart allows it
  in the instance's state (:data:`ALLOWED`); one outside it fails with a message naming the
  function and the state. Any failed call puts the instance in the state *error*, from which
  only getters, FMU states, reset and free are allowed (the standard's rule for fmi2Error).
- **Failures are messages, never crashes**: the constructor never raises; a bad value
  reference, parameter, package, step or a NaN output becomes a logged error naming it and a
  failed call. A set call is all or nothing. A step longer than :attr:`SbwSlave.max_step_size`
  is refused.
- **FMU states** hold every instance attribute (random generators, matrices, model objects),
  deep-copied, so a restored state reproduces a run bit for bit. A serialized state
  (:mod:`fmu_src.runtime.fmu_state`, which never runs code) holds the FMI flags, the variables and the
  dynamic state the class declares in :attr:`SbwSlave.state_schema` (:mod:`fmu_src.runtime.state_schema`),
  nothing else: reading one rebuilds the model from its parameters and fills that in, every value
  checked. A state that does not fit is refused with fmi2Error and changes nothing, not even the
  instance's FMI state.
- The modelDescription is completed by :mod:`fmu_src.runtime.model_description` (units,
  dependencies, a stable GUID); Real and Boolean inputs and outputs are served by the C shim's
  fast path (:mod:`fmu_src.runtime.fast_path`); what pythonfmu 0.7.0 gets wrong is worked around in
  :mod:`fmu_src.runtime.pythonfmu_070`.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Mapping
from typing import Any, TypeVar
from xml.etree.ElementTree import Element

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from fmu_src.runtime import fmu_state, model_description, pythonfmu_070
from fmu_src.runtime.fast_path import Mirror, link
from fmu_src.runtime.state_schema import INT32, Flag, Integer, Maybe, Real, Spec, Text
from fmu_src.runtime.values import SlaveCallError, ValueAccess
from fmu_src.runtime.variables import PLUMBING, Registration, VariableInfo, describe_exception

__all__ = ["ALLOWED", "PLUMBING", "STATES", "SbwSlave", "SlaveCallError", "VariableInfo",
           "describe_exception"]

F = TypeVar("F", bound=Callable[..., Any])

# The states of FMI 2.0's co-simulation state chart this FMU can be in (it never returns
# fmi2Pending, so never stepInProgress or stepCanceled).
INSTANTIATED, INITIALIZATION, STEP_COMPLETE = "instantiated", "initializationMode", "stepComplete"
STEP_FAILED, TERMINATED, ERROR = "stepFailed", "terminated", "error"
STATES = (INSTANTIATED, INITIALIZATION, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR)
_READABLE = frozenset({INITIALIZATION, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR})
_WRITABLE = frozenset({INSTANTIATED, INITIALIZATION, STEP_COMPLETE})
#: The states in which the standard's state chart allows each call.
ALLOWED: dict[str, frozenset[str]] = {
    "fmi2SetupExperiment": frozenset({INSTANTIATED}),
    "fmi2EnterInitializationMode": frozenset({INSTANTIATED}),
    "fmi2ExitInitializationMode": frozenset({INITIALIZATION}),
    "fmi2DoStep": frozenset({STEP_COMPLETE}),
    "fmi2Terminate": frozenset({STEP_COMPLETE, STEP_FAILED}),
    "fmi2Reset": frozenset(STATES),
    "fmi2GetFMUstate": frozenset(STATES),
    "fmi2SetFMUstate": frozenset(STATES),
    **{f"fmi2Get{t}": _READABLE for t in ("Real", "Integer", "Boolean", "String")},
    **{f"fmi2Set{t}": _WRITABLE for t in ("Real", "Integer", "Boolean", "String")},
}
_DO_STEP_ALLOWED = ALLOWED["fmi2DoStep"]
_INF = math.inf
_AFTER_INITIALIZATION = frozenset({STEP_COMPLETE, STEP_FAILED, TERMINATED})
#: The FMI flags of an instance, as a serialized state holds them.
FLAGS: dict[str, Spec] = {"_sbw_time": Real(), "_sbw_initialized": Flag(), "_sbw_state": Text(STATES),
                          "_sbw_error": Maybe(Text())}

_nextafter = math.nextafter
#: The communication point of a step must be the end of the last one within an absolute
#: TIME_TOLERANCE seconds, plus TIME_ULPS spacings of doubles at that time (the rounding of a
#: host that counts t = t0 + k h, a few ulps: nothing where a double resolves a nanosecond, that
#: is below 2**23 s, 97 days).
TIME_TOLERANCE = 1e-9
TIME_ULPS = 4.0
#: A step must span at least this many spacings of doubles at its time, so that t + h advances
#: by h to 0.4 %: a 1 ms step needs |t| < 2**35 s (1000 years), a 1 s step |t| < 2**45 s.
STEP_ULPS = 256.0


def time_spacing(t: float) -> float:
    """The spacing of doubles at ``t`` (math.ulp for every finite t but the largest, where it is
    inf: worded so that the native FMUs compute the same double with C's nextafter)."""
    return math.nextafter(abs(t), _INF) - abs(t)


class SavedState:
    """An FMU state in memory (``fmi2GetFMUstate``): the instance's attributes, deep-copied, and
    its variables' records (shared, never changed), which say how a variable is serialized."""

    def __init__(self, attributes: dict[str, Any], model: str, guid: str,
                 info: Mapping[str, VariableInfo] | None = None) -> None:
        self.attributes, self.model, self.guid, self.info = attributes, model, guid, info or {}


class BrokenState:
    """Stands in for a state that could not be (de)serialised; restoring it fails with ``reason``."""

    def __init__(self, reason: str) -> None:
        self.reason = reason


class StateRefusedError(SlaveCallError):
    """An FMU state that does not fit the instance: fmi2SetFMUstate fails and leaves the instance
    as it was, its FMI state included (as the native FMU's refused serialized state does)."""


def variable_spec(info: VariableInfo) -> Spec:
    """What a state may hold for a variable: what fmi2Set<Type> can set (a C double, int,
    fmi2Boolean or string), and for a Real output a finite number (every step checks it)."""
    if info.kind is float:
        return Real() if info.causality == "output" else Real(finite=False)
    if info.kind is int:
        return Integer(*INT32)
    return Flag() if info.kind is bool else Text()


def _fmi_call(where: str) -> Callable[[F], F]:
    """Decorate a method the wrapper calls: the state chart is checked, every failure logged,
    the instance put in the state *error*, and the failure raised."""
    allowed = ALLOWED[where]

    def decorate(method: F) -> F:
        @functools.wraps(method)
        def call(self: SbwSlave, *args: Any) -> Any:
            try:
                if self._sbw_state not in allowed:
                    raise SlaveCallError(self._refusal(where))
                return method(self, *args)
            except StateRefusedError as exc:
                raise self._report(where, exc, enter_error=False) from None
            except SlaveCallError as exc:
                raise self._report(where, exc) from None
            except Exception as exc:  # noqa: BLE001 - a bug here must not take the host down
                raise self._report(where, SlaveCallError(describe_exception(exc))) from None
            except BaseException as exc:  # KeyboardInterrupt, SystemExit: fails the call, raised on
                self._report(where, _interrupted(exc))
                raise

        return call  # type: ignore[return-value]

    return decorate


def _interrupted(exc: BaseException) -> SlaveCallError:
    """What is logged for a call that a KeyboardInterrupt (or SystemExit) ended."""
    return SlaveCallError(f"interrupted by {type(exc).__name__}")


class SbwSlave(Registration, ValueAccess, Fmi2Slave):
    """Base class of the bench's FMUs; see the module docstring.

    Class attributes a subclass may set: ``description``, ``author``, ``license``, ``version``,
    ``copyright``, ``default_experiment`` and ``max_step_size``.
    """

    author = "SBW test bench"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)
    #: The longest communication step (s) fmi2DoStep accepts: it bounds the work of one call.
    max_step_size = 1.0
    #: The dynamic state of the model's attributes (see :mod:`fmu_src.runtime.state_schema`): what a
    #: serialized state holds besides the FMI flags and the variables. Attributes it does not
    #: name are derived from the parameters (rebuilt by :meth:`initialize_model` when a state is
    #: read). None: the class declares none, and its states cannot be serialized.
    state_schema: Mapping[str, Spec] | None = None

    def __init__(self, **kwargs: Any) -> None:
        # Never raise from here: a failing constructor can take the host down. Remember the
        # failure instead; the instance is then in the state error from the start.
        if "logger" in kwargs:
            pythonfmu_070.release_loader_leaks()
        self._sbw_define_error: str | None = None
        self._sbw_info: dict[str, VariableInfo] = {}
        self._sbw_by_name: dict[str, Any] = {}
        self._sbw_fresh: dict[str, Any] | None = None
        self._sbw_guid: str | None = None
        # The C++ wrapper passes a 'logger' argument; the builder and unit tests do not.
        self._sbw_wrapped = "logger" in kwargs
        try:
            super().__init__(**kwargs)
        except Exception as exc:  # noqa: BLE001 - anything at all must be caught here
            self.vars, self.log_queue = {}, []
            self.instance_name = str(kwargs.get("instance_name", "?"))
            self.resources = kwargs.get("resources")
            self._sbw_define_error = f"pythonfmu initialisation failed: {exc!r}"
        self._sbw_time = 0.0
        self._sbw_initialized = False
        self._sbw_state = INSTANTIATED
        self._sbw_error: str | None = None
        if self._sbw_define_error is None:
            try:
                self.define_variables()
            except Exception as exc:  # noqa: BLE001
                self._sbw_define_error = f"define_variables failed: {describe_exception(exc)}"
        pythonfmu_070.dedupe_sys_path(self.resources)
        try:
            self._sbw_fresh = self._snapshot()
        except Exception as exc:  # noqa: BLE001
            self._sbw_define_error = f"cannot copy the fresh state: {describe_exception(exc)}"
        self._sbw_mirror: Mirror | None = None
        self._sbw_shim_holds = False
        if self._sbw_define_error is not None:
            self._sbw_state = ERROR
            self._sbw_error = f"this FMU could not be instantiated: {self._sbw_define_error}"
            self.log(f"{self.instance_name}: {self._sbw_define_error}", Fmi2Status.error)
        try:
            shim_link = link(self, self._no_fast_path, fast=self._sbw_define_error is None)
        except Exception as exc:  # noqa: BLE001 - no link then, never a failure
            shim_link = None
            self._no_fast_path(exc)
        if shim_link is not None:  # the shim holds our references, and serves the mirror
            self._sbw_shim_holds, self._sbw_mirror = True, shim_link.mirror

    def _no_fast_path(self, exc: Exception) -> None:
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

    # --- FMI calls -------------------------------------------------------------------------

    @_fmi_call("fmi2SetupExperiment")
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        if not math.isfinite(start_time):
            raise SlaveCallError(f"start time {start_time!r} is not finite")
        spacing = time_spacing(start_time)
        if not self.max_step_size >= STEP_ULPS * spacing:
            raise SlaveCallError(f"start time {start_time!r} s is too far from t = 0: doubles there are {spacing!r} s "
                               f"apart, and no step of at most {self.max_step_size!r} s (max_step_size) spans "
                               f"{STEP_ULPS:g} of them")
        self._sbw_time = float(start_time)

    @_fmi_call("fmi2EnterInitializationMode")
    def enter_initialization_mode(self) -> None:
        self._sbw_state = INITIALIZATION

    @_fmi_call("fmi2ExitInitializationMode")
    def exit_initialization_mode(self) -> None:
        try:
            self.initialize_model()
        except Exception as exc:  # noqa: BLE001
            raise SlaveCallError(f"initialization failed: {describe_exception(exc)}") from None
        self._check_outputs()
        self._sbw_initialized = True
        self._sbw_state = STEP_COMPLETE
        self._mirror_on()

    # fmi2DoStep, the one call of every step that always enters Python, does what _fmi_call
    # does (the state chart's table, the same reports) in its own body: one Python frame less.
    def do_step(self, current_time: float, step_size: float) -> bool:
        try:
            if self._sbw_state not in _DO_STEP_ALLOWED:
                raise SlaveCallError(self._refusal("fmi2DoStep"))
            mirror = self._sbw_mirror
            fast = mirror is not None and mirror.on
            if fast:
                pull = mirror.pull  # (a function the mirror holds: called as one, not as a method)
                pull(self)
            # A NaN fails every comparison, so these checks also refuse a NaN (or an infinite)
            # step size and communication point.
            if not 0.0 < step_size <= self.max_step_size or step_size == _INF:
                raise SlaveCallError(f"communication step size {step_size!r} s must be > 0 and at most "
                                   f"{self.max_step_size!r} s (max_step_size, the bound on one step)")
            expected = self._sbw_time
            scale = abs(expected)  # (time_spacing inline: one call less per step)
            if current_time != expected or not step_size >= STEP_ULPS * (_nextafter(scale, _INF) - scale):
                self._check_time(current_time, expected, step_size)
            try:
                self.step_model(current_time, step_size)
            except Exception as exc:  # noqa: BLE001
                message = f"step at t={current_time!r} failed: {describe_exception(exc)}"
                raise SlaveCallError(message) from None
            # the outputs checked (finite) and, with the fast path on, shared in one pass
            if fast:
                push_outputs = mirror.push_outputs
                fast = push_outputs(self)
            if not fast:
                self._check_outputs(current_time)
            self._sbw_time = current_time + step_size
            return True
        except SlaveCallError as exc:
            raise self._report("fmi2DoStep", exc) from None
        except Exception as exc:  # noqa: BLE001 - a bug here must not take the host down
            raise self._report("fmi2DoStep", SlaveCallError(describe_exception(exc))) from None
        except BaseException as exc:  # KeyboardInterrupt, SystemExit: fails the call, raised on
            self._report("fmi2DoStep", _interrupted(exc))
            raise

    @staticmethod
    def _check_time(current_time: float, expected: float, step_size: float) -> None:
        """The step advances the time by ``step_size`` (see STEP_ULPS) and starts at the end of
        the last one (TIME_TOLERANCE), or SlaveCallError."""
        spacing = time_spacing(expected)
        if not step_size >= STEP_ULPS * spacing:
            raise SlaveCallError(
                f"communication step size {step_size!r} s cannot advance the time {expected!r} s: doubles "
                f"there are {spacing!r} s apart and a step must span at least {STEP_ULPS:g} of them "
                f"({STEP_ULPS * spacing!r} s); start nearer t = 0")
        tolerance = TIME_TOLERANCE + TIME_ULPS * spacing
        if not -tolerance <= current_time - expected <= tolerance:
            raise SlaveCallError(
                f"communication point {current_time!r} does not match the end of the last step "
                f"{expected!r} within {tolerance!r} s (restore an FMU state to go back in time)")

    @_fmi_call("fmi2Terminate")
    def terminate(self) -> None:
        self._sbw_state = TERMINATED
        self._mirror_on()

    @_fmi_call("fmi2Reset")
    def reset(self) -> None:
        """Back to the freshly instantiated state (pythonfmu 0.7.0's C++ re-creates us instead)."""
        self._replace(copy.deepcopy(self._sbw_fresh, self._memo()))

    # --- getters and setters ---------------------------------------------------------------

    @_fmi_call("fmi2GetReal")
    def get_real(self, vrs: list[int]) -> list[float]:
        return self._get(vrs, float)

    @_fmi_call("fmi2GetInteger")
    def get_integer(self, vrs: list[int]) -> list[int]:
        values = self._get(vrs, int)
        for vr, value in zip(vrs, values, strict=True):  # the wrapper would truncate it silently
            if not INT32[0] <= value <= INT32[1]:
                raise SlaveCallError(f"{self._name(vr, int)!r} is {value}, outside the range of an "
                                   f"fmi2Integer [{INT32[0]}, {INT32[1]}]")
        return values

    @_fmi_call("fmi2GetBoolean")
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, bool)

    @_fmi_call("fmi2GetString")
    def get_string(self, vrs: list[int]) -> list[str]:
        values = self._get(vrs, str)
        for vr, value in zip(vrs, values, strict=True):  # the wrapper encodes it unchecked: a crash
            try:
                value.encode("utf-8")
            except UnicodeEncodeError as exc:
                raise SlaveCallError(f"{self._name(vr, str)!r} holds text that cannot be UTF-8 "
                                   f"({exc.reason} at index {exc.start})") from None
        return values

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

    def _replace(self, attributes: dict[str, Any]) -> None:
        """Make ``attributes`` the instance's (its plumbing stays)."""
        for name in [k for k in self.__dict__ if k not in PLUMBING and k not in attributes]:
            del self.__dict__[name]
        self.__dict__.update(attributes)
        self._mirror_on()

    def _guid(self) -> str:
        if self._sbw_guid is None:
            self._sbw_guid = (model_description.guid_of_unzipped(self.resources)
                              or model_description.stable_guid(self))
        return self._sbw_guid

    @_fmi_call("fmi2GetFMUstate")
    def _get_fmu_state(self) -> SavedState:
        try:
            return SavedState(self._snapshot(), type(self).__name__, self._guid(), self._sbw_info)
        except Exception as exc:  # noqa: BLE001
            raise SlaveCallError(f"cannot copy the state: {describe_exception(exc)}") from None

    @_fmi_call("fmi2SetFMUstate")
    def _set_fmu_state(self, state: Any) -> None:
        # Everything is checked, and a deserialized state built aside, before the instance is
        # touched: a refusal (StateRefusedError) leaves it as it was.
        if isinstance(state, BrokenState):
            raise StateRefusedError(f"cannot restore this FMU state: {state.reason}")
        if isinstance(state, fmu_state.Decoded):
            self._check_identity(state.model, state.guid)
            try:
                attributes = self._rebuild(state)
            except fmu_state.StateFormatError as exc:
                raise StateRefusedError(f"refused the deserialized state: {exc}") from None
            except Exception as exc:  # noqa: BLE001 - a state nobody foresaw: still refused, nothing changed
                raise StateRefusedError(f"refused the deserialized state: {describe_exception(exc)}") from None
            self._replace(attributes)
            return
        if not isinstance(state, SavedState):
            raise StateRefusedError(f"not an FMU state of this model: {type(state).__name__}")
        self._check_identity(state.model, state.guid)
        self._replace(copy.deepcopy(state.attributes, self._memo()))  # the state stays reusable

    def _check_identity(self, model: str, guid: str) -> None:
        if model != type(self).__name__:
            raise StateRefusedError(f"a state of model {model!r}, not of {type(self).__name__!r}")
        if guid != self._guid():
            raise StateRefusedError(f"a state of {model} with GUID {guid}, but this FMU's GUID is "
                                    f"{self._guid()} (another build of the model)")

    def _rebuild(self, state: fmu_state.Decoded) -> dict[str, Any]:
        """The attributes a deserialized state describes, built on a copy of this instance
        (which is not touched): its flags and variables are checked as fmi2Set<Type> would take
        them, the model is rebuilt from its parameters (checked as at initialization) and the
        declared dynamic state (:attr:`state_schema`) filled in, every field checked."""
        schema = self.state_schema
        if schema is None:
            raise fmu_state.StateFormatError(f"{type(self).__name__} declares no state schema")
        nodes = fmu_state.top_level_nodes(state)
        specs = {**FLAGS, **{name: variable_spec(info) for name, info in self._sbw_info.items()}}
        unknown = [name for name in nodes if name not in specs and name not in schema]
        if unknown:
            raise fmu_state.StateFormatError(
                f"it holds {unknown[0]!r}, which is not part of a {type(self).__name__} state (that is "
                f"the FMI flags, the variables and {', '.join(schema) or 'nothing else'})")
        missing = [name for name in specs if name not in nodes]
        if missing:
            raise fmu_state.StateFormatError(f"it lacks {missing[0]!r}")
        values = {name: spec.restore(nodes[name], None, None, state.blob, name) for name, spec in specs.items()}
        self._check_flags(values)
        clone = object.__new__(type(self))
        clone.__dict__.update({k: v for k, v in self.__dict__.items() if k in PLUMBING})
        clone.__dict__.update(copy.deepcopy(self._sbw_fresh, self._memo()))
        clone.__dict__.update(values)
        if values["_sbw_initialized"]:
            try:
                clone.initialize_model()
            except Exception as exc:  # noqa: BLE001
                raise fmu_state.StateFormatError(
                    f"its parameters do not build the model: {describe_exception(exc)}") from None
            clone.__dict__.update(values)  # (initialize_model sets the outputs' initial values)
        for name, spec in schema.items():
            built = clone.__dict__.get(name)
            if name not in nodes:
                if built is not None:
                    raise fmu_state.StateFormatError(f"it lacks {name!r}")
                continue
            if not values["_sbw_initialized"]:
                raise fmu_state.StateFormatError(
                    f"it holds {name!r}, but a state before initialization holds only the FMI flags and "
                    "the variables")
            clone.__dict__[name] = spec.restore(nodes[name], built, clone, state.blob, name)
        return {k: v for k, v in clone.__dict__.items() if k not in PLUMBING}

    @staticmethod
    def _check_flags(values: dict[str, Any]) -> None:
        """The FMI flags of a state fit together: a state after initialization is initialized, one
        before it is not, and the instance has an error message exactly in the state error."""
        fmi_state, initialized = values["_sbw_state"], values["_sbw_initialized"]
        if fmi_state in _AFTER_INITIALIZATION and not initialized:
            raise fmu_state.StateFormatError(f"its FMI state is {fmi_state}, but it is not initialized")
        if fmi_state in (INSTANTIATED, INITIALIZATION) and initialized:
            raise fmu_state.StateFormatError(f"its FMI state is {fmi_state}, but it is initialized")
        if (values["_sbw_error"] is None) != (fmi_state != ERROR):
            raise fmu_state.StateFormatError("it has an error message in a state other than error, or "
                                             "none in the state error")

    # The wrapper calls these two on the class (no instance to log to), so they never raise: a
    # state that cannot be written or read becomes a BrokenState, reported when it is restored.
    # Behind the shim, bytes with a bad header never get here: fmi2DeSerializeFMUstate refuses
    # them with a message.
    @classmethod
    def _fmu_state_to_bytes(cls, state: SavedState) -> bytes:
        try:
            return fmu_state.frame(*cls._state_tree(state), state.model, state.guid)
        except Exception as exc:  # noqa: BLE001
            broken = {"D": [["_sbw_broken", f"serializing failed: {describe_exception(exc)}"]]}
            return fmu_state.frame(broken, b"", getattr(state, "model", cls.__name__), getattr(state, "guid", ""))

    @classmethod
    def _state_tree(cls, state: SavedState) -> tuple[Any, bytes]:
        """The tree and array bytes of a serialized state: the flags, the variables and the
        attributes of :attr:`state_schema`, in the instance's order."""
        schema = cls.state_schema
        if schema is None:
            raise TypeError(f"{cls.__name__} declares no state_schema: its states cannot be serialized")
        blob = bytearray()
        entries = []
        for name, value in state.attributes.items():
            info = state.info.get(name)
            spec = FLAGS.get(name) or (variable_spec(info) if info is not None else schema.get(name))
            if spec is not None:
                entries.append([name, spec.encode(value, blob, name)])
        return {"D": entries}, bytes(blob)

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes) -> Any:
        try:
            decoded = fmu_state.decode(data, cls.__name__)
            broken = fmu_state.top_level_nodes(decoded).get("_sbw_broken")
            return BrokenState(broken) if isinstance(broken, str) else decoded
        except Exception as exc:  # noqa: BLE001
            return BrokenState(str(exc))

    # --- errors ----------------------------------------------------------------------------

    def _refusal(self, where: str) -> str:
        allowed = ", ".join(s for s in STATES if s in ALLOWED[where])
        text = f"not allowed in the state {self._sbw_state} (allowed in: {allowed})"
        if self._sbw_state == ERROR and self._sbw_error:
            text += f"; the instance failed earlier ({self._sbw_error}): reset it or restore a state"
        return text

    def _report(self, where: str, error: SlaveCallError, enter_error: bool = True) -> SlaveCallError:
        """Log a failed call at fmi2Error, enter the state error (unless not ``enter_error``: a
        refusal that changed nothing), and prepare the wrapper."""
        text = f"{self.instance_name}: {where}: {error}"
        if enter_error:
            if self._sbw_state != ERROR:
                self._sbw_state, self._sbw_error = ERROR, text
            self._mirror_on()  # off: every later call takes the checked path
        self.log(text, Fmi2Status.error)
        pythonfmu_070.balance_exception_references(self)
        return SlaveCallError(text)

    def _mirror_pull(self) -> None:
        """The inputs the shim has set into the attributes (if the fast path is on)."""
        mirror = self.__dict__.get("_sbw_mirror")
        if mirror is not None and mirror.on:
            mirror.pull(self)

    def _mirror_on(self) -> None:
        """Switch the shim's fast path on in the state stepComplete (the values written there
        first), off otherwise."""
        mirror = self.__dict__.get("_sbw_mirror")
        if mirror is None:
            return
        on = self._sbw_state == STEP_COMPLETE and mirror.push_outputs(self)  # non-finite: off
        if on:
            mirror.push_inputs(self)
        mirror.switch(on)

    def _check_outputs(self, step_time: float | None = None) -> None:
        """Every Real output is a finite number, or SlaveCallError naming the first that is not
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
                raise SlaveCallError(f"output {name!r} is {value!r}{when}")

    # --- model description -----------------------------------------------------------------

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """The modelDescription, with units, InitialUnknowns, dependencies and a stable GUID."""
        if self._sbw_define_error is not None:
            raise RuntimeError(f"{type(self).__name__}: {self._sbw_define_error}")
        options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": self.state_schema is not None}
        options.update(model_options or {})
        state, self._sbw_state = self._sbw_state, INITIALIZATION  # pythonfmu reads the starts
        try:
            return model_description.complete(self, super().to_xml(options))
        finally:
            self._sbw_state = state

