"""Reading a designer's surface from STEP: one face on a B-spline surface, through OpenCASCADE (OCP).

The surface becomes a :class:`BSplineSurface` over [0, 1] x [0, 1] in metres, whatever
unit the file is in (OCCT converts; ``xstep.cascade.unit`` is set to metres while
reading).  Accepted: exactly one face whose surface is (or OCCT converts to) a
non-rational, non-periodic B-spline of degree 3 in both directions, or of a lower degree,
which is raised to 3 exactly (the same surface).  Its knots are mapped linearly onto
[0, 1], which re-parameterises without changing the surface; the face's location (a
placement in an assembly) is applied to the poles.  Anything else — not STEP, no face,
several faces, a rational or periodic surface, a degree above 3 — is a
:class:`StepSurfaceError` saying which.

OCP is imported inside the functions, as in :mod:`._export`.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from loom._exceptions import ValidationError

from ._bspline import DEGREE, BSplineSurface

#: The largest STEP file read, bytes (a B-spline face of a few thousand poles is well under a megabyte).
MAX_STEP_BYTES = 16 * 1024 * 1024
#: The most poles a direction may have.
MAX_POLES = 512


class StepSurfaceError(ValidationError):
    """A STEP file that does not hold one usable B-spline surface; the message names the file."""

    reason = "STEP_SURFACE_INVALID"


def read_step_surface(data: bytes, *, name: str = "STEP file") -> BSplineSurface:
    """The one B-spline surface of a STEP file's bytes, metres, over [0, 1]^2.

    ``name`` starts every message (the path, or "seed_surface").
    """
    from OCP.BRep import BRep_Tool
    from OCP.GeomAdaptor import GeomAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.GeomConvert import GeomConvert
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    def bad(what: str) -> StepSurfaceError:
        return StepSurfaceError([f"{name}: {what}"])

    data = bytes(data)
    if not data:
        raise bad("is empty")
    if len(data) > MAX_STEP_BYTES:
        raise bad(f"{len(data)} bytes, more than {MAX_STEP_BYTES}")
    if not data.lstrip()[:13].upper().startswith(b"ISO-10303-21"):
        raise bad("is not a STEP file (it does not start with ISO-10303-21)")
    fd, path = tempfile.mkstemp(suffix=".step")
    printers = Message.DefaultMessenger_s().Printers()
    levels = [printers.Value(k).GetTraceLevel() for k in range(1, printers.Length() + 1)]
    # The reader defines OCCT's unit parameters when the first one is made (they are process-global), so read
    # the value to put back only once one exists: before, there is none, and it could not be put back.
    reader = STEPControl_Reader()
    saved = Interface_Static.CVal_s("xstep.cascade.unit")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        for k in range(1, printers.Length() + 1):
            printers.Value(k).SetTraceLevel(Message_Gravity.Message_Fail)
        if reader.ReadFile(path) != IFSelect_RetDone:
            raise bad("OpenCASCADE cannot read it as STEP")
        Interface_Static.SetCVal_s("xstep.cascade.unit", "M")
        reader.TransferRoots()
        shape = reader.OneShape()
    finally:
        os.unlink(path)
        Interface_Static.SetCVal_s("xstep.cascade.unit", saved)
        for k, level in enumerate(levels, start=1):
            printers.Value(k).SetTraceLevel(level)
    faces = []
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        faces.append(TopoDS.Face_s(explorer.Current()))
        explorer.Next()
    if len(faces) != 1:
        raise bad(f"holds {len(faces)} faces; a seed surface is exactly one B-spline face")
    location = TopLoc_Location()
    geom = BRep_Tool.Surface_s(faces[0], location)
    adaptor = GeomAdaptor_Surface(geom)
    if adaptor.GetType() == GeomAbs_BSplineSurface:
        bs = adaptor.BSpline()
    else:
        try:
            bs = GeomConvert.SurfaceToBSplineSurface_s(geom)
        except Exception as exc:  # noqa: BLE001 - OCCT's Standard_Failure: not convertible
            raise bad(f"its face's surface cannot be converted to a B-spline ({exc})") from exc
    if bs.IsURational() or bs.IsVRational():
        weights = [bs.Weight(i, j) for i in range(1, bs.NbUPoles() + 1) for j in range(1, bs.NbVPoles() + 1)]
        if max(weights) - min(weights) > 1e-12 * max(weights):
            raise bad("its surface is rational (a NURBS with unequal weights); Loom's forms are non-rational "
                      "B-splines")
    if bs.IsUPeriodic() or bs.IsVPeriodic():
        bs = bs.Copy()
        if bs.IsUPeriodic():
            bs.SetUNotPeriodic()
        if bs.IsVPeriodic():
            bs.SetVNotPeriodic()
    du, dv = bs.UDegree(), bs.VDegree()
    if du > DEGREE or dv > DEGREE:
        raise bad(f"its surface has degrees {du} x {dv}; Loom's forms are bicubic (degree 3 at most)")
    if du < DEGREE or dv < DEGREE:
        bs = bs.Copy()
        bs.IncreaseDegree(DEGREE, DEGREE)
    nu, nv = bs.NbUPoles(), bs.NbVPoles()
    if nu > MAX_POLES or nv > MAX_POLES:
        raise bad(f"its surface has {nu} x {nv} poles, more than {MAX_POLES} in a direction")
    trsf = location.Transformation()
    control = np.empty((nu, nv, 3))
    for i in range(nu):
        for j in range(nv):
            p = bs.Pole(i + 1, j + 1).Transformed(trsf)
            control[i, j] = (p.X(), p.Y(), p.Z())
    knots_u = _flat_knots(bs.UKnots(), bs.UMultiplicities())
    knots_v = _flat_knots(bs.VKnots(), bs.VMultiplicities())
    for axis, k, n in (("u", knots_u, nu), ("v", knots_v, nv)):
        if len(k) != n + DEGREE + 1:
            raise bad(f"its {axis} knots do not clamp ({len(k)} knots for {n} poles)")
        if not (np.all(k[:DEGREE + 1] == k[0]) and np.all(k[-DEGREE - 1:] == k[-1])):
            raise bad(f"its {axis} knot vector is not clamped (end knots of multiplicity {DEGREE + 1})")
    if not np.isfinite(control).all():
        raise bad("its poles are not finite")
    return BSplineSurface(control, _unit(knots_u), _unit(knots_v))


def _flat_knots(knots, mults) -> np.ndarray:  # noqa: ANN001
    out: list[float] = []
    for k in range(knots.Lower(), knots.Upper() + 1):
        out.extend([knots.Value(k)] * mults.Value(k))
    return np.array(out, dtype=float)


def _unit(knots: np.ndarray) -> np.ndarray:
    lo, hi = knots[0], knots[-1]
    out = (knots - lo) / (hi - lo)
    out[:DEGREE + 1], out[-DEGREE - 1:] = 0.0, 1.0
    return out


def read_step_file(path: str | os.PathLike[str]) -> BSplineSurface:
    """:func:`read_step_surface` of a file, its path naming it in every message."""
    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            data = fh.read(MAX_STEP_BYTES + 1)
    except OSError as exc:
        raise StepSurfaceError([f"{p}: cannot read ({exc.strerror})"]) from exc
    return read_step_surface(data, name=p)
