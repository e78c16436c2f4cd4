"""Printable forms, variant export and STEP reading (issue 12, items 6 and 7), checked by independent readers.

trimesh loads every STL and GLB back (watertight, volume, extents); OpenCASCADE's own
STEP reader and its own surface evaluation load every STEP back.  Expected values come
from the form's own outputs (its bounding box and area) and from closed forms.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from loom import AnalysisError, Blob, ValidationError
from loom.models.form import (
    DoorForm,
    StepSurfaceError,
    export_form,
    parse_scale,
    read_step_file,
    read_step_surface,
    thick_solid,
)
from loom.models.form._export import step_bytes
from loom.models.form._gltf import model_from_gltf

from tests.unit.step_check import read_step

trimesh = pytest.importorskip("trimesh")


@pytest.fixture(scope="module")
def model() -> DoorForm:
    return DoorForm()


def _lattice(seed: int, amplitude: float = 0.03) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-amplitude, amplitude, (5, 2, 2, 3))


def _variant(seed: int = 3) -> dict:
    return {"lattice": _lattice(seed), "b_pillar_scale": 1.2}


def _stl(blob: Blob):  # noqa: ANN202
    assert blob.media_type == "model/stl"
    return trimesh.load(io.BytesIO(blob.data), file_type="stl")  # trimesh merges the STL's vertices


def _ocp_faces(data: bytes, tmp_path, unit: str = "M"):  # noqa: ANN001, ANN202
    """The faces of a STEP file by OpenCASCADE's reader, in ``unit``."""
    path = tmp_path / "read.step"
    path.write_bytes(data)
    return read_step(path, unit)[1]


# -- the scale -------------------------------------------------------------------------------------------------------
def test_a_scale_is_model_over_real_and_a_bad_one_says_what_it_should_be() -> None:
    assert parse_scale("1:10") == pytest.approx(0.1)
    assert parse_scale(" 2 : 1 ") == 2.0
    assert parse_scale("1:12.5") == pytest.approx(0.08)
    for bad in ("1/10", "10", "a:b", "-1:10", "1:", ""):
        with pytest.raises(ValidationError, match=r"^scale: .* is not of the form A:B with positive numbers"):
            parse_scale(bad)
    with pytest.raises(ValidationError, match=r"^scale: '0:10' has a zero side"):
        parse_scale("0:10")
    with pytest.raises(ValidationError, match=r"^scale '1:100000': 1e-05 is outside 0.001 to 10"):
        parse_scale("1:100000")


# -- the printable solid ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scale, wall", [(0.1, 2.0), (1.0, 3.0), (0.05, 1.2)])
def test_the_printable_stl_is_a_watertight_solid_in_millimetres_at_scale(model: DoorForm, scale: float,
                                                                         wall: float) -> None:
    inputs = _variant()
    out = model.evaluate_outputs(inputs, ["bbox", "surface_area"])
    blob = export_form(model, inputs, format="stl", scale=scale, thickness_mm=wall)
    mesh = _stl(blob)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume
    assert mesh.volume > 0
    # Volume: the wall times the scaled area, to first order in the wall over the radius of curvature.
    area_mm2 = out["surface_area"] * (1e3 * scale) ** 2
    assert mesh.volume == pytest.approx(area_mm2 * wall, rel=0.03)
    # Extents: the outer skin is the form's own box at scale; the wall adds at most its thickness inward.
    lo, hi = out["bbox"] * 1e3 * scale
    sampling = 0.002 * float(np.max(hi - lo))  # the form's box is of a 64 x 64 sampling, the solid's 96 x 96
    assert np.all(mesh.bounds[0] >= lo - wall - sampling) and np.all(mesh.bounds[1] <= hi + wall + sampling)
    assert np.all(mesh.bounds[0] <= lo + sampling) and np.all(mesh.bounds[1] >= hi - sampling)
    assert mesh.extents[0] == pytest.approx((hi - lo)[0], abs=wall + sampling)  # 1.1 m of door at 1:10 = 110 mm
    assert mesh.extents[2] == pytest.approx((hi - lo)[2], abs=wall + sampling)


