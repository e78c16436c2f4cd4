"""The journal's own value encoding (schema 2): round trips, kinds, refusals, and no wire in it."""

from __future__ import annotations

import ast
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from loom import Blob, ValueType
from loom._journal_encoding import EncodingError, decode, encode, identical, kind_for
from loom.codec import kind_of, to_proto

LOOM = Path(__file__).resolve().parents[2] / "loom"
MESH = Blob("model/stl", b"solid pane\nendsolid pane\n")

CASES = [
    (2.5, None, ValueType.REAL),
    (-0.0, None, ValueType.REAL),
    (math.inf, None, ValueType.REAL),
    (3, ValueType.REAL, ValueType.REAL),
    (np.float64(1.25), None, ValueType.REAL),
    (7, None, ValueType.INTEGER),
    (-(2**63), None, ValueType.INTEGER),
    (2**63 - 1, ValueType.INTEGER, ValueType.INTEGER),
    (np.int32(-5), None, ValueType.INTEGER),
    (True, None, ValueType.BOOLEAN),
    (False, ValueType.BOOLEAN, ValueType.BOOLEAN),
    (np.bool_(True), None, ValueType.BOOLEAN),
    ("left door", None, ValueType.TEXT),
    ("", None, ValueType.TEXT),
    ("Tür – ø 4 mm ✓", ValueType.TEXT, ValueType.TEXT),
    ("steel", ValueType.CHOICE, ValueType.CHOICE),
    (np.arange(60, dtype=float).reshape(5, 2, 2, 3), None, ValueType.ARRAY),
    (np.array(4.5), None, ValueType.ARRAY),
    (np.zeros((0, 3)), None, ValueType.ARRAY),
    (np.array([[1, 2], [3, 4]], dtype=np.int64), None, ValueType.ARRAY),
    ([1.0, 2.0, 3.0], ValueType.ARRAY, ValueType.ARRAY),
    (np.asfortranarray(np.arange(6.0).reshape(2, 3)), None, ValueType.ARRAY),
    (MESH, None, ValueType.BLOB),
    (Blob("model/step", b""), ValueType.BLOB, ValueType.BLOB),
]


@pytest.mark.parametrize("value, type, kind", CASES, ids=[f"{c[2].name}-{i}" for i, c in enumerate(CASES)])
def test_every_kind_round_trips_exactly(value, type, kind):
    stored = encode(value, type)
    assert stored[0] == kind
    back, back_kind = decode(stored)
    assert back_kind is kind
    if kind is ValueType.ARRAY:
        want = np.asarray(value, dtype=float)
        assert back.dtype == np.float64 and back.shape == want.shape and back.tobytes() == want.tobytes()
        assert back.flags.writeable
    elif kind is ValueType.BLOB:
        assert (back.media_type, back.sha256, back.size_bytes, back.data) == (
            value.media_type, value.sha256, value.size_bytes, b"")
    else:
        assert type_of(back) is type_of(kind) and back == value
        assert encode(back, kind) == stored


def type_of(x):
    return {ValueType.REAL: float, ValueType.INTEGER: int, ValueType.BOOLEAN: bool,
            ValueType.TEXT: str, ValueType.CHOICE: str}.get(x, type(x)) if isinstance(x, ValueType) else type(x)


@pytest.mark.parametrize("value, type, kind", CASES, ids=[f"{c[2].name}-{i}" for i, c in enumerate(CASES)])
def test_a_value_gets_the_kind_the_wire_gives_it(value, type, kind):
    assert kind_for(value, type) is kind_of(to_proto(value, type)) is kind


def test_reals_keep_their_bits():
    nan = struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_0000_1234))[0]
    for x in (nan, -0.0, 5e-324):
        back, _ = decode(encode(x))
        assert struct.pack("<d", back) == struct.pack("<d", x)
    assert identical(decode(encode(np.array([nan, -0.0])))[0], np.array([nan, -0.0]))
    assert not identical(0.0, -0.0) and not identical(1, 1.0)


def test_the_layout_is_the_documented_one():
    assert encode(1.5) == b"\x01" + struct.pack("<d", 1.5)
    assert encode(-2) == b"\x02" + struct.pack("<q", -2)
    assert encode(True) == b"\x03\x01"
    assert encode("ab") == b"\x04ab"
    assert encode("ab", ValueType.CHOICE) == b"\x05ab"
    assert encode(np.array([[1.0], [2.0]])) == b"\x06\x02" + struct.pack("<QQ", 2, 1) + struct.pack("<2d", 1.0, 2.0)
    assert encode(MESH) == (b"\x07" + bytes.fromhex(MESH.sha256) + struct.pack("<Q", len(MESH.data))
                            + b"model/stl")


class Unstorable:
    pass


@pytest.mark.parametrize("value, type, error, message", [
    (2**63, None, ValueError, "the integer 9223372036854775808 does not fit in 64 bits"),
    (3, ValueType.CHOICE, TypeError, "a choice is text, not int"),
    (np.zeros((1,) * 33), None, ValueError, "an array has at most 32 axes, this one 33"),
    (Unstorable(), None, TypeError, "float() argument must be a string or a real number, not 'Unstorable'"),
    ("\ud800", None, UnicodeEncodeError, "surrogates not allowed"),
    (Blob("x", digest="abc"), None, ValueError, "non-hexadecimal number found in fromhex() arg at position 3"),
])
def test_values_that_have_no_stored_form_are_refused(value, type, error, message):
    with pytest.raises(error) as exc:
        encode(value, type)
    assert message in str(exc.value)


@pytest.mark.parametrize("raw, message", [
    (b"", "an empty value"),
    (b"\x09abc", "kind 9 is not one this Loom reads; a newer Loom may have written it"),
    (b"\x01\x00\x00", "a stored real of 2 bytes does not decode"),
    (b"\x03\x02", "a stored boolean of 1 bytes does not decode"),
    (b"\x06\x01" + struct.pack("<Q", 3) + struct.pack("<2d", 1, 2), "a stored array of 25 bytes does not decode"),
    (b"\x04\xff", "a stored text does not decode"),
])
def test_bytes_that_are_not_a_value_are_refused(raw, message):
    with pytest.raises(EncodingError) as exc:
        decode(raw)
    assert message in str(exc.value)


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(modules and names imported at module level, those imported anywhere) by a file; relative ones as '.x'."""
    top, anywhere = set(), set()
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            names = [base, *(base + a.name if base.endswith(".") else f"{base}.{a.name}" for a in node.names)]
        anywhere.update(names)
        if node in tree.body:
            top.update(names)
    return top, anywhere


def test_the_journal_does_not_import_the_wire_contract():
    for name in ("journal.py", "_journal_encoding.py", "_blobstore.py"):
        _, anywhere = _imports(LOOM / name)
        wire = {m for m in anywhere if m.startswith((".v1", "loom.v1", "google.protobuf"))
                or m.endswith((".to_proto", ".from_proto", ".kind_of"))}
        assert wire == set(), (name, wire)
    top, anywhere = _imports(LOOM / "journal.py")
    assert "._journal_v1" in anywhere and "._journal_v1" not in top  # imported only to migrate a schema-1 file
    assert ".v1.parameter_pb2" in _imports(LOOM / "_journal_v1.py")[0]
