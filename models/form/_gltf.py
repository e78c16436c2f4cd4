"""Binary glTF 2.0 (GLB) of Loom's triangle meshes, written directly (numpy, no trimesh).

One writer for every GLB Loom makes (the form model's ``mesh_glb``, the evolution
service's phenotypes), so they all follow the same conventions (docs/meshes.md):

- **Axes.** glTF is +Y up with the front of an asset facing +Z; Loom's models use the
  automotive body frame (x rearward, y outboard, z up).  Positions and normals are
  rotated — a proper rotation, so handedness and winding are kept — by
  :data:`GLTF_FROM_MODEL`: glTF X = −x (forward), Y = z (up), Z = y (outboard).  A
  viewer's default camera (on +Z) so sees a door's outside, the front of the car to
  its right.  :func:`model_from_gltf` undoes it.
- **Unit.** Metres, as glTF requires (the models' unit too: nothing is scaled).
- **Normals.** Per vertex, the area-weighted mean of the normals of the triangles
  around it, so they follow the triangles' winding, which faces outward (+y).
- **Material.** PBR: a dielectric paint (metallic 0, roughness 0.4), double-sided,
  since the surfaces are open skins whose inside is seen through any opening.
- **Names.** The one node and its mesh carry the name given (``door``, a variant id);
  the scene has none (three.js would give its name to the scene's group and rename the
  mesh ``door_1``; it strips ``.`` from object names, so variant ``1.3`` is ``13``
  there, and keeps the name as given in ``userData.name``); the material is ``paint``;
  ``asset.generator`` is ``Loom <version>``.

The output is a function of the input alone (no clock, no random): the same mesh
gives the same bytes.  The file is what the Khronos glTF validator passes with no
error and no warning (tests/unit/test_glb.py).
"""

from __future__ import annotations

import json
import struct
import threading
from collections.abc import Sequence

import numpy as np

#: glTF coordinates from model coordinates (row vectors: ``p_gltf = p_model @ GLTF_FROM_MODEL.T``).
#: Symmetric and orthogonal: it is its own inverse.
GLTF_FROM_MODEL = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])

#: The paint of a door: base colour (linear RGB, alpha), metallic and roughness factors.
PAINT = {"name": "paint", "base_color": (0.089, 0.147, 0.263, 1.0), "metallic": 0.0, "roughness": 0.4}

_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _UNSIGNED_INT, _SHORT = 5126, 5125, 5122
#: Normals are stored as normalized 16-bit integers (KHR_mesh_quantization): within 0.02° of the float32
#: ones, and a third of the bytes a journal keeps for every new form (docs/meshes.md).
_QUANTIZATION = "KHR_mesh_quantization"
_NORMAL_SCALE = 32767.0
#: A quantized normal's record: x, y, z as int16 and two bytes of padding (a vertex attribute's stride is a
#: multiple of 4 bytes).
_NORMAL_STRIDE = 8
_JSON, _BIN = 0x4E4F534A, 0x004E4942
_generator: list[str] = []


def gltf_from_model(points: np.ndarray) -> np.ndarray:
    """Model coordinates (…, 3) — x rearward, y outboard, z up — as glTF's (−x, z, y)."""
    p = np.asarray(points)
    return np.stack([-p[..., 0], p[..., 2], p[..., 1]], axis=-1)


def model_from_gltf(points: np.ndarray) -> np.ndarray:
    """glTF coordinates (…, 3) back in model coordinates (the same rotation: it is an involution)."""
    return gltf_from_model(points)


class _Triangles:
    """The triangles as the normals use them: one index array per corner, the index span, the
    vertex-by-triangle incidence (a sparse matrix: the sums of the triangles' normals at the vertices),
    and ``grid``: r when they are the triangles of an r x r sample grid (``_geometry.grid_faces``)."""

    def __init__(self, faces: np.ndarray) -> None:
        from ._geometry import grid_faces

        corners = np.ascontiguousarray(faces.T, dtype=np.intp)
        self.corners = corners
        self.count = corners.shape[1]
        self.span = (int(corners.min()), int(corners.max())) if corners.size else (0, -1)
        self._incidence: dict[int, object] = {}
        r = int(round(np.sqrt(self.count / 2))) + 1
        self.grid = r if r > 1 and 2 * (r - 1) ** 2 == self.count and np.array_equal(faces, grid_faces(r, r)) else 0

    def incidence(self, n: int):  # -> scipy.sparse.csr_matrix (n, triangles)
        m = self._incidence.get(n)
        if m is None:
            from scipy.sparse import csr_matrix

            rows, cols = self.corners.ravel(), np.tile(np.arange(self.count), 3)
            m = self._incidence[n] = csr_matrix((np.ones(rows.size, dtype=np.float32), (rows, cols)),
                                                shape=(n, self.count))
        return m


