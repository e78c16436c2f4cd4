"""STEP files read back by OpenCASCADE's own reader, independently of Loom's STEP code.

OCCT's reader converts a file's coordinates into the unit in ``xstep.cascade.unit``, a
parameter global to the process. A test that leaned on its default would pass or fail by
what ran before it in the same process, so :func:`read_step` always names the unit, and
puts the parameter back as it found it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def read_step(path: Path, unit: str = "M") -> tuple[Any, list[Any]]:
    """The shape of the STEP file at ``path`` and its faces, with coordinates in ``unit`` ("M" or "MM")."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    reader = STEPControl_Reader()  # defines the unit parameters the first time one is made
    assert reader.ReadFile(str(path)) == IFSelect_RetDone, f"OpenCASCADE cannot read {path}"
    saved = Interface_Static.CVal_s("xstep.cascade.unit")
    Interface_Static.SetCVal_s("xstep.cascade.unit", unit)
    try:
        assert reader.TransferRoots() >= 1, f"{path} has no shape to transfer"
    finally:
        Interface_Static.SetCVal_s("xstep.cascade.unit", saved)
    shape = reader.OneShape()
    faces, explorer = [], TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        faces.append(TopoDS.Face_s(explorer.Current()))
        explorer.Next()
    return shape, faces
