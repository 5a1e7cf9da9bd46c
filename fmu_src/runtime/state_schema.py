"""The declared dynamic state of an FMU: what its serialized state holds, checked as a whole.

An FMU class declares in ``state_schema`` the attributes its model keeps (what
:meth:`~fmu_src.runtime.slave_base.SbwSlave.initialize_model` builds) and, inside each, the fields that
change as the model runs: its dynamic state, each field with its type, shape and range. A
serialized state holds the FMI flags, the variables and these fields, nothing else. What a model
derives from its parameters (constants, tables, the road, compiled kernels, the factors cached
for the last step size) is not in it: reading a state rebuilds the model from the state's
parameters, as ``fmi2ExitInitializationMode`` does, and fills in only the declared fields, each
checked (:meth:`Spec.restore`). So a state is data: a field the class does not declare, a
missing one, one of another type, shape or class, or out of its range, refuses the whole state
with a message naming it.

The specs: :class:`Real`, :class:`Integer`, :class:`Flag`, :class:`Text`, :class:`Maybe`,
:class:`Items` (lists and tuples), :class:`Array` (numpy arrays), :class:`Generator` (numpy's
PCG64 generator) and :class:`Fields` (an object of the model, filled in place, or built anew
from its owner's parameters and the restored values). Nodes are those of
:mod:`fmu_src.runtime.fmu_state` (plain JSON values and one-key objects), so a state written here
decodes there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from fmu_src.runtime.fmu_state import DTYPES, StateFormatError

INT32 = (-(2**31), 2**31 - 1)
"""The range of an FMI 2.0 Integer (a C int)."""
_U128 = 2**128


def _kind(node: Any) -> str:
    """What a node is, for messages: a plain type, or the node's tag, as words."""
    if type(node) is dict and len(node) == 1:
        words = {"L": "a list", "T": "a tuple", "D": "a dict", "A": "a numpy array", "G": "a random generator",
                 "O": "an object"}
        return words.get(next(iter(node)), "an unknown node")
    return {type(None): "null", bool: "a bool", int: "an int", float: "a float", str: "a str"}.get(
        type(node), "an unknown node")


def _bound(value: float) -> str:
    return repr(value) if math.isfinite(value) else ("-inf" if value < 0 else "inf")


class Spec:
    """One value of a state: how it is written (:meth:`encode`) and read back (:meth:`restore`)."""

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        """The node of ``value`` (numpy arrays append their bytes to ``blob``).

        Raises TypeError naming ``path`` if ``value`` is not of this spec: the schema does not
        describe the model (a bug, found when a state is written)."""
        raise NotImplementedError

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        """The value of ``node``, checked. ``template`` is what the rebuilt model holds at this
        place, ``owner`` the object (or the instance) that holds it.

        Raises StateFormatError naming ``path``."""
        raise NotImplementedError

    def _mismatch(self, value: Any, path: str) -> TypeError:
        return TypeError(f"{path}: a {type(value).__name__} where the state schema declares {self}")


class _Plain(Spec):
    """A JSON scalar of exactly the Python type ``plain`` (``word``: what it is, in messages)."""

    plain: type = object
    word = "a value"

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        if type(value) is not self.plain:
            raise self._mismatch(value, path)
        return value

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        if type(node) is not self.plain:
            raise StateFormatError(f"{path} is {_kind(node)}, not {self.word}")
        self.check(node, path)
        return node

    def check(self, value: Any, path: str) -> None:
        """Raise StateFormatError naming ``path`` if ``value`` (of the right type) is not allowed."""


class Real(_Plain):
    """A Python float in ``[low, high]`` (``low_open``/``high_open``: the end excluded); finite
    unless ``finite=False`` (then any float, NaN and infinities included)."""

    plain, word = float, "a float"

    def __init__(self, low: float = -math.inf, high: float = math.inf, *, low_open: bool = False,
                 high_open: bool = False, finite: bool = True) -> None:
        self.low, self.high, self.low_open, self.high_open = low, high, low_open, high_open
        self.finite = finite

    def __repr__(self) -> str:
        return f"a finite float in {self.allowed()}" if self.finite else "a float"

    def allowed(self) -> str:
        """The allowed range, as the parameters' messages write it: ``"(0.0, 1.0]"``."""
        left = "(" if self.low_open or self.low == -math.inf else "["
        right = ")" if self.high_open or self.high == math.inf else "]"
        return f"{left}{_bound(self.low)}, {_bound(self.high)}{right}"

    def check(self, value: Any, path: str) -> None:
        if not self.finite:
            return
        if not math.isfinite(value):
            raise StateFormatError(f"{path} = {value!r} is not finite")
        below = value <= self.low if self.low_open else value < self.low
        above = value >= self.high if self.high_open else value > self.high
        if below or above:
            raise StateFormatError(f"{path} = {value!r} is invalid: allowed {self.allowed()}")