def _normals(xyz: list[np.ndarray], tri: _Triangles) -> np.ndarray:
    # Components apart (structure of arrays): nine 1-D gathers and a hand-written cross product are
    # several times faster than gathering (m, 3) rows and np.cross.
    x, y, z = (np.ascontiguousarray(c, dtype=np.float32) for c in xyz)
    if tri.grid and len(x) == tri.grid ** 2:
        return _unit(*_grid_sums((x, y, z), tri.grid))
    f0, f1, f2 = tri.corners
    ax, ay, az = x[f0], y[f0], z[f0]
    ux, uy, uz = x[f1] - ax, y[f1] - ay, z[f1] - az
    vx, vy, vz = x[f2] - ax, y[f2] - ay, z[f2] - az
    cross = np.empty((tri.count, 3), dtype=np.float32)  # twice the area times the unit normal, a row per triangle
    np.subtract(uy * vz, uz * vy, out=cross[:, 0])
    np.subtract(uz * vx, ux * vz, out=cross[:, 1])
    np.subtract(ux * vy, uy * vx, out=cross[:, 2])
    return _unit(tri.incidence(len(x)) @ cross, cross.sum(axis=0))


def _grid_sums(xyz: tuple[np.ndarray, ...], r: int) -> tuple[np.ndarray, np.ndarray]:
    """The same sums on an r x r grid by slicing, no gathers (the evolution path's meshes; 1.6x faster).

    Cell (a, b) holds the triangles (p00, p01, p10) and (p11, p10, p01) of ``grid_faces``.
    """
    c = [v.reshape(r, r) for v in xyz]
    u1 = [g[:-1, 1:] - g[:-1, :-1] for g in c]  # p01 - p00
    v1 = [g[1:, :-1] - g[:-1, :-1] for g in c]  # p10 - p00
    u2 = [g[1:, :-1] - g[1:, 1:] for g in c]  # p10 - p11
    v2 = [g[:-1, 1:] - g[1:, 1:] for g in c]  # p01 - p11
    sums = np.zeros((3, r, r), dtype=np.float32)
    total = np.empty(3)
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        c1 = u1[i] * v1[j] - u1[j] * v1[i]
        c2 = u2[i] * v2[j] - u2[j] * v2[i]
        both = c1 + c2
        s = sums[k]
        s[:-1, :-1] += c1
        s[1:, 1:] += c2
        s[:-1, 1:] += both
        s[1:, :-1] += both
        total[k] = both.sum()
    return sums.reshape(3, -1).T.copy(), total


def _unit(sums: np.ndarray, total: np.ndarray) -> np.ndarray:
    """The sums of the triangles' normals at the vertices as unit vectors; the mesh's mean for a zero sum."""
    length = np.sqrt(np.einsum("ij,ij->i", sums, sums))
    bad = length <= 1e-12 * max(float(length.max(initial=0.0)), 1e-300)
    if bad.any():
        size = float(np.linalg.norm(total))
        sums[bad] = total / size if size > 0 else (0.0, 0.0, 1.0)
        length[bad] = 1.0
    sums /= length[:, None]
    return sums.astype(np.float32)


#: Prepared triangles of the last index buffers written (a generation's meshes share theirs), by their bytes.
_prepared: dict[bytes, _Triangles] = {}
_prepared_lock = threading.Lock()


def _triangles(index_bytes: bytes) -> _Triangles:
    with _prepared_lock:
        tri = _prepared.get(index_bytes)
    if tri is None:
        tri = _Triangles(np.frombuffer(index_bytes, dtype=np.uint32).reshape(-1, 3))
        with _prepared_lock:
            while len(_prepared) >= 4:
                _prepared.pop(next(iter(_prepared)))
            _prepared[index_bytes] = tri
    return tri


def generator() -> str:
    """``Loom <version>``, the version of the installed distribution (looked up once)."""
    if not _generator:
        import loom

        _generator.append(f"Loom {loom.__version__}")
    return _generator[0]


