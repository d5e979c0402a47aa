"""msgpack <-> numpy codec for everything MSTT puts on the wire or on disk.

Plain msgpack values (nil, bool, int, float, str, bin, array, map with string keys) travel as
themselves. A numpy array travels as a map with exactly three keys::

    {"__nd__": "<dtype name>", "shape": [d0, d1, ...], "data": <bin>}

where the dtype name is one of ``float32``, ``float64``, ``int32``, ``int64``, ``uint8``, ``bool`` and
``data`` holds the elements in C order, little-endian, one byte per ``bool`` (0 or 1).
Any msgpack client can build or read such a map; see ``docs/protocol.md``.

Safety rules (the decoder's job is to never hand back something surprising):

- no pickle, no msgpack extension types (these include msgpack timestamps), no object dtypes;
- every decoded array is a fresh, writable, native-endian copy (never a view on the payload);
- the payload size, the length of every bin/str/array/map, the number of dimensions and the
  number of elements of each array are bounded (``Limits``);
- map keys must be strings.

Failures raise ``CodecError`` whose ``code`` is one of the protocol error codes
(``undecodable``, ``too_large``, ``bad_dtype``, ``bad_shape``), so the service can answer
with it directly.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Mapping

import msgpack
import numpy as np

ND_TAG = "__nd__"

#: dtype name on the wire -> little-endian numpy dtype used for the raw bytes
WIRE_DTYPES: dict[str, np.dtype] = {
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
    "uint8": np.dtype("|u1"),         # image pixels (frames of image worlds)
    "bool": np.dtype("|b1"),
}
_NATIVE = {name: np.dtype(name) for name in WIRE_DTYPES}


class CodecError(ValueError):
    """A payload that cannot be encoded or decoded; ``code`` is a protocol error code."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"CodecError({self.code!r}, {self.message!r})"


@dataclass(frozen=True)
class Limits:
    """Bounds applied while decoding (and, where given, encoding)."""

    max_bytes: int = 4 * 1024 * 1024          # whole payload
    max_elements: int = 1 << 20               # per array
    max_ndim: int = 4
    max_container_len: int = 1 << 16          # per msgpack array / map
    max_str_len: int = 1 << 16


DEFAULT_LIMITS = Limits()


# --------------------------------------------------------------------------- encoding


def _wire_name(dtype: np.dtype) -> str:
    if dtype.kind == "b":
        return "bool"
    if dtype.kind == "f" and dtype.itemsize in (4, 8):
        return "float32" if dtype.itemsize == 4 else "float64"
    if dtype.kind == "i" and dtype.itemsize in (4, 8):
        return "int32" if dtype.itemsize == 4 else "int64"
    if dtype.kind == "u" and dtype.itemsize == 1:
        return "uint8"
    raise CodecError("bad_dtype", f"dtype {dtype} is not allowed on the wire "
                                  f"(allowed: {', '.join(WIRE_DTYPES)})")


