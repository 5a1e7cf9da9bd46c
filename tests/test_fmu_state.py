"""The serialized FMU state format (fmu_src/runtime/fmu_state.py), against its documented layout, and the
declared dynamic state (fmu_src/runtime/state_schema.py): what a state may hold, checked as a whole."""

from __future__ import annotations

import json
import math
import struct
import zlib

import numpy as np
import pytest

from fmu_src.runtime import fmu_state
from fmu_src.runtime.fmu_state import StateFormatError
from fmu_src.runtime.state_schema import NORMAL_DRAWS, Array, Fields, Flag, Generator, Integer, Items, Maybe, Real, Text


class Filter:
    """A model part: parameters (derived) and a dynamic state."""

    def __init__(self, gain: float) -> None:
        self.gain = gain  # derived from the parameters
        self.cache = gain * 2.0  # derived
        self.x = 0.0
        self.history: list[float] = []
        self.previous: float | None = None


class Lazy:
    """A part its owner builds at the first step, from a parameter and a restored value."""

    def __init__(self, gain: float, h: float) -> None:
        self.factor, self.h, self.value = gain * h, h, 0.0


class Model:
    def __init__(self, gain: float = 2.0) -> None:
        self.gain = gain
        self.filter = Filter(gain)
        self.lazy: Lazy | None = None
        self.matrix = np.eye(2)
        self.rng = np.random.default_rng(7)
        self.pair = (0.0, 0.0)
        self.mode = 0


def _lazy(owner: Model, values: dict) -> Lazy:
    return Lazy(owner.gain, values["h"])


FILTER = Fields(f"{__name__}:Filter", {"x": Real(finite=False), "history": Items(Real(finite=False), at_most=8),
                                       "previous": Maybe(Real())})
MODEL = Fields(f"{__name__}:Model", {
    "filter": FILTER, "lazy": Maybe(Fields(f"{__name__}:Lazy", {"h": Real(0.0, 1.0, low_open=True), "value": Real()},
                                           build=_lazy)),
    "matrix": Array("<f8", (2, 2)), "rng": Generator(), "pair": Items(Real(), 2, kind=tuple),
    "mode": Integer(0, 3), "done": Flag(), "label": Text(("a", "b")),
}, optional=("done", "label"))


def _round_trip(model: Model, template: Model) -> Model:
    """``model`` written by MODEL, decoded from its bytes and restored onto ``template``."""
    blob = bytearray()
    tree = {"D": [["model", MODEL.encode(model, blob, "model")]]}
    decoded = fmu_state.decode(fmu_state.frame(tree, bytes(blob), "M", "g"), "M")
    node = fmu_state.top_level_nodes(decoded)["model"]
    return MODEL.restore(node, template, None, decoded.blob, "model")


def _node(model: Model) -> dict:
    blob = bytearray()
    return json.loads(json.dumps(MODEL.encode(model, blob, "model"))), bytes(blob)


def test_the_header_is_the_documented_layout() -> None:
    data = fmu_state.frame({"D": [["a", 1.0]]}, b"", "Model", "guid-1")
    magic, version, n_model, n_guid, n_payload, crc = struct.unpack_from("<8sIIIQI", data)
    assert (magic, version, n_model, n_guid) == (b"SBWSTATE", 1, 5, 6)
    assert data[32:37] == b"Model" and data[37:43] == b"guid-1"
    payload = data[43:]
    assert len(payload) == n_payload and zlib.crc32(payload) == crc
    (n_json,) = struct.unpack_from("<Q", payload)
    assert json.loads(payload[8:8 + n_json]) == {"D": [["a", 1.0]]}


