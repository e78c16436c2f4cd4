"""Every GLB Loom writes is correct glTF 2.0: the Khronos validator's verdict, and the file read back by hand.

The writers: the form model's ``mesh_glb`` (models/form/_export.py) and the evolution
phenotypes (models/evolution/_phenotype.py), both by models/form/_gltf.py.  Read back
with tests/unit/gltf_check.py (struct + json, no Loom code) and trimesh: Y up (the door's known
height along +Y), metres, unit normals facing outward (the model's +y is glTF's +Z),
a paint that is not metal, names.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from loom.models.form import DoorForm
from loom.models.form import _shapes

from gltf_check import (NORMAL_STEP, UNIT_TOL, DoorNetwork, assert_valid, mesh_of,  # beside this file
                        remaining, three_load, validate)  # (tests/unit is on sys.path)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
GLB = "model/gltf-binary"

#: glTF from the model's body frame, written out here from glTF 2.0 §3.4 (+Y up, the front
#: of an asset facing +Z) and docs/form.md (x rearward, y outboard, z up): the door's
#: outside is its front, so y -> +Z, z -> +Y and, to stay right-handed, x -> -X.
def to_gltf(p: np.ndarray) -> np.ndarray:
    return np.stack([-p[..., 0], p[..., 2], p[..., 1]], axis=-1)


@pytest.fixture(scope="module")
def form() -> DoorForm:
    """The door project's form model: its options (the lattice shape genes.yaml moves) from the project file."""
    options = yaml.safe_load((EXAMPLES / "door" / "project.yaml").read_text())["models"]["form"].get("options", {})
    return DoorForm(**options)


@pytest.fixture(scope="module")
def door_glbs(form: DoorForm) -> dict[str, tuple[bytes, dict]]:
    """The form model's GLB and its measures: at the defaults, with b_pillar_scale 1.4, and the archetype."""
    out = {}
    for label, inputs in {"door": {}, "door, b_pillar_scale 1.4": {"b_pillar_scale": 1.4},
                          "archetype": {"shape": "archetype"}}.items():
        values = form.evaluate_outputs(inputs, ["mesh_glb", "bbox", "surface_area"])
        out[label] = (values["mesh_glb"].data, values)
    return out


@pytest.fixture(scope="module")
def workbench(form: DoorForm, tmp_path_factory):  # noqa: ANN001, ANN201
    from loom.models.evolution import Workbench
    from loom.services.evolution import SqliteSessionStore

    folder = tmp_path_factory.mktemp("evolution")
    store = SqliteSessionStore.in_folder(folder)
    yield Workbench(DoorNetwork(form), store, scratch_dir=folder)
    store.close()


@pytest.fixture(scope="module")
def session_id(workbench) -> str:  # noqa: ANN001
    """A session of examples/door/genes.yaml's genes (lattice and bone), its generation 0 and one mutation.

    The verdicts and constraints (glass, cost, ergonomics) are left out: this project has the form alone.
    """
    import yaml

    from loom.models.evolution import spec_from_dict

    data = yaml.safe_load((EXAMPLES / "door" / "genes.yaml").read_text())
    data = {k: v for k, v in data.items() if k not in ("verdicts", "constraints", "on_violation", "max_resamples")}
    session = workbench.start(spec_from_dict(data, who="genes.yaml"), seed=3, rate=1.0)
    workbench.mutate(session.id)
    return session.id


@pytest.fixture(scope="module")
def variants(workbench, session_id) -> dict[str, tuple[bytes, np.ndarray]]:  # noqa: ANN001
    """Both generations' GLBs through Workbench.express (what ExpressVariants sends): id -> (GLB, samples)."""
    out = {}
    for number in (0, 1):
        _, phenotypes = workbench.express(session_id, number, media_types=[GLB])
        samples = workbench.samples(session_id, number)
        for p, grid in zip(phenotypes, samples):
            (blob,) = p.artifacts
            assert blob.media_type == GLB
            out[p.variant.id] = (blob.data, grid.reshape(-1, 3))
    return out


# -- the validator ----------------------------------------------------------------------------------------------
def test_every_glb_passes_the_khronos_validator_with_no_error_and_no_warning(door_glbs, variants):
    blobs = {label: data for label, (data, _) in door_glbs.items()} | {f"variant {k}": d for k, (d, _) in
                                                                         variants.items()}
    assert len(blobs) == 3 + 18
    reports = assert_valid(blobs)
    # What remains is informational only, and known: none (listed here so a new one is seen).
    assert remaining(reports) <= KNOWN_INFOS, remaining(reports) - KNOWN_INFOS
    info = reports["door"]["info"]
    assert info["generator"].startswith("Loom ") and info["drawCallCount"] == 1 and info["materialCount"] == 1
    assert info["totalVertexCount"] == 64 * 64 and info["totalTriangleCount"] == 2 * 63 * 63