def array_to_wire(arr: np.ndarray) -> dict:
    """The tagged-map form of an array (the form ``encode`` uses)."""
    arr = np.asarray(arr)
    name = _wire_name(arr.dtype)
    if name == "bool":
        data = np.ascontiguousarray(arr, dtype=np.uint8).tobytes()
    else:
        data = np.ascontiguousarray(arr, dtype=WIRE_DTYPES[name]).tobytes()
    return {ND_TAG: name, "shape": [int(n) for n in arr.shape], "data": data}


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return array_to_wire(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    raise CodecError("bad_dtype", f"cannot encode a value of type {type(obj).__name__}")


def encode(obj: Any, *, max_bytes: int | None = None) -> bytes:
    """msgpack bytes for ``obj`` (dicts, lists, scalars, str, bytes, numpy arrays and scalars)."""
    try:
        out = msgpack.packb(obj, default=_default, use_bin_type=True, strict_types=False)
    except CodecError:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise CodecError("bad_dtype", f"cannot encode: {e}") from None
    if max_bytes is not None and len(out) > max_bytes:
        raise CodecError("too_large", f"encoded payload is {len(out)} bytes (limit {max_bytes})")
    return out


def _sorted(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        obj = array_to_wire(obj)
    elif isinstance(obj, np.generic):
        obj = _default(obj)
    if isinstance(obj, Mapping):
        return {k: _sorted(obj[k]) for k in sorted(obj)}
    if isinstance(obj, (list, tuple)):
        return [_sorted(v) for v in obj]
    return obj


def encode_canonical(obj: Any) -> bytes:
    """Like ``encode`` but canonical: arrays become their tagged maps first, then every map's keys
    are sorted (so an array map is ``{"__nd__", "data", "shape"}`` in that order); ints take their
    shortest msgpack form, floats are float64, bytes are bin. Equal content gives equal bytes."""
    return encode(_sorted(obj))


def digest(obj: Any) -> str:
    """sha256 hex of the canonical encoding of ``obj``."""
    return hashlib.sha256(encode_canonical(obj)).hexdigest()


# --------------------------------------------------------------------------- decoding


def _array_from_wire(d: dict, limits: Limits) -> np.ndarray:
    if set(d) != {ND_TAG, "shape", "data"}:
        raise CodecError("undecodable", f"array map must have exactly the keys {ND_TAG!r}, 'shape', 'data'")
    name, shape, data = d[ND_TAG], d["shape"], d["data"]
    if not isinstance(name, str) or name not in WIRE_DTYPES:
        raise CodecError("bad_dtype", f"array dtype {name!r} is not allowed (allowed: {', '.join(WIRE_DTYPES)})")
    if not isinstance(shape, list) or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
        raise CodecError("bad_shape", "array shape must be a list of non-negative integers")
    if len(shape) > limits.max_ndim:
        raise CodecError("bad_shape", f"array has {len(shape)} dimensions (limit {limits.max_ndim})")
    if not isinstance(data, (bytes, bytearray)):
        raise CodecError("undecodable", "array data must be msgpack bin")
    n = 1
    for dim in shape:
        n *= dim
    if n > limits.max_elements:
        raise CodecError("too_large", f"array has {n} elements (limit {limits.max_elements})")
    wire = WIRE_DTYPES[name]
    if len(data) != n * wire.itemsize:
        raise CodecError("bad_shape", f"array data is {len(data)} bytes, shape {shape} of {name} needs {n * wire.itemsize}")
    if name == "bool":
        return np.frombuffer(data, dtype=np.uint8).reshape(shape) != 0     # a new array
    return np.frombuffer(data, dtype=wire).reshape(shape).astype(_NATIVE[name], copy=True)


def _ext_hook(code: int, data: bytes) -> Any:
    raise CodecError("undecodable", f"msgpack extension type {code} is not allowed")


def decode(payload: bytes | bytearray | memoryview, *, limits: Limits = DEFAULT_LIMITS) -> Any:
    """Decode msgpack bytes, turning tagged maps back into (copied) numpy arrays."""
    if payload is None:
        raise CodecError("undecodable", "empty payload")
    if len(payload) > limits.max_bytes:
        raise CodecError("too_large", f"payload is {len(payload)} bytes (limit {limits.max_bytes})")
    if len(payload) == 0:
        raise CodecError("undecodable", "empty payload")

    def hook(d: dict) -> Any:
        if ND_TAG in d:
            return _array_from_wire(d, limits)
        return d

    try:
        return msgpack.unpackb(
            bytes(payload),
            raw=False,
            use_list=True,
            strict_map_key=True,
            object_hook=hook,
            ext_hook=_ext_hook,
            max_str_len=limits.max_str_len,
            max_bin_len=limits.max_bytes,
            max_array_len=limits.max_container_len,
            max_map_len=limits.max_container_len,
            max_ext_len=0,
        )
    except CodecError:
        raise
    except msgpack.ExtraData:
        raise CodecError("undecodable", "trailing bytes after the msgpack value") from None
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError, UnicodeDecodeError) as e:
        msg = str(e) or type(e).__name__
        if "max_ext_len" in msg:
            raise CodecError("undecodable", "msgpack extension types (timestamps included) are not allowed") from None
        if "exceeds max" in msg:
            raise CodecError("too_large", f"payload exceeds a size limit: {msg}") from None
        raise CodecError("undecodable", f"not a valid msgpack payload: {msg}") from None
    except Exception as e:  # anything else the C unpacker may raise
        raise CodecError("undecodable", f"not a valid msgpack payload: {type(e).__name__}: {e}") from None
