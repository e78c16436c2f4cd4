"""Mesh and CAD export: STL through trimesh, GLB by :mod:`._gltf`, STEP through OpenCASCADE (OCP).

OCP is imported inside :func:`step_bytes` only, so ``import loom.models.form`` stays
light (CadQuery's OCP takes about a second to load).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from loom.models._step import deterministic_step

from . import _gltf
from ._bspline import BSplineSurface


def trimesh_of(vertices: np.ndarray, faces: np.ndarray):  # -> trimesh.Trimesh
    """A trimesh mesh of a sampled grid, without trimesh's processing (merging, checks)."""
    import trimesh

    return trimesh.Trimesh(vertices=np.asarray(vertices, dtype=float).reshape(-1, 3), faces=faces, process=False)


#: STL carries no unit; every STL Loom writes is in millimetres (the slicers' and the CAD convention, and
#: the glass model's), so a door and its glass open together at the same size.
STL_UNIT_PER_M = 1000.0


def stl_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A binary STL of the triangles, in millimetres: ``vertices`` (n, 3) in metres."""
    mm = np.asarray(vertices, dtype=float).reshape(-1, 3) * STL_UNIT_PER_M
    return bytes(trimesh_of(mm, faces).export(file_type="stl"))


def glb_bytes(vertices: np.ndarray, faces: np.ndarray, *, name: str = "door") -> bytes:
    """A binary glTF (GLB) of the triangulated grid: Y-up, metres, normals, a paint material (docs/meshes.md)."""
    return _gltf.glb(vertices, faces, name=name)


def step_bytes(surface: BSplineSurface, *, name: str = "door") -> bytes:
    """A STEP file (AP214, metres) holding the surface as one face on a Geom_BSplineSurface.

    The poles, knots and multiplicities are the surface's own, so the STEP surface is
    the exact B-spline, not a tessellation.
    """
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer
    from OCP.TColgp import TColgp_Array2OfPnt
    from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal

    nu, nv = surface.shape
    poles = TColgp_Array2OfPnt(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            x, y, z = (float(c) for c in surface.control[i, j])
            poles.SetValue(i + 1, j + 1, gp_Pnt(x, y, z))

    def knots(vector: np.ndarray) -> tuple[TColStd_Array1OfReal, TColStd_Array1OfInteger]:
        values, counts = np.unique(np.round(vector, 12), return_counts=True)
        kk, mm = TColStd_Array1OfReal(1, len(values)), TColStd_Array1OfInteger(1, len(values))
        for k, (val, cnt) in enumerate(zip(values, counts), start=1):
            kk.SetValue(k, float(val))
            mm.SetValue(k, int(cnt))
        return kk, mm

    uk, um = knots(surface.knots_u)
    vk, vm = knots(surface.knots_v)
    geom = Geom_BSplineSurface(poles, uk, vk, um, vm, 3, 3, False, False)
    face = BRepBuilderAPI_MakeFace(geom, 1e-7).Face()
    # The writer resets the unit parameters when it is made, so set them after; they
    # are process-global, so put them back afterwards.  Coordinates are metres and the
    # file says so (SI_UNIT($, .METRE.)); readers convert to their own unit.
    writer = STEPControl_Writer()
    saved = {key: Interface_Static.CVal_s(key) for key in _UNIT_KEYS}
    printers = Message.DefaultMessenger_s().Printers()
    levels = [printers.Value(k).GetTraceLevel() for k in range(1, printers.Length() + 1)]
    fd, path = tempfile.mkstemp(suffix=".step")
    os.close(fd)
    try:
        for k in range(1, printers.Length() + 1):
            printers.Value(k).SetTraceLevel(Message_Gravity.Message_Fail)
        for key in _UNIT_KEYS:
            Interface_Static.SetCVal_s(key, "M")
        Interface_Static.SetCVal_s("write.step.product.name", name)
        writer.Transfer(face, STEPControl_AsIs)
        if writer.Write(path) != IFSelect_RetDone:
            raise RuntimeError("STEPControl_Writer could not write the surface")
        with open(path, "rb") as fh:
            return deterministic_step(fh.read(), product=name)
    finally:
        os.unlink(path)
        for key, value in saved.items():
            Interface_Static.SetCVal_s(key, value)
        for k, level in enumerate(levels, start=1):
            printers.Value(k).SetTraceLevel(level)


#: The OCCT parameters for the unit of the shape and of the file.
_UNIT_KEYS = ("xstep.cascade.unit", "write.step.unit")