def test_the_solid_is_closed_by_construction(model: DoorForm) -> None:
    surface = model.geometry().surface(np.zeros((5, 2, 2, 3)))
    vertices, faces = thick_solid(surface, thickness_mm=2.0, scale=0.1, resolution=16)
    # every edge in exactly two triangles, once each way: closed and consistently oriented
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = {tuple(e) for e in edges.tolist()}
    assert len(directed) == len(edges)
    assert all((b, a) in directed for a, b in directed)
    assert len(vertices) == 2 * 16 * 16
    assert len(faces) == 2 * 2 * 15 * 15 + 2 * 4 * 15  # two skins, two triangles per boundary edge


def test_the_printable_glb_is_the_same_solid_in_metres(model: DoorForm) -> None:
    inputs = _variant(5)
    stl = _stl(export_form(model, inputs, format="stl", printable=True, scale=0.1))
    glb = export_form(model, inputs, format="glb", printable=True, scale=0.1)
    assert glb.media_type == "model/gltf-binary"
    scene = trimesh.load(io.BytesIO(glb.data), file_type="glb")
    mesh = next(iter(scene.geometry.values()))
    points = model_from_gltf(mesh.vertices)  # GLB is Y-up (docs/meshes.md); STL is in the model's frame, Z up
    assert np.array([points.min(axis=0), points.max(axis=0)]) * 1e3 == pytest.approx(stl.bounds, abs=1e-3)
    assert mesh.volume * 1e9 == pytest.approx(stl.volume, rel=1e-4)


def test_the_printable_glb_passes_the_khronos_validator_with_no_error_and_no_warning(model: DoorForm) -> None:
    """The printable solid goes through the one GLB writer (models/form/_gltf.py) as every other Loom GLB."""
    from gltf_check import assert_valid, remaining

    glb = export_form(model, _variant(5), format="glb", printable=True, scale=0.1)
    reports = assert_valid({"printable": glb.data})
    assert remaining(reports) == set(), remaining(reports)
    assert reports["printable"]["info"]["totalTriangleCount"] == 2 * 2 * 95 * 95 + 2 * 4 * 95


def test_the_skin_stl_without_scale_is_the_open_surface_in_millimetres(model: DoorForm) -> None:
    inputs = _variant(7)
    out = model.evaluate_outputs(inputs, ["bbox", "surface_area"])
    mesh = _stl(export_form(model, inputs, format="stl"))
    assert not mesh.is_watertight
    assert mesh.area == pytest.approx(out["surface_area"] * 1e6, rel=5e-3)
    assert mesh.bounds == pytest.approx(out["bbox"] * 1e3, abs=1e-3)


def test_a_wall_thicker_than_the_curvature_allows_is_refused_not_folded(model: DoorForm) -> None:
    surface = model.geometry().surface(np.zeros((5, 2, 2, 3)))
    with pytest.raises(ValidationError, match=r"^thickness: a 3000 mm wall at scale 1 folds the inner skin at \d+ "
                                              r"of \d+ triangles \(first near x=.* m\): it is thicker than"):
        thick_solid(surface, thickness_mm=3000.0, scale=1.0, resolution=32)
    for bad, message in ((0.0, "thickness: 0 mm is not a positive number of millimetres"),
                         (float("nan"), "thickness: nan mm is not a positive number of millimetres")):
        with pytest.raises(ValidationError, match=f"^{message}$"):
            thick_solid(surface, thickness_mm=bad)
    with pytest.raises(ValidationError, match=r"^resolution: 4 samples is outside 8 to 512$"):
        thick_solid(surface, resolution=4)


def test_export_lists_every_setting_that_does_not_fit(model: DoorForm) -> None:
    with pytest.raises(ValidationError) as caught:
        export_form(model, {}, format="obj", scale=50.0)
    assert caught.value.problems == ["format: 'obj' is not one of step, stl, glb",
                                     "scale: 50 is outside 0.001 to 10 (model length over real length)"]
    with pytest.raises(ValidationError, match="format: step is the exact surface at full size in metres"):
        export_form(model, {}, format="step", printable=True)


def test_a_folded_variant_cannot_be_exported(model: DoorForm) -> None:
    folded = np.zeros((5, 2, 2, 3))
    folded[:, 1, :, 1] = -0.35  # the outer layer of nodes pushed behind the inner one
    with pytest.raises(AnalysisError, match="^form.lattice: the deformation folds space"):
        export_form(model, {"lattice": folded}, format="stl", printable=True)


