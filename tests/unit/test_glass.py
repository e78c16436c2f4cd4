"""GlassSubsystem alone: the pane's physics, its exported solids, the build cache, bad inputs."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest

from loom import AnalysisError
from loom.models.glass import GlassSubsystem
from loom.models.glass import _geometry
from loom.values import check_value

pytestmark = pytest.mark.cad

#: The beltline, cavity and glass radius of the form's door at b_pillar_scale 1, for a stand-in form
#: (docs/form.md: beltline 0.66 m, cavity 0.66 - 0.08 m of sill, glass radius 1.87 m).
BELT, CAVITY, RADIUS = 0.66, 0.58, 1.9
#: Daylight opening of a front door (x, z), m: 0.49 m from the beltline to its top at the B-pillar.
OPENING = [(0.22, 0.66), (1.01, 0.66), (1.01, 1.15), (0.62, 1.10), (0.40, 0.99), (0.22, 0.76)]


def stand_in_outline(scale: float = 1.0) -> np.ndarray:
    """The opening with everything above the beltline stretched by ``scale`` (the B-pillar bone)."""
    pts = [(x, 0.0, BELT + (z - BELT) * scale) for x, z in OPENING]
    return np.array([*pts, pts[0]], dtype=float)


@pytest.fixture(scope="module")
def model() -> GlassSubsystem:
    return GlassSubsystem()


def inputs(model: GlassSubsystem, scale: float = 1.0, **changes) -> dict:
    values = {p.name: p.default for p in model.interface.inputs}
    values.update(window_outline=stand_in_outline(scale), beltline_height=BELT, cavity_depth=CAVITY,
                  glass_radius=RADIUS)
    values.update(changes)
    return values


# -- import ------------------------------------------------------------------------------------
def test_import_does_not_load_cadquery():
    code = "import sys, loom.models.glass; print('cadquery' in sys.modules, 'OCP' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    assert out.stdout.split() == ["False", "False"]


def test_every_output_declares_its_dependencies(model):
    deps = model.interface.dependencies
    assert {o.name for o in model.interface.outputs} == set(deps)
    assert deps["pane_thickness"] == ("thickness",)
    assert "density" in deps["pane_mass"] and "density" not in deps["pane_area"]
    assert "inner_panel_gap" in deps["clearance"] and "inner_panel_gap" not in deps["travel"]


# -- physics -----------------------------------------------------------------------------------
def test_baseline_pane_fits_in_door(model):
    out = model.evaluate(inputs(model))
    assert out["fits_in_door"] is True
    assert out["pane_height"] == pytest.approx(0.52)          # 0.49 m above the beltline + 0.03 m overlap
    assert out["travel"] == pytest.approx(0.495)              # 0.49 m + 5 mm belt seal clearance
    assert out["travel"] < out["available_travel"] < 0.55     # the arc costs some of the 0.55 m straight drop
    assert 3.0 < out["pane_mass"] < 4.0                       # ~0.33 m**2 of 4 mm glass
    assert out["pane_area"] * 0.004 * 2500 == pytest.approx(out["pane_mass"])
    assert 20.0 < out["clearance"] < 60.0                     # the sagitta of the drop eats some of the 60 mm gap
    assert out["fit_reason"].startswith("fits: travel 495 mm")


def test_taller_b_pillar_makes_a_pane_that_does_not_fit(model):
    base, tall = model.evaluate(inputs(model)), model.evaluate(inputs(model, 1.4))
    assert tall["pane_height"] > base["pane_height"]
    assert tall["pane_mass"] > base["pane_mass"]
    assert tall["regulator_load"] > base["regulator_load"]
    assert tall["channel_length"] > base["channel_length"]
    assert tall["fits_in_door"] is False
    # Both reasons: the cavity is too shallow, and the arc sweeps into the inner panel.
    assert tall["travel"] > tall["available_travel"]
    assert tall["clearance"] < 0.0
    assert "the pane needs 691 mm of travel but the 580 mm cavity allows only" in tall["fit_reason"]


def test_trends_are_monotonic_in_pane_height(model):
    runs = [model.evaluate(inputs(model, s)) for s in (0.8, 1.0, 1.2, 1.4)]
    for key in ("pane_height", "pane_mass", "pane_area", "travel", "friction_force", "regulator_load",
                "channel_length"):
        values = [r[key] for r in runs]
        assert values == sorted(values) and len(set(values)) == 4, key
    clearances = [r["clearance"] for r in runs]
    assert clearances == sorted(clearances, reverse=True)


def test_a_flatter_pane_keeps_more_clearance(model):
    tight, flat = (model.evaluate(inputs(model, glass_radius=r))["clearance"] for r in (1.0, 2.0))
    assert flat > tight


def test_regulator_load_is_weight_plus_friction_over_efficiency(model):
    v = inputs(model)
    out = model.evaluate(v)
    frictionless = model.evaluate({**v, "channel_friction": 0.0})
    weight = frictionless["regulator_load"] * v["regulator_efficiency"]
    assert weight == pytest.approx(out["pane_mass"] * 9.80665, rel=0.02)   # nearly vertical path
    assert out["regulator_load"] == pytest.approx((weight + out["friction_force"]) / v["regulator_efficiency"])
    perfect = model.evaluate({**v, "regulator_efficiency": 1.0})
    assert perfect["regulator_load"] == pytest.approx(out["regulator_load"] * v["regulator_efficiency"])


def test_thickness_is_echoed_and_scales_mass(model):
    thin, thick = (model.evaluate(inputs(model, thickness=t)) for t in (3.5, 5.0))
    assert thin["pane_thickness"] == 3.5 and thick["pane_thickness"] == 5.0
    assert thick["pane_mass"] / thin["pane_mass"] == pytest.approx(5.0 / 3.5, rel=0.01)


def test_a_deeper_cavity_lets_the_tall_pane_travel(model):
    tall = inputs(model, 1.2)
    assert model.evaluate(tall)["travel"] > model.evaluate(tall)["available_travel"]
    out = model.evaluate({**tall, "cavity_depth": 0.65})   # a 10 mm sill instead of 80 mm
    assert out["travel"] <= out["available_travel"]


# -- exported solids ---------------------------------------------------------------------------
def _solids(model, scale=1.0):
    v = inputs(model, scale)
    from loom.models.glass._outline import polygon_xz

    lay = _geometry.layout(v["window_outline"], polygon_xz(v["window_outline"]), beltline=BELT,
                           cavity_depth=v["cavity_depth"], radius=v["glass_radius"], thickness=v["thickness"] / 1000,
                           tangent_depth=v["tangent_depth"], belt_overlap=v["belt_overlap"],
                           seal_clearance=v["seal_clearance"], inner_panel_gap=v["inner_panel_gap"])
    return _geometry.build(lay)


@pytest.mark.parametrize("scale", [1.0, 1.4])
def test_step_reads_back_with_the_same_volume(model, scale, tmp_path):
    import cadquery as cq

    solids = _solids(model, scale)
    out = model.evaluate(inputs(model, scale))
    assert out["glass_step"].data == solids.step and out["glass_step"].media_type == "model/step"
    path = tmp_path / "glass.step"
    path.write_bytes(solids.step)
    shape = cq.importers.importStep(str(path)).val()
    assert len(shape.Solids()) == 5                   # pane, two run channels, two rails
    assert shape.Volume() / 1e9 == pytest.approx(solids.assembly_volume, rel=0.005)


@pytest.mark.parametrize("scale", [1.0, 1.4])
def test_stl_is_watertight_with_the_same_volume(model, scale):
    import trimesh

    solids = _solids(model, scale)
    mesh = trimesh.load(io.BytesIO(solids.stl), file_type="stl")
    assert mesh.is_watertight
    assert mesh.volume / 1e9 == pytest.approx(solids.assembly_volume, rel=0.01)


def test_pane_volume_matches_the_shell_formula(model):
    # A shell of thickness t over a mid-surface of area A holds A * t; the trimmed
    # pane's projected area is the opening's plus the overlap band, divided by cos(tilt).
    solids = _solids(model)
    assert solids.pane_volume == pytest.approx(0.3349 * 0.004, rel=0.01)


def test_exports_are_byte_identical_across_builds(model):
    GlassSubsystem.cache_clear()
    first = _solids(model)
    GlassSubsystem.cache_clear()
    second = _solids(model)
    assert first.step == second.step and first.stl == second.stl


# -- the build cache ---------------------------------------------------------------------------
def test_identical_rebuild_hits_the_cache(model):
    GlassSubsystem.cache_clear()
    a = model.evaluate(inputs(model))
    info = GlassSubsystem.cache_info()
    assert (info.hits, info.misses, info.size) == (0, 1, 1)
    b = model.evaluate(inputs(model))
    assert GlassSubsystem.cache_info().hits == 1
    assert a["glass_step"] == b["glass_step"] and a["pane_mass"] == b["pane_mass"]
    # Inputs that do not change the solids reuse them too.
    model.evaluate(inputs(model, density=2600.0, channel_friction=0.5))
    assert GlassSubsystem.cache_info().hits == 2
    model.evaluate(inputs(model, thickness=5.0))
    assert GlassSubsystem.cache_info().misses == 2


# -- bad inputs --------------------------------------------------------------------------------
def _fails(model, **changes) -> str:
    with pytest.raises(AnalysisError) as err:
        model.evaluate(inputs(model, **changes))
    assert err.value.model == "glass"
    return err.value.message


def test_outline_that_is_not_n_by_3(model):
    assert _fails(model, window_outline=np.zeros((5, 2))) == (
        "glass: window_outline must be an (N, 3) array of points, got shape 5x2")


def test_outline_with_too_few_points(model):
    tri = np.array([[0.2, 0, 0.6], [1.0, 0, 0.6], [0.2, 0, 0.6]])
    assert _fails(model, window_outline=tri) == (
        "glass: window_outline needs at least 3 distinct points and a closing point, got 3 points")
    degenerate = np.array([[0.2, 0, 0.6], [1.0, 0, 0.6], [1.0, 0, 0.6], [0.2, 0, 0.6]])
    assert _fails(model, window_outline=degenerate) == (
        "glass: window_outline needs at least 3 distinct points, got 2")


def test_outline_that_does_not_close(model):
    open_ = stand_in_outline()[:-1]
    assert _fails(model, window_outline=open_) == (
        "glass: window_outline is not closed: the last point is 100 mm from the first")


def test_outline_that_crosses_itself(model):
    bow = np.array([[0.2, 0, 0.6], [1.0, 0, 1.0], [1.0, 0, 0.6], [0.2, 0, 1.0], [0.2, 0, 0.6]])
    assert _fails(model, window_outline=bow) == (
        "glass: window_outline crosses itself in the x–z plane (edge 0 meets edge 2)")


def test_outline_with_no_area(model):
    line = np.array([[0.2, 0, 0.6], [0.6, 0, 0.8], [1.0, 0, 1.0], [0.2, 0, 0.6]])
    assert _fails(model, window_outline=line) == "glass: window_outline encloses no area in the x–z plane"


def test_outline_below_the_beltline(model):
    assert _fails(model, beltline_height=1.2) == (
        "glass: window_outline lies wholly below the beltline (1.15 m <= beltline_height 1.2 m)")


def test_radius_too_small_for_the_pane(model):
    message = _fails(model, glass_radius=0.4)
    assert message == ("glass: glass_radius 0.4 m is too small: the pane reaches 0.64 m from the glass "
                       "cylinder's axis (0.15 m below the beltline), more than its inner radius 0.396 m allows")


def test_analysis_error_names_the_inputs(model):
    with pytest.raises(AnalysisError) as err:
        model.evaluate(inputs(model, glass_radius=0.4))
    assert err.value.metadata["inputs"] == "glass_radius,window_outline,tangent_depth,thickness"


def test_negative_thickness_is_caught_by_bounds(model):
    spec = model.interface["thickness"]
    assert check_value(spec, -4.0, path="glass.thickness") == [
        "glass.thickness: -4 mm is below the minimum 3 mm"]
    assert check_value(model.interface["window_outline"], np.zeros((4, 2)), path="glass.window_outline") == [
        "glass.window_outline: shape 4x2 does not match anyx3"]


def test_the_numbers_alone_build_no_solid(model):
    GlassSubsystem.cache_clear()
    numbers = [p.name for p in model.interface.outputs if p.name not in ("glass_step", "glass_stl")]
    verdict = model.evaluate_outputs(inputs(model), numbers)
    assert set(verdict) == set(numbers)
    assert GlassSubsystem.cache_info() == (0, 0, 0, _geometry.CACHE.maxsize)  # nothing was built
    full = model.evaluate(inputs(model))
    assert GlassSubsystem.cache_info().misses == 1
    assert all(full[k] == verdict[k] for k in numbers)  # the same numbers whether or not the files were asked


def test_a_verdict_does_not_load_cadquery():
    code = ("import sys; from loom.models.glass import GlassSubsystem; m = GlassSubsystem(); "
            "v = {p.name: p.default for p in m.interface.inputs}; "
            "out = m.evaluate_outputs(v, ['fits_in_door', 'pane_mass', 'regulator_load']); "
            "print(out['fits_in_door'], 'cadquery' in sys.modules, 'OCP' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    assert out.stdout.split() == ["True", "False", "False"]


# -- the pane's volume and centroid without CadQuery ---------------------------------------------
def _layout(model, outline, **changes):
    from loom.models.glass._outline import polygon_xz, simplify

    v = inputs(model, window_outline=outline, **changes)
    return _geometry.layout(v["window_outline"], simplify(polygon_xz(v["window_outline"])),
                            beltline=v["beltline_height"], cavity_depth=v["cavity_depth"], radius=v["glass_radius"],
                            thickness=v["thickness"] / 1000, tangent_depth=v["tangent_depth"],
                            belt_overlap=v["belt_overlap"], seal_clearance=v["seal_clearance"],
                            inner_panel_gap=v["inner_panel_gap"])


def _rectangle(x0, x1, z0, z1):
    pts = [(x0, 0.0, z0), (x1, 0.0, z0), (x1, 0.0, z1), (x0, 0.0, z1)]
    return np.array([*pts, pts[0]])


@pytest.mark.parametrize("z_low", [BELT - 0.05, BELT])  # below the belt band's bottom, and on the beltline
def test_a_rectangular_pane_has_the_closed_form_volume_and_centroid(model, z_low):
    # The shell at u = z - z_axis spans sqrt(r_i² - u²) .. sqrt(r_o² - u²) in y, so over a rectangle
    # [x0, x1] x [z_bottom, z1] (the band below the belt has the rectangle's width)
    #   V = (x1 - x0) [S(r_o) - S(r_i)],  S(r) = ∫ sqrt(r² - u²) du = (u sqrt(r² - u²) + r² asin(u / r)) / 2
    #   ∫ u sqrt(r² - u²) du = -(r² - u²)^(3/2) / 3,   ∫ y dy over the span = (r_o² - r_i²) / 2.
    x0, x1, z1 = 0.3, 1.0, 1.1
    lay = _layout(model, _rectangle(x0, x1, z_low, z1))
    z0 = min(z_low, BELT - inputs(model)["belt_overlap"])
    assert lay.z_bottom == pytest.approx(z0)
    ro, ri = lay.r_outer, lay.r_inner
    u0, u1 = z0 - lay.z_axis, z1 - lay.z_axis

    def span(f):
        return (f(ro, u1) - f(ro, u0)) - (f(ri, u1) - f(ri, u0))

    w0 = span(lambda r, u: (u * np.sqrt(r * r - u * u) + r * r * np.arcsin(u / r)) / 2)
    w1 = span(lambda r, u: -((r * r - u * u) ** 1.5) / 3)
    volume = (x1 - x0) * w0
    centroid = ((x0 + x1) / 2, lay.y_axis + (ro ** 2 - ri ** 2) / 2 * (x1 - x0) * (z1 - z0) / volume,
                lay.z_axis + w1 / w0)
    pane = _geometry.pane_properties(lay)
    assert pane.volume == pytest.approx(volume, rel=1e-12)
    assert np.abs(np.subtract(pane.centroid, centroid)).max() < 1e-12


def _wavy(seed: int) -> np.ndarray:
    """A concave opening: the stand-in's with its top edge rippled and its front pillar notched."""
    rng = np.random.default_rng(seed)
    top = [(x, 1.05 + 0.06 * np.sin(7 * x) + rng.uniform(-0.01, 0.01)) for x in np.linspace(1.0, 0.25, 12)]
    pts = [(0.22, BELT + 0.02), (1.01, BELT + 0.02), *top, (0.30, 0.85), (0.26, 0.80)]
    ring = [(x, 0.0, z) for x, z in pts]
    return np.array([*ring, ring[0]])


@pytest.mark.parametrize("outline", [stand_in_outline(1.0), stand_in_outline(1.4), stand_in_outline(0.7),
                                     _wavy(1), _wavy(2)], ids=["scale-1", "scale-1.4", "scale-0.7", "wavy-1", "wavy-2"])
def test_the_pane_by_quadrature_is_occs_measure_of_the_built_solid(model, outline):
    lay = _layout(model, outline)
    pane = _geometry.pane_properties(lay)
    solids = _geometry.build(lay)  # OCC measures the CadQuery solid: an independent reader of the same pane
    assert pane.volume == pytest.approx(solids.pane_volume, rel=1e-9)
    assert np.abs(np.subtract(pane.centroid, solids.pane_centroid)).max() < 1e-9  # m