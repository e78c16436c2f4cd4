"""`loom evolve export` and seeded sessions through real services (issue 12, items 6 and 7).

The door project by `loom up`, the evolution service by `loom evolve serve`, the CLI as a
user runs it.  Every file is loaded back by an independent reader (trimesh for STL and
GLB, OpenCASCADE for STEP) and compared with what an in-process DoorForm makes of the
variant's own values (read back from the service), never with figures copied from output.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh
import yaml

from loom.codec import from_proto
from loom.models.form import DoorForm
from loom.models.form._export import step_bytes
from loom.models.form._gltf import model_from_gltf
from loom.services.evolution import EvolutionClient

from ..unit.step_check import read_step
from .conftest import EXAMPLES

pytestmark = pytest.mark.integration

GENES = EXAMPLES / "door" / "genes.yaml"
PROJECT = EXAMPLES / "door" / "project.yaml"


def _project_form() -> DoorForm:
    """A DoorForm with the door project's options (its lattice shape), as the project's form model is."""
    options = yaml.safe_load(PROJECT.read_text())["models"]["form"].get("options", {})
    return DoorForm(**options)


def _variant_inputs(client: EvolutionClient, sid: str, ref: str) -> dict:
    """The form inputs of variant G.N as the service expresses them."""
    g, n = (int(x) for x in ref.split("."))
    phenotype = client.express(sid, g, artifacts=False).phenotypes[n]
    assert phenotype.variant_id == ref
    values = {v.path: from_proto(v.value) for v in phenotype.values}
    return {k.split(".", 1)[1]: v for k, v in values.items() if k.startswith("form.")}


def _ocp_points(path, uv: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """Points of the one face of a STEP file, by OpenCASCADE's reader and its own evaluation, in metres."""
    from OCP.BRep import BRep_Tool

    faces = read_step(path, unit="M")[1]
    assert len(faces) == 1
    geom = BRep_Tool.Surface_s(faces[0])
    return np.array([[geom.Value(u, v).X(), geom.Value(u, v).Y(), geom.Value(u, v).Z()] for u, v in uv])


def test_loom_evolve_export_writes_any_variant_as_step_stl_and_glb_without_committing(up):
    run = up(PROJECT)
    head = run.client.head()
    try:
        served = json.loads(run.loom("evolve", "serve", "--json", check=True).stdout)
        started = json.loads(run.loom("evolve", "start", str(GENES), "--seed", "7", "--rate", "2", "--json",
                                      check=True).stdout)
        run.loom("evolve", "mutate", "--json", check=True)
        sid = started["session"]
        form = _project_form()
        out = run.run_dir.parent
        with EvolutionClient(served["address"]) as client:
            printed = _variant_inputs(client, sid, "0.4")
            stepped = _variant_inputs(client, sid, "1.3")

        # A printable STL at 1:10: closed, outward, millimetres at the scale of the form's own box.
        r = json.loads(run.loom("evolve", "export", "0.4", "--format", "stl", "--scale", "1:10", "--thickness", "2.5",
                                "-o", str(out / "door-1to10.stl"), "--json", check=True).stdout)
        assert r["variant"] == "0.4" and r["media_type"] == "model/stl" and r["printable"]
        mesh = trimesh.load(out / "door-1to10.stl")
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        own = form.evaluate_outputs(printed, ["bbox", "surface_area"])
        lo, hi = own["bbox"] * 1e3 * 0.1
        slack = 2.5 + 0.002 * float(np.max(hi - lo))
        assert np.all(mesh.bounds[0] >= lo - slack) and np.all(mesh.bounds[1] <= hi + slack)
        assert mesh.extents[0] == pytest.approx((hi - lo)[0], abs=slack)
        assert mesh.extents[2] == pytest.approx((hi - lo)[2], abs=slack)
        assert mesh.volume == pytest.approx(own["surface_area"] * 1e6 * 0.01 * 2.5, rel=0.03)

        # STEP (the format from the suffix): OpenCASCADE reads back the variant's exact surface.
        run.loom("evolve", "export", "1.3", "-o", str(out / "v13.step"), check=True)
        control = form.evaluate_outputs(stepped, ["control_net"])["control_net"]
        expected = form.base(str(stepped.get("shape", "door"))).surface.with_control(control)
        uv = np.random.default_rng(0).uniform(0.0, 1.0, (40, 2))
        assert np.abs(_ocp_points(out / "v13.step", uv) - expected.points(uv)).max() < 1e-9

        # GLB: the skin's grid in metres, in glTF's axes (Y up: docs/meshes.md).
        run.loom("evolve", "export", "1.3", "--format", "glb", "-o", str(out / "v13.glb"), check=True)
        glb = model_from_gltf(np.asarray(trimesh.load(out / "v13.glb", force="mesh").vertices))
        t = np.linspace(0.0, 1.0, form.resolution)
        assert np.array([glb.min(0), glb.max(0)]) == pytest.approx(
            np.array([expected.grid(t, t).reshape(-1, 3).min(0), expected.grid(t, t).reshape(-1, 3).max(0)]), abs=1e-6)
        assert run.client.head() == head  # nothing committed

        # Errors name what was wrong, and write nothing.
        for args, message in (
                (["0.99", "--format", "stl"], "generation 0 has no variant 99 (0 is its origin, 1..8 its variants)"),
                (["7.1", "--format", "stl"], "no generation 7 (there are 2)"),
                (["1.1", "--format", "step", "--scale", "1:10"], "format: step is the exact surface at full size"),
                (["1.1", "--format", "stl", "--scale", "1/10"], "scale: '1/10' is not of the form A:B"),
                (["1.1", "-o", str(out / "v.obj")], "export: give --format step, stl or glb")):
            bad = run.loom("evolve", "export", *args, "-o", str(out / "never.stl")) if "-o" not in args \
                else run.loom("evolve", "export", *args)
            assert bad.returncode == 1 and message in bad.stderr, (args, bad.stderr)
        assert not (out / "never.stl").exists() and not (out / "v.obj").exists()
    finally:
        run.loom("evolve", "stop")