def test_the_declared_state_round_trips_bit_for_bit_and_the_rest_is_the_rebuilt_models() -> None:
    model = Model(gain=2.0)
    model.filter.x, model.filter.history, model.filter.previous = -0.0, [math.nan, math.inf, 0.1], 3.5
    model.filter.cache = 99.0  # a derived value that is not the parameters' any more: not in the state
    model.lazy = Lazy(2.0, 1e-3)
    model.lazy.value = 0.25
    model.matrix = np.array([[1.0, 0.2], [0.2, 0.5]])
    model.rng.normal(size=5)
    model.pair, model.mode, model.done = (1.0, -2.0), 3, True
    template = Model(gain=2.0)  # what the parameters build
    restored = _round_trip(model, template)
    assert restored is template and restored.filter is template.filter  # filled in place
    f = restored.filter
    assert math.copysign(1.0, f.x) == -1.0 and math.isnan(f.history[0]) and f.history[1:] == [math.inf, 0.1]
    assert f.previous == 3.5 and f.cache == 4.0  # derived: rebuilt, not restored
    assert restored.lazy.factor == 2.0 * 1e-3 and restored.lazy.value == 0.25  # built from gain and h
    assert np.array_equal(restored.matrix, model.matrix) and restored.pair == (1.0, -2.0)
    assert restored.mode == 3 and restored.done is True and not hasattr(restored, "label")
    assert restored.rng.normal() == model.rng.normal()  # the generator's state too


def _mutated(path: tuple, value) -> dict:
    """The node of a fresh Model with the node at ``path`` (keys into the JSON) replaced by
    ``value`` (or removed, for value ``...``)."""
    node, blob = _node(Model())
    parent = node
    for key in path[:-1]:
        parent = parent[key]
    if value is ...:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return node, blob


FIELDS = ("O", 1)
FILTER_FIELDS = ("O", 1, "filter", "O", 1)


@pytest.mark.parametrize(("path", "value", "words"), [
    ((*FIELDS, "force_per_amp"), -1e6, "model.force_per_amp is not part of the state"),
    ((*FILTER_FIELDS, "cache"), 1.0, "model.filter.cache is not part of the state"),
    ((*FILTER_FIELDS, "x"), ..., "model.filter lacks the field 'x'"),
    ((*FILTER_FIELDS, "x"), 1, "model.filter.x is an int, not a float"),
    ((*FILTER_FIELDS, "x"), "1.0", "model.filter.x is a str, not a float"),
    ((*FILTER_FIELDS, "previous"), math.inf, "model.filter.previous = inf is not finite"),
    ((*FILTER_FIELDS, "history"), {"L": [0.0] * 9}, "model.filter.history has 9 items, at most 8"),
    ((*FILTER_FIELDS, "history"), {"T": []}, "model.filter.history is a tuple, not a list"),
    ((*FIELDS, "pair"), {"T": [0.0]}, "model.pair has 1 items, not 2"),
    ((*FIELDS, "mode"), 4, "model.mode = 4 is invalid: allowed [0, 3]"),
    ((*FIELDS, "mode"), True, "model.mode is a bool, not an int"),
    ((*FIELDS, "label"), "c", "model.label = 'c' is not one of ('a', 'b')"),
    ((*FIELDS, "label"), "a\x00", "model.label holds a NUL"),
    ((*FIELDS, "label"), "\ud800", "model.label is not valid UTF-8"),
    ((*FIELDS, "lazy"), {"O": [f"{__name__}:Lazy", {"h": 0.0, "value": 0.0}]},
     "model.lazy.h = 0.0 is invalid: allowed (0.0, 1.0]"),
    ((*FIELDS, "filter", "O", 0), "os:system", "model.filter is a os:system in the state, not a"),
    ((*FIELDS, "filter"), {"X": "builtins:print"}, "model.filter is an unknown node, not a"),
    ((*FIELDS, "matrix", "A", 1), [4], "model.matrix is a <f8 array of shape (4,), not"),
    ((*FIELDS, "rng", "G", 0), "MT19937", "model.rng is a 'MT19937' generator"),
    ((*FIELDS, "rng", "G", 1, "D", 1, 1, "D", 1, 1), 2, "model.rng.state.inc is even"),
    ((*FIELDS, "rng", "G", 1, "D", 1, 1, "D", 0, 1), 2**128,
     "model.rng.state.state = 340282366920938463463374607431768211456 is invalid"),
    ((*FIELDS, "rng", "G", 1, "D", 2, 1), 2, "model.rng.has_uint32 = 2 is invalid"),
])
def test_anything_the_schema_does_not_declare_is_refused_naming_it(path, value, words) -> None:
    node, blob = _mutated(path, value)
    with pytest.raises(StateFormatError) as info:
        MODEL.restore(node, Model(), None, blob, "model")
    assert words in str(info.value)


