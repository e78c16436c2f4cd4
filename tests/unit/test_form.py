"""The door form: B-spline exactness, the deformers, the outputs, the exports, the errors."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest

import loom
import loom.models.form as form
from loom import ValueType
from loom.models.form import DoorForm, Lattice
from loom.models.form._bspline import basis
from loom.models.form._ffd import bernstein

from tests.unit.step_check import read_step

@pytest.fixture(scope="module")
def model() -> DoorForm:
    return DoorForm()


@pytest.fixture(scope="module")
def outputs(model: DoorForm) -> dict:
    return model.evaluate({})


@pytest.fixture(scope="module")
def outputs_14(model: DoorForm) -> dict:
    return model.evaluate({"b_pillar_scale": 1.4})


def _random_lattice(seed: int, amplitude: float = 0.03) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-amplitude, amplitude, (5, 2, 2, 3))


def test_public_names() -> None:
    assert sorted(form.__all__) == sorted([
        "BSplineSurface", "BaseSurface", "DoorForm", "FitResult", "FormGeometry", "Lattice", "ScanError",
        "StepSurfaceError", "archetype", "door", "export_form", "fit_lattice", "load_points", "parse_scale",
        "read_step_file", "read_step_surface", "render_before_after", "render_door", "render_grid", "thick_solid"])


def test_import_loads_neither_ocp_nor_cadquery_nor_matplotlib() -> None:
    code = ("import sys, loom.models.form; "
            "print(any(m in sys.modules for m in ('OCP', 'cadquery', 'matplotlib', 'trimesh')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- the surface and the lattice ------------------------------------------------------------
def test_regular_lattice_is_the_identity() -> None:
    pts = np.random.default_rng(0).uniform(0.0, 1.0, (50, 3)) * [1.1, 0.2, 1.0]
    lat = Lattice.around(pts, (5, 2, 2), 0.02)
    assert np.allclose(lat.weights(pts) @ lat.nodes().reshape(-1, 3), pts, atol=1e-12)
    assert np.allclose(lat.jacobian(pts, np.zeros(60)), 1.0)


def test_zero_lattice_reproduces_the_surface(model: DoorForm) -> None:
    geo = model.geometry()
    assert np.allclose(geo.deformed_control(np.zeros((5, 2, 2, 3))), geo.base.surface.control, atol=1e-12)
    t = geo.params
    assert np.allclose(geo.sample_batch(np.zeros((1, 60)))[0], geo.base.surface.grid(t, t), atol=1e-12)


def test_ffd_of_the_control_points_is_the_deformed_b_spline(model: DoorForm) -> None:
    # Independently: Bernstein FFD of every control point, then B-spline evaluation of
    # the deformed net; against the one-GEMM batch path.
    geo = model.geometry()
    genes = np.stack([_random_lattice(s).ravel() for s in range(8)])
    batch = geo.sample_batch(genes)
    lo, size = geo.lattice.lo, geo.lattice.size
    ctrl = geo.base.surface.control.reshape(-1, 3)
    stw = (ctrl - lo) / size
    t = geo.params
    for b in range(8):
        nodes = geo.lattice.nodes() + genes[b].reshape(5, 2, 2, 3)
        bx, by, bz = bernstein(4, stw[:, 0]), bernstein(1, stw[:, 1]), bernstein(1, stw[:, 2])
        moved = np.einsum("pi,pj,pk,ijkc->pc", bx, by, bz, nodes).reshape(geo.base.surface.control.shape)
        direct = np.einsum("ai,ijc,bj->abc", basis(geo.base.surface.knots_u, t), moved,
                           basis(geo.base.surface.knots_v, t))
        assert np.allclose(batch[b], direct, atol=1e-12)
        assert np.allclose(geo.surface(genes[b]).grid(t, t), direct, atol=1e-12)


def test_batch_is_one_weight_matrix_of_the_documented_shape(model: DoorForm) -> None:
    geo = model.geometry()
    assert geo.w.shape == (64 * 64, 20)
    assert geo.faces.shape == (2 * 63 * 63, 3)
    assert model.sample_batch(np.zeros((8, 60))).shape == (8, 64, 64, 3)


def test_other_lattice_shapes(model: DoorForm) -> None:
    m = DoorForm(lattice_shape=(4, 3, 3))
    assert m.interface["lattice"].shape == (4, 3, 3, 3)
    out = m.evaluate_outputs({"lattice": np.zeros((4, 3, 3, 3))}, ["b_pillar_height"])
    base = model.evaluate_outputs({}, ["b_pillar_height"])
    assert out["b_pillar_height"] == pytest.approx(base["b_pillar_height"], abs=1e-12)


# -- the bone --------------------------------------------------------------------------------
def test_bone_scales_the_b_pillar_height_by_the_factor(outputs: dict, outputs_14: dict) -> None:
    assert outputs_14["b_pillar_height"] == pytest.approx(1.4 * outputs["b_pillar_height"], rel=1e-9)
    assert outputs_14["beltline_height"] == pytest.approx(outputs["beltline_height"], abs=1e-12)
    assert outputs_14["frame_top_height"] > outputs["frame_top_height"] + 0.15


def test_bone_leaves_the_door_below_the_beltline_unchanged(model: DoorForm) -> None:
    base, scaled = model.geometry(), model.geometry(b_pillar_scale=1.4)
    v = np.linspace(0.0, base.base.v_belt, 40)
    u = np.linspace(0.0, 1.0, 40)
    before = base.surface(np.zeros(60)).grid(u, v)
    after = scaled.surface(np.zeros(60)).grid(u, v)
    assert np.abs(after - before).max() < 1e-12
    # ... and moves it smoothly above: no jump right above the beltline.
    just_above = scaled.surface(np.zeros(60)).grid(u, [base.base.v_belt + 0.01])
    assert np.abs(just_above - base.surface(np.zeros(60)).grid(u, [base.base.v_belt + 0.01])).max() < 1e-3


def test_bone_works_on_the_archetype(model: DoorForm) -> None:
    a = model.evaluate_outputs({"shape": "archetype"}, ["b_pillar_height"])
    b = model.evaluate_outputs({"shape": "archetype", "b_pillar_scale": 1.4}, ["b_pillar_height"])
    assert b["b_pillar_height"] == pytest.approx(1.4 * a["b_pillar_height"], rel=1e-9)


# -- the outputs -----------------------------------------------------------------------------
CONTRACT = {
    "b_pillar_height": (ValueType.REAL, "m"), "beltline_height": (ValueType.REAL, "m"),
    "frame_top_height": (ValueType.REAL, "m"), "b_pillar_x": (ValueType.REAL, "m"),
    "b_pillar_width": (ValueType.REAL, "m"), "cavity_depth": (ValueType.REAL, "m"),
    "window_outline": (ValueType.ARRAY, "m"), "window_height": (ValueType.REAL, "m"),
    "window_width": (ValueType.REAL, "m"), "glass_radius": (ValueType.REAL, "m"),
    "surface_area": (ValueType.REAL, "m**2"), "bbox": (ValueType.ARRAY, "m"),
    "mesh_glb": (ValueType.BLOB, ""), "mesh_stl": (ValueType.BLOB, ""), "surface_step": (ValueType.BLOB, ""),
}


def test_interface_keeps_the_contract(model: DoorForm) -> None:
    spec = model.interface
    for name, (kind, unit) in CONTRACT.items():
        assert spec[name].type is kind and spec[name].unit == unit, name
        assert set(spec.depends_on(name)) == {"lattice", "b_pillar_scale", "shape", "bevel_radius", "seed_surface"}
    assert spec["window_outline"].shape == (-1, 3)
    assert spec["bbox"].shape == (2, 3)
    assert spec["mesh_glb"].media_type == "model/gltf-binary"
    assert spec["mesh_stl"].media_type == "model/stl"
    assert spec["surface_step"].media_type == "model/step"
    assert spec["lattice"].shape == (5, 2, 2, 3) and spec["lattice"].unit == "m"
    assert spec["shape"].choices == ("door", "archetype", "seed")
    assert spec["seed_surface"].type is ValueType.BLOB and spec["seed_surface"].media_type == "model/step"


def test_outputs_have_the_declared_types_and_shapes(model: DoorForm, outputs: dict) -> None:
    from loom.values import check_value

    assert set(outputs) == {p.name for p in model.interface.outputs}
    for p in model.interface.outputs:
        value = outputs[p.name]
        if p.type is ValueType.REAL:
            assert isinstance(value, float) and np.isfinite(value), p.name
        elif p.type is ValueType.ARRAY:
            assert isinstance(value, np.ndarray) and np.isfinite(value).all(), p.name
        else:
            assert isinstance(value, loom.Blob) and value.media_type == p.media_type and value.size_bytes > 0
        assert check_value(p, value, path=f"form.{p.name}") == []


def test_door_figures_at_scale_1(outputs: dict) -> None:
    # A front door about 1.1 m long and 1.2 m tall including the window frame.
    assert outputs["beltline_height"] == pytest.approx(0.66, abs=0.005)
    assert outputs["b_pillar_height"] == pytest.approx(0.54, abs=0.005)
    assert outputs["frame_top_height"] == pytest.approx(1.20, abs=0.005)
    assert outputs["b_pillar_width"] == pytest.approx(0.08, abs=0.002)
    assert outputs["b_pillar_x"] == pytest.approx(1.10 - 0.08, abs=0.01)
    assert outputs["cavity_depth"] == pytest.approx(outputs["beltline_height"] - 0.08, abs=1e-12)
    assert 1.0 <= outputs["glass_radius"] <= 2.0
    lo, hi = outputs["bbox"]
    assert lo[0] == pytest.approx(0.0, abs=0.01) and hi[0] == pytest.approx(1.10, abs=0.01)
    assert lo[2] == pytest.approx(0.0, abs=0.005) and hi[2] == pytest.approx(1.20, abs=0.005)
    assert 0.1 < hi[1] - lo[1] < 0.2


def test_window_outline_is_closed_ordered_and_on_the_surface(model: DoorForm, outputs: dict) -> None:
    w = outputs["window_outline"]
    assert 64 <= len(w) <= 200 and np.array_equal(w[0], w[-1])
    steps = np.linalg.norm(np.diff(w, axis=0), axis=1)
    assert steps.max() < 4 * np.median(steps)  # ordered: no jumps
    # Counter-clockwise seen from outside (+y): positive area about +y, y = z x x.
    z, x = w[:, 2], w[:, 0]
    assert 0.5 * np.sum(z[:-1] * x[1:] - z[1:] * x[:-1]) > 0
    on = model.geometry().base.surface.points(model.geometry().base.window_uv)
    assert np.allclose(on, w, atol=1e-12)
    assert outputs["window_height"] == pytest.approx(z.max() - z.min())
    assert outputs["window_width"] == pytest.approx(x.max() - x.min())
    assert outputs["window_height"] == pytest.approx(0.50, abs=0.02)


def test_surface_area_matches_a_fine_mesh(model: DoorForm, outputs: dict) -> None:
    surf = model.geometry().surface(np.zeros(60))
    t = np.linspace(0.0, 1.0, 401)
    g = surf.grid(t, t)
    a, b, c, d = g[:-1, :-1], g[1:, :-1], g[:-1, 1:], g[1:, 1:]
    area = 0.5 * (np.linalg.norm(np.cross(b - a, c - a), axis=-1) + np.linalg.norm(np.cross(c - d, b - d), axis=-1))
    assert outputs["surface_area"] == pytest.approx(area.sum(), rel=1e-4)


def test_stl_reloads_with_the_grid_counts_and_the_area(outputs: dict) -> None:
    import trimesh

    mesh = trimesh.load(io.BytesIO(outputs["mesh_stl"].data), file_type="stl", process=False)
    assert len(mesh.faces) == 2 * 63 * 63
    assert mesh.area == pytest.approx(outputs["surface_area"] * 1e6, rel=5e-3)  # millimetres: m² x 1e6 = mm²
    assert mesh.bounds == pytest.approx(outputs["bbox"] * 1e3, abs=1e-3)
    assert float(np.mean(mesh.face_normals[:, 1])) > 0.8  # faces face outward (+y)


def test_glb_reloads_with_the_grid(outputs: dict) -> None:
    import trimesh

    scene = trimesh.load(io.BytesIO(outputs["mesh_glb"].data), file_type="glb", process=False)
    mesh = next(iter(scene.geometry.values()))
    assert len(mesh.vertices) == 64 * 64 and len(mesh.faces) == 2 * 63 * 63
    assert mesh.area == pytest.approx(outputs["surface_area"], rel=5e-3)


@pytest.mark.cad
@pytest.mark.parametrize("inputs", [{}, {"b_pillar_scale": 1.4, "lattice": _random_lattice(7)}])
def test_step_reloads_with_ocp_as_one_b_spline_face_of_the_same_area(model: DoorForm, inputs: dict, tmp_path) -> None:
    pytest.importorskip("OCP")
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepGProp import BRepGProp
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.GProp import GProp_GProps

    out = model.evaluate(inputs)
    path = tmp_path / "door.step"
    path.write_bytes(out["surface_step"].data)
    shape, faces = read_step(path, unit="MM")  # the file says metres: read into mm, the area comes back in mm²
    assert len(faces) == 1
    assert BRepAdaptor_Surface(faces[0]).GetType() == GeomAbs_BSplineSurface
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(shape, props)
    area_m2 = props.Mass() / 1e6
    assert area_m2 == pytest.approx(out["surface_area"], rel=0.01)


def test_numeric_outputs_alone_do_not_build_the_blobs(model: DoorForm) -> None:
    out = model.evaluate_outputs({}, ["b_pillar_height", "window_outline"])
    assert set(out) == {"b_pillar_height", "window_outline"}


# -- the archetype ---------------------------------------------------------------------------
def test_archetype_is_the_bevelled_box(model: DoorForm) -> None:
    r = 0.05
    base = model.base("archetype", r)
    (x0, y0, z0), (x1, y1, z1) = model.archetype_box
    out = model.evaluate_outputs({"shape": "archetype", "bevel_radius": r}, ["bbox", "glass_radius"])
    assert np.allclose(out["bbox"], model.archetype_box, atol=1e-9)
    assert out["glass_radius"] == 100.0  # the window is on the flat face: the glass subsystem's flattest
    # The section at mid-height (v on the face) is the rounded rectangle: the front
    # fillet's points lie on a circle of radius r about (x0 + r, y1 - r).
    v_mid = float(base.surface.invert_xz(np.array([[0.5 * (x0 + x1), 0.3]]))[0, 1])
    p = base.surface.grid(np.linspace(0.0, 0.25, 400), [v_mid])[:, 0]
    on_fillet = (p[:, 0] > x0 + 1e-6) & (p[:, 0] < x0 + r) & (p[:, 1] > y1 - r)
    radius = np.hypot(p[on_fillet, 0] - (x0 + r), p[on_fillet, 1] - (y1 - r))
    assert np.abs(radius - r).max() < 3e-4 * r
    a0 = model.evaluate_outputs({"shape": "archetype", "bevel_radius": 0.02}, ["surface_area"])["surface_area"]
    a1 = model.evaluate_outputs({"shape": "archetype", "bevel_radius": 0.10}, ["surface_area"])["surface_area"]
    assert a1 < a0  # rounder edges, less skin


# -- bad input -------------------------------------------------------------------------------
def test_an_inside_out_lattice_is_an_analysis_error_naming_the_lattice(model: DoorForm) -> None:
    lattice = np.zeros((5, 2, 2, 3))
    lattice[:, 1, :, 1] = -0.35  # the outer layer of nodes pushed behind the inner one
    with pytest.raises(loom.AnalysisError) as info:
        model.evaluate({"lattice": lattice})
    assert info.value.message.startswith(
        "form.lattice: the deformation folds space: the Jacobian determinant of the lattice map is ")
    assert "(must be positive) at 696 of 696 points of the surface and its control net, worst at x=" \
        in info.value.message
    assert info.value.metadata == {"model": "form", "input": "lattice"}


def test_a_lattice_folding_the_middle_of_the_door_is_an_analysis_error(model: DoorForm) -> None:
    lattice = np.zeros((5, 2, 2, 3))
    lattice[2, 1, :, 1] = -0.6  # the middle outer nodes pushed through the inner layer
    with pytest.raises(loom.AnalysisError) as info:
        model.evaluate({"lattice": lattice})
    assert info.value.message == (
        "form.lattice: the deformation folds space: the Jacobian determinant of the lattice map is -0.26 "
        "(must be positive) at 251 of 696 points of the surface and its control net, worst at x=0.545 m, "
        "y=-0.020 m, z=0.921 m")
    # The same lattice must fold the door with its B-pillar scaled by 1.4 too (tests/integration/test_door.py
    # applies it after the scenario): it folds where 0.6 m x B_2^4(1/2) = 0.225 m exceeds the lattice box's
    # depth, so the door, margins included, must stay shallower than that at s = 1.4.
    with pytest.raises(loom.AnalysisError, match="^form.lattice: the deformation folds space: "):
        model.evaluate_outputs({"lattice": lattice, "b_pillar_scale": 1.4}, ["b_pillar_height"])


def test_a_non_finite_lattice_is_an_analysis_error(model: DoorForm) -> None:
    lattice = np.zeros((5, 2, 2, 3))
    lattice[2, 1, 0, 1] = np.inf
    with pytest.raises(loom.AnalysisError) as info:
        model.evaluate({"lattice": lattice})
    assert info.value.message == ("form.lattice: 1 node displacement(s) are not finite (NaN or infinite), "
                                  "at node (2, 1, 0)")


# -- pictures --------------------------------------------------------------------------------
def test_pictures_are_written(model: DoorForm, outputs: dict, outputs_14: dict, tmp_path) -> None:
    from PIL import Image

    form.render_door(outputs, tmp_path / "door.png", title="door")
    form.render_before_after(outputs, outputs_14, tmp_path / "ba.png", labels=("1.0", "1.4"))
    grids = list(model.sample_batch(np.stack([_random_lattice(s, 0.02).ravel() for s in range(9)])))
    form.render_grid(grids, [f"v{i}" for i in range(9)], tmp_path / "grid.png")
    for name, size in (("door.png", (1320, 616)), ("ba.png", (1320, 924)), ("grid.png", (1020, 990))):
        with Image.open(tmp_path / name) as im:
            assert im.size == size
            assert len(np.unique(np.asarray(im.convert("RGB").resize((64, 64))).reshape(-1, 3), axis=0)) > 20