class Integer(_Plain):
    """A Python int (not a bool) in ``[low, high]``."""

    plain, word = int, "an int"

    def __init__(self, low: int, high: int) -> None:
        self.low, self.high = low, high

    def __repr__(self) -> str:
        return f"an int in [{self.low}, {self.high}]"

    def check(self, value: Any, path: str) -> None:
        if not self.low <= value <= self.high:
            raise StateFormatError(f"{path} = {value!r} is invalid: allowed [{self.low}, {self.high}]")


class Flag(_Plain):
    """A bool."""

    plain, word = bool, "a bool"

    def __repr__(self) -> str:
        return "a bool"


class Text(_Plain):
    """A str that a C string can carry (UTF-8, no NUL); one of ``choices`` if given."""

    plain, word = str, "a str"

    def __init__(self, choices: Iterable[str] | None = None) -> None:
        self.choices = None if choices is None else tuple(choices)

    def __repr__(self) -> str:
        return "a str" if self.choices is None else f"one of {self.choices}"

    def check(self, value: Any, path: str) -> None:
        if "\x00" in value:
            raise StateFormatError(f"{path} holds a NUL character (no C string can)")
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise StateFormatError(f"{path} is not valid UTF-8 (a lone surrogate)") from None
        if self.choices is not None and value not in self.choices:
            raise StateFormatError(f"{path} = {value!r} is not one of {self.choices}")


class Maybe(Spec):
    """None, or a value of ``spec``."""

    def __init__(self, spec: Spec) -> None:
        self.spec = spec

    def __repr__(self) -> str:
        return f"None or {self.spec!r}"

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        return None if value is None else self.spec.encode(value, blob, path)

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        return None if node is None else self.spec.restore(node, template, owner, blob, path)


class Items(Spec):
    """A list (or, ``kind=tuple``, a tuple) of values of ``item``: exactly ``length`` of them,
    at most ``at_most``, or (neither given) as many as the rebuilt model holds there."""

    def __init__(self, item: Spec, length: int | None = None, *, at_most: int | None = None,
                 kind: type = list) -> None:
        self.item, self.length, self.at_most, self.kind = item, length, at_most, kind

    def __repr__(self) -> str:
        return f"a {self.kind.__name__} of {self.item!r}"

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        if type(value) is not self.kind:
            raise self._mismatch(value, path)
        tag = "L" if self.kind is list else "T"
        return {tag: [self.item.encode(v, blob, f"{path}[{i}]") for i, v in enumerate(value)]}

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        tag = "L" if self.kind is list else "T"
        if type(node) is not dict or set(node) != {tag}:
            raise StateFormatError(f"{path} is {_kind(node)}, not a {self.kind.__name__}")
        body = node[tag]
        if self.at_most is not None:
            if len(body) > self.at_most:
                raise StateFormatError(f"{path} has {len(body)} items, at most {self.at_most} allowed")
        else:
            length = self.length if self.length is not None else len(template or ())
            if len(body) != length:
                raise StateFormatError(f"{path} has {len(body)} items, not {length}")
        items = template if type(template) is self.kind and len(template) == len(body) else None
        return self.kind(self.item.restore(v, items[i] if items else None, owner, blob, f"{path}[{i}]")
                         for i, v in enumerate(body))