def glb(positions: np.ndarray, indices: bytes | np.ndarray, *, name: str, material: dict = PAINT) -> bytes:
    """A GLB of one triangle mesh given in **model** coordinates (metres): positions (n, 3), triangles.

    ``indices`` are the triangles, an (m, 3) integer array or its uint32 bytes (the
    evolution path keeps them as bytes, shared by a generation).  Bad input raises
    ValueError naming what is wrong.
    """
    model = np.asarray(positions)
    if model.dtype.kind not in "iuf" or model.size % 3:
        raise ValueError(f"glb {name!r}: vertices must be real (x, y, z) triples, got {model.dtype} of shape "
                         f"{model.shape}")
    model = model.reshape(-1, 3)
    if isinstance(indices, (bytes, bytearray, memoryview)):
        index_bytes = bytes(indices)
        if len(index_bytes) % 12:
            raise ValueError(f"glb {name!r}: {len(index_bytes)} bytes of indices are not whole uint32 triangles")
    else:
        faces = np.asarray(indices)
        if faces.dtype.kind not in "iu" or faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"glb {name!r}: triangles must be an (m, 3) integer array, "
                             f"got {faces.dtype} of shape {faces.shape}")
        if faces.size and faces.min() < 0:
            raise ValueError(f"glb {name!r}: a triangle names a negative vertex index {int(faces.min())}")
        index_bytes = np.ascontiguousarray(faces, dtype=np.uint32).tobytes()
    tri = _triangles(index_bytes)
    if not tri.count or not len(model):
        raise ValueError(f"glb {name!r}: a mesh needs vertices and triangles "
                         f"(got {len(model)} vertices, {tri.count} triangles)")
    if tri.span[1] >= len(model):
        raise ValueError(f"glb {name!r}: a triangle names vertex {tri.span[1]}, past the last of {len(model)} "
                         "vertices")
    # glTF (X, Y, Z) = model (-x, z, y), a component at a time (1-D reductions are the fast ones)
    xyz = [np.negative(model[:, 0], dtype=np.float32), model[:, 2].astype(np.float32), model[:, 1].astype(np.float32)]
    lo, hi = [float(c.min()) for c in xyz], [float(c.max()) for c in xyz]
    if not np.isfinite(lo + hi).all():  # a NaN or an infinity anywhere shows in the bounds
        raise ValueError(f"glb {name!r}: the vertices hold non-finite coordinates (NaN or infinity)")
    pos = np.stack(xyz, axis=1)
    nrm = _normals(xyz, tri)
    return _pack(name, material, index_bytes, 3 * tri.count, tri.span, pos, (lo, hi), nrm)


def quantized_normals(nrm: np.ndarray) -> bytes:
    """Unit normals (n, 3) as KHR_mesh_quantization's normalized int16, a padded 8-byte record each."""
    records = np.zeros((len(nrm), _NORMAL_STRIDE // 2), dtype=np.int16)
    np.rint(np.clip(nrm, -1.0, 1.0) * _NORMAL_SCALE, out=records[:, :3], casting="unsafe")
    return records.tobytes()


def _pack(name: str, material: dict, index_bytes: bytes, n_idx: int, span: tuple[int, int],
          pos: np.ndarray, bounds: tuple[list[float], list[float]], nrm: np.ndarray) -> bytes:
    pos_bytes, nrm_bytes = pos.tobytes(), quantized_normals(nrm)
    # Every length is a multiple of 4 (uint32 indices, float32 vectors, 8-byte normals): each view starts aligned.
    views = [(index_bytes, _ELEMENT_ARRAY_BUFFER), (pos_bytes, _ARRAY_BUFFER), (nrm_bytes, _ARRAY_BUFFER)]
    offsets = np.cumsum([0] + [len(b) for b, _ in views]).tolist()
    doc = {
        "asset": {"version": "2.0", "generator": generator()},
        "extensionsUsed": [_QUANTIZATION],
        "extensionsRequired": [_QUANTIZATION],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [{"name": name, "primitives": [
            {"attributes": {"POSITION": 1, "NORMAL": 2}, "indices": 0, "material": 0, "mode": 4}]}],
        "materials": [_material(material)],
        "buffers": [{"byteLength": offsets[-1]}],
        "bufferViews": [{"buffer": 0, "byteOffset": offsets[k], "byteLength": len(b), "target": t}
                        | ({"byteStride": _NORMAL_STRIDE} if k == 2 else {})
                        for k, (b, t) in enumerate(views)],
        "accessors": [
            {"bufferView": 0, "componentType": _UNSIGNED_INT, "count": n_idx, "type": "SCALAR",
             "min": [span[0]], "max": [span[1]]},
            {"bufferView": 1, "componentType": _FLOAT, "count": len(pos), "type": "VEC3",
             "min": bounds[0], "max": bounds[1]},
            {"bufferView": 2, "componentType": _SHORT, "normalized": True, "count": len(nrm), "type": "VEC3"},
        ],
    }
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = b"".join(b for b, _ in views)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([struct.pack("<4sII", b"glTF", 2, total), struct.pack("<II", len(text), _JSON), text,
                     struct.pack("<II", len(binary), _BIN), binary])


def _material(m: dict) -> dict:
    color: Sequence[float] = m["base_color"]
    return {"name": m["name"], "doubleSided": True,
            "pbrMetallicRoughness": {"baseColorFactor": [float(c) for c in color],
                                     "metallicFactor": float(m["metallic"]), "roughnessFactor": float(m["roughness"])}}
