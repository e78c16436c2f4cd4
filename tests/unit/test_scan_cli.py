"""`loom scan fit POINTS`: a point file in, the fitted surface out as STEP, the residuals as a table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loom.cli import main
from loom.models.form import DoorForm, read_step_file


@pytest.fixture(scope="module")
def truth() -> tuple[object, np.ndarray]:
    """A door deformed by a known lattice (its surface), and 600 points on it (m)."""
    form = DoorForm()
    lattice = np.random.default_rng(4).uniform(-0.02, 0.02, (5, 2, 2, 3))
    surface = form.geometry().surface(lattice)
    uv = np.random.default_rng(5).uniform(0.0, 1.0, (600, 2))
    return surface, surface.points(uv)


def _distances(surface, points: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """Each point's distance to the surface: nearest of a 60 x 60 sampling, then scipy's least squares on (u, v)."""
    from scipy.optimize import least_squares
    from scipy.spatial import cKDTree

    t = np.linspace(0.0, 1.0, 60)
    nearest = cKDTree(surface.grid(t, t).reshape(-1, 3)).query(points)[1]
    out = []
    for q, k in zip(points, nearest):
        fit = least_squares(lambda uv: surface.points(uv[None, :])[0] - q, [t[k // 60], t[k % 60]],
                            bounds=([0.0, 0.0], [1.0, 1.0]), xtol=1e-12, ftol=1e-12)
        out.append(np.linalg.norm(fit.fun))
    return np.array(out)


def test_a_csv_in_millimetres_fits_to_a_step_surface_within_the_scan_and_prints_its_residuals(truth, tmp_path,
                                                                                               capsys) -> None:
    surface, points = truth
    csv = tmp_path / "scan.csv"
    csv.write_text("x,y,z\n" + "".join(f"{x * 1e3:.4f},{y * 1e3:.4f},{z * 1e3:.4f}\n" for x, y, z in points))
    out = tmp_path / "fitted.step"
    assert main(["scan", "fit", str(csv), "--unit", "mm", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "rms (mm)" in printed and "max (mm)" in printed and "wrote the fitted surface" in printed
    fitted = read_step_file(out)  # OpenCASCADE reads it back
    d = _distances(fitted, points[::3])
    assert d.max() < 1e-3  # every third scan point within 1 mm of the fitted surface read back
    rms = float(printed.split("rms (mm)")[1].split()[1].strip("│ "))
    assert 0.0 < rms < d.max() * 1e3 * 1.5


def test_the_json_residuals_are_the_distances_to_the_written_surface(truth, tmp_path, capsys) -> None:
    _, points = truth
    xyz = tmp_path / "scan.xyz"
    xyz.write_text("# a scan\n" + "".join(f"{x:.7f} {y:.7f} {z:.7f}\n" for x, y, z in points[:200]))
    assert main(["scan", "fit", str(xyz), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["step"] == str(xyz.with_suffix(".step")) and xyz.with_suffix(".step").exists()
    r = data["residuals"]
    assert r["points"] == r["used"] == 200 and r["outside the lattice box"] == 0
    assert 0.0 <= r["median (mm)"] <= r["90th percentile (mm)"] <= r["max (mm)"] < 1.0
    d = _distances(read_step_file(xyz.with_suffix(".step")), points[:200]) * 1e3
    assert r["max (mm)"] == pytest.approx(d.max(), abs=1e-3) and r["rms (mm)"] == pytest.approx(
        np.sqrt(np.mean(d ** 2)), abs=1e-3)
    assert np.asarray(data["displacements"]).shape == (5, 2, 2, 3)


def test_a_ply_point_cloud_fits(truth, tmp_path, capsys) -> None:
    trimesh = pytest.importorskip("trimesh")
    _, points = truth
    ply = tmp_path / "scan.ply"
    trimesh.PointCloud(points[:300]).export(ply)
    assert main(["scan", "fit", str(ply), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["residuals"]["used"] == 300


@pytest.mark.parametrize("text, message", [
    ("1 2 3\n4 5 6\n# fine\n7 x 9\n", "{p}:4: '7 x 9' is not a point: its first three fields must be numbers (x y z)"),
    ("0.1 0.2 0.3\n\n0.4 0.5\n", "{p}:3: '0.4 0.5' has 2 field(s); a point has three numbers (x y z)"),
    ("0.1 0.2 0.3\n0.1 nan 0.3\n", "{p}:2: '0.1 nan 0.3' is not a finite point"),
    ("# only comments\n\n", "{p}: holds no points"),
    ("10 10 10\n11 11 11\n", "{p}: none of the 2 points lies in the lattice box"),
])
def test_a_bad_point_file_is_an_error_naming_its_line(tmp_path, capsys, text: str, message: str) -> None:
    p = tmp_path / "bad.xyz"
    p.write_text(text)
    assert main(["scan", "fit", str(p)]) == 1
    err = capsys.readouterr().err
    assert f"loom scan: {message.format(p=p)}" in err
    assert not p.with_suffix(".step").exists()  # nothing half-written


def test_a_missing_file_and_a_bad_lattice_are_named(tmp_path, capsys) -> None:
    assert main(["scan", "fit", str(tmp_path / "none.csv")]) == 1
    assert f"loom scan: {tmp_path / 'none.csv'}: no such file" in capsys.readouterr().err
    p = tmp_path / "ok.xyz"
    p.write_text("0.5 0 0.5\n")
    assert main(["scan", "fit", str(p), "--lattice", "5x1x2"]) == 1
    assert "--lattice: '5x1x2' is not three node counts of at least 2, e.g. 5x2x2" in capsys.readouterr().err
