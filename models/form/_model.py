"""DoorForm: the door's outer surface as a Loom model."""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from loom import AnalysisError, Blob, Model, ValueType

from . import _shapes
from ._export import glb_bytes, step_bytes, stl_bytes
from ._ffd import DEFAULT_MARGIN, DEFAULT_SHAPE
from ._geometry import DEFAULT_RESOLUTION, FLAT_GLASS_RADIUS, FormGeometry

#: Options and their defaults.
DEFAULT_B_PILLAR_WIDTH = 0.08
DEFAULT_SILL_HEIGHT = 0.08
DEFAULT_BEVEL_RADIUS = 0.05
#: Bounds of the bone scale and of a node displacement.
B_PILLAR_SCALE_RANGE = (0.5, 2.0)
MAX_DISPLACEMENT = 1.0
#: The inputs every geometric output depends on.
GEOMETRY_INPUTS = ("lattice", "b_pillar_scale", "shape", "bevel_radius", "seed_surface")
#: "seed": a designer's surface (the input seed_surface, STEP) as the base, thesis §3.2.2.
SHAPES = ("door", "archetype", "seed")
STEP_MEDIA_TYPE = "model/step"
MEDIA_TYPES = {"mesh_glb": "model/gltf-binary", "mesh_stl": "model/stl", "surface_step": "model/step"}
#: Geometries kept per model instance (one per shape, bevel radius, bone scale and seed; each computes its
#: measuring matrices only when first measured).
_CACHE_SIZE = 64
#: Seed base surfaces (read from STEP) kept per model instance, by the STEP's hash.
_SEED_CACHE_SIZE = 4


