"""The serialized FMU state format (fmu_src/fmu_state.py), against its documented layout."""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np
import pytest

from fmu_src import fmu_state


@dataclass(frozen=True)
class Frozen:
    a: float
    b: tuple


class Slots:
    __slots__ = ("x", "y")

    def __init__(self) -> None:
        self.x = 1.0


@dataclass
class Model:
    gain: float = 2.0
    history: list = field(default_factory=list)
    matrix: np.ndarray = field(default_factory=lambda: np.eye(2))
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(7))
    frozen: Frozen = field(default_factory=lambda: Frozen(1.0, (1, "a")))
    slots: Slots = field(default_factory=Slots)
    kernel: object = math.sin  # opaque: code is never in a state


def state_of(model: Model) -> dict:
    shared = np.arange(3.0)
    return {"_t": 0.25, "flag": True, "count": 3, "name": "x", "none": None, "model": model,
            "shared_a": shared, "shared_b": shared, "values": [math.nan, -0.0, math.inf, 2**70],
            "scalars": (np.float64(0.1), np.int32(-4), np.bool_(True)),
            "ints": np.array([[1, 2], [3, 4]], dtype=np.int64), "keys": {(1, 2): "t", 3.5: [1]}}


def test_the_header_is_the_documented_layout() -> None:
    data = fmu_state.encode({"a": 1.0}, "Model", "guid-1")
    magic, version, n_model, n_guid, n_payload, crc = struct.unpack_from("<8sIIIQI", data)
    assert (magic, version, n_model, n_guid) == (b"SBWSTATE", 1, 5, 6)
    assert data[32:37] == b"Model" and data[37:43] == b"guid-1"
    payload = data[43:]
    assert len(payload) == n_payload and zlib.crc32(payload) == crc
    (n_json,) = struct.unpack_from("<Q", payload)
    assert json.loads(payload[8:8 + n_json]) == {"D": [["a", 1.0]]}


def test_a_state_round_trips_bit_for_bit_onto_a_template() -> None:
    model = Model()
    model.history.extend([model.matrix, 1.5])  # shared with the matrix field
    model.rng.normal(size=5)
    model.slots.y = [model]  # a cycle back to the model
    saved = state_of(model)
    data = fmu_state.encode(saved, "Model", "g")
    template = state_of(Model())  # a fresh model: what the instance rebuilds
    kernel = template["model"].kernel
    restored = fmu_state.apply(fmu_state.decode(data, "Model"), template)
    m = restored["model"]
    assert m is template["model"]  # filled in place
    assert m.kernel is kernel  # opaque values: the template's
    assert m.gain == 2.0 and m.history[0] is m.matrix and m.slots.y[0] is m
    assert m.frozen == Frozen(1.0, (1, "a")) and m.slots.x == 1.0
    assert restored["shared_a"] is restored["shared_b"]
    assert np.array_equal(restored["ints"], saved["ints"]) and restored["ints"].dtype == np.int64
    values = restored["values"]
    assert math.isnan(values[0]) and math.copysign(1.0, values[1]) == -1.0 and values[2:] == [math.inf, 2**70]
    assert [type(v) for v in restored["scalars"]] == [np.float64, np.int32, np.bool_]
    assert restored["keys"] == {(1, 2): "t", 3.5: [1]}
    assert m.rng.normal() == model.rng.normal()  # the generator's state too
    assert fmu_state.encode(restored, "Model", "g") == fmu_state.encode(saved, "Model", "g")


def test_objects_the_template_lacks_are_created_only_for_allowed_classes() -> None:
    saved = {"frozen": Frozen(5.0, (1,)), "rng": np.random.default_rng(3)}
    data = fmu_state.decode(fmu_state.encode(saved, "M", "g"))
    with pytest.raises(fmu_state.StateFormatError, match="not a class a state may create"):
        fmu_state.apply(data, {"frozen": None, "rng": None})
    allowed = fmu_state.resolver(frozenset({__name__.split(".")[0]}))
    restored = fmu_state.apply(data, {"frozen": None, "rng": None}, allowed)
    assert restored["frozen"] == Frozen(5.0, (1,))
    assert restored["rng"].normal() == np.random.default_rng(3).normal()
    # code is never created: an object with a function in it needs the template's
    with_code = fmu_state.decode(fmu_state.encode({"model": Model()}, "M", "g"))
    with pytest.raises(fmu_state.StateFormatError, match="kernel: a builtins:builtin_function"):
        fmu_state.apply(with_code, {"model": None}, allowed)
    assert fmu_state.resolver(frozenset({"os"}))("os:system") is None  # a function, not a class
    assert fmu_state.resolver(frozenset({"subprocess"}))("subprocess:Popen") is None  # has __del__
    assert fmu_state.resolver(frozenset({"vehicle_models"}))("builtins:object") is None  # another package


@pytest.mark.parametrize("bad", [
    b"", b"SBWSTATE", b"NOTSTATE" + bytes(40),
    b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, 99, 0) + b"MG",  # truncated payload
    b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, 8, zlib.crc32(struct.pack("<Q", 5))) + b"MG"
    + struct.pack("<Q", 5),  # JSON longer than the payload
])
def test_malformed_bytes_are_refused_with_a_message(bad: bytes) -> None:
    with pytest.raises(fmu_state.StateFormatError):
        fmu_state.decode(bad)


def test_a_deeply_nested_or_lying_tree_is_refused() -> None:
    deep: object = 1.0
    for _ in range(fmu_state.MAX_DEPTH + 5):
        deep = {"L": [deep]}
    text = json.dumps({"D": [["a", deep]]}).encode()
    payload = struct.pack("<Q", len(text)) + text
    data = b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, len(payload), zlib.crc32(payload)) + b"MG" + payload
    with pytest.raises(fmu_state.StateFormatError, match="nested deeper"):
        fmu_state.decode(data)
    text = json.dumps({"D": [["a", {"A": ["<f8", [1000], 0]}]]}).encode()  # no array bytes
    payload = struct.pack("<Q", len(text)) + text
    data = b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, len(payload), zlib.crc32(payload)) + b"MG" + payload
    with pytest.raises(fmu_state.StateFormatError, match="past the array bytes"):
        fmu_state.decode(data)
