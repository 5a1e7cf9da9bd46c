"""Getting and setting an FMU's values by value reference: checked once per batch, then fast.

A master asks for the same list of references every step, so a list seen before has its names
checked once and is fetched by one ``operator.attrgetter``. A set call is all or nothing: every
reference, causality and value is checked before the first is set.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from fmu_src.runtime.fast_path import fetcher
from fmu_src.runtime.variables import describe_exception

_BATCH_CACHE_SIZE = 256
"""Most lists of value references a slave remembers as checked (per type, get and set)."""


class SlaveCallError(RuntimeError):
    """An FMI call the slave fails (inside the FMU): raised through pythonfmu's wrapper, which
    reports fmi2Error to the host. (The host's side of a failed call is the harness's
    :class:`sim_harness.cosim.instances.InstanceCallError`.)"""


def _unsigned(vr: Any) -> Any:
    """A value reference as the host meant it (the wrapper passes them as signed ints)."""
    return vr % (1 << 32) if type(vr) is int and vr < 0 else vr


class ValueAccess:
    """The value access of :class:`~fmu_src.runtime.slave_base.SbwSlave` (a mixin: it needs the slave's
    variables, FMI state and fast-path mirror)."""

    vars: dict[int, Any]
    __dict__: dict[str, Any]

    def _lookups(self) -> dict[str, Any]:
        """Per-instance caches of what never changes after the variables are registered: the
        names behind checked (value reference, type) pairs and the Real outputs."""
        cache = self.__dict__.get("_sbw_cache")
        if cache is None:
            outputs = tuple(n for n, i in self._sbw_info.items() if i.causality == "output" and i.kind is float)
            cache = self.__dict__["_sbw_cache"] = {
                "outputs": outputs, "fetch_outputs": fetcher(outputs), "names": {}, "get": {}, "set": {},
            }
        return cache

    def _name(self, vr: Any, kind: type) -> str:
        names = self._lookups()["names"]
        try:
            return names[vr, kind]
        except (KeyError, TypeError):
            var = self.vars.get(vr) if isinstance(vr, int) else None
            if var is None:
                raise SlaveCallError(f"unknown value reference {_unsigned(vr)!r} "
                                   f"(valid: 0..{len(self.vars) - 1})") from None
            info = self._sbw_info[var.name]
            if info.kind is not kind:
                raise SlaveCallError(f"value reference {vr} ({var.name!r}) is a "
                                   f"{info.kind.__name__}, not a {kind.__name__}") from None
            if type(vr) is int:
                names[vr, kind] = var.name
            return var.name

    def _get(self, vrs: Iterable[int], kind: type) -> list[Any]:
        # The C++ wrapper reads exactly nvr items from the returned list without checking them:
        # always return a full list of the right type, or raise. A list of references seen
        # before (a master asks for the same batch every step) is fetched by one attrgetter.
        self._mirror_pull()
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
        values = []
        for vr in vrs:
            name = self._name(vr, kind)
            try:
                values.append(kind(getattr(self, name)))
            except Exception as exc:  # noqa: BLE001
                raise SlaveCallError(f"cannot read {name!r}: {describe_exception(exc)}") from None
        if key is not None and all(type(vr) is int for vr in vrs):
            if len(gets) >= _BATCH_CACHE_SIZE:
                gets.clear()
            gets[key] = fetcher([self._name(vr, kind) for vr in vrs])
        return values

    def _set(self, vrs: Sequence[int], values: Sequence[Any], kind: type) -> None:
        """Set all the values, or none: every reference and value is checked first."""
        if len(vrs) != len(values):
            raise SlaveCallError(f"{len(vrs)} references but {len(values)} values")
        sets = self._lookups()["set"]
        try:  # a list of references already checked in this phase (parameters become fixed)
            key = (kind, self._sbw_initialized, *vrs)
            names = sets.get(key)
        except TypeError:
            names = key = None
        if names is None:
            names = tuple(self._settable(vr, kind) for vr in vrs)
            if key is not None and all(type(vr) is int for vr in vrs):
                if len(sets) >= _BATCH_CACHE_SIZE:
                    sets.clear()
                sets[key] = names
        try:
            converted = list(map(kind, values))
        except (TypeError, ValueError) as exc:
            raise SlaveCallError(f"a value is not a {kind.__name__}: {exc}") from None
        if kind is str:
            self._check_lengths(names, converted)
        mirror = self._sbw_mirror
        if mirror is not None and mirror.on:  # the other inputs' latest values first
            mirror.pull(self)
        for name, value in zip(names, converted, strict=True):
            setattr(self, name, value)
        if mirror is not None and mirror.on:
            mirror.push_inputs(self)

    def _check_lengths(self, names: Sequence[str], values: Sequence[str]) -> None:
        """Every string fits the native twin's capacity (``max_string_bytes``, in UTF-8), or
        SlaveCallError worded as the native FMU's."""
        most = self.max_string_bytes
        for name, value in zip(names, values, strict=True):
            if len(value) > most // 4 and len(value.encode("utf-8", "surrogatepass")) > most:
                raise SlaveCallError(f"the string for {name!r} has {len(value.encode('utf-8', 'surrogatepass'))} "
                                   f"bytes: allowed at most {most}")

    def _settable(self, vr: Any, kind: type) -> str:
        name = self._name(vr, kind)
        causality = self._sbw_info[name].causality
        if causality == "output":
            raise SlaveCallError(f"{name!r} is an output and cannot be set")
        if causality == "parameter" and self._sbw_state not in ("instantiated", "initializationMode"):
            raise SlaveCallError(f"parameter {name!r} is fixed after initialization "
                               f"(this instance is in the state {self._sbw_state})")
        return name
