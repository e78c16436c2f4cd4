"""The GLBs of a running door project and of the evolution service in its own process: valid glTF, Y up.

`loom up` the door project, read ``form.mesh_glb`` over gRPC before and after
``form.b_pillar_scale`` = 1.4, then a generation of variants from the evolution
service; every file through the Khronos glTF validator (0 errors, 0 warnings, no
info or hint) and read back by hand (tests/unit/gltf_check.py).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from loom.services import supervisor
from loom.services.evolution import EvolutionClient

from ..unit.gltf_check import UNIT_TOL, assert_valid, mesh_of, remaining
from .conftest import EXAMPLES

pytestmark = pytest.mark.integration


def _y_up_door(data: bytes, bbox: np.ndarray, name: str) -> None:
    m = mesh_of(data)
    p, n = m["positions"], m["normals"]
    assert m["doc"]["nodes"][0]["name"] == name and m["doc"]["asset"]["generator"].startswith("Loom ")
    # model z (up) is glTF Y, model y (outboard) glTF Z, model x (rearward) glTF -X
    assert p[:, 1].min() == pytest.approx(bbox[0, 2], abs=1e-6) and p[:, 1].max() == pytest.approx(bbox[1, 2], abs=1e-6)
    assert p[:, 2].min() == pytest.approx(bbox[0, 1], abs=1e-6) and p[:, 2].max() == pytest.approx(bbox[1, 1], abs=1e-6)
    assert -p[:, 0].max() == pytest.approx(bbox[0, 0], abs=1e-6)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=UNIT_TOL) and float(np.mean(n[:, 2])) > 0.8
    assert m["material"]["pbrMetallicRoughness"]["metallicFactor"] <= 0.1 and m["material"]["doubleSided"] is True


def test_the_door_and_the_evolution_service_write_valid_y_up_glbs(up, tmp_path):
    run = up(EXAMPLES / "door" / "project.yaml")
    before = run.client.get(["form.mesh_glb", "form.bbox"], blob_data=True)
    run.client.propagate({"form.b_pillar_scale": 1.4}, author="test", message="a taller B-pillar")
    after = run.client.get(["form.mesh_glb", "form.bbox"], blob_data=True)
    blobs = {"door": before["form.mesh_glb"].data, "door, b_pillar_scale 1.4": after["form.mesh_glb"].data}
    _y_up_door(blobs["door"], np.asarray(before["form.bbox"]), "door")
    _y_up_door(blobs["door, b_pillar_scale 1.4"], np.asarray(after["form.bbox"]), "door")
    height = [np.ptp(mesh_of(blobs[k])["positions"][:, 1]) for k in blobs]
    assert height[1] > height[0] + 0.05  # the taller B-pillar stands taller along +Y

    state = tmp_path / "evolution"
    process = supervisor.start("the evolution service", [
        sys.executable, "-m", "loom.services.evolution", "--solver", run.solver, "--state-dir", str(state)],
        port_file=tmp_path / "evolution.port", log=tmp_path / "evolution.log")
    try:
        client = EvolutionClient(f"127.0.0.1:{process.wait_serving(60)}")
        client.wait_ready()
        sid = client.start((EXAMPLES / "door" / "genes.yaml").read_text(), spec_name="genes.yaml", seed=5,
                           rate=1.0).session.session_id
        client.mutate(sid)
        expressed = client.express(sid)
        client.close()
    finally:
        assert process.stop(30) == 0
    ids = [p.variant_id for p in expressed.phenotypes]
    assert ids == [f"1.{k}" for k in range(9)]
    for p in expressed.phenotypes:
        (artifact,) = p.artifacts
        assert artifact.media_type == "model/gltf-binary"
        m = mesh_of(artifact.data)
        assert m["doc"]["nodes"][0]["name"] == p.variant_id and m["doc"]["meshes"][0]["name"] == p.variant_id
        assert np.allclose(np.linalg.norm(m["normals"], axis=1), 1.0, atol=UNIT_TOL)
        assert np.ptp(m["positions"][:, 1]) > 1.0 and np.ptp(m["positions"][:, 2]) < 0.5  # a door standing in Y
        blobs[f"variant {p.variant_id}"] = artifact.data

    reports = assert_valid(blobs)
    assert remaining(reports) == set()
