"""Scan import: fit the lattice deformer to a point cloud by linear least squares.

The deformed surface is ``S(u, v; D) = S0(u, v) + W(u, v) D``: linear in the node
displacements D (W is the B-spline basis at (u, v) times the Bernstein weights of the
control points).  What is not linear is which surface point a scan point belongs to.
The fit alternates the two, like ICP:

1. correspondence: each scan point q_k takes the parameters (u_k, v_k) of its closest
   point on the current surface (nearest of a 129 x 129 sampling, then Gauss–Newton
   foot-point steps on the exact surface), and the unit normal n_k there;
2. displacements: with (u_k, v_k) and n_k fixed, minimise
   ``(1/N) [sum_interior (n_k . (S0_k + W_k D - q_k))^2 + sum_edge |S0_k + W_k D - q_k|^2]
   + lambda |D|^2``: point-to-plane for points whose foot point is inside the surface
   (they say nothing about sliding along it), point-to-point for points whose foot
   point is on the surface's edge (they place the edge).  Tikhonov toward zero
   displacement; the normal equations ``(A^T A / N + lambda I) D = A^T b / N``.

At the fixed point each residual is the point's distance to the surface.  The edges
make the tangential moves observable; the Tikhonov term keeps the remaining, truly
unobservable combinations (if any) at zero instead of letting them drift.  Points outside the lattice box
are not used and are reported in :class:`FitResult`, never dropped silently.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from loom import LoomError

#: Tikhonov weight lambda (per point, on displacements in metres).
DEFAULT_REGULARIZATION = 1e-5
#: Alternations at most, and the change of the largest displacement (m) that ends them.
DEFAULT_ITERATIONS, DEFAULT_TOLERANCE = 50, 1e-6
_SEED_SAMPLES = 129
_XYZ_SUFFIXES = (".xyz", ".txt", ".csv", ".pts", ".asc")


class ScanError(LoomError):
    """A scan file cannot be read, or holds no usable points; the message names the path."""

    reason = "SCAN_INVALID"


@dataclass(frozen=True)
class FitResult:
    """The lattice fitted to a scan."""

    #: Node displacements, shape (*lattice_shape, 3), m: the ``lattice`` input of DoorForm.
    displacements: np.ndarray
    #: RMS and largest distance of the used scan points to the fitted surface, m.
    rms_m: float
    max_error_m: float
    #: Indices (into the given points) of the points outside the lattice box, not used.
    outside: np.ndarray
    #: Number of points used, alternations run, and whether the last change was below tolerance.
    used: int = 0
    iterations: int = 0
    converged: bool = False
    regularization: float = DEFAULT_REGULARIZATION
    #: Parameters (u, v) of the used points' closest surface points.
    uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    #: The first few outside points, for the report.
    outside_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    def summary(self) -> str:
        """One line for a log: RMS and largest error, points used, points outside."""
        text = (f"fitted {self.used} points in {self.iterations} iterations: rms {self.rms_m * 1e3:.3f} mm, "
                f"max {self.max_error_m * 1e3:.3f} mm")
        if self.outside.size:
            first = ", ".join("(" + ", ".join(f"{c:.3f}" for c in p) + ")" for p in self.outside_points[:3])
            text += f"; {self.outside.size} points outside the lattice box not used (first: {first})"
        return text


def load_points(path: str | os.PathLike[str]) -> np.ndarray:
    """The points (n, 3), m, of a PLY, STL or OBJ file (by trimesh) or of an XYZ text file.

    An XYZ or CSV file (``.xyz .txt .csv .pts .asc``) holds one point a line, its first three
    numbers separated by spaces, tabs or commas; lines starting with ``#`` are comments,
    and one header line of names may precede the first point.  Raises :class:`ScanError`
    naming ``path`` (and ``path:line`` for a bad line of a text file) when the file is
    missing, unreadable, empty or holds non-finite values.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise ScanError(f"{p}: no such file")
    suffix = os.path.splitext(p)[1].lower()
    try:
        if suffix in _XYZ_SUFFIXES:
            points = _read_text_points(p)
        else:
            import trimesh

            loaded = trimesh.load(p, process=False)
            if isinstance(loaded, trimesh.Scene):
                geoms = list(loaded.geometry.values())
                points = np.vstack([np.asarray(g.vertices) for g in geoms]) if geoms else np.zeros((0, 3))
            else:
                points = np.asarray(loaded.vertices, dtype=float)
    except ScanError:
        raise
    except (OSError, ValueError, KeyError, IndexError, TypeError, UnicodeDecodeError) as exc:
        raise ScanError(f"{p}: cannot read points: {exc}") from exc
    if points.size == 0:
        raise ScanError(f"{p}: holds no points")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        raise ScanError(f"{p}: {int((~finite).sum())} points are not finite, the first is point "
                        f"{int(np.argmin(finite))}")
    return points


