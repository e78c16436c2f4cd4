"""How the journal stores the bytes of a blob: compressed, and checked when read back.

A blob's identity is the SHA-256 of its *uncompressed* bytes; how they are kept is
the stored row's ``codec``, a list of steps joined by ``+`` and applied left to right
when packing (right to left when unpacking):

``raw``
    the bytes as they are (compression would not make them smaller: a PNG, a zip).
``zstd``
    a Zstandard frame (RFC 8878, with the content size in its header), level
    :data:`ZSTD_LEVEL`.
``shuffle:H:S``
    the first ``H`` bytes as they are, then the following whole records of ``S`` bytes
    transposed (byte 0 of every record, then byte 1 of every record, ...), then the
    tail.  Records of floats compress far better so: the sign and exponent bytes of
    neighbouring values are alike.  Used for binary STL (an 84-byte header, then
    50-byte triangles) and GLB (4-byte words, or 8-byte records: Loom's quantized normals).

:func:`pack` tries the plain and, for those media types, the shuffled form and keeps
the smallest.  Why Zstandard, and the ratios measured on the door's blobs, are in
docs/journal.md.
"""

from __future__ import annotations

import numpy as np
import zstandard

#: The Zstandard level blobs are compressed with (1 fast ... 19 small); see docs/journal.md.
ZSTD_LEVEL = 9
#: Media type -> the shuffles worth trying for it, as (header bytes, record bytes).
SHUFFLES: dict[str, tuple[tuple[int, int], ...]] = {
    "model/stl": ((84, 50),),
    "model/gltf-binary": ((0, 4), (0, 8)),  # 4-byte words; Loom's 8-byte quantized normals
}
#: Blobs smaller than this are stored raw: a frame's header would eat the gain.
MIN_COMPRESS = 64


class CodecError(ValueError):
    """Stored bytes that this Loom cannot unpack (an unknown codec, a damaged frame)."""


def shuffle(data: bytes, head: int, stride: int) -> bytes:
    """``data`` with its records of ``stride`` bytes after ``head`` bytes transposed."""
    count = max(len(data) - head, 0) // stride
    if count < 2:
        return data
    body = np.frombuffer(data, dtype=np.uint8, count=count * stride, offset=head).reshape(count, stride)
    return b"".join((data[:head], body.T.tobytes(), data[head + count * stride:]))


def unshuffle(data: bytes, head: int, stride: int) -> bytes:
    """The inverse of :func:`shuffle` (the record count follows from the length)."""
    count = max(len(data) - head, 0) // stride
    if count < 2:
        return data
    body = np.frombuffer(data, dtype=np.uint8, count=count * stride, offset=head).reshape(stride, count)
    return b"".join((data[:head], body.T.tobytes(), data[head + count * stride:]))


def _compress(data: bytes) -> bytes:
    return zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_content_size=True).compress(data)


def pack(media_type: str, data: bytes) -> tuple[str, bytes]:
    """(codec, stored bytes) for a blob: the smallest of raw, zstd and, for some media types, shuffle+zstd."""
    if len(data) < MIN_COMPRESS:
        return "raw", data
    best = ("raw", data)
    candidates = [("zstd", data)]
    candidates += [(f"shuffle:{h}:{s}+zstd", shuffle(data, h, s)) for h, s in SHUFFLES.get(media_type, ())]
    for codec, prepared in candidates:
        stored = _compress(prepared)
        if len(stored) < len(best[1]):
            best = (codec, stored)
    return best


def unpack(codec: str, stored: bytes) -> bytes:
    """The blob's bytes from a stored row; :class:`CodecError` if the codec or the bytes are not readable."""
    data = bytes(stored)
    for step in reversed(codec.split("+")):
        name, _, args = step.partition(":")
        try:
            if name == "raw" and not args:
                continue
            if name == "zstd" and not args:
                data = zstandard.ZstdDecompressor().decompress(data)
                continue
            if name == "shuffle":
                head, stride = (int(a) for a in args.split(":"))
                if head < 0 or stride < 1:
                    raise ValueError(f"a header of {head} bytes and records of {stride} bytes")
                data = unshuffle(data, head, stride)
                continue
        except (zstandard.ZstdError, ValueError) as exc:
            raise CodecError(f"{step} cannot unpack the stored bytes: {exc}") from exc
        raise CodecError(f"unknown codec step {step!r} (of {codec!r}); a newer Loom may have written it")
    return data