def test_a_session_seeded_with_a_step_surface_starts_from_it_and_its_dry_runs_use_it(up):
    run = up(PROJECT)
    out = run.run_dir.parent
    form = DoorForm()
    lattice = np.random.default_rng(21).uniform(-0.03, 0.03, (5, 2, 2, 3))
    designer = form.geometry(b_pillar_scale=1.25).surface(lattice)  # a designer's door, not the project's
    (out / "designer.step").write_bytes(step_bytes(designer, name="designer"))
    try:
        served = json.loads(run.loom("evolve", "serve", "--json", check=True).stdout)
        plain = json.loads(run.loom("evolve", "start", str(GENES), "--seed", "3", "--check", "--json",
                                    check=True).stdout)
        seeded = json.loads(run.loom("evolve", "start", str(GENES), "--seed", "3", "--check", "--json",
                                     "--seed-step", str(out / "designer.step"), check=True).stdout)
        origin = seeded["members"][0]
        # generation 0's origin is the seed: the lattice and the bone undeformed ...
        assert origin["id"] == "0.0" and origin["verdict"]["error"] == ""
        # ... and the exported origin is the designer's surface within 0.1 mm
        run.loom("evolve", "--session", seeded["session"], "export", "0.0", "-o", str(out / "origin.step"),
                 check=True)
        uv = np.random.default_rng(2).uniform(0.0, 1.0, (60, 2))
        assert np.abs(_ocp_points(out / "origin.step", uv) - designer.points(uv)).max() < 1e-4
        with EvolutionClient(served["address"]) as client:
            glb = client.express(seeded["session"], 0, media_types=["model/gltf-binary"]).phenotypes[0].artifacts[0]
        mesh = trimesh.load(io.BytesIO(glb.data), file_type="glb", force="mesh")
        t = np.linspace(0.0, 1.0, form.resolution)
        vertices = model_from_gltf(np.asarray(mesh.vertices))  # glTF is Y-up: back in the model's frame
        assert np.abs(vertices - designer.grid(t, t).reshape(-1, 3)).max() < 1e-4  # float32 GLB
        # The dry runs went through the project's form with the seed: the verdicts differ from the plain session's.
        assert origin["verdict"]["values"] != plain["members"][0]["verdict"]["values"]
        # A file that is not a STEP surface is refused, naming the field, and starts nothing.
        (out / "notes.txt").write_text("not a surface\n")
        bad = run.loom("evolve", "start", str(GENES), "--seed-step", str(out / "notes.txt"))
        assert bad.returncode == 1 and "seed_surface: is not a STEP file" in bad.stderr, bad.stderr
        sessions = json.loads(run.loom("evolve", "sessions", "--json", check=True).stdout)
        assert len(sessions) == 2
    finally:
        run.loom("evolve", "stop")
