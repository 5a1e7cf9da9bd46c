"""The serialized FMU state: a versioned, self-describing byte format that can never run code.

``fmi2SerializeFMUstate`` writes, and ``fmi2DeSerializeFMUstate`` reads (all integers little
endian)::

    offset  size  field
    0       8     magic b"SBWSTATE"
    8       4     format version (uint32), FORMAT_VERSION
    12      4     length of the model identifier (uint32), at most 256
    16      4     length of the GUID (uint32), at most 256
    20      8     length of the payload (uint64), at most MAX_PAYLOAD
    28      4     CRC-32 of the payload (uint32, zlib's)
    32      ...   model identifier (ASCII), GUID (ASCII), payload

and nothing after the payload. The payload is a uint64 length, that many bytes of UTF-8 JSON,
then the bytes of the arrays. The JSON holds plain values only: null, booleans, numbers
(floats as ``repr``, so they round-trip bit for bit, NaN and infinities included), strings,
and one-key objects (``TAGS``) for lists, tuples, dicts, numpy arrays (dtype, shape, offset
into the array bytes) and scalars, numpy random generators (their bit generator's state),
objects (their fields), opaque values and references to an earlier node (shared and cyclic
structure).

Decoding never imports or calls anything named in the bytes. :func:`apply` fills the objects
of a *template* (the instance's model rebuilt from the state's parameters) in place; an object
the template lacks (one a model builds lazily) is created with ``object.__new__`` (no
constructor runs) only if its class is one of the model's own (:func:`resolver`). Opaque values
(functions, compiled kernels, the slave itself) are not in the state; the template's are kept.
The C shim (``fmu_src/shim/fmi2_shim.c``) checks the same header before a state reaches Python.
"""

from __future__ import annotations

import json
import struct
import sys
import types
import zlib
from collections.abc import Callable
from typing import Any

import numpy as np

MAGIC = b"SBWSTATE"
FORMAT_VERSION = 1
HEADER = struct.Struct("<8sIIIQI")
MAX_NAME = 256
MAX_PAYLOAD = 1 << 30
MAX_DEPTH = 200
#: numpy dtypes an array or scalar of the state may have
DTYPES = frozenset({"|b1", "|i1", "|u1", "<i2", "<u2", "<i4", "<u4", "<i8", "<u8", "<f4", "<f8", "<c16"})
TAGS = ("L", "T", "D", "A", "N", "G", "O", "X", "R")
_PLAIN = (type(None), bool, int, float, str)
_BIT_GENERATORS = {cls.__name__: cls for cls in (np.random.PCG64, np.random.PCG64DXSM,
                                                 np.random.MT19937, np.random.Philox,
                                                 np.random.SFC64)}


class StateFormatError(ValueError):
    """Bytes that are not a state of this FMU, or a state that does not fit the instance; the
    message says which."""


# --- encoding -------------------------------------------------------------------------------


def _qualname(obj: Any) -> str:
    cls = type(obj)
    return f"{cls.__module__}:{cls.__qualname__}"


def _opaque(obj: Any) -> bool:
    """Values the state does not hold: code, types, modules, C objects without fields."""
    if isinstance(obj, (types.FunctionType, types.BuiltinFunctionType, types.MethodType,
                        types.ModuleType, type)) or callable(obj) and not hasattr(obj, "__dict__"):
        return True
    return not hasattr(obj, "__dict__") and not _slots(type(obj))


def _slots(cls: type) -> tuple[str, ...]:
    names: list[str] = []
    for klass in cls.__mro__:
        slots = klass.__dict__.get("__slots__", ())
        names.extend([slots] if isinstance(slots, str) else slots)
    return tuple(n for n in dict.fromkeys(names) if n not in ("__dict__", "__weakref__"))


def _fields(obj: Any) -> dict[str, Any]:
    fields = dict(getattr(obj, "__dict__", {}))
    for name in _slots(type(obj)):
        if hasattr(obj, name):
            fields[name] = getattr(obj, name)
    return fields


