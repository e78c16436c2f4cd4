"""GLB files checked from outside Loom: the Khronos glTF validator, and a reader of the container of our own.

- :func:`validate` runs tools/gltf-validator/validate.mjs (the npm ``gltf-validator``,
  pinned by its package-lock.json, installed by ``make gltf-validator``) on GLBs and
  returns the validator's reports; :func:`assert_valid` asks 0 errors and 0 warnings.
- :func:`three_load` loads GLBs with three.js's GLTFLoader (tools/gltf-validator/three-load.mjs)
  and returns the meshes three.js made: their materials, attributes and world bounds.
- :func:`read_glb` parses a GLB with ``struct`` and ``json`` only (glTF 2.0 §4.4: the
  12-byte header, the JSON chunk, the BIN chunk), and :func:`accessor` reads an
  accessor's data as numpy, independently of Loom's writer and of trimesh.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

VALIDATOR = Path(__file__).resolve().parents[2] / "tools" / "gltf-validator"


def _run(script: str, package: str, blobs: dict[str, bytes]) -> dict[str, Any]:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the glTF checks need Node.js 18 or later")
    if not (VALIDATOR / "node_modules" / package / "package.json").is_file():
        pytest.fail(f"the npm package {package} of tools/gltf-validator is not installed: run `make gltf-validator`")
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k, data in enumerate(blobs.values()):
            path = Path(tmp) / f"{k}.glb"
            path.write_bytes(data)
            paths.append(str(path))
        proc = subprocess.run([node, str(VALIDATOR / script), *paths], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def validate(blobs: dict[str, bytes]) -> dict[str, dict[str, Any]]:
    """The validator's report of each GLB (name -> report), all in one Node.js process."""
    return dict(zip(blobs, _run("validate.mjs", "gltf-validator", blobs)["reports"]))


def three_load(blobs: dict[str, bytes]) -> dict[str, list[dict[str, Any]]]:
    """What three.js's GLTFLoader makes of each GLB (name -> its meshes: name, material, bounds...)."""
    return {name: f["meshes"] for name, f in zip(blobs, _run("three-load.mjs", "three", blobs)["files"])}


def assert_valid(blobs: dict[str, bytes]) -> dict[str, dict[str, Any]]:
    """Every GLB passes the validator with no error and no warning; returns the reports (infos, hints left)."""
    reports = validate(blobs)
    for name, report in reports.items():
        issues = report["issues"]
        bad = [m for m in issues["messages"] if m["severity"] in (0, 1)]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, f"{name}: {json.dumps(bad, indent=1)}"
        assert report["info"]["version"] == "2.0" and report["mimeType"] == "model/gltf-binary", name
    return reports


def remaining(reports: dict[str, dict[str, Any]]) -> set[tuple[int, str]]:
    """The (severity, code) of the infos (2) and hints (3) the reports hold."""
    return {(m["severity"], m["code"]) for r in reports.values() for m in r["issues"]["messages"]}


def read_glb(data: bytes) -> tuple[dict[str, Any], bytes]:
    """The JSON document and the BIN chunk of a GLB, its framing checked."""
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_len % 4 == 0
    doc = json.loads(data[20:20 + json_len])
    at = 20 + json_len
    bin_len, bin_type = struct.unpack_from("<II", data, at)
    assert bin_type == 0x004E4942 and bin_len % 4 == 0 and at + 8 + bin_len == len(data)
    return doc, data[at + 8:at + 8 + bin_len]


#: The step of a normal stored as a normalized int16 (KHR_mesh_quantization), as Loom's GLBs store them.
NORMAL_STEP = 1.0 / 32767
#: How far such a normal's length may be from 1: each of its three components rounded by half a step, and
#: the float32 unit vector it was rounded from.
UNIT_TOL = np.sqrt(3) * NORMAL_STEP / 2 + 1e-6
_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def accessor(doc: dict[str, Any], binary: bytes, index: int) -> np.ndarray:
    """An accessor's elements (count, width) from the BIN chunk, read by its view's stride, normalized integers
    as the floats they stand for."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_COMPONENTS[acc["componentType"]]).newbyteorder("<")
    width = _WIDTHS[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride", width * dtype.itemsize)  # bytes from one element to the next
    assert stride % dtype.itemsize == 0 and stride >= width * dtype.itemsize
    items = (acc["count"] - 1) * stride // dtype.itemsize + width  # the last element ends the accessor
    assert start + items * dtype.itemsize <= view.get("byteOffset", 0) + view["byteLength"]
    flat = np.frombuffer(binary, dtype=dtype, count=items, offset=start)
    values = np.lib.stride_tricks.as_strided(flat, shape=(acc["count"], width), strides=(stride, dtype.itemsize))
    if acc.get("normalized"):  # KHR_mesh_quantization's rule for signed components: max(c / (2^(b-1) - 1), -1)
        return np.maximum(values / float(np.iinfo(dtype).max), -1.0)
    return values.copy()


def mesh_of(data: bytes) -> dict[str, Any]:
    """The one mesh of a Loom GLB: its document, positions, normals, triangles and material."""
    doc, binary = read_glb(data)
    (prim,) = doc["meshes"][doc["nodes"][doc["scenes"][doc["scene"]]["nodes"][0]]["mesh"]]["primitives"]
    return {"doc": doc, "positions": accessor(doc, binary, prim["attributes"]["POSITION"]).astype(float),
            "normals": accessor(doc, binary, prim["attributes"]["NORMAL"]).astype(float),
            "triangles": accessor(doc, binary, prim["indices"]).reshape(-1, 3).astype(np.int64),
            "material": doc["materials"][prim["material"]], "mode": prim.get("mode", 4)}


class DoorNetwork:
    """A project of one in-process form model at its defaults (what the evolution Workbench asks of a network)."""

    def __init__(self, form) -> None:  # noqa: ANN001
        self.interface = form.interface

    def interfaces(self):  # noqa: ANN201
        return ({"form": self.interface}, [f"form.{p.name}" for p in self.interface.inputs],
                {"form": "loom.models.form:DoorForm"})

    def read(self, paths):  # noqa: ANN001, ANN201
        return 0, {p: self.interface[p.split(".", 1)[1]].default for p in paths}
