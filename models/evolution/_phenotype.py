"""Phenotypes: gene vectors expressed by the spec's phenotype model, in this process, a generation at once.

A model **publishes a phenotype** when its interface has BLOB outputs (typed
artifacts: a media type and bytes).  :class:`ModelPhenotype` expresses any such
model by evaluating an in-process instance for each variant and keeping its blobs.
The form model (:class:`loom.models.form.DoorForm`) has a fast path,
:class:`FormPhenotype`: every variant of a generation with one GEMM
(``DoorForm.sample_batch``) and a GLB per variant written directly (no trimesh) with
the form model's glTF conventions.  The pictures
— the contact sheet of a generation and the drawing of a session's lineage —
import matplotlib (Agg) inside the functions.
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


def load_model(run: str, options: Mapping[str, Any] | None = None) -> Any:
    """An instance of the model class named ``"package.module:Class"``; ValidationError naming what failed."""
    import importlib

    from loom import Model
    from loom._exceptions import ValidationError

    module_name, sep, attr = run.partition(":")
    if not sep or not module_name or not attr:
        raise ValidationError([f"{run!r}: a model class is named as 'package.module:Class'"])
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValidationError([f"{run}: cannot be loaded in the evolution service's process ({exc})"]) from exc
    if not (isinstance(cls, type) and issubclass(cls, Model)):
        raise ValidationError([f"{run}: {attr} is not a loom.Model subclass"])
    return cls(**dict(options or {}))


def artifact_outputs(interface: Any) -> dict[str, str]:
    """{output name: media type} of a model's BLOB outputs: the artifacts its phenotype is made of."""
    from loom import ValueType

    return {p.name: p.media_type for p in interface.outputs if p.type is ValueType.BLOB}


class ModelPhenotype:
    """Expresses a session's gene vectors through an in-process instance of any model that publishes a
    phenotype (BLOB outputs): one evaluation per variant, the blobs of the media types asked for."""

    def __init__(self, model: str, instance: Any) -> None:
        self.model = model
        self.instance = instance
        self.outputs = artifact_outputs(instance.interface)
        if not self.outputs:
            from loom._exceptions import ValidationError

            raise ValidationError([f"phenotype model {model}: publishes no phenotype (it has no BLOB outputs, "
                                   f"the typed artifacts a phenotype is made of)"])

    @property
    def media_types(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.outputs.values()))

    def input_paths(self) -> list[str]:
        return [f"{self.model}.{p.name}" for p in self.instance.interface.inputs]

    def inputs(self, session: Session, genes: np.ndarray) -> dict[str, Any]:
        out = {p.name: session.base[f"{self.model}.{p.name}"] for p in self.instance.interface.inputs
               if f"{self.model}.{p.name}" in session.base}
        for path, value in session.values(genes).items():
            model, param = split_path(path)
            if model == self.model:
                out[param] = value
        return out

    def artifacts(self, session: Session, variants: Sequence[Variant], media_types: Sequence[str]) -> list[tuple]:
        from loom._exceptions import LoomError

        names = [n for n, m in self.outputs.items() if m in media_types]
        evaluate = getattr(self.instance, "evaluate_outputs", None)
        out = []
        for v in variants:
            try:
                result = (evaluate(self.inputs(session, v.genes), names) if evaluate is not None
                          else self.instance.evaluate(self.inputs(session, v.genes)))
            except LoomError:
                out.append(())  # a variant the model cannot express (its verdict says why) has no artifacts
                continue
            out.append(tuple(result[n] for n in names if n in result))
        return out

    def artifact(self, session: Session, variant: Variant, media_type: str) -> Any:
        """The variant's first artifact of ``media_type`` (a Blob); the model's error (a LoomError) if it cannot
        express the variant, ValidationError naming what it makes if it makes no such artifact."""
        from loom._exceptions import ValidationError

        names = [n for n, m in self.outputs.items() if m == media_type]
        if not names:
            raise ValidationError([f"format: the phenotype model {self.model} makes no {media_type} (it makes "
                                   f"{', '.join(self.media_types)})"])
        evaluate = getattr(self.instance, "evaluate_outputs", None)
        inputs = self.inputs(session, variant.genes)
        result = evaluate(inputs, names[:1]) if evaluate is not None else self.instance.evaluate(inputs)
        return result[names[0]]


