"""Printable forms and variant export: the door skin thickened into a closed solid, in millimetres.

A surface is an open skin; a printer or a slicer needs a closed, watertight solid.  The
solid here is built on a sampled grid of the exact B-spline surface S(u, v):

* the outer skin: the samples P_ab = S(u_a, v_b), scaled to the print (``scale``, e.g.
  0.1 for 1:10) and to millimetres;
* the inner skin: each sample offset inward along the unit normal by the wall thickness
  t (in millimetres of the print), Q_ab = P_ab - t n_ab, with n = S_v x S_u / |S_v x S_u|
  (outward, +y) from the surface's own derivatives (the mesh's vertex normals where the
  surface is degenerate, as the archetype's collapsed corners are);
* side walls: two triangles for each boundary edge of the grid, joining it to its
  offset copy.

The three parts share their boundary vertices, so every edge belongs to exactly two
triangles (watertight and manifold) and every triangle faces outward (positive volume).
The offset is exact at the samples; it folds where t exceeds the local radius of
curvature of the scaled surface, and :func:`thick_solid` refuses that rather than
writing a self-intersecting solid.  The volume is ``t * area - t**2 * integral of H dA``
(H the mean curvature), which the tests check against the surface's own area.

Every STL Loom writes is in millimetres (:func:`loom.models.form._export.stl_bytes`);
GLB is in metres, glTF's unit.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from loom import Blob
from loom._exceptions import ValidationError

from ._bspline import BSplineSurface
from ._geometry import grid_faces

#: Wall thickness of a printed form, millimetres of the print.
DEFAULT_WALL_MM = 2.0
#: Samples per parameter direction of a printable solid.
DEFAULT_PRINT_RESOLUTION = 96
#: Bounds of the print scale (model size over real size) and of the samples per direction.
SCALE_RANGE = (1e-3, 10.0)
RESOLUTION_RANGE = (8, 512)
#: Export formats and their media types.
FORMATS = {"step": "model/step", "stl": "model/stl", "glb": "model/gltf-binary"}
MM_PER_M = 1000.0

_SCALE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*:\s*(\d+(?:\.\d*)?|\.\d+)\s*$")


def parse_scale(text: str) -> float:
    """The scale "1:10" as a factor (0.1): model length over real length.

    ValidationError naming the text when it is not "A:B" with A and B positive numbers,
    or when A/B lies outside SCALE_RANGE.
    """
    m = _SCALE.match(str(text))
    if not m:
        raise ValidationError([f"scale: {text!r} is not of the form A:B with positive numbers (e.g. 1:10)"])
    a, b = float(m.group(1)), float(m.group(2))
    if a <= 0.0 or b <= 0.0:
        raise ValidationError([f"scale: {text!r} has a zero side; both sides must be positive (e.g. 1:10)"])
    return check_scale(a / b, what=f"scale {text!r}")


def check_scale(scale: float, *, what: str = "scale") -> float:
    lo, hi = SCALE_RANGE
    if not (math.isfinite(scale) and lo <= scale <= hi):
        raise ValidationError([f"{what}: {scale:g} is outside {lo:g} to {hi:g} (model length over real length)"])
    return float(scale)


def _unit_normals(points: np.ndarray, su: np.ndarray, sv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit outward normals (S_v x S_u) at the samples; the mesh's vertex normals where that is degenerate."""
    n = np.cross(sv, su).reshape(-1, 3)
    length = np.linalg.norm(n, axis=1)
    bad = length <= 1e-9 * max(float(length.max()), 1e-300)
    if bad.any():
        p = points.reshape(-1, 3)
        face_n = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
        vertex_n = np.zeros_like(p)
        for k in range(3):
            np.add.at(vertex_n, faces[:, k], face_n)
        n[bad] = vertex_n[bad]
        length = np.linalg.norm(n, axis=1)
        n = _fill_from_neighbours(n, length > 0.0, rows=points.shape[0])
        length = np.linalg.norm(n, axis=1)
        flat = length <= 0.0
        if flat.any():
            x, y, z = p[int(np.argmax(flat))]
            raise ValidationError([f"printable: {int(flat.sum())} of {len(p)} samples of the surface have no normal "
                                   f"(a region collapsed to a line or a point, first at ({x:.4g}, {y:.4g}, {z:.4g}) "
                                   f"in the print's mm), so its wall has no direction there"])
    return n / length[:, None]


