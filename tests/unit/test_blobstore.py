"""How the journal stores blob bytes: shuffles, Zstandard, the codec chosen, refusals."""

from __future__ import annotations

import hashlib
import random

import numpy as np
import pytest

from loom import _blobstore as store
from loom.models.form._export import glb_bytes, stl_bytes


def smooth_mesh(n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """A sampled smooth surface (like the door's) and its triangles."""
    u, v = np.meshgrid(np.linspace(0, 1.2, n), np.linspace(0, 0.9, n), indexing="ij")
    vertices = np.stack([u, 0.05 * np.sin(3 * u) * np.cos(2 * v), v], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    faces = np.concatenate([np.stack([a, a + n, a + 1], 1), np.stack([a + 1, a + n, a + n + 1], 1)])
    return vertices, faces


@pytest.mark.parametrize("length", [0, 1, 50, 83, 84, 133, 134, 184, 1000, 1001])
@pytest.mark.parametrize("head, stride", [(84, 50), (0, 4), (3, 7)])
def test_unshuffle_undoes_shuffle_for_any_length(length, head, stride):
    data = random.Random(length * 31 + stride).randbytes(length)
    shuffled = store.shuffle(data, head, stride)
    assert len(shuffled) == len(data)
    assert store.unshuffle(shuffled, head, stride) == data


def test_shuffle_transposes_whole_records_after_the_header():
    assert store.shuffle(b"HHabcABCxy", 2, 3) == b"HHaAbBcCxy"


def test_a_smooth_binary_stl_is_shuffled_then_compressed_and_comes_back_exactly():
    data = stl_bytes(*smooth_mesh())
    codec, stored = store.pack("model/stl", data)
    assert codec == "shuffle:84:50+zstd"
    assert len(stored) * 2.5 < len(data)
    assert store.unpack(codec, stored) == data
    assert len(stored) < len(store.pack("application/octet-stream", data)[1])  # the shuffle pays


def test_a_glb_comes_back_exactly():
    data = glb_bytes(*smooth_mesh())
    codec, stored = store.pack("model/gltf-binary", data)
    assert codec in ("zstd", "shuffle:0:4+zstd", "shuffle:0:8+zstd") and len(stored) * 2 < len(data)
    assert store.unpack(codec, stored) == data


def test_text_is_compressed_and_incompressible_or_tiny_bytes_are_kept_raw():
    step = b"".join(b"#%d = CARTESIAN_POINT('',(%.9f,%.9f,0.));\n" % (i, i / 7, i / 11) for i in range(3000))
    codec, stored = store.pack("model/step", step)
    assert codec == "zstd" and len(stored) * 3 < len(step) and store.unpack(codec, stored) == step
    noise = random.Random(1).randbytes(20_000)
    assert store.pack("image/png", noise) == ("raw", noise)
    assert store.pack("model/stl", b"solid x\nendsolid x\n") == ("raw", b"solid x\nendsolid x\n")
    assert store.unpack("raw", b"") == b""


def test_an_ascii_stl_is_not_shuffled_when_that_does_not_pay():
    text = b"solid s\n" + b"".join(b"facet normal 0 0 1\n outer loop\n  vertex %d 0 0\n endloop\nendfacet\n" % i
                                   for i in range(500)) + b"endsolid s\n"
    codec, stored = store.pack("model/stl", text)
    assert codec == "zstd" and store.unpack(codec, stored) == text


def test_an_unknown_codec_or_damaged_bytes_are_refused():
    with pytest.raises(store.CodecError) as exc:
        store.unpack("brotli", b"...")
    assert str(exc.value) == "unknown codec step 'brotli' (of 'brotli'); a newer Loom may have written it"
    with pytest.raises(store.CodecError) as exc:
        store.unpack("shuffle:0:0+zstd", store.pack("text/plain", b"a" * 100)[1])
    assert str(exc.value).startswith("shuffle:0:0 cannot unpack the stored bytes")
    codec, stored = store.pack("text/plain", b"abc" * 1000)
    with pytest.raises(store.CodecError, match=r"^zstd cannot unpack the stored bytes: "):
        store.unpack(codec, stored[:-4])
    assert hashlib.sha256(store.unpack(codec, stored)).hexdigest() == hashlib.sha256(b"abc" * 1000).hexdigest()