#: The infos and hints the validator may still report of a Loom GLB, (severity, code).
KNOWN_INFOS: set[tuple[int, str]] = set()


def test_a_file_with_a_fault_is_caught_by_the_validator(door_glbs):
    """The validator, as the tests run it, does report errors: a NORMAL that is not unit length is one."""
    data = bytearray(door_glbs["door"][0])
    m = mesh_of(bytes(data))
    doc = m["doc"]
    view = doc["bufferViews"][doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]]["bufferView"]]
    start = 20 + struct.unpack_from("<I", data, 12)[0] + 8 + view["byteOffset"]
    data[start:start + 6] = np.array([32767, 32767, 0], dtype="<i2").tobytes()  # (1, 1, 0): of length √2
    issues = validate({"broken": bytes(data)})["broken"]["issues"]
    assert issues["numErrors"] >= 1
    assert "ACCESSOR_VECTOR3_NON_UNIT" in {m["code"] for m in issues["messages"]}


# -- read back: axes, units, normals, material, names ----------------------------------------------------------
def test_the_axes_are_a_proper_rotation_and_its_own_inverse():
    from loom.models.form._gltf import GLTF_FROM_MODEL, gltf_from_model, model_from_gltf

    p = np.random.default_rng(4).normal(size=(10, 3))
    assert np.array_equal(gltf_from_model(p), to_gltf(p)) and np.allclose(p @ GLTF_FROM_MODEL.T, to_gltf(p))
    assert np.linalg.det(GLTF_FROM_MODEL) == pytest.approx(1.0)  # handedness and winding kept
    assert np.array_equal(model_from_gltf(gltf_from_model(p)), p)


def test_the_door_is_y_up_in_metres_its_height_along_plus_y(door_glbs):
    m = mesh_of(door_glbs["door"][0])
    p = m["positions"]
    # The door's definition (docs/form.md): bottom at z = 0, roof rail 1.20 m high at the B-pillar, 1.10 m long
    # from the hinge edge (x = 0) rearward, the crown outboard (+y).  The B-spline fits it within 4 mm.
    assert p[:, 1].min() == pytest.approx(0.0, abs=0.004)
    assert p[:, 1].max() == pytest.approx(_shapes.RAIL_REAR, abs=0.004)
    assert p[:, 0].max() == pytest.approx(0.0, abs=0.004) and p[:, 0].min() == pytest.approx(-_shapes.DOOR_LENGTH,
                                                                                               abs=0.004)
    assert np.ptp(p[:, 2]) < 0.25  # a door skin is thin across the car: the depth is along Z