@functools.lru_cache(maxsize=16)
def _grid_bases(surface: Any, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """The B-spline bases (R, nu) and (R, nv) of a surface on the uniform R x R grid (read-only)."""
    t = np.linspace(0.0, 1.0, resolution)
    nu, nv = surface.basis_u(t), surface.basis_v(t)
    nu.setflags(write=False)
    nv.setflags(write=False)
    return nu, nv


class DoorForm(Model):
    """The outer surface of a front car door: a bicubic B-spline with three deformers.

    The base surface is the door (``shape = "door"``) or the thesis's procedural
    archetype, a box from the door's bounding volume with its edges bevelled to
    ``bevel_radius`` (``shape = "archetype"``).  On it act, in this order, the
    skeleton bone along the B-pillar (``b_pillar_scale``) and the lattice
    free-form deformation (``lattice``: node displacements).  Every deformer moves
    control points, so the result is an exact B-spline surface.

    Frame: x rearward from the hinge edge (x = 0), y outward, z up from the door
    bottom (z = 0); metres.  See docs/form.md.

    Options: ``lattice_shape`` (nodes along x, y, z; default (5, 2, 2)),
    ``lattice_margin`` (m, 0.02), ``resolution`` (samples per direction of the
    meshes, 64), ``b_pillar_width`` (m, 0.08: the B-pillar section of the window
    frame), ``sill_height`` (m, 0.08: the structure below the glass cavity) and
    ``archetype_box`` (2 x 3 corners, m; default the door's bounding box).
    """

    name = "form"
    version = "1"

    def setup(self) -> None:
        o = self.options
        self.lattice_shape: tuple[int, int, int] = tuple(int(n) for n in o.get("lattice_shape", DEFAULT_SHAPE))  # type: ignore[assignment]
        if len(self.lattice_shape) != 3 or min(self.lattice_shape) < 2:
            raise ValueError(f"form: lattice_shape must be three node counts of at least 2, not {self.lattice_shape}")
        self.margin = float(o.get("lattice_margin", DEFAULT_MARGIN))
        self.resolution = int(o.get("resolution", DEFAULT_RESOLUTION))
        self.b_pillar_width = float(o.get("b_pillar_width", DEFAULT_B_PILLAR_WIDTH))
        self.sill_height = float(o.get("sill_height", DEFAULT_SILL_HEIGHT))
        door = _shapes.door(self.b_pillar_width)
        box = o.get("archetype_box")
        self.archetype_box = door.surface.bbox() if box is None else np.asarray(box, dtype=float).reshape(2, 3)
        max_bevel = _shapes.max_bevel(self.archetype_box, _shapes.archetype_belt(self.archetype_box))
        self._cache: dict[tuple[str, float, float, str], FormGeometry] = {}
        self._seeds: dict[str, _shapes.BaseSurface] = {}

        self.add_input("lattice", type=ValueType.ARRAY, unit="m", shape=(*self.lattice_shape, 3),
                       default=np.zeros((*self.lattice_shape, 3)), minimum=-MAX_DISPLACEMENT,
                       maximum=MAX_DISPLACEMENT,
                       description="Displacements of the lattice nodes from the regular lattice (zeros: undeformed); "
                                   "node (i, j, k) counts along x, y, z.")
        self.add_input("b_pillar_scale", unit="", default=1.0, minimum=B_PILLAR_SCALE_RANGE[0],
                       maximum=B_PILLAR_SCALE_RANGE[1],
                       description="Scale of the skeleton bone along the B-pillar: the B-pillar height, beltline to "
                                   "roof rail, grows by this factor; nothing below the beltline moves.")
        self.add_input("shape", type=ValueType.CHOICE, choices=SHAPES, default="door",
                       description="The base surface: the door, or the procedural archetype (a bevelled box from the "
                                   "door's bounding volume).")
        self.add_input("bevel_radius", unit="m", default=min(DEFAULT_BEVEL_RADIUS, max_bevel), minimum=0.0,
                       maximum=max_bevel,
                       description="Radius of the archetype box's rounded edges (its one gene); used when "
                                   "shape is 'archetype'.")
        self.add_input("seed_surface", type=ValueType.BLOB, media_type=STEP_MEDIA_TYPE,
                       default=Blob(STEP_MEDIA_TYPE, b""),
                       description="A designer's surface as the base when shape is 'seed' (thesis 3.2.2): a STEP "
                                   "file holding one B-spline face of degree 3 or less, in any unit, parameterised "
                                   "like the door (u rearward, v up); the lattice is built around its control net "
                                   "and the measurements read the door's features (beltline, window) at the same "
                                   "parameters. Ignored for the other shapes.")

        def out(name: str, unit: str, description: str, **kw: Any) -> None:
            self.add_output(name, unit=unit, depends_on=GEOMETRY_INPUTS, description=description, **kw)

        out("b_pillar_height", "m", "Height of the B-pillar edge of the window frame, beltline to roof rail.")
        out("beltline_height", "m", "z of the beltline at the B-pillar above the door bottom.")
        out("frame_top_height", "m", "z of the top of the window frame at the B-pillar above the door bottom.")
        out("b_pillar_x", "m", "x of the B-pillar: the rearmost point of the window opening.")
        out("b_pillar_width", "m", "Visible (side-view) width of the B-pillar section of the window frame, at the "
                                   "height of the opening's rearmost point.")
        out("cavity_depth", "m", "Height below the beltline free for the glass to drop into: beltline height minus "
                                 "the sill structure.")
        out("window_outline", "m", "The daylight opening: a closed polyline on the surface (last point = first), "
                                   "counter-clockwise seen from outside.", type=ValueType.ARRAY, shape=(-1, 3))
        out("window_height", "m", "z extent of the window opening.")
        out("window_width", "m", "x extent of the window opening.")
        out("glass_radius", "m", "Radius of the circle fitted to vertical (y-z) sections of the window region: the "
                                 "side glass's tumblehome radius; 100 m (the glass subsystem's flattest) for a region that is "
                                 "flatter, flat or curving inward.", maximum=FLAT_GLASS_RADIUS)
        out("glass_curvature", "1/m", "Signed curvature of the window's vertical sections (positive: bulging "
                                      "outward); 1 / glass_radius where that is below 100 m.")
        out("surface_area", "m**2", "Area of the surface.")
        out("bbox", "m", "Bounding box of the surface: min corner, max corner.", type=ValueType.ARRAY, shape=(2, 3))
        out("control_net", "m", "The deformed control net of the B-spline surface (nu, nv, 3).",
            type=ValueType.ARRAY, shape=(-1, -1, 3))
        for name, media in MEDIA_TYPES.items():
            what = {"mesh_glb": "Triangle mesh of the sampled surface (binary glTF), for viewing.",
                    "mesh_stl": "Triangle mesh of the sampled surface (binary STL, millimetres).",
                    "surface_step": "The exact B-spline surface as one face (STEP AP214, metres)."}[name]
            out(name, "", what, type=ValueType.BLOB, media_type=media)

    # -- geometry ------------------------------------------------------------------
    def base(self, shape: str = "door", bevel_radius: float = DEFAULT_BEVEL_RADIUS,
             seed_surface: Blob | bytes | None = None) -> _shapes.BaseSurface:
        """The undeformed base surface for ``shape`` (for "seed", read from the STEP ``seed_surface``)."""
        if shape == "archetype":
            return _shapes.archetype(self.archetype_box, bevel_radius, self.b_pillar_width)
        if shape == "seed":
            return self._seed_base(seed_surface)
        return _shapes.door(self.b_pillar_width)

    def _seed_base(self, seed_surface: Blob | bytes | None) -> _shapes.BaseSurface:
        """The seed's base surface, read once per STEP (by its hash): every geometry and batch of one seed shares it,
        so the bone and grid matrices cached per base are computed once."""
        data = seed_surface.data if isinstance(seed_surface, Blob) else bytes(seed_surface or b"")
        key = hashlib.sha256(data).hexdigest()
        base = self._seeds.get(key)
        if base is None:
            base = self._read_seed(data)
            if len(self._seeds) >= _SEED_CACHE_SIZE:
                self._seeds.pop(next(iter(self._seeds)))
            self._seeds[key] = base
        return base

    def _read_seed(self, data: bytes) -> _shapes.BaseSurface:
        from ._step_read import StepSurfaceError, read_step_surface

        who = f"{self._who}.seed_surface"
        if not data:
            raise AnalysisError(self._who, f"{who}: empty; shape 'seed' needs a STEP surface",
                                metadata={"input": "seed_surface"})
        try:
            surface = read_step_surface(data, name=who)
        except StepSurfaceError as exc:
            raise AnalysisError(self._who, "; ".join(exc.problems), metadata={"input": "seed_surface"}) from exc
        door = _shapes.door(self.b_pillar_width)
        return _shapes.BaseSurface("seed", surface, door.v_belt, door.window_uv)

    def geometry(self, shape: str = "door", bevel_radius: float = DEFAULT_BEVEL_RADIUS,
                 b_pillar_scale: float = 1.0, seed_surface: Blob | bytes | None = None) -> FormGeometry:
        """The precomputed pipeline (bone, lattice, weight matrices) for these inputs; cached."""
        seed = b""
        if shape == "seed":
            seed = seed_surface.data if isinstance(seed_surface, Blob) else bytes(seed_surface or b"")
        key = (shape, float(bevel_radius) if shape == "archetype" else 0.0, float(b_pillar_scale),
               hashlib.sha256(seed).hexdigest() if shape == "seed" else "")
        geo = self._cache.get(key)
        if geo is None:
            geo = FormGeometry(self.base(shape, bevel_radius, seed), float(b_pillar_scale), self.lattice_shape,
                               self.margin, self.resolution)
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = geo
        return geo

    def sample_batch(self, genes: np.ndarray, *, shape: str = "door", bevel_radius: float = DEFAULT_BEVEL_RADIUS,
                     b_pillar_scale: float = 1.0, seed_surface: Blob | bytes | None = None) -> np.ndarray:
        """Sampled surfaces (B, R, R, 3) of a batch of lattice gene vectors (B, 3 * nodes), by one GEMM.

        No fold check here (the evolution service checks a chosen variant by evaluating
        it); the faces of every sampled surface are ``geometry(...).faces``.
        """
        return self.geometry(shape, bevel_radius, b_pillar_scale, seed_surface).sample_batch(genes)

    def sample_variants(self, lattices: np.ndarray, b_pillar_scales: np.ndarray, *, shape: str = "door",
                        bevel_radius: float = DEFAULT_BEVEL_RADIUS,
                        seed_surface: Blob | bytes | None = None) -> np.ndarray:
        """Sampled surfaces (B, R, R, 3) of B variants, each with its own lattice (B, 3 * nodes) and bone scale.

        The same surfaces as ``geometry(shape, bevel, s).sample_batch`` one variant at a
        time, batched: the bone is linear in s (C_s = C + (s - 1) dC), each variant's
        lattice box is the bounding box of C_s grown by the margin, its Bernstein weights
        Wc_s come from one vectorised evaluation, its deformed net is C_s + Wc_s D, and
        the nets are sampled through the surface's tensor product, Nu C Nv^T, which no
        deformer changes.
        """
        from ._bone import bone_displacement
        from ._ffd import bernstein

        d = np.asarray(lattices, dtype=float)
        b = d.shape[0]
        l, m, n = self.lattice_shape
        d = d.reshape(b, l * m * n, 3)
        scales = np.asarray(b_pillar_scales, dtype=float).reshape(b)
        base = self.base(shape, bevel_radius, seed_surface)
        c0 = base.surface.control.reshape(-1, 3)
        control = c0[None] + (scales - 1.0)[:, None, None] * bone_displacement(base).reshape(1, -1, 3)
        lo = control.min(axis=1, keepdims=True) - self.margin
        hi = control.max(axis=1, keepdims=True) + self.margin
        stw = ((control - lo) / (hi - lo)).reshape(-1, 3)
        bx, by, bz = (bernstein(k - 1, stw[:, a]).reshape(b, -1, k) for a, k in enumerate((l, m, n)))
        wc = (bx[..., :, None, None] * by[..., None, :, None] * bz[..., None, None, :]).reshape(b, -1, l * m * n)
        deformed = (control + np.matmul(wc, d)).reshape(b, *base.surface.control.shape)
        nu, nv = _grid_bases(base.surface, self.resolution)
        return np.matmul(np.matmul(nu, deformed.transpose(0, 3, 1, 2)), nv.T).transpose(0, 2, 3, 1)

    # -- evaluation ----------------------------------------------------------------
    def evaluate(self, inputs: Mapping[str, Any]) -> dict[str, Any]:
        return self.evaluate_outputs(inputs)

    def evaluate_outputs(self, inputs: Mapping[str, Any], outputs: Iterable[str] | None = None) -> dict[str, Any]:
        """Like :meth:`evaluate`, computing only ``outputs`` (all when None): the blobs are the dear ones."""
        want = set(outputs) if outputs is not None else {p.name for p in self.interface.outputs}
        spec = self.interface
        shape = str(inputs.get("shape", spec["shape"].default))
        bevel = float(inputs.get("bevel_radius", spec["bevel_radius"].default))
        scale = float(inputs.get("b_pillar_scale", spec["b_pillar_scale"].default))
        lattice = np.asarray(inputs.get("lattice", spec["lattice"].default), dtype=float)
        if not np.isfinite(scale):
            raise AnalysisError(self._who, f"{self._who}.b_pillar_scale: {scale} is not a finite number")
        if lattice.size != self.lattice_shape[0] * self.lattice_shape[1] * self.lattice_shape[2] * 3:
            raise AnalysisError(self._who, f"{self._who}.lattice: shape {'x'.join(map(str, lattice.shape))} does "
                                           f"not match {'x'.join(map(str, self.lattice_shape))}x3")
        geo = self.geometry(shape, bevel, scale, inputs.get("seed_surface"))
        problems = geo.problems(lattice)
        if problems:
            raise AnalysisError(self._who, f"{self._who}.lattice: " + "; ".join(problems),
                                metadata={"input": "lattice"})
        control = geo.deformed_control(lattice)
        m = geo.measure(control)
        result: dict[str, Any] = {k: v for k, v in m.items() if k in want}
        if "cavity_depth" in want:
            result["cavity_depth"] = float(m["beltline_height"]) - self.sill_height
        if "control_net" in want:
            result["control_net"] = control
        samples = m["samples"]
        if "mesh_glb" in want:
            result["mesh_glb"] = Blob(MEDIA_TYPES["mesh_glb"], glb_bytes(samples, geo.faces, name=shape))
        if "mesh_stl" in want:
            result["mesh_stl"] = Blob(MEDIA_TYPES["mesh_stl"], stl_bytes(samples, geo.faces))
        if "surface_step" in want:
            result["surface_step"] = Blob(MEDIA_TYPES["surface_step"],
                                          step_bytes(geo.base.surface.with_control(control), name=shape))
        return result