def _fill_from_neighbours(normals: np.ndarray, known: np.ndarray, *, rows: int, rounds: int = 4) -> np.ndarray:
    """Normals where none is known (a collapsed corner), as the sum of the unit normals of their grid neighbours."""
    n = normals.reshape(rows, -1, 3).copy()
    ok = known.reshape(rows, -1).copy()
    for _ in range(rounds):
        if ok.all():
            break
        unit = np.where(ok[..., None], n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300), 0.0)
        pad = np.pad(unit, ((1, 1), (1, 1), (0, 0)))
        near = sum(pad[1 + da:pad.shape[0] - 1 + da, 1 + db:pad.shape[1] - 1 + db]
                   for da in (-1, 0, 1) for db in (-1, 0, 1))
        fill = ~ok & (np.linalg.norm(near, axis=-1) > 0.0)
        n[fill] = near[fill]
        ok |= fill
    return n.reshape(-1, 3)


def boundary_loop_faces(rows: int, cols: int, offset: int) -> np.ndarray:
    """The side walls of a rows x cols grid and its copy at vertex ``offset``: two triangles per boundary edge.

    Each boundary edge a -> b (as the grid's triangles, facing +y, traverse it) gives the
    triangles (b, a, a') and (b, a', b'), a' = a + offset: they traverse the edge b -> a
    and its copy a' -> b', the opposite ways of the outer and the (reversed) inner skin.
    """
    faces = grid_faces(rows, cols)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = edges.min(axis=1) * (rows * cols) + edges.max(axis=1)  # one integer per undirected edge
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse.ravel()] == 1]
    a, b = boundary[:, 0], boundary[:, 1]
    return np.concatenate([np.stack([b, a, a + offset], 1), np.stack([b, a + offset, b + offset], 1)])


