"""The door project end to end: the B-pillar scenario through real services, and its CAD files read back."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from loom import AnalysisError, ValidationError

from ..unit.step_check import read_step
from .conftest import EXAMPLES, ROOT

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def door(tmp_path_factory):
    """One door project for the module (CadQuery takes seconds to load)."""
    from .conftest import Running, loom
    from loom.client import SolverClient

    base = tmp_path_factory.mktemp("door")
    run_dir = base / ".loom"
    proc = loom(run_dir, "up", str(EXAMPLES / "door" / "project.yaml"), "--state-dir", str(base / "state"),
                "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    running = Running(run_dir, base / "state", info, SolverClient(info["solver"], timeout=300))
    yield running
    running.client.close()
    loom(run_dir, "down")


def test_the_b_pillar_scenario_passes_through_every_model(door):
    proc = door.loom("run", str(ROOT / "scenarios" / "b_pillar.yaml"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "2 passed, 0 failed"
    revision = door.client.log(limit=1, include_changes=True)[0]
    assert revision.change_set == {"form.b_pillar_scale": 1.4}
    changed_models = {c.path.split(".")[0] for c in revision.changes}
    assert changed_models == {"form", "glass", "cost", "ergonomics"}  # one revision reaches every model
    after = door.client.get(["glass.pane_area", "glass.pane_mass", "glass.pane_thickness", "glass.fit_reason"])
    # physical sense: mass = area x thickness x density of glass (2500 kg/m³)
    assert after["glass.pane_mass"] == pytest.approx(after["glass.pane_area"] * after["glass.pane_thickness"] / 1000
                                                     * 2500, rel=0.02)
    assert after["glass.fit_reason"].startswith("does not fit: the pane needs")


def test_exported_solids_load_back_watertight_with_their_volume(door):
    import trimesh

    values = door.client.get(["glass.glass_stl", "glass.pane_area", "glass.pane_thickness", "form.mesh_stl",
                              "form.surface_area"], blob_data=True)
    glass = trimesh.load(io.BytesIO(values["glass.glass_stl"].data), file_type="stl")
    assert glass.is_watertight and glass.volume > 0
    pane_volume_mm3 = values["glass.pane_area"] * 1e6 * values["glass.pane_thickness"]
    assert glass.volume > pane_volume_mm3  # the pane plus its channels and rails, in mm³
    surface = trimesh.load(io.BytesIO(values["form.mesh_stl"].data), file_type="stl")
    assert surface.area == pytest.approx(values["form.surface_area"] * 1e6, rel=0.01)  # in mm², as the glass


def test_the_step_files_open_in_an_independent_reader(door, tmp_path):
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    values = door.client.get(["glass.glass_step", "form.surface_step", "form.surface_area"], blob_data=True)
    for name, blob in (("glass", values["glass.glass_step"]), ("form", values["form.surface_step"])):
        path = tmp_path / f"{name}.step"
        path.write_bytes(blob.data)
        shape = read_step(path, unit="MM")[0]
        props = GProp_GProps()
        if name == "glass":
            BRepGProp.VolumeProperties_s(shape, props)
            assert props.Mass() > 0
        else:
            BRepGProp.SurfaceProperties_s(shape, props)
            # the file says metres; OCC's reader works in millimetres, so the area comes back in mm²
            assert props.Mass() / 1e6 == pytest.approx(values["form.surface_area"], rel=0.01)


def test_bad_door_inputs_are_named_and_change_nothing(door):
    before_head = door.client.head()
    before = door.client.get(["glass.thickness", "form.lattice", "glass.pane_mass"])
    with pytest.raises(ValidationError) as err:
        door.client.propagate({"glass.thickness": "-1 mm"})
    assert err.value.problems == ["glass.thickness: -1 mm is below the minimum 3 mm"]
    folded = np.zeros_like(before["form.lattice"])  # the project's lattice shape (5 x 2 x 3 nodes)
    folded[2, 1, :, 1] = -0.6  # the middle outer nodes pushed through the inner layer: the lattice folds
    with pytest.raises(AnalysisError, match=r"^form.lattice: the deformation folds space: the Jacobian") as err:
        door.client.propagate({"form.lattice": folded})
    assert err.value.model == "form" and err.value.reason == "ANALYSIS_FAILED"
    assert door.client.head() == before_head
    after = door.client.get(["glass.thickness", "form.lattice", "glass.pane_mass"])
    assert after["glass.thickness"] == before["glass.thickness"]
    np.testing.assert_array_equal(after["form.lattice"], before["form.lattice"])
