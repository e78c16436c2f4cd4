"""Phenotypes: gene vectors expressed as door surfaces, in this process, a generation at once.

The form model (:class:`loom.models.form.DoorForm`) evaluates every variant of a
generation with one GEMM (``DoorForm.sample_batch``); the meshes are GLB, one per
variant, built with trimesh's ``process=False``.  The pictures — the contact
sheet of a generation and the drawing of a session's lineage — import matplotlib
(Agg) inside the functions.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from loom.paths import split_path

from ._session import Generation, Session, Variant

#: Inputs of the form model a phenotype needs besides the genes.
FORM_INPUTS = ("lattice", "b_pillar_scale", "shape", "bevel_radius")
GLB_MEDIA_TYPE = "model/gltf-binary"


class FormPhenotype:
    """Expresses a session's gene vectors through an in-process DoorForm named ``model`` in the project."""

    def __init__(self, model: str = "form", *, lattice_shape: Sequence[int] = (5, 2, 2)) -> None:
        from loom.models.form import DoorForm

        self.model = model
        self.form = DoorForm(lattice_shape=tuple(int(n) for n in lattice_shape))
        self._indices: tuple[Any, bytes, int] | None = None

    def inputs(self, session: Session, genes: np.ndarray) -> dict[str, Any]:
        """The form model's inputs for a gene vector: the session's starting values with the genes applied."""
        out = {name: session.base[f"{self.model}.{name}"] for name in FORM_INPUTS
               if f"{self.model}.{name}" in session.base}
        for path, value in session.values(genes).items():
            model, param = split_path(path)
            if model == self.model:
                out[param] = value
        return out

    def samples(self, session: Session, variants: Sequence[Variant]) -> np.ndarray:
        """Sampled surfaces (B, R, R, 3) of the variants: one GEMM per distinct (shape, bevel, bone scale)."""
        inputs = [self.inputs(session, v.genes) for v in variants]
        spec = self.form.interface
        keys = [(str(i.get("shape", spec["shape"].default)), float(i.get("bevel_radius", spec["bevel_radius"].default)),
                 float(i.get("b_pillar_scale", spec["b_pillar_scale"].default)), _seed_key(i)) for i in inputs]
        r = self.form.resolution
        out = np.empty((len(variants), r, r, 3))
        for key in dict.fromkeys(keys):
            rows = [k for k, kk in enumerate(keys) if kk == key]
            lattices = np.array([np.asarray(inputs[k].get("lattice", spec["lattice"].default), dtype=float).ravel()
                                 for k in rows])
            out[rows] = self.form.sample_batch(lattices, shape=key[0], bevel_radius=key[1], b_pillar_scale=key[2],
                                               seed_surface=inputs[rows[0]].get("seed_surface"))
        return out

    def faces(self, session: Session) -> np.ndarray:
        i = self.inputs(session, session.current.origin.genes)
        spec = self.form.interface
        return self.form.geometry(str(i.get("shape", spec["shape"].default)),
                                  float(i.get("bevel_radius", spec["bevel_radius"].default)),
                                  float(i.get("b_pillar_scale", spec["b_pillar_scale"].default)),
                                  i.get("seed_surface")).faces

    def meshes(self, session: Session, samples: np.ndarray, names: Sequence[str] = ()) -> list[bytes]:
        """One GLB per sampled surface (the grid's triangles, shared), written directly: no trimesh on this path."""
        faces = self.faces(session)
        key = (faces.shape, faces.ctypes.data)
        if self._indices is None or self._indices[0] != key:
            self._indices = (key, np.ascontiguousarray(faces, dtype=np.uint32).tobytes(), int(faces.max()))
        _, indices, top = self._indices
        return [glb_bytes(s.reshape(-1, 3), indices, top, name=names[k] if k < len(names) else "")
                for k, s in enumerate(samples)]

    def outline(self, session: Session, variant: Variant) -> np.ndarray | None:
        """The window outline of a variant, or None when the form cannot compute it (a folded lattice)."""
        from loom._exceptions import LoomError

        try:
            return self.form.evaluate_outputs(self.inputs(session, variant.genes), ["window_outline"])["window_outline"]
        except LoomError:
            return None


def _seed_key(inputs: Mapping[str, Any]) -> str:
    """The seed surface's hash ("" for none): variants of one seed share a geometry (issue 12, item 7)."""
    seed = inputs.get("seed_surface")
    return seed.sha256 if seed is not None and getattr(seed, "data", b"") else ""


