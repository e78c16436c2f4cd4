"""Benchmark: the GLBs of a generation (nine variants) and of the door, against a positions-only GLB.

Run: ``.venv/bin/python benchmarks/bench_glb.py [--rounds N] [--quick]``

- Case: the evolution path's nine GLBs of a generation
  (``loom.models.evolution._phenotype.glb_bytes``: Y-up positions, normals, a
  material, names; docs/meshes.md), from sampled surfaces of one GEMM.
- Case: one ``mesh_glb`` of the form model's writer (triangles as an array).
- Floor, interleaved: the same nine meshes as the smallest GLB that holds them — JSON,
  uint32 indices and float32 positions, no normals, no material, no rotation (what
  Loom wrote before issue 11; kept here as a floor).  The ratio is what correct glTF
  costs over a bare container.  Both wall time and the thread's CPU time are shown,
  since the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import struct
import time

import numpy as np

from _common import fmt_spread, median
from loom.models.evolution._phenotype import glb_bytes
from loom.models.form import DoorForm
from loom.models.form._export import glb_bytes as form_glb_bytes


def bare_glb(vertices: np.ndarray, indices: bytes, top: int) -> bytes:
    """The floor: a GLB of positions and indices only."""
    pos = np.ascontiguousarray(vertices, dtype=np.float32)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 1}, "indices": 0}]}],
           "buffers": [{"byteLength": len(indices) + pos.nbytes}],
           "bufferViews": [{"buffer": 0, "byteLength": len(indices)},
                           {"buffer": 0, "byteOffset": len(indices), "byteLength": pos.nbytes}],
           "accessors": [{"bufferView": 0, "componentType": 5125, "count": len(indices) // 4, "type": "SCALAR",
                          "min": [0], "max": [top]},
                         {"bufferView": 1, "componentType": 5126, "count": len(pos), "type": "VEC3",
                          "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()}]}
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = indices + pos.tobytes()
    return b"".join([struct.pack("<4sII", b"glTF", 2, 28 + len(text) + len(binary)),
                     struct.pack("<II", len(text), 0x4E4F534A), text, struct.pack("<II", len(binary), 0x004E4942),
                     binary])


def timed(fn, clock) -> float:  # noqa: ANN001
    t0 = clock()
    fn()
    return clock() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=300)
    parser.add_argument("--quick", action="store_true", help="30 rounds, for a smoke run")
    args = parser.parse_args()
    rounds = 30 if args.quick else args.rounds

    form = DoorForm()
    geo = form.geometry()
    samples = geo.sample_batch(np.random.default_rng(0).uniform(-0.03, 0.03, (9, 60))).reshape(9, -1, 3)
    indices = np.ascontiguousarray(geo.faces, dtype=np.uint32).tobytes()
    top = int(geo.faces.max())

    cases = {
        "floor: nine positions-only GLBs": lambda: [bare_glb(s, indices, top) for s in samples],
        "nine variant GLBs (evolution path)": lambda: [glb_bytes(s, indices, name=f"1.{k}")
                                                       for k, s in enumerate(samples)],
        "one door GLB (form model's writer)": lambda: form_glb_bytes(samples[0], geo.faces),
    }
    for fn in cases.values():  # warm up
        for _ in range(5):
            fn()
    wall = {k: [] for k in cases}
    cpu = {k: [] for k in cases}
    for _ in range(rounds):  # interleaved, so every case sees the same machine
        for name, fn in cases.items():
            wall[name].append(timed(fn, time.perf_counter))
            cpu[name].append(timed(fn, time.thread_time))
    floor_wall, floor_cpu = median(wall["floor: nine positions-only GLBs"]), median(cpu["floor: nine positions-only GLBs"])
    sizes = {"floor: nine positions-only GLBs": len(bare_glb(samples[0], indices, top)),
             "nine variant GLBs (evolution path)": len(glb_bytes(samples[0], indices, name="1.0")),
             "one door GLB (form model's writer)": len(form_glb_bytes(samples[0], geo.faces))}
    print(f"{'case':38s} {'wall median':>12s} {'spread (ms)':>16s} {'x floor':>8s} {'CPU median':>11s} {'x floor':>8s}"
          f" {'bytes/GLB':>10s}")
    for name in cases:
        w, c = median(wall[name]), median(cpu[name])
        print(f"{name:38s} {w * 1e3:9.2f} ms {fmt_spread(wall[name], digits=2):>16s} {w / floor_wall:8.2f} "
              f"{c * 1e3:8.2f} ms {c / floor_cpu:8.2f} {sizes[name]:10d}")


if __name__ == "__main__":
    main()
