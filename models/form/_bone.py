"""The skeleton bone along the B-pillar.

Two joints sit on the rear (B-pillar) edge of the surface, u = 1: the lower one on the
beltline, J0 = S(1, v_belt), the upper one at the roof rail, J1 = S(1, 1).  The bone is
the segment between them, with unit direction a.  Scaling the bone by s moves every
control point bound to it along the bone::

    P' = P + (s - 1) w(P) h(P) a,    h(P) = (P_z - J0_z) / a_z

h is the point's height above the lower joint measured along the bone, so a point on
the bone goes to J0 + s (P - J0): the B-pillar grows by exactly s.  The skin weight
w = w_u(column) w_v(row) is the smoothstep 3t^2 - 2t^3 of the column's Greville
abscissa t = (u_(i+1) + u_(i+2) + u_(i+3)) / 3 (1 for the B-pillar column, 0 for the
hinge column; t runs along x), times 1 for control rows whose basis function starts
at or above the beltline knot and 0 for the rest, so the surface below the beltline
does not move at all and the displacement grows from the beltline as (v - v_belt)^3.
"""

from __future__ import annotations

import functools

import numpy as np

from ._shapes import BaseSurface


def joints(base: BaseSurface) -> tuple[np.ndarray, np.ndarray]:
    """The bone's lower joint (beltline, rear edge) and upper joint (roof rail, rear edge)."""
    p = base.surface.points(np.array([[1.0, base.v_belt], [1.0, 1.0]]))
    return p[0], p[1]


def bone_weights(base: BaseSurface) -> np.ndarray:
    """The skin weight of every control point: (nu, nv)."""
    surf = base.surface
    nu, nv = surf.shape
    k = surf.knots_u
    t = np.array([k[i + 1:i + 4].mean() for i in range(nu)])
    wu = 3.0 * t**2 - 2.0 * t**3
    rows = surf.knots_v[:nv] >= base.v_belt - 1e-12
    return wu[:, None] * rows[None, :]


@functools.lru_cache(maxsize=32)
def bone_displacement(base: BaseSurface) -> np.ndarray:
    """The control net's displacement per unit of (s - 1): w(P) h(P) a, (nu, nv, 3).  The bone is linear in s,
    so this is computed once per base surface (read-only)."""
    control = base.surface.control
    j0, j1 = joints(base)
    a = (j1 - j0) / np.linalg.norm(j1 - j0)
    h = (control[..., 2] - j0[2]) / a[2]
    out = (bone_weights(base) * h)[..., None] * a
    out.setflags(write=False)
    return out


def scale_bone(base: BaseSurface, scale: float) -> np.ndarray:
    """The control net with the B-pillar bone scaled by ``scale``: (nu, nv, 3)."""
    control = base.surface.control
    if scale == 1.0:
        return control.copy()
    return control + (scale - 1.0) * bone_displacement(base)
