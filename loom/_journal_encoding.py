"""The journal's own encoding of a value (schema 2): a kind tag, then a payload.

The journal does not store wire messages, so that the contract (``loom.v1``) can
change without touching recorded revisions.  Every stored value is one byte string:

=========  ============================================================================
byte 0     the kind: :class:`loom.ValueType`'s number (1 real ... 7 blob)
real       float64, little-endian (8 bytes), bit for bit (-0.0 and NaN payloads kept)
integer    int64, little-endian two's complement (8 bytes)
boolean    one byte, 0 or 1
text       UTF-8
choice     UTF-8
array      uint8 number of axes ``d``, ``d`` x uint64 extents (little-endian), then the
           elements as float64 little-endian in C order
blob       the SHA-256 of the content (32 raw bytes), its size (uint64 little-endian),
           then the media type in UTF-8; the content itself is in the blob tables
=========  ============================================================================

The kind a Python value gets is the one the wire gives it (see :func:`kind_for`), so
a journal and the solver agree on what a value is.  The empty byte string is never a
value: the journal uses it to say "the same as this path's previous value".
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

from .types import Blob, ValueType

_F64 = struct.Struct("<d")
_I64 = struct.Struct("<q")
_U64 = struct.Struct("<Q")
_REAL, _INTEGER, _BOOLEAN, _TEXT, _CHOICE, _ARRAY, _BLOB = (bytes([t]) for t in (
    ValueType.REAL, ValueType.INTEGER, ValueType.BOOLEAN, ValueType.TEXT, ValueType.CHOICE, ValueType.ARRAY,
    ValueType.BLOB))
_TYPES = {int(t): t for t in ValueType}
_TRUE, _FALSE = _BOOLEAN + b"\x01", _BOOLEAN + b"\x00"
#: The most axes an array may have (one byte holds the count).
MAX_AXES = 32


class EncodingError(ValueError):
    """A stored value does not decode: the file is damaged or was written by a newer Loom."""


def kind_for(value: Any, type: ValueType | None = None) -> ValueType:
    """The kind ``value`` is stored as; ``type`` tells a choice from text, a real from an integer.

    The same rules as the wire's (``loom.values.to_proto``): a choice when asked for,
    then blob, boolean, integer (unless a real was asked for), text, array (an
    ndarray, or anything when an array was asked for), and a real otherwise.
    """
    if type is ValueType.CHOICE:
        return ValueType.CHOICE
    if isinstance(value, Blob):
        return ValueType.BLOB
    if isinstance(value, (bool, np.bool_)):
        return ValueType.BOOLEAN
    if isinstance(value, (int, np.integer)) and type is not ValueType.REAL:
        return ValueType.INTEGER
    if isinstance(value, str):
        return ValueType.TEXT
    if isinstance(value, np.ndarray) or type is ValueType.ARRAY:
        return ValueType.ARRAY
    return ValueType.REAL


def encode(value: Any, type: ValueType | None = None, *, sha256: str | None = None) -> bytes:
    """The stored form of ``value``; TypeError or ValueError if it has none.

    For a blob, ``sha256`` may pass its hash when the caller has it already (it is
    not computed twice).
    """
    kind = kind_for(value, type)
    if kind is ValueType.REAL:
        return _REAL + _F64.pack(float(value))
    if kind is ValueType.INTEGER:
        number = int(value)
        if not -(2**63) <= number < 2**63:
            raise ValueError(f"the integer {number} does not fit in 64 bits")
        return _INTEGER + _I64.pack(number)
    if kind is ValueType.BOOLEAN:
        return _TRUE if value else _FALSE
    if kind is ValueType.TEXT:
        return _TEXT + value.encode("utf-8")
    if kind is ValueType.CHOICE:
        if not isinstance(value, str):
            raise TypeError(f"a choice is text, not {type_name(value)}")
        return _CHOICE + value.encode("utf-8")
    if kind is ValueType.ARRAY:
        arr = np.asarray(value, dtype=float)
        if arr.ndim > MAX_AXES:
            raise ValueError(f"an array has at most {MAX_AXES} axes, this one {arr.ndim}")
        return b"".join((_ARRAY, bytes([arr.ndim]), *(_U64.pack(n) for n in arr.shape),
                         np.ascontiguousarray(arr, dtype="<f8").tobytes()))
    blob: Blob = value
    digest = bytes.fromhex(sha256 or blob.sha256)
    if len(digest) != 32:
        raise ValueError(f"a blob's sha256 is 64 hexadecimal digits, not {sha256 or blob.sha256!r}")
    return b"".join((_BLOB, digest, _U64.pack(blob.size_bytes), blob.media_type.encode("utf-8")))


def decode(raw: bytes) -> tuple[Any, ValueType]:
    """(value, kind) of a stored value; :class:`EncodingError` if it is not one.

    Blobs come back by hash only (no data); arrays as new float64 arrays.
    """
    if not raw:
        raise EncodingError("an empty value")
    kind = _TYPES.get(raw[0])
    body = memoryview(raw)[1:]
    try:
        if kind is ValueType.REAL and len(body) == 8:
            return _F64.unpack(body)[0], kind
        if kind is ValueType.INTEGER and len(body) == 8:
            return _I64.unpack(body)[0], kind
        if kind is ValueType.BOOLEAN and len(body) == 1 and body[0] in (0, 1):
            return body[0] == 1, kind
        if kind in (ValueType.TEXT, ValueType.CHOICE):
            return str(body, "utf-8"), kind
        if kind is ValueType.ARRAY and len(body) >= 1:
            axes = body[0]
            shape = struct.unpack_from(f"<{axes}Q", body, 1)
            start = 1 + 8 * axes
            if len(body) - start == 8 * math.prod(shape):
                return np.frombuffer(body, dtype="<f8", offset=start).astype(np.float64).reshape(shape), kind
        if kind is ValueType.BLOB and len(body) >= 40:
            size = _U64.unpack_from(body, 32)[0]
            return Blob(str(body[40:], "utf-8"), b"", digest=body[:32].hex(), size=size), kind
    except (struct.error, UnicodeDecodeError) as exc:
        raise EncodingError(f"a stored {kind.name.lower() if kind else 'value'} does not decode: {exc}") from exc
    if kind is None:
        raise EncodingError(f"kind {raw[0]} is not one this Loom reads; a newer Loom may have written it")
    raise EncodingError(f"a stored {kind.name.lower()} of {len(body)} bytes does not decode")


def identical(a: Any, b: Any) -> bool:
    """Whether two decoded values are the same bit for bit, kind included (NaN equals itself)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    if isinstance(a, float):
        return _F64.pack(a) == _F64.pack(b)
    if isinstance(a, Blob):
        return (a.media_type, a.sha256, a.size_bytes, a.data) == (b.media_type, b.sha256, b.size_bytes, b.data)
    return bool(a == b)


def type_name(value: Any) -> str:
    return type(value).__name__