def _read_text_points(p: str) -> np.ndarray:
    """The points of an XYZ/CSV text file; ScanError naming ``path:line`` for the first bad line.

    One point a line, its first three fields numbers, separated by spaces, tabs or commas;
    blank lines and lines starting with ``#`` are skipped, and so is one header line of
    names (``x,y,z``) before the first point.
    """
    rows: list[list[float]] = []
    with open(p, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.replace(",", " ").split()
            try:
                values = [float(x) for x in fields[:3]]
            except ValueError:
                if not rows and all(not _is_number(x) for x in fields):
                    continue  # a header of names before the first point
                raise ScanError(f"{p}:{lineno}: {text[:60]!r} is not a point: its first three fields must be "
                                f"numbers (x y z)") from None
            if len(values) < 3:
                raise ScanError(f"{p}:{lineno}: {text[:60]!r} has {len(values)} field(s); a point has three "
                                f"numbers (x y z)")
            if not all(np.isfinite(values)):
                raise ScanError(f"{p}:{lineno}: {text[:60]!r} is not a finite point")
            rows.append(values)
    return np.array(rows, dtype=float).reshape(-1, 3)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _project(surface, q: np.ndarray, uv: np.ndarray, steps: int = 4) -> np.ndarray:
    """Gauss–Newton foot-point steps: the parameters of the closest surface points."""
    for _ in range(steps):
        r = q - surface.points(uv)
        su, sv = surface.points(uv, du=1), surface.points(uv, dv=1)
        a, b, c = (su * su).sum(1), (su * sv).sum(1), (sv * sv).sum(1)
        gu, gv = (su * r).sum(1), (sv * r).sum(1)
        det = a * c - b * b
        det = np.where(det < 1e-18, 1e-18, det)
        uv = np.clip(uv + np.stack([(c * gu - b * gv) / det, (a * gv - b * gu) / det], axis=1), 0.0, 1.0)
    return uv


def _closest(surface, q: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    t = np.linspace(0.0, 1.0, _SEED_SAMPLES)
    tree = cKDTree(surface.grid(t, t).reshape(-1, 3))
    idx = tree.query(q)[1]
    uv = np.stack([t[idx // _SEED_SAMPLES], t[idx % _SEED_SAMPLES]], axis=1)
    return _project(surface, q, uv)


def fit_lattice(points: np.ndarray, *, lattice_shape: tuple[int, int, int] = (5, 2, 2), shape: str = "door",
                bevel_radius: float = 0.05, b_pillar_scale: float = 1.0,
                regularization: float = DEFAULT_REGULARIZATION, iterations: int = DEFAULT_ITERATIONS,
                tolerance: float = DEFAULT_TOLERANCE, model=None) -> FitResult:
    """The lattice displacements whose deformed surface best fits ``points`` (n, 3), m.

    ``shape``, ``bevel_radius`` and ``b_pillar_scale`` select the base surface and the
    bone, as the DoorForm inputs of those names; ``model`` is a DoorForm to take its
    options from (default: a new one with ``lattice_shape``).  Raises ValueError for
    points of the wrong shape or when no point lies in the lattice box.
    """
    from ._model import DoorForm

    q_all = np.asarray(points, dtype=float)
    if q_all.ndim != 2 or q_all.shape[1] != 3 or not np.isfinite(q_all).all():
        raise ValueError(f"fit_lattice: points must be a finite (n, 3) array, got shape {q_all.shape}")
    form = model if model is not None else DoorForm(lattice_shape=lattice_shape)
    geo = form.geometry(shape, bevel_radius, b_pillar_scale)
    inside = geo.lattice.inside(q_all)
    outside = np.flatnonzero(~inside)
    q = q_all[inside]
    if len(q) == 0:
        raise ValueError(f"fit_lattice: none of the {len(q_all)} points lies in the lattice box "
                         f"{np.round(geo.lattice.lo, 3).tolist()} .. {np.round(geo.lattice.hi, 3).tolist()}")
    n_nodes = geo.lattice.node_count
    d = np.zeros((n_nodes, 3))
    surface = geo.surface(d)
    uv = _closest(surface, q)
    ctrl0 = geo.control.reshape(-1, 3)
    reg = regularization * np.eye(3 * n_nodes)
    converged, it = False, 0
    for it in range(1, iterations + 1):
        basis = geo.base.surface.point_matrix(uv)
        w = basis @ geo.wc                      # (N, nodes): S = S0 + w D
        r0 = q - basis @ ctrl0                  # what w D must make up
        edge = np.any((uv <= 1e-9) | (uv >= 1.0 - 1e-9), axis=1)
        normal = np.cross(surface.points(uv, dv=1), surface.points(uv, du=1))
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-15)
        # Interior points: point-to-plane rows n_k . (w_k D) = n_k . r0_k (the foot point
        # may slide along the surface); points whose foot lies on the surface's edge:
        # point-to-point rows (the edge itself must move to them).
        inner = ~edge
        rows_in = (w[inner, :, None] * normal[inner, None, :]).reshape(int(inner.sum()), 3 * n_nodes)
        rhs_in = np.einsum("ij,ij->i", normal[inner], r0[inner])
        we = w[edge]
        rows_edge = np.einsum("ki,cd->kcid", we, np.eye(3)).reshape(3 * len(we), 3 * n_nodes)
        rhs_edge = r0[edge].ravel()
        a = np.vstack([rows_in, rows_edge])
        b = np.concatenate([rhs_in, rhs_edge])
        d_new = np.linalg.solve(a.T @ a / len(q) + reg, a.T @ b / len(q)).reshape(n_nodes, 3)
        change = float(np.abs(d_new - d).max())
        d = d_new
        surface = geo.surface(d)
        uv = _project(surface, q, uv)
        if change < tolerance:
            converged = True
            break
    dist = np.linalg.norm(q - surface.points(uv), axis=1)
    return FitResult(
        displacements=d.reshape(*geo.lattice_shape, 3), rms_m=float(np.sqrt(np.mean(dist**2))),
        max_error_m=float(dist.max()), outside=outside, used=len(q), iterations=it, converged=converged,
        regularization=regularization, uv=uv, outside_points=q_all[outside[:5]],
    )