# -- STEP out and back -----------------------------------------------------------------------------------------------
def test_the_exported_step_is_the_variant_surface_by_opencascade(model: DoorForm, tmp_path) -> None:
    from OCP.BRep import BRep_Tool

    inputs = _variant(11)
    blob = export_form(model, inputs, format="step")
    assert blob.media_type == "model/step"
    faces = _ocp_faces(blob.data, tmp_path)
    assert len(faces) == 1
    geom = BRep_Tool.Surface_s(faces[0])
    expected = model.geometry(b_pillar_scale=1.2).surface(inputs["lattice"])
    uv = np.random.default_rng(0).uniform(0.0, 1.0, (50, 2))
    ours = expected.points(uv)
    theirs = np.array([[geom.Value(u, v).X(), geom.Value(u, v).Y(), geom.Value(u, v).Z()] for u, v in uv])
    assert np.abs(theirs - ours).max() < 1e-9  # metres: the exact surface, not a tessellation


def test_a_step_surface_reads_back_as_the_same_b_spline(model: DoorForm, tmp_path) -> None:
    surface = model.geometry().surface(_lattice(2))
    back = read_step_surface(step_bytes(surface))
    assert np.abs(back.control - surface.control).max() < 1e-12
    assert np.allclose(back.knots_u, surface.knots_u) and np.allclose(back.knots_v, surface.knots_v)
    path = tmp_path / "door.step"
    path.write_bytes(step_bytes(surface))
    assert np.abs(read_step_file(path).control - surface.control).max() < 1e-12


def _write_step(shape, tmp_path, unit: str) -> bytes:  # noqa: ANN001
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    writer = STEPControl_Writer()
    saved = Interface_Static.CVal_s("write.step.unit")
    Interface_Static.SetCVal_s("write.step.unit", unit)
    try:
        writer.Transfer(shape, STEPControl_AsIs)
        path = tmp_path / f"shape-{unit}.step"
        writer.Write(str(path))
    finally:
        Interface_Static.SetCVal_s("write.step.unit", saved)
    return path.read_bytes()


def test_a_step_in_millimetres_and_of_a_lower_degree_reads_in_metres_as_the_same_surface(tmp_path) -> None:
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt
    from OCP.TColgp import TColgp_Array2OfPnt
    from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal

    # A bilinear patch in millimetres (OCCT's default unit), degree 1 x 1, over [0, 2] x [0, 5].
    corners = {(1, 1): (0, 0, 0), (2, 1): (1000, 0, 0), (1, 2): (0, 50, 800), (2, 2): (1000, 20, 900)}
    poles = TColgp_Array2OfPnt(1, 2, 1, 2)
    for (i, j), p in corners.items():
        poles.SetValue(i, j, gp_Pnt(*map(float, p)))

    def knots(hi: float) -> tuple:
        k, m = TColStd_Array1OfReal(1, 2), TColStd_Array1OfInteger(1, 2)
        k.SetValue(1, 0.0)
        k.SetValue(2, hi)
        m.SetValue(1, 2)
        m.SetValue(2, 2)
        return k, m

    (uk, um), (vk, vm) = knots(2.0), knots(5.0)
    face = BRepBuilderAPI_MakeFace(Geom_BSplineSurface(poles, uk, vk, um, vm, 1, 1), 1e-7).Face()
    surface = read_step_surface(_write_step(face, tmp_path, "MM"), name="patch.step")
    assert surface.shape == (4, 4)  # degree raised to 3: four poles a direction, the same surface
    uv = np.random.default_rng(1).uniform(0, 1, (30, 2))
    c = {k: np.array(v, dtype=float) / 1e3 for k, v in corners.items()}
    u, v = uv[:, :1], uv[:, 1:]
    bilinear = (1 - u) * (1 - v) * c[1, 1] + u * (1 - v) * c[2, 1] + (1 - u) * v * c[1, 2] + u * v * c[2, 2]
    assert np.abs(surface.points(uv) - bilinear).max() < 1e-9


