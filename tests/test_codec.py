"""shared.codec: round trips, the dtype whitelist, limits, copies, no pickle, canonical bytes."""
import msgpack
import numpy as np
import pytest

from shared import codec
from shared.codec import CodecError, Limits, decode, encode, encode_canonical


@pytest.mark.parametrize("dtype", ["float32", "float64", "int32", "int64", "bool"])
@pytest.mark.parametrize("shape", [(), (0,), (5,), (3, 4), (2, 0, 3), (1, 2, 3, 4)])
def test_round_trip_every_allowed_dtype_and_shape(dtype, shape):
    rng = np.random.default_rng(0)
    a = np.asarray(rng.normal(size=shape) * 100).astype(dtype)
    b = decode(encode({"a": a}))["a"]
    assert b.dtype == np.dtype(dtype) and b.shape == a.shape
    assert np.array_equal(a, b)


def test_plain_values_and_numpy_scalars():
    obj = {"i": 3, "f": 1.5, "s": "x", "b": b"\x00\x01", "n": None, "t": True, "l": [1, [2, 3]],
           "np_f": np.float32(2.5), "np_i": np.int64(-7), "np_b": np.bool_(True)}
    out = decode(encode(obj))
    assert out["np_f"] == 2.5 and out["np_i"] == -7 and out["np_b"] is True
    assert out["l"] == [1, [2, 3]] and out["b"] == b"\x00\x01" and out["n"] is None


def test_decode_copies_and_is_writable_and_native():
    payload = encode({"a": np.arange(4, dtype=np.float32)})
    a = decode(payload)["a"]
    assert a.flags.writeable and a.flags.owndata and a.dtype.isnative
    a[0] = 99.0                                 # must not touch the payload
    assert decode(payload)["a"][0] == 0.0


def test_big_endian_and_non_contiguous_inputs_are_normalized():
    a = np.arange(12, dtype=">f8").reshape(3, 4)[:, ::2]
    b = decode(encode(a))
    assert b.dtype == np.float64 and b.dtype.isnative and np.array_equal(a, b)


def test_bool_bytes_other_than_0_1_become_true():
    raw = msgpack.packb({"__nd__": "bool", "shape": [3], "data": b"\x00\x02\xff"}, use_bin_type=True)
    assert decode(raw).tolist() == [False, True, True]


@pytest.mark.parametrize("arr", [np.zeros(2, np.float16), np.zeros(2, np.uint16), np.zeros(2, np.complex64),
                                 np.array(["a"]), np.array([object()], dtype=object), np.zeros(2, np.int16)])
def test_encode_rejects_dtypes_outside_the_whitelist(arr):
    with pytest.raises(CodecError) as ei:
        encode({"a": arr})
    assert ei.value.code == "bad_dtype"


def test_encode_rejects_arbitrary_objects_no_pickle():
    class Thing:
        pass

    for bad in (Thing(), {1, 2}, lambda: 0):
        with pytest.raises(CodecError):
            encode({"x": bad})


def _packed(obj):
    return msgpack.packb(obj, use_bin_type=True)


@pytest.mark.parametrize("payload,code", [
    (b"", "undecodable"),
    (b"\xc1", "undecodable"),                                       # reserved byte
    (b"\x93\x01", "undecodable"),                                   # truncated array
    (_packed([1]) + b"x", "undecodable"),                           # trailing bytes
    (_packed({1: 2}), "undecodable"),                               # non-string key
    (_packed(msgpack.ExtType(5, b"xyz")), "undecodable"),           # extension type
    (_packed(msgpack.Timestamp(1, 0)), "undecodable"),              # timestamp extension
    (b"\x91" * 5000 + b"\xc0", "undecodable"),                      # absurd nesting
    (b"\xa2\xff\xfe", "undecodable"),                               # invalid utf-8 str
    (_packed({"__nd__": "object", "shape": [1], "data": b"x"}), "bad_dtype"),
    (_packed({"__nd__": "float16", "shape": [1], "data": b"xx"}), "bad_dtype"),
    (_packed({"__nd__": "float32", "shape": [2], "data": b"x"}), "bad_shape"),
    (_packed({"__nd__": "float32", "shape": [-1], "data": b""}), "bad_shape"),
    (_packed({"__nd__": "float32", "shape": "2", "data": b""}), "bad_shape"),
    (_packed({"__nd__": "float32", "shape": [1] * 5, "data": b"abcd"}), "bad_shape"),
    (_packed({"__nd__": "float32", "shape": [1 << 30, 1 << 30], "data": b""}), "too_large"),
    (_packed({"__nd__": "float32", "shape": [1], "data": "abcd"}), "undecodable"),
    (_packed({"__nd__": "float32", "shape": [1], "data": b"abcd", "extra": 1}), "undecodable"),
    (b"\xdd\xff\xff\xff\xff", "too_large"),                         # array header claiming 4G items
])
def test_decode_rejections(payload, code):
    with pytest.raises(CodecError) as ei:
        decode(payload)
    assert ei.value.code == code, ei.value.message


def test_size_limits():
    lim = Limits(max_bytes=1000, max_elements=10, max_container_len=8)
    with pytest.raises(CodecError) as ei:
        decode(b"\xc0" * 1001, limits=lim)
    assert ei.value.code == "too_large"
    with pytest.raises(CodecError) as ei:
        decode(encode(np.zeros(11, np.float32)), limits=lim)
    assert ei.value.code == "too_large"
    with pytest.raises(CodecError) as ei:
        decode(encode(list(range(9))), limits=lim)
    assert ei.value.code == "too_large"
    with pytest.raises(CodecError) as ei:
        encode(np.zeros(1000), max_bytes=100)
    assert ei.value.code == "too_large"
    assert decode(encode(np.zeros(10, np.float32)), limits=lim).shape == (10,)


def test_canonical_encoding_is_order_independent_and_sorted():
    a = np.arange(3, dtype=np.float32)
    x = encode_canonical({"b": 1, "a": {"z": a, "y": [np.int64(2)]}})
    y = encode_canonical({"a": {"y": [2], "z": a.copy()}, "b": 1})
    assert x == y
    raw = msgpack.unpackb(x, raw=False)
    assert list(raw) == ["a", "b"] and list(raw["a"]["z"]) == ["__nd__", "data", "shape"]
    assert codec.digest({"k": a}) == codec.digest({"k": a.astype(np.float32)})
    assert codec.digest({"k": a}) != codec.digest({"k": a.astype(np.float64)})


def test_wire_format_is_readable_with_plain_msgpack():
    raw = msgpack.unpackb(encode(np.array([[1.0, 2.0]], np.float32)), raw=False)
    assert raw["__nd__"] == "float32" and raw["shape"] == [1, 2]
    assert np.frombuffer(raw["data"], "<f4").tolist() == [1.0, 2.0]


def test_uint8_pixels_round_trip():
    frames = np.random.default_rng(0).integers(0, 256, (5, 64 * 64 * 3), dtype=np.uint8)
    back = decode(encode({"demo": frames}))["demo"]
    assert back.dtype == np.uint8 and np.array_equal(back, frames)
