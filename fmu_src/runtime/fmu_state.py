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
and one-key objects (``TAGS``): ``{"L": [...]}`` a list, ``{"T": [...]}`` a tuple,
``{"D": [[key, value], ...]}`` a dict, ``{"A": [dtype, shape, offset]}`` a numpy array (its
bytes at ``offset`` in the array bytes), ``{"G": [name, state]}`` a numpy random generator (its
bit generator's state), ``{"O": ["module:Class", {field: value}]}`` an object's fields. The top
level is a dict of the instance's attributes.

:func:`decode` checks the envelope and this grammar, nothing more; what a state of an FMU may
hold (which attributes and fields, of which types, shapes and ranges) is its class's
declaration, checked as a whole when the state is restored (:mod:`fmu_src.runtime.state_schema`).
Decoding never imports or calls anything named in the bytes: a class name is only compared
with the class of the object the rebuilt model has at that place.
The C shim (``fmu_src/runtime/shim/fmi2_shim.c``) checks the same header before a state reaches Python.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from typing import Any

MAGIC = b"SBWSTATE"
FORMAT_VERSION = 1
HEADER = struct.Struct("<8sIIIQI")
MAX_NAME = 256
MAX_PAYLOAD = 1 << 30
MAX_DEPTH = 200
#: numpy dtypes an array of the state may have, and the size of one element (bytes)
DTYPES = {"|b1": 1, "|i1": 1, "|u1": 1, "<i2": 2, "<u2": 2, "<i4": 4, "<u4": 4, "<i8": 8, "<u8": 8,
          "<f4": 4, "<f8": 8, "<c16": 16}
TAGS = ("L", "T", "D", "A", "G", "O")
_PLAIN = (type(None), bool, int, float, str)


class StateFormatError(ValueError):
    """Bytes that are not a state of this FMU, or a state that does not fit the instance; the
    message says which."""


# --- encoding -------------------------------------------------------------------------------


def frame(tree: Any, blob: bytes, model: str, guid: str) -> bytes:
    """The bytes of a state: the node ``tree`` (see the module docstring; for an FMU,
    :mod:`fmu_src.runtime.state_schema` writes it) and the array bytes ``blob``, of model ``model`` with
    GUID ``guid``."""
    text = json.dumps(tree, separators=(",", ":"), allow_nan=True).encode()
    payload = struct.pack("<Q", len(text)) + text + bytes(blob)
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
    """The grammar of a decoded tree (so that a state's reader meets only well-formed nodes)."""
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
        ok = (type(dtype) is str and dtype in DTYPES and type(shape) is list and len(shape) <= 32
              and all(type(n) is int and 0 <= n <= MAX_PAYLOAD for n in shape)
              and type(offset) is int and offset >= 0)
        if ok:
            if offset + math.prod(shape) * DTYPES[dtype] > blob_size:
                raise StateFormatError("malformed payload: an array reaches past the array bytes")
    elif tag == "G" and type(body) is list and len(body) == 2:
        ok = type(body[0]) is str
        _check(body[1], blob_size, depth + 1)
    elif tag == "O" and type(body) is list and len(body) == 2 and type(body[1]) is dict:
        ok = type(body[0]) is str
        for value in body[1].values():
            _check(value, blob_size, depth + 1)
    if not ok:
        raise StateFormatError(f"malformed payload: a bad {tag!r} node")


# --- reading the top level -----------------------------------------------------------------


def top_level_nodes(decoded: Decoded) -> dict[str, Any]:
    """The top-level attributes of a decoded state, name to node: the tree must be a dict of
    distinct string names."""
    tree = decoded.tree
    if type(tree) is not dict or set(tree) != {"D"}:
        raise StateFormatError("malformed payload: the state is not a dict of attributes")
    nodes: dict[str, Any] = {}
    for key, value in tree["D"]:
        if type(key) is not str:
            raise StateFormatError(f"malformed payload: an attribute name {key!r} is not a string")
        if key in nodes:
            raise StateFormatError(f"malformed payload: the attribute {key!r} twice")
        nodes[key] = value
    return nodes