@pytest.mark.parametrize("label", ["door", "door, b_pillar_scale 1.4", "archetype"])
def test_positions_are_the_model_surface_rotated_to_gltf_axes(door_glbs, form, label):
    data, values = door_glbs[label]
    m = mesh_of(data)
    bbox = np.asarray(values["bbox"])
    # accessor bounds, as glTF asks (and the validator checks against the data): the model's bbox, rotated
    acc = m["doc"]["accessors"][m["doc"]["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    lo, hi = np.minimum(to_gltf(bbox[0]), to_gltf(bbox[1])), np.maximum(to_gltf(bbox[0]), to_gltf(bbox[1]))
    assert np.allclose(acc["min"], lo, atol=1e-6) and np.allclose(acc["max"], hi, atol=1e-6)
    # Y extent is the model's height (its z), so b_pillar_scale's taller pillar is taller along +Y
    assert np.ptp(m["positions"][:, 1]) == pytest.approx(bbox[1, 2] - bbox[0, 2], abs=1e-6)
    # the triangles are the grid's, their winding kept: the area is the model's own surface_area
    tri = m["positions"][m["triangles"]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert area == pytest.approx(values["surface_area"], rel=5e-3)


def test_the_b_pillar_scale_makes_the_glb_taller_along_y(door_glbs):
    before = mesh_of(door_glbs["door"][0])["positions"]
    after = mesh_of(door_glbs["door, b_pillar_scale 1.4"][0])["positions"]
    assert after[:, 1].max() > before[:, 1].max() + 0.05


def _check_normals(m: dict, *, all_outward: bool, mean_outward: float = 0.8) -> None:
    n, p, t = m["normals"], m["positions"], m["triangles"]
    assert n.shape == p.shape
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=UNIT_TOL)
    # derived from the surface: each triangle's own normal (from its winding) agrees with its vertices' normals
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    big = np.linalg.norm(face, axis=1) > 1e-12
    agree = np.einsum("ij,ij->i", face[big], n[t[big]].sum(axis=1))
    assert (agree > 0).all()
    # outward: the model's outboard +y is glTF's +Z (the front of the asset, where a viewer's camera starts)
    if all_outward:
        assert (n[:, 2] > 0).all()
    else:
        assert np.mean(n[:, 2]) > mean_outward


@pytest.mark.parametrize("label", ["door", "door, b_pillar_scale 1.4", "archetype"])
def test_door_normals_are_unit_and_face_outward(door_glbs, label):
    m = mesh_of(door_glbs[label][0])
    # the archetype's bevelled box wraps round its edges, its normals there turning sideways
    _check_normals(m, all_outward=label != "archetype", mean_outward=0.6)


def test_normals_agree_with_trimeshs_own_from_the_triangles(door_glbs):
    import trimesh

    data = door_glbs["door"][0]
    m = mesh_of(data)
    mesh = trimesh.Trimesh(vertices=m["positions"], faces=m["triangles"], process=False)
    cos = np.einsum("ij,ij->i", mesh.vertex_normals, m["normals"])
    assert np.percentile(cos, 1) > 0.999 and cos.min() > 0.99
    scene = trimesh.load(io.BytesIO(data), file_type="glb", process=False)  # trimesh reads the file too
    (loaded,) = scene.geometry.values()
    assert np.allclose(loaded.vertices, m["positions"]) and np.array_equal(loaded.faces, m["triangles"])


def test_the_material_is_a_double_sided_paint_not_a_metal_and_everything_is_named(door_glbs):
    m = mesh_of(door_glbs["door"][0])
    doc, mat = m["doc"], m["material"]
    pbr = mat["pbrMetallicRoughness"]
    assert pbr["metallicFactor"] <= 0.1 and 0.2 <= pbr["roughnessFactor"] <= 0.8
    assert len(pbr["baseColorFactor"]) == 4 and pbr["baseColorFactor"][3] == 1.0 and max(pbr["baseColorFactor"]) > 0
    assert mat["doubleSided"] is True and mat["name"] == "paint"  # an open skin: its inside shows through openings
    assert doc["asset"]["version"] == "2.0" and doc["asset"]["generator"].startswith("Loom ")
    assert doc["scenes"][doc["scene"]]["nodes"] == [0] and doc["nodes"][0]["name"] == "door"
    assert doc["meshes"][0]["name"] == "door" and m["mode"] == 4
    assert "matrix" not in doc["nodes"][0] and "rotation" not in doc["nodes"][0]  # the axes are in the data
    assert mesh_of(door_glbs["archetype"][0])["doc"]["nodes"][0]["name"] == "archetype"


def test_three_js_loads_a_lit_double_sided_y_up_door_named_door(door_glbs, variants):
    """three.js's GLTFLoader, as a page runs it: a MeshStandardMaterial that is not metal, both sides, normals,
    the door standing on y = 0 up to its 1.20 m roof rail, named as the node (the scene has no name to take it)."""
    loaded = three_load({"door": door_glbs["door"][0], "variant": variants["1.3"][0]})
    (door,), (variant,) = loaded["door"], loaded["variant"]
    for mesh in (door, variant):
        assert mesh["material"] == "MeshStandardMaterial" and mesh["metalness"] == 0 and mesh["doubleSided"]
        assert mesh["attributes"] == ["normal", "position"] and mesh["vertices"] == 64 * 64
    assert door["name"] == "door" and door["userData"] == {"name": "door"}
    assert variant["userData"] == {"name": "1.3"}  # three.js strips "." from object names ("13"), keeps it here
    assert door["min"][1] == pytest.approx(0.0, abs=0.004) and door["max"][1] == pytest.approx(_shapes.RAIL_REAR,
                                                                                                abs=0.004)
    assert door["max"][2] - door["min"][2] < 0.25  # thin along Z, the direction a default camera looks along


def test_each_variant_glb_is_its_sampled_surface_y_up_named_by_its_id(variants):
    assert {k.split(".")[0] for k in variants} == {"0", "1"} and len(variants) == 18
    for vid, (data, samples) in variants.items():
        m = mesh_of(data)
        doc = m["doc"]
        assert doc["nodes"][0]["name"] == vid and doc["meshes"][0]["name"] == vid
        assert m["material"]["pbrMetallicRoughness"]["metallicFactor"] <= 0.1 and m["material"]["doubleSided"]
        assert np.allclose(m["positions"], to_gltf(samples), atol=1e-6)
        _check_normals(m, all_outward=False)
    assert len({d for d, _ in variants.values()}) == 18  # each its own surface


def test_the_output_is_deterministic(door_glbs, variants, workbench, session_id):
    again = DoorForm().evaluate_outputs({"b_pillar_scale": 1.4}, ["mesh_glb"])["mesh_glb"].data
    assert again == door_glbs["door, b_pillar_scale 1.4"][0]
    _, phenotypes = workbench.express(session_id, 1, media_types=[GLB])
    assert [p.artifacts[0].data for p in phenotypes] == [variants[p.variant.id][0] for p in phenotypes]


# -- bad input --------------------------------------------------------------------------------------------------
def test_bad_meshes_are_refused_with_what_is_wrong():
    from loom.models.evolution._phenotype import glb_bytes as variant_glb
    from loom.models.form._export import glb_bytes

    square = np.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]])
    faces = np.array([[0, 2, 1], [1, 2, 3]])
    assert glb_bytes(square, faces)[:4] == b"glTF"
    with pytest.raises(ValueError, match="non-finite"):
        glb_bytes(np.where(square == 1, np.nan, square), faces)
    with pytest.raises(ValueError, match="names vertex 4, past the last of 4 vertices"):
        glb_bytes(square, faces + 1)
    with pytest.raises(ValueError, match="negative vertex index -1"):
        glb_bytes(square, faces - 1)
    with pytest.raises(ValueError, match=r"\(m, 3\) integer array"):
        glb_bytes(square, faces.astype(float))
    with pytest.raises(ValueError, match=r"vertices must be real \(x, y, z\) triples, got float64 of shape \(4, 2\)"):
        glb_bytes(square[:, :2], faces)
    with pytest.raises(ValueError, match="needs vertices and triangles"):
        glb_bytes(square, np.zeros((0, 3), dtype=int))
    with pytest.raises(ValueError, match="not whole uint32 triangles"):
        variant_glb(square, faces.astype(np.uint32).tobytes()[:-4], name="0.1")
    with pytest.raises(ValueError, match="'0.1': a triangle names vertex 4"):
        variant_glb(square, (faces + 1).astype(np.uint32).tobytes(), name="0.1")