def test_the_draws_of_a_block_fit_the_block() -> None:
    from vehicle_models.sensors import NormalDraws

    draws = NormalDraws(np.random.default_rng(3))
    draws.draw()
    node = json.loads(json.dumps(NORMAL_DRAWS.encode(draws, bytearray(), "noise")))
    restored = NORMAL_DRAWS.restore(node, NormalDraws(np.random.default_rng(0)), None, b"", "noise")
    assert restored._values == draws._values and restored._next == 1 and restored.draw() == draws.draw()
    for values, position, words in (([0.0] * 3, 0, "3 drawn values, not 0 or the block of 1024"),
                                     ([], 1, "the next draw 1 is past the 0 drawn values")):
        node["O"][1]["_values"], node["O"][1]["_next"] = {"L": values}, position
        with pytest.raises(StateFormatError, match=words):
            NORMAL_DRAWS.restore(node, NormalDraws(np.random.default_rng(0)), None, b"", "noise")


def test_a_value_the_schema_does_not_describe_is_not_written() -> None:
    model = Model()
    model.mode = 1.0  # a float where an int is declared: the schema does not describe the model
    with pytest.raises(TypeError, match="model.mode: a float where the state schema declares an int"):
        MODEL.encode(model, bytearray(), "model")


@pytest.mark.parametrize("bad", [
    b"", b"SBWSTATE", b"NOTSTATE" + bytes(40),
    b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, 99, 0) + b"MG",  # truncated payload
    b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, 8, zlib.crc32(struct.pack("<Q", 5))) + b"MG"
    + struct.pack("<Q", 5),  # JSON longer than the payload
])
def test_malformed_bytes_are_refused_with_a_message(bad: bytes) -> None:
    with pytest.raises(StateFormatError):
        fmu_state.decode(bad)


def _framed(tree) -> bytes:
    text = json.dumps(tree).encode()
    payload = struct.pack("<Q", len(text)) + text
    return b"SBWSTATE" + struct.pack("<IIIQI", 1, 1, 1, len(payload), zlib.crc32(payload)) + b"MG" + payload


def test_a_deeply_nested_lying_or_foreign_tree_is_refused() -> None:
    deep: object = 1.0
    for _ in range(fmu_state.MAX_DEPTH + 5):
        deep = {"L": [deep]}
    with pytest.raises(StateFormatError, match="nested deeper"):
        fmu_state.decode(_framed({"D": [["a", deep]]}))
    with pytest.raises(StateFormatError, match="past the array bytes"):
        fmu_state.decode(_framed({"D": [["a", {"A": ["<f8", [1000], 0]}]]}))  # no array bytes
    for tag, body in (("X", "builtins:print"), ("R", 0), ("N", ["<f8", 1.0]), ("A", [[], [1], 0])):
        with pytest.raises(StateFormatError, match=f"a bad '{tag}' node"):
            fmu_state.decode(_framed({"D": [["a", {tag: body}]]}))
    for tree, words in (({"D": [[1, 2.0]]}, "an attribute name 1 is not a string"),
                        ({"D": [["a", 1.0], ["a", 2.0]]}, "the attribute 'a' twice"),
                        ({"L": []}, "not a dict of attributes")):
        with pytest.raises(StateFormatError, match=words):
            fmu_state.top_level_nodes(fmu_state.decode(_framed(tree)))