def test_a_step_that_is_not_one_b_spline_face_is_refused_saying_why(tmp_path) -> None:
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox

    box = _write_step(BRepPrimAPI_MakeBox(1.0, 2.0, 3.0).Shape(), tmp_path, "MM")
    with pytest.raises(StepSurfaceError, match=r"^box.step: holds 6 faces; a seed surface is exactly one B-spline "
                                               r"face$"):
        read_step_surface(box, name="box.step")
    with pytest.raises(StepSurfaceError, match=r"^x: is not a STEP file \(it does not start with ISO-10303-21\)$"):
        read_step_surface(b"solid door\nendsolid\n", name="x")
    with pytest.raises(StepSurfaceError, match=r"^x: is empty$"):
        read_step_surface(b"", name="x")
    with pytest.raises(StepSurfaceError, match=r"^x: OpenCASCADE cannot read it as STEP$"):
        read_step_surface(b"ISO-10303-21;\nHEADER;\nnonsense", name="x")
    missing = tmp_path / "none.step"
    with pytest.raises(StepSurfaceError, match=f"^{missing}: cannot read"):
        read_step_file(missing)


# -- the seed as the base ----------------------------------------------------------------------------------------------
def test_a_seed_surface_is_the_origin_within_a_tenth_of_a_millimetre(model: DoorForm) -> None:
    designer = model.geometry(b_pillar_scale=1.3).surface(_lattice(9, 0.04))  # a surface the door's lattice made
    seed = Blob("model/step", step_bytes(designer))
    out = model.evaluate_outputs({"shape": "seed", "seed_surface": seed}, ["control_net", "bbox", "mesh_glb"])
    t = np.linspace(0, 1, 40)
    got = designer.with_control(out["control_net"]).grid(t, t)
    assert np.abs(got - designer.grid(t, t)).max() < 1e-4  # 0.1 mm
    lattice = model.geometry("seed", seed_surface=seed).lattice
    box = designer.control.reshape(-1, 3)
    assert np.allclose(lattice.lo, box.min(axis=0) - 0.02) and np.allclose(lattice.hi, box.max(axis=0) + 0.02)
    # and the lattice deforms it like any base
    moved = model.evaluate_outputs({"shape": "seed", "seed_surface": seed, "lattice": _lattice(1, 0.02)},
                                   ["control_net"])["control_net"]
    assert np.abs(moved - out["control_net"]).max() > 1e-3


def test_shape_seed_without_a_surface_or_with_a_bad_one_says_so(model: DoorForm) -> None:
    with pytest.raises(AnalysisError, match=r"form.seed_surface: empty; shape 'seed' needs a STEP surface"):
        model.evaluate_outputs({"shape": "seed"}, ["bbox"])
    with pytest.raises(AnalysisError, match=r"form.seed_surface: is not a STEP file"):
        model.evaluate_outputs({"shape": "seed", "seed_surface": Blob("model/step", b"hello")}, ["bbox"])


def test_the_archetype_box_edges_are_sharp_so_its_inward_wall_is_refused_there(model: DoorForm) -> None:
    # The bevelled box's side walls meet at right angles (its corner patches collapse onto the box's edges):
    # an inward offset of a convex sharp edge folds, whatever the wall, and is refused rather than written.
    with pytest.raises(ValidationError, match=r"^thickness: a 2 mm wall at scale 0.1 folds the inner skin at \d+ "):
        export_form(model, {"shape": "archetype", "bevel_radius": 0.05}, format="stl", scale=0.1)


def test_reading_a_seed_first_in_a_process_leaves_occts_unit_as_it_found_it(tmp_path):
    """OCCT's unit parameters are process-global and defined by the first reader made: a seed read before any
    other STEP work must still put xstep.cascade.unit back (else every later STEP reader reads in metres)."""
    import subprocess
    import sys

    from loom.models.form import DoorForm

    step = tmp_path / "door.step"
    step.write_bytes(DoorForm().evaluate({})["surface_step"].data)
    code = ("import sys; from loom.models.form._step_read import read_step_surface; "
            "from OCP.STEPControl import STEPControl_Reader; from OCP.Interface import Interface_Static; "
            "STEPControl_Reader(); default = Interface_Static.CVal_s('xstep.cascade.unit'); "
            f"read_step_surface(open({str(step)!r}, 'rb').read()); "
            "print(default, Interface_Static.CVal_s('xstep.cascade.unit'))")
    fresh = ("from loom.models.form._step_read import read_step_surface; "
             "from OCP.Interface import Interface_Static; "
             f"read_step_surface(open({str(step)!r}, 'rb').read()); print(Interface_Static.CVal_s('xstep.cascade.unit'))")
    default, after = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert after == default
    first = subprocess.run([sys.executable, "-c", fresh], capture_output=True, text=True, check=True).stdout.split()
    assert first == [default]
