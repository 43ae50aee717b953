"""The monitor's fast wire-to-JSON path gives the strict decoder's values, bits and refusals exactly."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

from vhfi.nodes.monitor.jsonwire import WireRejected, _array_as_lists, json_bytes, wire_to_json_dict
from vhfi.schema import DecodeError, encode
from vhfi.schema.arrays import decode_array, encode_array
from vhfi.schema.golden import canonical_examples

RNG = np.random.default_rng(7)
# Values a float64 must survive exactly: subnormals, -0.0, extremes, and ordinary numbers.
SPECIAL = np.array([5e-324, -0.0, 1.7976931348623157e308, -2.2250738585072014e-308, 1.0 / 3.0, 123456.789])


@pytest.mark.parametrize("shape", [(0,), (2,), (6,), (12,), (2, 12), (6, 12), (0, 3), (3, 0), (2, 3, 2)])
def test_a_wire_array_gives_the_strict_decoders_nested_lists(shape):
    values = RNG.standard_normal(shape)
    if values.size >= SPECIAL.size:
        values.flat[: SPECIAL.size] = SPECIAL
    wire = encode_array(values)
    fast = _array_as_lists(wire, "a")
    assert fast == decode_array(wire, "a").tolist()
    # The recording's JSON text reads back to the very bits (-0.0 and subnormals included).
    back = np.asarray(json.loads(json_bytes({"a": fast}))["a"], dtype=np.float64).reshape(values.shape)
    assert np.array_equal(back.view(np.uint64), values.view(np.uint64))


BAD = {
    "not a map": [1.0, 2.0],
    "wrong dtype": {"shape": [2], "dtype": ">f8", "data": b"\0" * 16},
    "short data": {"shape": [2], "dtype": "<f8", "data": b"\0" * 15},
    "bool in shape": {"shape": [True], "dtype": "<f8", "data": b"\0" * 8},
    "negative dim": {"shape": [-1], "dtype": "<f8", "data": b""},
    "str data": {"shape": [1], "dtype": "<f8", "data": "\0" * 8},
    "extra key": {"shape": [1], "dtype": "<f8", "data": b"\0" * 8, "x": 1},
    "huge": {"shape": [1 << 16, 2], "dtype": "<f8", "data": b""},
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_malformed_wire_array_is_refused_with_the_strict_decoders_reason(case):
    with pytest.raises(DecodeError) as strict:
        decode_array(BAD[case], "a")
    with pytest.raises(WireRejected) as fast:
        _array_as_lists(BAD[case], "a")
    assert (fast.value.reason, str(fast.value)) == (strict.value.reason, str(strict.value))


@pytest.mark.parametrize("kind", sorted(canonical_examples()))
def test_every_kind_converts_as_its_decoded_message_reads(kind):
    msg = canonical_examples()[kind]
    obj = wire_to_json_dict(encode(msg))
    for name, value in obj.items():
        if isinstance(getattr(msg, name, None), np.ndarray):
            assert value == getattr(msg, name).tolist(), name
    # A field too many, or one missing, is refused as before.
    wire = msgpack.unpackb(encode(msg), raw=False)
    with pytest.raises(WireRejected, match="fields"):
        wire_to_json_dict(msgpack.packb({**wire, "extra": 1}, use_bin_type=True))
    with pytest.raises(WireRejected, match="fields"):
        wire_to_json_dict(msgpack.packb({k: v for k, v in wire.items() if k != "seq"}, use_bin_type=True))