class FormPhenotype:
    """Expresses a session's gene vectors through an in-process DoorForm named ``model`` in the project."""

    media_types = (GLB_MEDIA_TYPE,)

    def __init__(self, model: str = "form", *, lattice_shape: Sequence[int] = (5, 2, 2)) -> None:
        from loom.models.form import DoorForm

        self.model = model
        self.form = DoorForm(lattice_shape=tuple(int(n) for n in lattice_shape))
        self._indices: tuple[Any, bytes] | None = None

    def input_paths(self) -> list[str]:
        return [f"{self.model}.{p}" for p in FORM_INPUTS]

    def artifacts(self, session: Session, variants: Sequence[Variant], media_types: Sequence[str]) -> list[tuple]:
        from loom import Blob

        if GLB_MEDIA_TYPE not in media_types:
            return [() for _ in variants]
        glbs = self.meshes(session, self.samples(session, variants), [v.id for v in variants])
        return [(Blob(GLB_MEDIA_TYPE, g),) for g in glbs]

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
        """Sampled surfaces (B, R, R, 3) of the variants: one GEMM per distinct (shape, bevel, seed), each variant
        with its own bone scale (``DoorForm.sample_variants``)."""
        inputs = [self.inputs(session, v.genes) for v in variants]
        spec = self.form.interface
        keys = [(str(i.get("shape", spec["shape"].default)), float(i.get("bevel_radius", spec["bevel_radius"].default)),
                 _seed_key(i)) for i in inputs]
        scales = np.array([float(i.get("b_pillar_scale", spec["b_pillar_scale"].default)) for i in inputs])
        r = self.form.resolution
        out = np.empty((len(variants), r, r, 3))
        default = np.asarray(spec["lattice"].default, dtype=float)
        for key in dict.fromkeys(keys):
            rows = [k for k, kk in enumerate(keys) if kk == key]
            lattices = np.array([np.asarray(inputs[k].get("lattice", default), dtype=float).ravel() for k in rows])
            out[rows] = self.form.sample_variants(lattices, scales[rows], shape=key[0], bevel_radius=key[1],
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
            self._indices = (key, np.ascontiguousarray(faces, dtype=np.uint32).tobytes())
        indices = self._indices[1]
        return [glb_bytes(s.reshape(-1, 3), indices, name=names[k] if k < len(names) else "")
                for k, s in enumerate(samples)]

    def outline(self, session: Session, variant: Variant) -> np.ndarray | None:
        """The window outline of a variant, or None when the form cannot compute it (a folded lattice)."""
        from loom._exceptions import LoomError

        try:
            return self.form.evaluate_outputs(self.inputs(session, variant.genes), ["window_outline"])["window_outline"]
        except LoomError:
            return None


def _seed_key(inputs: Mapping[str, Any]) -> str:
    """The seed surface's hash ("" for none): variants of one seed share a base surface (issue 12, item 7)."""
    seed = inputs.get("seed_surface")
    return seed.sha256 if seed is not None and getattr(seed, "data", b"") else ""


def glb_bytes(vertices: np.ndarray, indices: bytes, *, name: str = "") -> bytes:
    """A binary glTF 2.0 of one variant's mesh: ``vertices`` (n, 3), ``indices`` (uint32 triangles, as bytes).

    The form model's conventions (``loom.models.form._gltf``, docs/meshes.md): Y-up,
    metres, per-vertex normals, a double-sided paint material, the scene, node and mesh
    named ``name`` (the variant id; ``variant`` when none is given).  Written with
    numpy, no trimesh.
    """
    from loom.models.form._gltf import glb

    return glb(vertices, indices, name=name or "variant")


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


def sheet_side(variants: int) -> int:
    """Cells a side of the contact sheet of ``variants`` variants and the origin: 3 up to 8, 4 up to 15, 5 up to 24."""
    side = 3
    while side * side < variants + 1:
        side += 1
    return side


def contact_sheet(phenotype: FormPhenotype, session: Session, generation: Generation,
                  path: str | os.PathLike[str]) -> str:
    """A PNG of a generation: its origin at the centre of a square grid (3 x 3 for up to 8 variants, 4 x 4 up to
    15, 5 x 5 up to 24), its variants around it, labelled.  After mating the centre shows every parent."""
    from loom.models.form import render_grid

    if not isinstance(phenotype, FormPhenotype):
        from loom._exceptions import ValidationError

        raise ValidationError([f"session {session.id}: the contact sheet draws sampled surfaces of a form model; "
                               f"the phenotype model {phenotype.model} is expressed as artifacts only "
                               f"(ExpressVariants)"])
    variants = generation.variants
    side = sheet_side(len(variants))
    centre_cell = min((side // 2) * side + side // 2, len(variants))
    centre = generation.centre
    cells: list[Any] = [*variants[:centre_cell], None, *variants[centre_cell:]]
    members = [*variants, *centre]
    grids = list(phenotype.samples(session, members))
    outlines_all = [phenotype.outline(session, v) for v in members]
    by_id = {id(v): (g, o) for v, g, o in zip(members, grids, outlines_all)}
    forms: list[Any] = []
    outlines: list[Any] = []
    labels = []
    for v in cells:
        if v is None:
            forms.append([by_id[id(c)][0] for c in centre] if len(centre) > 1 else by_id[id(centre[0])][0])
            outlines.append([by_id[id(c)][1] for c in centre] if len(centre) > 1 else by_id[id(centre[0])][1])
            labels.append(verdict_label(centre[0], session.spec.verdicts) if len(centre) == 1 else
                          "parents " + " × ".join(c.id for c in centre))
        else:
            forms.append(by_id[id(v)][0])
            outlines.append(by_id[id(v)][1])
            labels.append(verdict_label(v, session.spec.verdicts))
    title = (f"session {session.id} — generation {generation.number} ({generation.operator}, "
             f"rate {generation.rate:g})")
    return render_grid(forms, labels, path, rows=side, cols=side, title=title, origin=centre_cell,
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
