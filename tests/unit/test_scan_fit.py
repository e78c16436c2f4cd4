"""Scan import: loading point files and fitting the lattice to a point cloud."""

from __future__ import annotations

import numpy as np
import pytest

from loom.models.form import DoorForm, FitResult, ScanError, fit_lattice, load_points
from loom.models.form.scan import _closest

NOISE = 0.0005  # m, standard deviation per coordinate


@pytest.fixture(scope="module")
def model() -> DoorForm:
    return DoorForm()


def _scan(model: DoorForm, seed: int, count: int = 4000, amplitude: float = 0.03):
    """A door deformed by a random lattice, sampled at random parameters and noised."""
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-amplitude, amplitude, (5, 2, 2, 3))
    surface = model.geometry().surface(truth)
    points = surface.points(rng.uniform(0.0, 1.0, (count, 2))) + rng.normal(0.0, NOISE, (count, 3))
    return truth, surface, points


def test_fit_recovers_the_shape_of_an_unseen_deformation(model: DoorForm) -> None:
    # Seed 20240613 was not used while choosing the method or its regularization.
    truth, surface, points = _scan(model, 20240613)
    result = fit_lattice(points, model=model)
    assert isinstance(result, FitResult) and result.displacements.shape == (5, 2, 2, 3)
    assert result.outside.size == 0 and result.used == len(points)
    # The scan points sit at the noise level from the fitted surface (normal noise only).
    assert result.rms_m < 1.05 * NOISE
    assert result.max_error_m < 5 * NOISE
    # Held out: a grid of the true surface, none of it in the scan, lies on the fitted one.
    t = np.linspace(0.02, 0.98, 30)
    held_out = surface.grid(t, t).reshape(-1, 3)
    fitted = model.geometry().surface(result.displacements)
    gap = np.linalg.norm(fitted.points(_closest(fitted, held_out)) - held_out, axis=1)
    assert np.sqrt(np.mean(gap**2)) < 0.2e-3
    assert gap.max() < 1.0e-3
    # The outputs other models use agree with the truth's.  b_pillar_height is measured at the
    # beltline knot on the B-pillar edge, a parameter point a scan lets slide along the edge:
    # it agrees to 3 mm here (2.2 mm: 0.4 % of the 0.54 m pillar), not to the noise.
    got = model.evaluate_outputs({"lattice": result.displacements}, ["b_pillar_height", "glass_radius"])
    want = model.evaluate_outputs({"lattice": truth}, ["b_pillar_height", "glass_radius"])
    assert got["b_pillar_height"] == pytest.approx(want["b_pillar_height"], abs=3e-3)
    assert got["glass_radius"] == pytest.approx(want["glass_radius"], rel=0.05)


def test_fit_of_the_undeformed_door_is_near_zero(model: DoorForm) -> None:
    t = np.linspace(0.0, 1.0, 50)
    points = model.geometry().surface(np.zeros(60)).grid(t, t).reshape(-1, 3)
    result = fit_lattice(points, model=model)
    assert np.abs(result.displacements).max() < 1e-6
    assert result.rms_m < 1e-7 and result.converged


def test_points_outside_the_lattice_box_are_reported_not_used(model: DoorForm) -> None:
    _, _, points = _scan(model, 5, count=1500, amplitude=0.01)
    strays = np.array([[3.0, 0.0, 0.5], [0.5, -2.0, 0.5], [0.5, 0.0, 9.0]])
    cloud = np.vstack([points[:700], strays, points[700:]])
    result = fit_lattice(cloud, model=model)
    assert result.outside.tolist() == [700, 701, 702]
    assert np.array_equal(result.outside_points, strays)
    assert result.used == 1500
    assert "3 points outside the lattice box not used (first: (3.000, 0.000, 0.500)" in result.summary()


def test_no_point_in_the_box_is_an_error(model: DoorForm) -> None:
    with pytest.raises(ValueError, match="none of the 2 points lies in the lattice box"):
        fit_lattice(np.array([[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]]), model=model)


# -- files -----------------------------------------------------------------------------------
def test_load_points_reads_xyz_ply_and_stl(tmp_path) -> None:
    import trimesh

    pts = np.random.default_rng(1).uniform(0.0, 1.0, (30, 3))
    xyz = tmp_path / "scan.xyz"
    xyz.write_text("# x y z\n" + "\n".join(f"{a:.9f}, {b:.9f}\t{c:.9f} 255 0 0" for a, b, c in pts) + "\n")
    assert np.allclose(load_points(xyz), pts, atol=1e-9)
    ply = tmp_path / "scan.ply"
    trimesh.PointCloud(pts).export(ply)
    assert np.allclose(load_points(ply), pts)
    mesh = trimesh.creation.box()
    stl = tmp_path / "scan.stl"
    mesh.export(stl)
    assert load_points(stl).shape[1] == 3 and len(load_points(stl)) > 0


def test_load_points_names_the_path_when_it_cannot(tmp_path) -> None:
    missing = tmp_path / "none.ply"
    with pytest.raises(ScanError, match=f"^{missing}: no such file$"):
        load_points(missing)
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2 3\n# a comment\n4 five 6\n")
    with pytest.raises(ScanError, match=f"^{bad}:3: '4 five 6' is not a point: its first three fields must be "
                                        f"numbers \\(x y z\\)$"):
        load_points(bad)
    short = tmp_path / "short.xyz"
    short.write_text("1 2 3\n\n4 5\n")
    with pytest.raises(ScanError, match=f"^{short}:3: '4 5' has 2 field\\(s\\); a point has three numbers"):
        load_points(short)
    empty = tmp_path / "empty.xyz"
    empty.write_text("# nothing\n")
    with pytest.raises(ScanError, match=f"^{empty}: holds no points$"):
        load_points(empty)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"\x00\x01 not a ply at all")
    with pytest.raises(ScanError, match=f"^{garbage}: cannot read points: "):
        load_points(garbage)