def glb_bytes(vertices: np.ndarray, indices: bytes, top_index: int, *, name: str = "") -> bytes:
    """A binary glTF 2.0 of one triangle mesh: ``vertices`` (n, 3) and ``indices`` (uint32 triangles, as bytes).

    The same file trimesh writes for a mesh without normals or materials, in a
    few microseconds: a JSON chunk (one node, one mesh, two accessors) and a
    binary chunk (indices, then float32 positions), each padded to 4 bytes.
    """
    import json
    import struct

    pos = np.ascontiguousarray(vertices, dtype=np.float32)
    pos_bytes = pos.tobytes()
    n_idx = len(indices) // 4
    doc = {
        "asset": {"version": "2.0", "generator": "loom.models.evolution"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, **({"name": name} if name else {})}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1}, "indices": 0, "mode": 4}]}],
        "buffers": [{"byteLength": len(indices) + len(pos_bytes)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(indices), "target": 34963},
                        {"buffer": 0, "byteOffset": len(indices), "byteLength": len(pos_bytes), "target": 34962}],
        "accessors": [{"bufferView": 0, "componentType": 5125, "count": n_idx, "type": "SCALAR",
                       "min": [0], "max": [top_index]},
                      {"bufferView": 1, "componentType": 5126, "count": len(pos), "type": "VEC3",
                       "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()}],
    }
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = indices + pos_bytes
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([struct.pack("<4sII", b"glTF", 2, total), struct.pack("<II", len(text), 0x4E4F534A), text,
                     struct.pack("<II", len(binary), 0x004E4942), binary])


def verdict_label(variant: Variant, spec_verdicts: Sequence[str]) -> str:
    """A cell label: the number, then each verdict short, then what the variant breaks."""
    from loom.units import format_unit

    head = f"{variant.number}" if variant.number else "0 (origin)"
    v = variant.verdict
    if v is None:
        return head
    if v.error:
        return f"{head}  ✗ {v.error[:48]}"
    parts = []
    for path in spec_verdicts:
        if path not in v.values:
            continue
        x, unit = v.values[path], format_unit(v.units.get(path, ""))
        name = split_path(path).name
        if isinstance(x, bool):
            parts.append(f"{name} {'✓' if x else '✗'}")
        elif isinstance(x, (int, float)):
            parts.append(f"{name} {x:.4g}{' ' + unit if unit else ''}")
        else:
            parts.append(f"{name} {x}")
    lines = [head + ("  ✓" if v.ok else "  ✗ breaks " + "; ".join(v.broken))]
    lines.extend(parts)  # one verdict a line: they stay inside their cell
    return "\n".join(lines)


def contact_sheet(phenotype: FormPhenotype, session: Session, generation: Generation,
                  path: str | os.PathLike[str]) -> str:
    """A PNG of a generation: its origin at the centre of a 3 x 3 grid, its variants around it, labelled."""
    from loom.models.form import render_grid

    variants = generation.variants
    cells = [*variants[:4], generation.origin, *variants[4:]]
    origin_cell = min(4, len(variants))
    grids = phenotype.samples(session, cells)
    outlines = [phenotype.outline(session, v) for v in cells]
    labels = [verdict_label(v, session.spec.verdicts) for v in cells]
    title = (f"session {session.id} — generation {generation.number} ({generation.operator}, "
             f"rate {generation.rate:g})")
    return render_grid(list(grids), labels, path, rows=3, cols=3, title=title, origin=origin_cell,
                       outlines=outlines)


#: The most generations a lineage drawing shows (the most recent ones).
MAX_LINEAGE = 40


def lineage_png(session: Session, path: str | os.PathLike[str] | None = None) -> bytes:
    """A drawing of the session's tree of generations (PNG bytes; also written to ``path`` if given).

    One box per generation (the last MAX_LINEAGE), left to right by depth, with its operator and
    settings; an edge from each generation to its parent; the head framed, and
    committed variants named with their revisions.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    every = session.generations
    gens = every[-MAX_LINEAGE:]  # the drawing grows with what it shows: the most recent generations
    shown = {g.number for g in gens}
    children: dict[int, list[int]] = {}
    for g in gens:
        children.setdefault(g.parent if g.parent in shown else -1, []).append(g.number)
    pos: dict[int, tuple[float, float]] = {}
    row = [0]

    def place(n: int, depth: int) -> None:
        kids = children.get(n, [])
        for k in kids:
            place(k, depth + 1)
        if kids:
            y = sum(pos[k][1] for k in kids) / len(kids)
        else:
            y = float(row[0])
            row[0] += 1
        pos[n] = (float(depth), y)

    for root in children.get(-1, []):
        place(root, 0)
    depth = max((p[0] for p in pos.values()), default=0.0)
    fig, ax = plt.subplots(figsize=(max(6.0, 2.4 * (depth + 1)), max(3.0, 1.1 * max(row[0], 1))), dpi=100)
    for g in gens:
        x, y = pos[g.number]
        if g.parent in shown:
            px, py = pos[g.parent]
            ax.plot([px + 0.35, x - 0.35], [-py, -y], color="#999", lw=1, zorder=1)
        committed = [f"{v.id}→r{v.committed_revision}" for v in g.members
                     if v.committed_revision is not None]
        text = _generation_text(g) + ("\ncommitted " + ", ".join(committed) if committed else "")
        ax.text(x, -y, text, ha="center", va="center", fontsize=7, zorder=2,
                bbox={"boxstyle": "round,pad=0.4", "fc": "#fff7e0" if g.number == session.head else "white",
                      "ec": "#c60" if g.number == session.head else "#555", "lw": 1.6 if g.number == session.head else 0.8})
    ax.set_xlim(-0.6, depth + 0.6)
    ax.set_ylim(-(row[0] - 0.5), 0.5)
    ax.axis("off")
    drawn = "" if len(gens) == len(every) else f" (the last {len(gens)} drawn)"
    ax.set_title(f"session {session.id} (seed {session.seed}): {len(every)} generations{drawn}, head {session.head}",
                 fontsize=9, loc="left")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        with open(path, "wb") as f:
            f.write(data)
    return data


def _generation_text(g: Generation) -> str:
    s: Mapping[str, Any] = g.settings
    what = {"start": f"rate {s.get('rate', g.rate):g}", "mutate": f"rate {s.get('rate', g.rate):g}",
            "steer": "rank " + " ".join(f"{r['variant'].split('.')[1]}{'+' if r['weight'] > 0 else '-'}"
                                        for r in s.get("ranks", [])),
            "select": f"from {s.get('variant', '')}"}.get(g.operator, " × ".join(s.get("parents", [])))
    return f"G{g.number} {g.operator}\n{what}"
