"""Registration of an FMU's variables: what :class:`~fmu_src.runtime.slave_base.SbwSlave` knows about
each parameter, input and output beyond pythonfmu's record (:class:`VariableInfo`)."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Variability, Integer, Real, String

from fmu_src.runtime.units import unit_exponents

_DIMENSIONLESS = ("", "1", "-")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*$")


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
        "_sbw_wrapped", "_sbw_cache", "_sbw_mirror", "_sbw_guid", "_sbw_shim_holds",
    }
)


#: Lower bounds the FMUs declare tighter than their parameter dataclass does, per dataclass
#: ("module.Class"): the smallest physically meaningful value, closed, where the dataclass's
#: open bound at 0 lets a denormal such as 5e-324 through to a model that then fails every step
#: ("not finite"). Only the estimator's are here: its package, sbw_estimator, stays as
#: calibrated; the plant declares its own in vehicle_models. The native FMUs' tables take them
#: from here too (fmu_src/native/variable_table.py).
FMU_LOWER_BOUNDS: dict[str, dict[str, float]] = {
    "sbw_estimator.params.EstimatorParameters": {
        "mass": 1.0,  # kg: a 1:10 model car
        "yaw_inertia": 0.01,  # kg.m2: the same
        "roll_frequency": 0.1,  # Hz: body roll of a road vehicle is 1-3 Hz
        "observer_bandwidth": 0.1,  # rad/s: a 10 s observer time constant
        "model_trail": 1e-4,  # m: a tenth of a millimetre of trail
    },
}


def fmu_metadata(cls: Any) -> list[tuple[Any, dict[str, Any]]]:
    """(field, metadata) of every :func:`sbw_common.params.quantity` field of ``cls`` (a
    dataclass or an instance of one) with the FMU's lower bounds of :data:`FMU_LOWER_BOUNDS`."""
    from sbw_common.params import parameter_fields

    kind = cls if isinstance(cls, type) else type(cls)
    bounds = FMU_LOWER_BOUNDS.get(f"{kind.__module__}.{kind.__qualname__}", {})
    out = []
    for field in parameter_fields(cls):
        meta = dict(field.metadata)
        if field.name in bounds:
            meta.update(low=bounds[field.name], low_open=False)
        out.append((field, meta))
    return out


class Registration:
    """The registration methods of :class:`~fmu_src.runtime.slave_base.SbwSlave` (a mixin: it needs
    pythonfmu's ``register_variable`` and the slave's ``_sbw_info`` and ``_sbw_by_name``)."""

    _sbw_info: dict[str, VariableInfo]
    _sbw_by_name: dict[str, Any]
    #: The most bytes (UTF-8) of a String value, as the native twin's capacity without its NUL:
    #: a longer string is refused by fmi2SetString.
    max_string_bytes = 1023
    #: Checks of String parameters beyond their type, by variable name: ``rule(name, value)``
    #: raises ParameterError (run after the ranges, before the dataclass is built).
    string_rules: dict[str, Any] = {}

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

    def add_parameters_from(self, cls: type, prefix: str = "", *, skip: tuple[str, ...] = (),
                            only: tuple[str, ...] | None = None) -> None:
        """Register one parameter per :func:`sbw_common.params.quantity` field of ``cls`` (in the
        fields' order; none of ``skip``; with ``only``, those fields in its order).

        Names are ``prefix + field``; default, unit and meaning come from the field; the allowed
        range is appended to the description.
        """
        from sbw_common.params import allowed_range

        fields = [(f, m) for f, m in fmu_metadata(cls) if f.name not in skip]
        if only is not None:
            by_name = {f.name: (f, m) for f, m in fields}
            fields = [by_name[name] for name in only]
        for field, meta in fields:
            default = field.default
            if field.type in (float, "float") and type(default) is int:
                default = float(default)
            if field.type in (str, "str") and meta.get("choices") is None:
                rule = self.string_rules.get(prefix + field.name)
                allowed = getattr(rule, "allowed", None) or f"a string of at most {self.max_string_bytes} bytes"
            else:
                allowed = allowed_range(meta)
            doc = f"{meta['doc']} (allowed {allowed})"
            self.add_parameter(prefix + field.name, default, meta["unit"], doc)

    def collect(self, cls: type, prefix: str = "", replaced: Mapping[str, Any] | None = None) -> Any:
        """Build ``cls`` from the current parameter values ``self.<prefix + field>``, or from
        ``replaced[prefix + field]`` where it has one (a value the FMU derived otherwise).

        Raises ParameterError naming ``prefix + field`` and its allowed range.
        """
        from sbw_common.params import check_value, from_mapping

        fields = fmu_metadata(cls)
        values = {prefix + f.name: getattr(self, prefix + f.name) for f, _ in fields}
        values.update(replaced or {})
        # the FMU's own bounds and string rules, in the native twin's order: every range, then the
        # strings (then the dataclass's own checks, which the values then pass up to its cross rules)
        for f, meta in fields:
            check_value(prefix + f.name, values[prefix + f.name], meta)
        for f, _ in fields:
            rule = self.string_rules.get(prefix + f.name)
            if rule is not None:
                rule(prefix + f.name, values[prefix + f.name])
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