class Array(Spec):
    """A numpy array of dtype ``dtype`` (a numpy dtype string, e.g. ``"<f8"``) and ``shape``,
    every element finite if it is a float."""

    def __init__(self, dtype: str, shape: tuple[int, ...]) -> None:
        if dtype not in DTYPES:
            raise ValueError(f"dtype {dtype!r} is not one a state can hold: {sorted(DTYPES)}")
        self.dtype, self.shape = dtype, tuple(shape)

    def __repr__(self) -> str:
        return f"a {self.dtype} array of shape {self.shape}"

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        import numpy as np

        if type(value) is not np.ndarray or value.dtype.str != self.dtype or value.shape != self.shape:
            raise self._mismatch(value, path)
        offset = len(blob)
        blob += np.ascontiguousarray(value).tobytes()
        return {"A": [self.dtype, list(self.shape), offset]}

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        import numpy as np

        if type(node) is not dict or set(node) != {"A"}:
            raise StateFormatError(f"{path} is {_kind(node)}, not a numpy array")
        dtype, shape, offset = node["A"]  # (the decoder checked the node's grammar and bounds)
        if dtype != self.dtype or tuple(shape) != self.shape:
            raise StateFormatError(f"{path} is a {dtype} array of shape {tuple(shape)}, not {self!r}")
        count = math.prod(self.shape)
        array = np.frombuffer(blob, dtype=np.dtype(dtype), count=count, offset=offset).reshape(self.shape).copy()
        if array.dtype.kind in "fc" and not np.isfinite(array).all():
            raise StateFormatError(f"{path} holds a value that is not finite")
        return array


class Generator(Spec):
    """A numpy random Generator on a PCG64 bit generator (``numpy.random.default_rng``'s): its
    128-bit state and odd increment, and the cached half word."""

    def __repr__(self) -> str:
        return "a PCG64 random generator"

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        import numpy as np

        if type(value) is not np.random.Generator or type(value.bit_generator) is not np.random.PCG64:
            raise self._mismatch(value, path)
        s = value.bit_generator.state
        words = [["state", s["state"]["state"]], ["inc", s["state"]["inc"]]]
        return {"G": ["PCG64", {"D": [["bit_generator", "PCG64"], ["state", {"D": words}],
                                      ["has_uint32", s["has_uint32"]], ["uinteger", s["uinteger"]]]}]}

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        import numpy as np

        if type(node) is not dict or set(node) != {"G"}:
            raise StateFormatError(f"{path} is {_kind(node)}, not a random generator")
        name, body = node["G"]
        if name != "PCG64":
            raise StateFormatError(f"{path} is a {name!r} generator, not a PCG64 one")
        outer = _entries(body, {"bit_generator", "state", "has_uint32", "uinteger"}, path)
        words = _entries(outer["state"], {"state", "inc"}, f"{path}.state")
        if outer["bit_generator"] != "PCG64":
            raise StateFormatError(f"{path}.bit_generator is {outer['bit_generator']!r}, not 'PCG64'")
        for key, value, high in (("state.state", words["state"], _U128), ("state.inc", words["inc"], _U128),
                                 ("has_uint32", outer["has_uint32"], 2), ("uinteger", outer["uinteger"], 2**32)):
            if type(value) is not int or not 0 <= value < high:
                raise StateFormatError(f"{path}.{key} = {value!r} is invalid: allowed an int in [0, {high})")
        if words["inc"] % 2 == 0:
            raise StateFormatError(f"{path}.state.inc is even (no PCG64 state)")
        generator = template if type(template) is np.random.Generator and \
            type(template.bit_generator) is np.random.PCG64 else np.random.Generator(np.random.PCG64())
        generator.bit_generator.state = {"bit_generator": "PCG64", "state": dict(words),
                                         "has_uint32": outer["has_uint32"], "uinteger": outer["uinteger"]}
        return generator


def _entries(node: Any, keys: set[str], path: str) -> dict[str, Any]:
    """A dict node with exactly the string keys ``keys``, as a dict of nodes."""
    if type(node) is not dict or set(node) != {"D"}:
        raise StateFormatError(f"{path} is {_kind(node)}, not a dict")
    entries = {}
    for key, value in node["D"]:
        if type(key) is not str or key in entries:
            raise StateFormatError(f"{path} has a key {key!r} twice or not a string")
        entries[key] = value
    if set(entries) != keys:
        raise StateFormatError(f"{path} has the keys {sorted(entries)}, not {sorted(keys)}")
    return entries