class _Encoder:
    def __init__(self, opaque: Callable[[Any], bool]) -> None:
        self.is_opaque = opaque
        self.ids: dict[int, int] = {}
        self.keep: list[Any] = []  # keeps encoded objects alive, so ids stay unique
        self.blob = bytearray()

    def node(self, obj: Any) -> Any:
        kind = type(obj)
        if kind in _PLAIN:
            return obj
        if isinstance(obj, np.generic):
            if obj.dtype.str not in DTYPES:
                raise TypeError(f"numpy scalar of dtype {obj.dtype} cannot be saved")
            return {"N": [obj.dtype.str, obj.item()]}
        if id(obj) in self.ids:
            return {"R": self.ids[id(obj)]}
        self.ids[id(obj)] = len(self.ids)
        self.keep.append(obj)
        if kind is list:
            return {"L": [self.node(v) for v in obj]}
        if kind is tuple:
            return {"T": [self.node(v) for v in obj]}
        if kind is dict:
            return {"D": [[self.node(k), self.node(v)] for k, v in obj.items()]}
        if kind is np.ndarray:
            array = np.ascontiguousarray(obj)
            if array.dtype.str not in DTYPES:
                raise TypeError(f"numpy array of dtype {array.dtype} cannot be saved")
            offset = len(self.blob)
            self.blob += array.tobytes()
            return {"A": [array.dtype.str, list(array.shape), offset]}
        if kind is np.random.Generator:
            state = obj.bit_generator.state
            return {"G": [type(obj.bit_generator).__name__, self.node(state)]}
        if self.is_opaque(obj) or _opaque(obj):
            return {"X": _qualname(obj)}
        return {"O": [_qualname(obj), {k: self.node(v) for k, v in _fields(obj).items()}]}


def encode(attributes: dict[str, Any], model: str, guid: str,
           opaque: Callable[[Any], bool] = lambda obj: False) -> bytes:
    """The bytes of a state: ``attributes`` (an instance's ``__dict__`` without its plumbing) of
    model ``model`` with GUID ``guid``. ``opaque(value)`` says which values to leave out
    (besides code and C objects).

    Raises
    ------
    TypeError
        For a value the format cannot hold (a numpy array of objects, say).
    """
    encoder = _Encoder(opaque)
    text = json.dumps(encoder.node(attributes), separators=(",", ":")).encode()
    payload = struct.pack("<Q", len(text)) + text + bytes(encoder.blob)
    model_b, guid_b = model.encode("ascii"), guid.encode("ascii")
    header = HEADER.pack(MAGIC, FORMAT_VERSION, len(model_b), len(guid_b), len(payload),
                         zlib.crc32(payload))
    return header + model_b + guid_b + payload


# --- decoding -------------------------------------------------------------------------------


class Decoded:
    """A state read from bytes: its model, GUID and plain tree (not yet applied to anything)."""

    def __init__(self, model: str, guid: str, tree: Any, blob: bytes) -> None:
        self.model, self.guid, self.tree, self.blob = model, guid, tree, blob