def thick_solid(surface: BSplineSurface, *, thickness_mm: float = DEFAULT_WALL_MM, scale: float = 1.0,
                resolution: int = DEFAULT_PRINT_RESOLUTION) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) in mm, faces (m, 3)): the surface at ``scale``, thickened inward by ``thickness_mm``.

    ValidationError when the thickness, scale or resolution is out of range, or when the
    inward offset folds (the wall is thicker than the scaled surface's radius of curvature
    somewhere; the message says where, in the surface's own metres).
    """
    check_scale(scale)
    if not (math.isfinite(thickness_mm) and thickness_mm > 0.0):
        raise ValidationError([f"thickness: {thickness_mm:g} mm is not a positive number of millimetres"])
    lo, hi = RESOLUTION_RANGE
    if not lo <= int(resolution) <= hi:
        raise ValidationError([f"resolution: {resolution} samples is outside {lo} to {hi}"])
    r = int(resolution)
    t = np.linspace(0.0, 1.0, r)
    factor = MM_PER_M * scale
    outer = _grid(surface, t) * factor
    faces = grid_faces(r, r)
    normals = _unit_normals(outer, _grid(surface, t, du=1), _grid(surface, t, dv=1), faces)
    outer = outer.reshape(-1, 3)
    inner = outer - thickness_mm * normals
    # The offset must not fold: every inner triangle keeps the orientation of its outer one.
    n_out = np.cross(outer[faces[:, 1]] - outer[faces[:, 0]], outer[faces[:, 2]] - outer[faces[:, 0]])
    n_in = np.cross(inner[faces[:, 1]] - inner[faces[:, 0]], inner[faces[:, 2]] - inner[faces[:, 0]])
    regular = np.linalg.norm(n_out, axis=1) > 1e-12 * float(np.linalg.norm(n_out, axis=1).max())
    folded = (np.einsum("ij,ij->i", n_out, n_in) <= 0.0) & regular
    if folded.any():
        worst = int(np.flatnonzero(folded)[0])
        x, y, z = outer[faces[worst, 0]] / factor
        raise ValidationError([f"thickness: a {thickness_mm:g} mm wall at scale {scale:g} folds the inner skin at "
                               f"{int(folded.sum())} of {len(faces)} triangles (first near x={x:.3f} m, y={y:.3f} m, "
                               f"z={z:.3f} m): it is thicker than the surface's radius of curvature there"])
    n = r * r
    vertices = np.vstack([outer, inner])
    solid = np.concatenate([faces, faces[:, ::-1] + n, boundary_loop_faces(r, r, n)])
    return vertices, solid.astype(np.int64)


def _grid(surface: BSplineSurface, t: np.ndarray, du: int = 0, dv: int = 0) -> np.ndarray:
    """``surface.grid(t, t, du, dv)`` as two matrix products (Nu P Nv^T per coordinate), not a 3-operand einsum."""
    bu, bv = surface.basis_u(t, du), surface.basis_v(t, dv)
    return np.einsum("ai,ijc->ajc", bu, np.einsum("ijc,bj->ibc", surface.control, bv, optimize=True),
                     optimize=True)


def variant_surface(form: Any, inputs: Mapping[str, Any]) -> BSplineSurface:
    """The exact deformed surface a DoorForm makes of ``inputs`` (AnalysisError for a folded lattice)."""
    spec = form.interface
    shape = str(inputs.get("shape", spec["shape"].default))
    bevel = float(inputs.get("bevel_radius", spec["bevel_radius"].default))
    control = form.evaluate_outputs(inputs, ["control_net"])["control_net"]
    return form.base(shape, bevel, inputs.get("seed_surface")).surface.with_control(control)


def export_form(form: Any, inputs: Mapping[str, Any], *, format: str, printable: bool = False,  # noqa: A002
                scale: float | None = None, thickness_mm: float = DEFAULT_WALL_MM,
                resolution: int = DEFAULT_PRINT_RESOLUTION, name: str = "door") -> Blob:
    """One file of the form a DoorForm makes of ``inputs``: ``format`` "step", "stl" or "glb".

    * step: the exact B-spline surface as one face, metres (no scale, not printable);
    * stl: the skin's sampled grid in millimetres; printable (or with a ``scale``) the
      closed solid of :func:`thick_solid`, millimetres at ``scale``;
    * glb: the skin's sampled grid in metres (glTF's unit); printable, the closed solid,
      metres at ``scale``.

    ValidationError for an unknown format or settings that do not fit it, with every
    problem listed; AnalysisError (from the form) for a folded lattice.
    """
    from ._export import glb_bytes, step_bytes, stl_bytes

    problems = []
    if format not in FORMATS:
        problems.append(f"format: {format!r} is not one of {', '.join(FORMATS)}")
    if scale is not None:
        try:
            check_scale(float(scale))
        except ValidationError as exc:
            problems.extend(exc.problems)
    if format == "step" and (printable or scale is not None):
        problems.append("format: step is the exact surface at full size in metres; a printable solid or a scale "
                        "is for stl or glb")
    if problems:
        raise ValidationError(problems)
    surface = variant_surface(form, inputs)
    if format == "step":
        return Blob(FORMATS["step"], step_bytes(surface, name=name))
    solid = printable or scale is not None
    if solid:
        vertices, faces = thick_solid(surface, thickness_mm=thickness_mm, scale=1.0 if scale is None else scale,
                                      resolution=resolution)
    else:
        t = np.linspace(0.0, 1.0, form.resolution)
        vertices, faces = surface.grid(t, t).reshape(-1, 3), grid_faces(form.resolution, form.resolution)
        vertices = vertices * MM_PER_M  # in mm, as the solid's
    if format == "stl":
        return Blob(FORMATS["stl"], stl_bytes(vertices / MM_PER_M, faces))
    return Blob(FORMATS["glb"], glb_bytes(vertices / MM_PER_M, faces))
