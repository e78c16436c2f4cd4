"""The evolution service's messages as the page reads them (JSON), and a generation's meshes in one response."""

from __future__ import annotations

import json
import struct
from typing import Any

from loom.codec import from_proto
from loom.evolution.v1 import evolution_pb2 as epb

from ._backend import json_value

#: A_i of the marks the page sets (as `loom evolve rank`: docs/evolution.md).
MARKS = {"++": 1.0, "+": 0.5, "-": -0.5, "--": -1.0}


def _optional(msg: Any, field: str) -> Any:  # noqa: ANN401
    return getattr(msg, field) if msg.HasField(field) else None


def operator_name(value: int) -> str:
    return epb.Operator.Name(value).removeprefix("OPERATOR_").lower().replace("_", "-")


def variant_json(v: epb.Variant) -> dict[str, Any]:
    out: dict[str, Any] = {"id": v.variant_id, "generation": v.generation, "number": v.number,
                           "operator": operator_name(v.operator), "parents": list(v.parents),
                           "genes": list(v.genes), "resamples": v.resamples,
                           "committed_revision": _optional(v, "committed_revision"), "verdict": None}
    if v.HasField("verdict"):
        out["verdict"] = {"ok": v.verdict.ok, "error": v.verdict.error, "revision": _optional(v.verdict, "revision"),
                          "broken": list(v.verdict.broken_constraints),
                          "values": {p.path: {"value": json_value(from_proto(p.value)), "unit": p.unit}
                                     for p in v.verdict.values}}
    return out


def generation_json(g: epb.Generation) -> dict[str, Any]:
    return {"number": g.number, "parent": _optional(g, "parent"), "operator": operator_name(g.operator),
            "rate": g.rate, "members": [variant_json(v) for v in [g.origin, *g.variants]]}


def session_json(s: epb.Session) -> dict[str, Any]:
    return {"id": s.session_id, "seed": s.seed, "name": s.spec.name, "base_revision": s.base_revision,
            "author": s.author, "momentum": s.momentum, "head_generation": s.head_generation,
            "generation_count": s.generation_count,
            "genes": [{"path": g.path, "name": g.name or g.path, "minimum": g.minimum, "maximum": g.maximum}
                      for g in s.spec.genes],
            "verdicts": list(s.spec.verdicts), "constraints": list(s.spec.constraints)}


def pack_meshes(response: epb.ExpressVariantsResponse, members: set[int] | None) -> bytes:
    """The generation's GLBs in one body: a little-endian uint32 header length, the JSON header
    ``{"generation": G, "meshes": [{"id", "number", "size"}...]}``, then the GLBs one after another."""
    header: list[dict[str, Any]] = []
    blobs: list[bytes] = []
    for p in response.phenotypes:
        number = int(p.variant_id.rpartition(".")[2])
        if members is not None and number not in members:
            continue
        glb = next((a for a in p.artifacts if a.media_type == "model/gltf-binary"), None)
        if glb is None:
            continue
        header.append({"id": p.variant_id, "number": number, "size": len(glb.data)})
        blobs.append(bytes(glb.data))
    text = json.dumps({"generation": response.generation, "meshes": header}).encode()
    return struct.pack("<I", len(text)) + text + b"".join(blobs)