def test_the_grid_shortcut_gives_the_normals_of_the_general_path(form):
    """The writer sums a sample grid's triangle normals by slicing; the same triangles shuffled take the
    general path (a sparse vertex-by-triangle sum): both are the area-weighted normals, alike to float32."""
    from loom.models.form import _gltf

    geo = form.geometry(b_pillar_scale=1.2)
    genes = int(np.prod(form.interface["lattice"].shape))  # every coordinate of every lattice node
    grid = geo.sample_batch(np.random.default_rng(1).uniform(-0.03, 0.03, (1, genes)))[0].reshape(-1, 3)
    faces = geo.faces
    shuffled = faces[np.random.default_rng(2).permutation(len(faces))]
    a, b = mesh_of(_gltf.glb(grid, faces, name="grid")), mesh_of(_gltf.glb(grid, shuffled, name="shuffled"))
    assert _gltf._triangles(faces.astype(np.uint32).tobytes()).grid == 64
    assert _gltf._triangles(shuffled.astype(np.uint32).tobytes()).grid == 0
    assert np.allclose(a["normals"], b["normals"], atol=NORMAL_STEP + 2e-6)  # a float32 ulp apart may round apart
    p, t = a["positions"], a["triangles"]  # and both are the area-weighted means, computed here in float64
    cross = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    sums = np.zeros_like(p)
    for k in range(3):
        np.add.at(sums, t[:, k], cross)
    assert np.allclose(a["normals"], sums / np.linalg.norm(sums, axis=1, keepdims=True), atol=2e-5 + NORMAL_STEP / 2)


def test_a_degenerate_corner_still_gets_a_unit_normal():
    """A vertex whose triangles have no area (a collapsed grid row) takes the mesh's mean normal: valid glTF."""
    from loom.models.form._export import glb_bytes

    pts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 1]])  # 4 and 5 coincide
    faces = np.array([[0, 3, 1], [1, 3, 4], [1, 4, 2], [2, 4, 5], [4, 5, 4]])
    data = glb_bytes(pts, faces)
    m = mesh_of(data)
    assert np.allclose(np.linalg.norm(m["normals"], axis=1), 1.0, atol=UNIT_TOL)
    assert np.allclose(m["normals"], [0.0, 0.0, 1.0], atol=NORMAL_STEP / 2)  # model +y: glTF +Z
    assert_valid({"degenerate": data})
