"""The deformation pipeline and the measurements, precomputed once per base and bone.

base surface --bone (B-pillar scale)--> control net C --lattice FFD (displacements D)--> C + Wc D

Everything after the bone is linear in D, so each measurement is a fixed matrix
applied to the deformed control net, and a sampled surface is ``S0 + W D`` with
``W = kron(Nu, Nv) Wc``: one GEMM for a whole generation of variants.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._bone import scale_bone
from ._bspline import BSplineSurface, gauss_nodes
from ._ffd import DEFAULT_MARGIN, DEFAULT_SHAPE, Lattice
from ._shapes import BaseSurface

#: Default samples per parameter direction of the viewing mesh.
DEFAULT_RESOLUTION = 64
#: Stations and points per station of the window's vertical sections (glass radius).
GLASS_STATIONS, GLASS_POINTS = 5, 17
#: Fold checks: a grid of this many surface samples per direction.
CHECK_SAMPLES = 24
#: Radius reported for a window region that is flat, curves inward or is flatter than this, m: the flattest
#: cylinder the glass subsystem models (its glass_radius maximum).  Over a 0.5 m tall pane a 100 m radius
#: bulges 0.3 mm (c^2 / 8R), less than the pane's thickness tolerance: flat, as far as the glass is concerned.
FLAT_GLASS_RADIUS = 100.0


@functools.lru_cache(maxsize=16)
def grid_matrix(surface: BSplineSurface, resolution: int) -> np.ndarray:
    """kron(Nu, Nv) of a surface on the uniform resolution x resolution grid: the same for every bone scale of a
    base surface, so computed once for it."""
    t = np.linspace(0.0, 1.0, resolution)
    out = surface.grid_matrix(t, t)
    out.setflags(write=False)
    return out


def grid_faces(rows: int, cols: int) -> np.ndarray:
    """Triangles of a rows x cols sample grid (vertex a * cols + b), normals facing +y (outward)."""
    a, b = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    p00 = (a * cols + b).ravel()
    p01, p10, p11 = p00 + 1, p00 + cols, p00 + cols + 1
    return np.concatenate([np.stack([p00, p01, p10], 1), np.stack([p11, p10, p01], 1)]).astype(np.int64)


def signed_curvature(y: np.ndarray, z: np.ndarray) -> float:
    """Curvature of the circle fitted to points of a y–z section (Taubin's algebraic fit).

    Positive when the centre lies inboard (toward -y): an outward bulge.  The fit is
    well-conditioned down to a straight line (curvature 0).
    """
    x1, y1 = z - z.mean(), y - y.mean()
    zz = x1 * x1 + y1 * y1
    zm = float(zz.mean())
    if zm <= 0.0:
        return 0.0
    m = np.column_stack([(zz - zm) / (2.0 * np.sqrt(zm)), x1, y1])
    a = np.linalg.svd(m, full_matrices=False)[2][-1]
    a0 = a[0] / (2.0 * np.sqrt(zm))
    disc = a[1] ** 2 + a[2] ** 2 - 4.0 * a0 * (-zm * a0)
    if disc <= 0.0:
        return 0.0
    return float(2.0 * abs(a0) / np.sqrt(disc) * np.sign(a0 * a[2]))


def _glass_sections(base: BaseSurface) -> np.ndarray:
    """Parameters of vertical sections through the window region: (stations, points, 2)."""
    uv = base.window_uv
    u0, u1 = uv[:, 0].min(), uv[:, 0].max()
    stations = u0 + (u1 - u0) * np.linspace(0.35, 0.85, GLASS_STATIONS)
    out = []
    for us in stations:
        a, b = uv[:-1], uv[1:]
        cross = (a[:, 0] - us) * (b[:, 0] - us) <= 0.0
        cross &= a[:, 0] != b[:, 0]
        f = (us - a[cross, 0]) / (b[cross, 0] - a[cross, 0])
        vs = a[cross, 1] + f * (b[cross, 1] - a[cross, 1])
        lo, hi = float(vs.min()), float(vs.max())
        pad = 0.02 * (hi - lo)
        v = np.linspace(lo + pad, hi - pad, GLASS_POINTS)
        out.append(np.stack([np.full_like(v, us), v], axis=1))
    return np.array(out)


@functools.lru_cache(maxsize=32)
def _measure_matrices(base: BaseSurface) -> dict[str, np.ndarray]:
    """The measuring matrices of a base surface: basis matrices at fixed parameters, the same for every bone
    scale and lattice (the deformers move control points, not parameters)."""
    surf = base.surface
    edge = np.linspace(0.0, 1.0, 65)
    sections = _glass_sections(base)
    gu, gwu = gauss_nodes(surf.knots_u, 6)
    gv, gwv = gauss_nodes(surf.knots_v, 6)
    return {
        "bottom": surf.grid_matrix(edge, np.array([0.0])),
        "rear": surf.point_matrix(np.array([[1.0, base.v_belt], [1.0, 1.0]])),
        "outline": surf.point_matrix(base.window_uv),
        "outline_rear": surf.point_matrix(np.column_stack([np.ones(len(base.window_uv)),
                                                           base.window_uv[:, 1]])),
        "glass": surf.point_matrix(sections.reshape(-1, 2)),
        "glass_shape": np.array(sections.shape[:2]),
        "area_u": surf.grid_matrix(gu, gv, du=1),
        "area_v": surf.grid_matrix(gu, gv, dv=1),
        "area_weights": np.outer(gwu, gwv).ravel(),
    }


@functools.lru_cache(maxsize=32)
def _check_matrices(surface: BSplineSurface) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fold checks' basis matrices on the CHECK_SAMPLES grid: points, d/du, d/dv (per base surface)."""
    c = np.linspace(0.0, 1.0, CHECK_SAMPLES)
    return surface.grid_matrix(c, c), surface.grid_matrix(c, c, du=1), surface.grid_matrix(c, c, dv=1)


@dataclass(eq=False)
class FormGeometry:
    """A base surface with its bone scaled, its lattice and every matrix the outputs use."""

    base: BaseSurface
    b_pillar_scale: float = 1.0
    lattice_shape: tuple[int, int, int] = DEFAULT_SHAPE
    margin: float = DEFAULT_MARGIN
    resolution: int = DEFAULT_RESOLUTION
    control: np.ndarray = field(init=False)
    lattice: Lattice = field(init=False)

    def __post_init__(self) -> None:
        # Only what every use needs is computed here; the sampling and measuring matrices are computed when
        # first used (a generation's sampled surfaces need only the bone, the lattice and the grid matrix).
        self.control = scale_bone(self.base, self.b_pillar_scale)
        self.lattice = Lattice.around(self.control, self.lattice_shape, self.margin)
        #: Wc: Bernstein weights of the control points (n_ctrl, n_nodes).
        self.wc = self.lattice.weights(self.control.reshape(-1, 3))
        self.nodes = self.lattice.nodes().reshape(-1, 3)
        self.params = np.linspace(0.0, 1.0, self.resolution)

    @functools.cached_property
    def m_grid(self) -> np.ndarray:
        """The sampling matrix kron(Nu, Nv) of the viewing grid (R*R, n_ctrl): shared by every bone scale."""
        return grid_matrix(self.base.surface, self.resolution)

    @functools.cached_property
    def w(self) -> np.ndarray:
        """W = kron(Nu, Nv) Wc: weights of the sampled points (R*R, n_nodes)."""
        return np.ascontiguousarray(self.m_grid @ self.wc)

    @functools.cached_property
    def samples0(self) -> np.ndarray:
        return self.m_grid @ self.control.reshape(-1, 3)

    @functools.cached_property
    def faces(self) -> np.ndarray:
        return grid_faces(self.resolution, self.resolution)

    @property
    def _measures(self) -> dict[str, np.ndarray]:
        return _measure_matrices(self.base)

    @functools.cached_property
    def _checks(self) -> dict[str, Any]:
        # Fold checks: the FFD Jacobian at the control points and at surface samples,
        # and the surface normal (S_v x S_u, outward) on a grid.
        flat = self.control.reshape(-1, 3)
        mg, mu, mv = _check_matrices(self.base.surface)
        points = np.vstack([flat, mg @ flat])
        return {"points": points,
                "w": [self.lattice.weights(points, axis=a) / self.lattice.size[a] for a in range(3)],
                "mu": mu, "mv": mv, "normals0": np.cross(mv @ flat, mu @ flat)}

    @property
    def check_points(self) -> np.ndarray:
        return self._checks["points"]

    # -- deformation ----------------------------------------------------------------
    @property
    def gene_count(self) -> int:
        return self.lattice.node_count * 3

    def deformed_control(self, displacements: np.ndarray) -> np.ndarray:
        """The control net C + Wc D: (nu, nv, 3)."""
        d = np.asarray(displacements, dtype=float).reshape(-1, 3)
        return (self.control.reshape(-1, 3) + self.wc @ d).reshape(self.control.shape)

    def surface(self, displacements: np.ndarray) -> BSplineSurface:
        """The deformed surface: an exact B-spline with the base's knots."""
        return self.base.surface.with_control(self.deformed_control(displacements))

    def sample_batch(self, genes: np.ndarray) -> np.ndarray:
        """Sampled surfaces of a batch of gene vectors (B, n_nodes * 3): (B, R, R, 3).

        One GEMM, W (R*R x n) against the B deformed lattices side by side (n x 3B);
        the result is a view of its output.
        """
        g = np.asarray(genes, dtype=float)
        b = g.shape[0]
        nodes = (g.reshape(b, -1, 3) + self.nodes[None]).transpose(1, 0, 2).reshape(self.nodes.shape[0], 3 * b)
        out = self.w @ nodes
        r = self.resolution
        return out.reshape(r * r, b, 3).transpose(1, 0, 2).reshape(b, r, r, 3)

    # -- checks --------------------------------------------------------------------
    def _normals(self, flat_control: np.ndarray) -> np.ndarray:
        su, sv = self._checks["mu"] @ flat_control, self._checks["mv"] @ flat_control
        return np.cross(sv, su)

    def problems(self, displacements: np.ndarray) -> list[str]:
        """What is wrong with a lattice: non-finite nodes, a folding map, a folded surface."""
        d = np.asarray(displacements, dtype=float).reshape(-1, 3)
        l, m, n = self.lattice_shape
        bad = np.where(~np.isfinite(d).all(axis=1))[0]
        if bad.size:
            where = ", ".join(str(tuple(int(i) for i in np.unravel_index(k, (l, m, n)))) for k in bad[:4])
            more = f" and {bad.size - 4} more" if bad.size > 4 else ""
            return [f"{bad.size} node displacement(s) are not finite (NaN or infinite), at node {where}{more}"]
        nodes = self.nodes + d
        cols = [w @ nodes for w in self._checks["w"]]
        det = np.einsum("ij,ij->i", np.cross(cols[0], cols[1]), cols[2])
        out = []
        folded = det <= 0.0
        if folded.any():
            worst = int(np.argmin(det))
            x, y, z = self.check_points[worst]
            out.append(f"the deformation folds space: the Jacobian determinant of the lattice map is "
                       f"{det[worst]:.3g} (must be positive) at {int(folded.sum())} of {len(det)} points of the "
                       f"surface and its control net, worst at x={x:.3f} m, y={y:.3f} m, z={z:.3f} m")
            return out
        flat = self.deformed_control(d).reshape(-1, 3)
        normals = self._normals(flat)
        normals0 = self._checks["normals0"]
        dots = np.einsum("ij,ij->i", normals, normals0)
        # Where the base surface is degenerate (the archetype's corners collapse to the
        # box's edges: zero normal) there is nothing to reverse.
        regular = np.linalg.norm(normals0, axis=1) > 1e-9 * float(np.abs(normals0).max())
        flipped = (dots <= 0.0) & regular
        if flipped.any():
            out.append(f"the deformed surface folds over itself: its normal reverses at {int(flipped.sum())} of "
                       f"{len(dots)} sample points")
        return out

    # -- measurements --------------------------------------------------------------
    def measure(self, control: np.ndarray) -> dict[str, object]:
        """Every numeric output of a deformed control net (see DoorForm for the meanings)."""
        flat = control.reshape(-1, 3)
        m = self._measures
        z_bottom = float((m["bottom"] @ flat)[:, 2].min())
        belt, top = m["rear"] @ flat
        outline = m["outline"] @ flat
        outline[-1] = outline[0]
        rear = m["outline_rear"] @ flat
        i = int(np.argmax(outline[:, 0]))
        sections = (m["glass"] @ flat).reshape(*(int(n) for n in m["glass_shape"]), 3)
        kappa = float(np.mean([signed_curvature(s[:, 1], s[:, 2]) for s in sections]))
        su, sv = m["area_u"] @ flat, m["area_v"] @ flat
        area = float(m["area_weights"] @ np.linalg.norm(np.cross(su, sv), axis=1))
        samples = self.m_grid @ flat
        return {
            "beltline_height": float(belt[2] - z_bottom),
            "frame_top_height": float(top[2] - z_bottom),
            "b_pillar_height": float(top[2] - belt[2]),
            "b_pillar_x": float(outline[i, 0]),
            "b_pillar_width": float(rear[i, 0] - outline[i, 0]),
            "window_outline": outline,
            "window_height": float(outline[:, 2].max() - outline[:, 2].min()),
            "window_width": float(outline[:, 0].max() - outline[:, 0].min()),
            "glass_curvature": kappa,
            "glass_radius": float(1.0 / kappa) if kappa > 1.0 / FLAT_GLASS_RADIUS else FLAT_GLASS_RADIUS,
            "surface_area": area,
            "bbox": np.array([samples.min(axis=0), samples.max(axis=0)]),
            "samples": samples,
        }