class Fields(Spec):
    """An object of class ``qualname`` (``"module:QualName"``) of the model, of which the state
    holds the fields ``fields``; its other fields are derived from the parameters.

    ``optional``: fields the object has only after a certain point (set by a step, not by the
    constructor): a state may lack them. ``build(owner, values)``: make the object anew from its
    owner's parameters and the restored ``values`` (for one the model builds lazily, or whose
    derived fields follow from a restored one); without it the rebuilt model's object is filled
    in place. ``check(obj)``: a message if the restored fields do not fit together (else None).
    """

    def __init__(self, qualname: str, fields: Mapping[str, Spec], *, optional: Iterable[str] = (),
                 build: Callable[[Any, dict[str, Any]], Any] | None = None,
                 check: Callable[[Any], str | None] | None = None) -> None:
        self.qualname, self.fields = qualname, dict(fields)
        self.optional = frozenset(optional)
        self.build, self.check = build, check
        if not self.optional <= set(self.fields):
            raise ValueError(f"{qualname}: optional fields {sorted(self.optional - set(self.fields))} "
                             "are not declared")

    def __repr__(self) -> str:
        return f"a {self.qualname}"

    def encode(self, value: Any, blob: bytearray, path: str) -> Any:
        cls = type(value)
        if f"{cls.__module__}:{cls.__qualname__}" != self.qualname:
            raise self._mismatch(value, path)
        fields = {}
        held = vars(value)
        for name, spec in self.fields.items():
            if name in held:
                fields[name] = spec.encode(held[name], blob, f"{path}.{name}")
            elif name not in self.optional:
                raise TypeError(f"{path}: a {self.qualname} without its field {name!r}")
        return {"O": [self.qualname, fields]}

    def restore(self, node: Any, template: Any, owner: Any, blob: bytes, path: str) -> Any:
        if type(node) is not dict or set(node) != {"O"}:
            raise StateFormatError(f"{path} is {_kind(node)}, not a {self.qualname}")
        qualname, fields = node["O"]
        if qualname != self.qualname:
            raise StateFormatError(f"{path} is a {qualname} in the state, not a {self.qualname}")
        unknown = sorted(set(fields) - set(self.fields))
        if unknown:
            raise StateFormatError(
                f"{path}.{unknown[0]} is not part of the state (a {self.qualname}'s state is "
                f"{sorted(self.fields)}; the rest is derived from the parameters)")
        missing = sorted(set(self.fields) - set(fields) - self.optional)
        if missing:
            raise StateFormatError(f"{path} lacks the field {missing[0]!r}")
        if self.build is None:
            cls = type(template)
            if template is None or f"{cls.__module__}:{cls.__qualname__}" != self.qualname:
                what = "nothing" if template is None else f"a {cls.__module__}:{cls.__qualname__}"
                raise StateFormatError(f"{path}: a {self.qualname} in the state, {what} in the model "
                                       "its parameters build")
            held = vars(template)
        else:
            held = {}  # built anew: no template (its derived fields would be stale)
        values = {name: spec.restore(fields[name], held.get(name), template, blob, f"{path}.{name}")
                  for name, spec in self.fields.items() if name in fields}
        if self.build is None:
            target = template
        else:
            try:
                target = self.build(owner, values)
            except (ValueError, ArithmeticError) as exc:
                raise StateFormatError(f"{path}: cannot be built from these values: {exc}") from None
        for name in self.optional - set(values):
            vars(target).pop(name, None)
        vars(target).update(values)
        problem = self.check(target) if self.check is not None else None
        if problem:
            raise StateFormatError(f"{path}: {problem}")
        return target


# --- the state of model parts that several FMUs share -----------------------------------------

NORMAL_DRAWS_BLOCK = 1024
"""The block of :class:`vehicle_models.sensors.NormalDraws` (its constructor's default)."""


def _draws_fit(draws: Any) -> str | None:
    if len(draws._values) not in (0, draws.block):
        return f"{len(draws._values)} drawn values, not 0 or the block of {draws.block}"
    if draws._next > len(draws._values):
        return f"the next draw {draws._next} is past the {len(draws._values)} drawn values"
    return None


NORMAL_DRAWS = Fields(
    "vehicle_models.sensors:NormalDraws",
    {"rng": Generator(), "_values": Items(Real(), at_most=NORMAL_DRAWS_BLOCK),
     "_next": Integer(0, NORMAL_DRAWS_BLOCK)},
    check=_draws_fit,
)
"""A block of standard-normal draws (:class:`vehicle_models.sensors.NormalDraws`): the
generator, the block drawn from it and the position in the block."""