def decode(data: bytes, model: str | None = None) -> Decoded:
    """Read and check the bytes of a state: header, lengths, checksum and the JSON's grammar.

    ``model``: the model identifier the state must have (None: any).

    Raises
    ------
    StateFormatError
        Saying which: not a state, another format version, truncated, another model,
        corrupted, or malformed.
    """
    data = bytes(data)
    if len(data) < len(MAGIC) or data[:len(MAGIC)] != MAGIC:
        raise StateFormatError("not a serialized FMU state of this project (no SBWSTATE magic)")
    if len(data) < HEADER.size:
        raise StateFormatError(f"truncated: {len(data)} bytes, the header alone has {HEADER.size}")
    _, version, n_model, n_guid, n_payload, crc = HEADER.unpack_from(data)
    if version != FORMAT_VERSION:
        raise StateFormatError(f"state format version {version}; this FMU reads version "
                               f"{FORMAT_VERSION}")
    if n_model > MAX_NAME or n_guid > MAX_NAME or n_payload > MAX_PAYLOAD:
        raise StateFormatError(f"corrupted header: lengths {n_model}, {n_guid}, {n_payload} "
                               f"(at most {MAX_NAME}, {MAX_NAME}, {MAX_PAYLOAD})")
    size = HEADER.size + n_model + n_guid + n_payload
    if len(data) < size:
        raise StateFormatError(f"truncated: {len(data)} of {size} bytes")
    if len(data) > size:
        raise StateFormatError(f"{len(data) - size} bytes after the end of the state")
    try:
        state_model = data[HEADER.size:HEADER.size + n_model].decode("ascii")
        guid = data[HEADER.size + n_model:HEADER.size + n_model + n_guid].decode("ascii")
    except UnicodeDecodeError:
        raise StateFormatError("corrupted header: the model or GUID is not ASCII") from None
    if model is not None and state_model != model:
        raise StateFormatError(f"a state of model {state_model!r}, not of {model!r}")
    payload = data[size - n_payload:]
    if zlib.crc32(payload) != crc:
        raise StateFormatError(f"corrupted: the payload's CRC-32 is {zlib.crc32(payload):#010x}, "
                               f"the header says {crc:#010x}")
    if n_payload < 8:
        raise StateFormatError("malformed payload: no JSON length")
    (n_json,) = struct.unpack_from("<Q", payload)
    if n_json > n_payload - 8:
        raise StateFormatError(f"malformed payload: JSON of {n_json} bytes in {n_payload - 8}")
    try:
        tree = json.loads(payload[8:8 + n_json].decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise StateFormatError(f"malformed payload: {exc}") from None
    blob = payload[8 + n_json:]
    _check(tree, len(blob), 0)
    return Decoded(state_model, guid, tree, blob)


def _check(node: Any, blob_size: int, depth: int) -> None:
    """The grammar of a decoded tree (so :func:`apply` meets only well-formed nodes)."""
    if depth > MAX_DEPTH:
        raise StateFormatError(f"malformed payload: nested deeper than {MAX_DEPTH}")
    if type(node) in _PLAIN:
        return
    if type(node) is not dict or len(node) != 1:
        raise StateFormatError(f"malformed payload: {type(node).__name__} node")
    ((tag, body),) = node.items()
    ok = False
    if tag in ("L", "T") and type(body) is list:
        for item in body:
            _check(item, blob_size, depth + 1)
        ok = True
    elif tag == "D" and type(body) is list:
        for pair in body:
            if type(pair) is not list or len(pair) != 2:
                raise StateFormatError("malformed payload: a dict entry is not a pair")
            _check(pair[0], blob_size, depth + 1)
            _check(pair[1], blob_size, depth + 1)
        ok = True
    elif tag == "A" and type(body) is list and len(body) == 3:
        dtype, shape, offset = body
        ok = (dtype in DTYPES and type(shape) is list and len(shape) <= 32
              and all(type(n) is int and 0 <= n <= MAX_PAYLOAD for n in shape)
              and type(offset) is int and offset >= 0)
        if ok:
            count = int(np.prod(shape, dtype=np.int64)) if shape else 1
            if offset + count * np.dtype(dtype).itemsize > blob_size:
                raise StateFormatError("malformed payload: an array reaches past the array bytes")
    elif tag == "N" and type(body) is list and len(body) == 2:
        ok = body[0] in DTYPES and type(body[1]) in (bool, int, float)
    elif tag == "G" and type(body) is list and len(body) == 2:
        ok = type(body[0]) is str
        _check(body[1], blob_size, depth + 1)
    elif tag == "O" and type(body) is list and len(body) == 2 and type(body[1]) is dict:
        ok = type(body[0]) is str
        for value in body[1].values():
            _check(value, blob_size, depth + 1)
    elif tag == "X":
        ok = type(body) is str
    elif tag == "R":
        ok = type(body) is int and body >= 0
    if not ok:
        raise StateFormatError(f"malformed payload: a bad {tag!r} node")


# --- applying to a template -----------------------------------------------------------------


class _Applier:
    def __init__(self, blob: bytes, resolve: Callable[[str], type | None]) -> None:
        self.blob, self.resolve = blob, resolve
        self.nodes: list[Any] = []

    def _register(self, value: Any) -> int:
        self.nodes.append(value)
        return len(self.nodes) - 1

    def value(self, node: Any, template: Any, path: str) -> Any:
        if type(node) in _PLAIN:
            return node
        ((tag, body),) = node.items()
        if tag == "N":
            return np.dtype(body[0]).type(body[1])
        if tag == "R":
            if body >= len(self.nodes):
                raise StateFormatError(f"{path}: a reference to node {body}, not seen yet")
            return self.nodes[body]
        if tag == "L":
            out: list[Any] = []
            self._register(out)
            items = template if type(template) is list and len(template) == len(body) else None
            out.extend(self.value(v, items[i] if items else None, f"{path}[{i}]")
                       for i, v in enumerate(body))
            return out
        if tag == "T":
            slot = self._register(None)
            items = template if type(template) is tuple and len(template) == len(body) else None
            result = tuple(self.value(v, items[i] if items else None, f"{path}[{i}]")
                           for i, v in enumerate(body))
            self.nodes[slot] = result
            return result
        if tag == "D":
            result_d: dict[Any, Any] = {}
            self._register(result_d)
            inner = template if type(template) is dict else {}
            for key_node, value_node in body:
                key = self.value(key_node, None, path)
                try:
                    result_d[key] = self.value(value_node, inner.get(key), f"{path}[{key!r}]")
                except TypeError:
                    raise StateFormatError(f"{path}: an unhashable dict key") from None
            return result_d
        if tag == "A":
            dtype, shape, offset = body
            count = int(np.prod(shape, dtype=np.int64)) if shape else 1
            array = np.frombuffer(self.blob, dtype=np.dtype(dtype), count=count, offset=offset)
            result_a = array.reshape(shape).copy()
            self._register(result_a)
            return result_a
        if tag == "G":
            if (type(template) is not np.random.Generator
                    or type(template.bit_generator).__name__ != body[0]):
                if body[0] not in _BIT_GENERATORS:
                    raise StateFormatError(f"{path}: a {body[0]!r} generator in the state, not "
                                           f"one of numpy's {sorted(_BIT_GENERATORS)}")
                template = np.random.Generator(_BIT_GENERATORS[body[0]]())
            self._register(template)
            try:
                template.bit_generator.state = self.value(body[1], None, path)
            except (TypeError, ValueError, KeyError) as exc:
                raise StateFormatError(f"{path}: a bad generator state: {exc}") from None
            return template
        if tag == "X":
            if template is None or _qualname(template) != body:
                raise StateFormatError(f"{path}: a {body} in the state, {_describe(template)} here")
            self._register(template)
            return template
        # "O": fill the template's object in place, or a new one of an allowed class
        qualname, fields = body
        if template is not None and _qualname(template) == qualname and not _opaque(template):
            target = template
        else:
            cls = self.resolve(qualname)
            if cls is None:
                raise StateFormatError(f"{path}: a {qualname} in the state, {_describe(template)} "
                                       "here (and not a class a state may create)")
            target = object.__new__(cls)
        self._register(target)
        current = _fields(target)
        values = {name: self.value(v, current.get(name), f"{path}.{name}")
                  for name, v in fields.items()}
        set_fields(target, values, current)
        return target


def set_fields(obj: Any, values: dict[str, Any], current: dict[str, Any] | None = None) -> None:
    """Give ``obj`` exactly the fields ``values`` (frozen dataclasses and slots included)."""
    current = _fields(obj) if current is None else current
    for name in current:
        if name not in values:
            object.__delattr__(obj, name)
    for name, value in values.items():
        if not isinstance(name, str):
            raise StateFormatError(f"a field name {name!r} is not a string")
        object.__setattr__(obj, name, value)


def resolver(packages: frozenset[str]) -> Callable[[str], type | None]:
    """The classes a state may create objects of: plain classes (no ``__new__`` or ``__del__``
    of their own) of modules already imported from the top-level ``packages``, looked up by name
    in the modules' and classes' dicts (no import, no attribute hook runs)."""

    def resolve(qualname: str) -> type | None:
        module_name, _, name = qualname.partition(":")
        module = sys.modules.get(module_name)
        if module_name.split(".")[0] not in packages or module is None or not name:
            return None
        obj: Any = module
        for part in name.split("."):
            obj = vars(obj).get(part) if hasattr(obj, "__dict__") else None
            if obj is None:
                return None
        if (not isinstance(obj, type) or obj.__new__ is not object.__new__
                or f"{obj.__module__}:{obj.__qualname__}" != qualname
                or any("__del__" in vars(k) for k in obj.__mro__)):  # a finalizer would run
            return None
        return obj

    return resolve


def apply(decoded: Decoded, attributes: dict[str, Any],
          resolve: Callable[[str], type | None] = lambda qualname: None) -> dict[str, Any]:
    """The values of ``decoded``'s top-level attributes, built on ``attributes`` (the template:
    objects in it are filled in place, so build the template on a copy of the instance); an
    object the template lacks is created if ``resolve`` allows its class.

    Raises
    ------
    StateFormatError
        Naming the first attribute that does not fit the template.
    """
    tree = decoded.tree
    if type(tree) is not dict or set(tree) != {"D"}:
        raise StateFormatError("malformed payload: the state is not a dict of attributes")
    values = _Applier(decoded.blob, resolve).value(tree, attributes, "")
    if any(type(k) is not str for k in values):
        raise StateFormatError("malformed payload: an attribute name is not a string")
    return values


def top_level(decoded: Decoded) -> dict[str, Any]:
    """The plain (non-container) top-level attributes of a decoded state: its variables and
    flags, which are needed to rebuild the template."""
    tree = decoded.tree
    if type(tree) is not dict or set(tree) != {"D"}:
        raise StateFormatError("malformed payload: the state is not a dict of attributes")
    plain = {}
    for key, value in tree["D"]:
        if type(key) is not str:
            raise StateFormatError("malformed payload: an attribute name is not a string")
        if type(value) in _PLAIN:
            plain[key] = value
    return plain


def _describe(value: Any) -> str:
    return "nothing" if value is None else f"a {_qualname(value)}"
