"""The glass subsystem's layout (numpy) and its solids (CadQuery, loaded lazily).

Two layers:

* :func:`layout` works out, with plain trigonometry, where the glass cylinder's
  axis lies, how far the pane must drop, how far the door lets it drop, the
  clearance to the inner panel along the drop path, and the run channels' and
  rails' arcs.  No CadQuery.
* :func:`build` turns a layout into solids with CadQuery: the pane (a cylindrical
  shell intersected with the prism of the window outline), the front and rear
  run channels (U sections revolved about the glass axis, so they follow the
  drop path) and two regulator rails; it measures them and exports STEP and STL.
  Builds are memoised in :data:`CACHE`, keyed by a SHA-256 of the geometric inputs.

Solids are built and exported in millimetres (the CAD convention; the STEP file
says so in its units); the layout is in metres.
"""

from __future__ import annotations

import hashlib
import math
import os
import struct
import tempfile
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from loom.models._step import deterministic_step

from ._outline import chord_at, lateral_position, top_at

#: U section of the run channels (mm): wall, base, glass engagement depth, lip
#: clearance each side of the glass, gap between the glass edge and the channel base.
CHANNEL_WALL_MM = 2.0
CHANNEL_BASE_MM = 2.0
CHANNEL_ENGAGEMENT_MM = 12.0
CHANNEL_LIP_CLEARANCE_MM = 1.5
CHANNEL_EDGE_GAP_MM = 3.0
#: Regulator rails (mm): a 20 x 6 mm section, 10 mm inboard of the glass, at a
#: quarter and three quarters of the beltline chord.
RAIL_WIDTH_MM = 20.0
RAIL_DEPTH_MM = 6.0
RAIL_OFFSET_MM = 10.0
#: STL tessellation: absolute chordal deviation (mm) and angular deviation (rad).
STL_TOLERANCE_MM = 0.05
STL_ANGULAR_TOLERANCE = 0.1
#: Smallest radial margin (m) between the pane and the glass axis.
AXIS_MARGIN = 0.005


class LayoutError(ValueError):
    """The inputs describe a pane that cannot exist; ``inputs`` names the culprits."""

    def __init__(self, message: str, inputs: tuple[str, ...]) -> None:
        super().__init__(message)
        self.inputs = inputs


@dataclass(frozen=True)
class Arc:
    """A guide (run channel or rail) revolved about the glass axis at ``x``, between two angles."""

    x: float
    phi_from: float
    phi_to: float


@dataclass(frozen=True)
class Layout:
    """Where everything lies, in metres and radians (angles measured from +y toward +z)."""

    ring: np.ndarray          # (K, 2) x–z polygon of the window outline
    y_axis: float             # the glass cylinder's axis, parallel to x
    z_axis: float
    r_outer: float
    r_inner: float
    beltline: float
    z_bottom: float           # the pane's lowest point when closed
    z_top: float              # the pane's highest point
    chord: tuple[float, float]  # x of the pane's front and rear edges at the beltline
    overlap_top: float        # top of the below-beltline band fused to the outline
    travel: float             # required vertical drop of the pane's highest point
    available_travel: float   # the drop the cavity allows before the pane bottoms out
    clearance: float          # minimum lateral clearance to the inner panel along the drop (m)
    rotation: float           # the pane's rotation about the axis for the required travel
    edges_engaged: float      # pane edge length held in the two run channels when closed
    belt_length: float        # the pane's width at the beltline (length of each belt seal)
    channels: tuple[Arc, Arc]
    rails: tuple[Arc, Arc]

    @property
    def r_mid(self) -> float:
        return 0.5 * (self.r_outer + self.r_inner)

    @property
    def pane_height(self) -> float:
        return self.z_top - self.z_bottom

    @property
    def channel_length(self) -> float:
        return sum(self.r_mid * (a.phi_to - a.phi_from) for a in self.channels)

    def max_weight_factor(self, phi_centroid: float) -> float:
        """max cos(phi) of the pane's centroid over its travel: the share of the weight along the path."""
        lo, hi = phi_centroid - self.rotation, phi_centroid
        if lo <= 0.0 <= hi:
            return 1.0
        return max(math.cos(lo), math.cos(hi))


def _phi(z: float, z_axis: float, r: float) -> float:
    return math.asin(max(-1.0, min(1.0, (z - z_axis) / r)))


def layout(outline: np.ndarray, ring: np.ndarray, *, beltline: float, cavity_depth: float, radius: float,
           thickness: float, tangent_depth: float, belt_overlap: float, seal_clearance: float,
           inner_panel_gap: float) -> Layout:
    """The layout of the pane in the door, or LayoutError naming the inputs that make it impossible.

    ``thickness`` in metres here.  The glass is a cylinder about an axis parallel
    to x, ``tangent_depth`` below the beltline (where the glass surface is
    vertical), with its outer surface through the outline's lowest points.  The
    pane drops by rotating about that axis, as curved door glass does.
    """
    z_min, z_top = float(ring[:, 1].min()), float(ring[:, 1].max())
    if z_top <= beltline:
        raise LayoutError(f"window_outline lies wholly below the beltline ({z_top:.4g} m <= "
                          f"beltline_height {beltline:.4g} m)", ("window_outline", "beltline_height"))
    z_join = max(beltline, z_min)
    chord = chord_at(ring, z_join + 1e-3)
    if chord is None or chord[1] - chord[0] < 0.01:
        raise LayoutError("window_outline has no width just above the beltline to carry the pane",
                          ("window_outline", "beltline_height"))
    z_bottom = min(z_min, beltline - belt_overlap)
    r_o, r_i = radius, radius - thickness
    r_m = 0.5 * (r_o + r_i)
    z_axis = beltline - tangent_depth
    reach = max(z_top - z_axis, z_axis - z_bottom)
    if reach > r_i - AXIS_MARGIN:
        raise LayoutError(
            f"glass_radius {radius:.4g} m is too small: the pane reaches {reach:.4g} m from the glass "
            f"cylinder's axis ({tangent_depth:.4g} m below the beltline), more than its inner radius "
            f"{r_i:.4g} m allows", ("glass_radius", "window_outline", "tangent_depth", "thickness"))
    y_ref = lateral_position(outline)
    y_axis = y_ref - math.sqrt(r_o ** 2 - (z_min - z_axis) ** 2)

    # Required drop: the highest point goes below the belt seal.
    top_to = beltline - seal_clearance
    rotation = _phi(z_top, z_axis, r_m) - _phi(top_to, z_axis, r_m)
    travel = z_top - top_to
    phi_low = _phi(z_bottom, z_axis, r_m) - rotation
    if phi_low < -math.pi / 2:
        raise LayoutError(
            f"glass_radius {radius:.4g} m is too small for the drop path: the pane's bottom would pass "
            f"below the glass cylinder and turn upward", ("glass_radius", "window_outline", "tangent_depth"))

    # Available drop: rotate until the bottom reaches the cavity floor.
    z_floor = beltline - cavity_depth
    phi_floor = max(-math.pi / 2, _phi(z_floor, z_axis, r_m))
    max_rotation = _phi(z_bottom, z_axis, r_m) - phi_floor
    available = z_top - (z_axis + r_m * math.sin(_phi(z_top, z_axis, r_m) - max_rotation))

    # Clearance of the inner surface to the inner panel, a vertical plane
    # inner_panel_gap inboard of the glass at the beltline.  cos is concave on
    # the swept range, so the minimum is at an end of it.
    phi_i_belt = _phi(beltline, z_axis, r_i)
    phi_i_low = _phi(z_bottom, z_axis, r_i) - rotation
    clearance = min(inner_panel_gap, inner_panel_gap + r_i * (math.cos(phi_i_low) - math.cos(phi_i_belt)))

    # Run channels at the pane's front and rear edges at the beltline, from the
    # cavity floor to the top of the pane at that edge.
    e = CHANNEL_ENGAGEMENT_MM / 1000.0
    x_f, x_r = chord
    top_f = top_at(ring, x_f + e / 2) or z_join
    top_r = top_at(ring, x_r - e / 2) or z_join
    phi_bottom = _phi(z_bottom, z_axis, r_m)
    channels = (Arc(x_f, phi_floor, _phi(top_f, z_axis, r_m)), Arc(x_r, phi_floor, _phi(top_r, z_axis, r_m)))
    edges_engaged = r_m * ((channels[0].phi_to - phi_bottom) + (channels[1].phi_to - phi_bottom))
    phi_belt = _phi(beltline, z_axis, r_m)
    width = x_r - x_f
    rails = (Arc(x_f + 0.25 * width, phi_floor, phi_belt), Arc(x_f + 0.75 * width, phi_floor, phi_belt))
    return Layout(
        ring=ring, y_axis=y_axis, z_axis=z_axis, r_outer=r_o, r_inner=r_i, beltline=beltline,
        z_bottom=z_bottom, z_top=z_top, chord=chord, overlap_top=z_join, travel=travel,
        available_travel=available, clearance=clearance, rotation=rotation, edges_engaged=edges_engaged,
        belt_length=width, channels=channels, rails=rails,
    )


# -- the pane's mass properties, by quadrature -----------------------------------------------------

class PaneProperties(NamedTuple):
    """The trimmed pane's volume (m**3) and centroid (m), the same solid :func:`build` makes."""

    volume: float
    centroid: tuple[float, float, float]


#: Gauss–Legendre nodes per slab, and the tallest slab (m).  The shell's width in y is smooth on the pane but
#: has a square-root singularity ``AXIS_MARGIN`` or more beyond its reach (:func:`layout` refuses less); a
#: slab whose half-height is that margin has the singularity at least one half-height outside it, where
#: 16 nodes converge as (2 + √3)^-32 ≈ 5e-19 (Bernstein ellipse): the error is rounding.
_GAUSS = np.polynomial.legendre.leggauss(16)
_SLAB = 2.0 * AXIS_MARGIN


def pane_properties(lay: Layout) -> PaneProperties:
    """Volume and centroid of the pane: the cylindrical shell about the glass axis, on its outboard side,
    trimmed by the prism (along y) of the outline and the below-belt band — what :func:`_pane` builds in OCC.

    At height z (u = z − z_axis) the shell spans y − y_axis ∈ [√(r_i² − u²), √(r_o² − u²)], a width w(u)
    that does not depend on x.  So, with L(z) the length and M(z) the first moment in x of the trim's
    section at z::

        V = ∫ w L dz      x̄ = ∫ w M dz / V      z̄ = ∫ w L z dz / V
        ȳ = y_axis + (r_o² − r_i²) / 2 · ∫ L dz / V         (∫ y dy over the shell's span)

    L and M are piecewise polynomial (degree 1 and 2) between the heights of the outline's vertices, the
    band's ends and where the outline crosses the band's sides; each piece is integrated by Gauss–Legendre.
    No CadQuery: this is how a dry run's verdict gets the pane's mass without building a solid.
    """
    ring = lay.ring
    a, b = ring, np.roll(ring, -1, axis=0)
    band = lay.z_bottom < ring[:, 1].min() - 1e-6
    x_f, x_r = lay.chord
    z_band = (lay.z_bottom, lay.overlap_top + 1e-3)
    breaks = [ring[:, 1], np.array([lay.z_bottom, lay.z_top])]
    if band:
        breaks.append(np.array(z_band))
        for x in (x_f, x_r):  # where the outline's edges cross the band's vertical sides
            dx = b[:, 0] - a[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                f = (x - a[:, 0]) / dx
            cross = (dx != 0) & (f > 0) & (f < 1)
            breaks.append(a[cross, 1] + f[cross] * (b[cross, 1] - a[cross, 1]))
    levels = np.unique(np.clip(np.concatenate(breaks), lay.z_bottom, lay.z_top))
    # Split every piece into slabs no taller than _SLAB, then place the nodes.
    lo, hi = levels[:-1], levels[1:]
    count = np.maximum(1, np.ceil((hi - lo) / _SLAB)).astype(int)
    heights = np.repeat((hi - lo) / count, count)
    index = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)  # a slab's place in its piece
    starts = np.repeat(lo, count) + index * heights
    t, wt = _GAUSS
    z = (starts[:, None] + heights[:, None] * (t[None, :] + 1.0) / 2.0).ravel()
    dz = (heights[:, None] * wt[None, :] / 2.0).ravel()

    start, end = _section(a, b, z)
    length, moment = _measure(start, end)
    if band:
        inside = (z > z_band[0]) & (z < z_band[1])
        clipped_l, clipped_m = _measure(np.clip(start, x_f, x_r), np.clip(end, x_f, x_r))
        length = length + inside * ((x_r - x_f) - clipped_l)
        moment = moment + inside * ((x_r ** 2 - x_f ** 2) / 2.0 - clipped_m)
    u = z - lay.z_axis
    w = np.sqrt(lay.r_outer ** 2 - u ** 2) - np.sqrt(lay.r_inner ** 2 - u ** 2)
    volume = float(np.sum(dz * w * length))
    area = float(np.sum(dz * length))
    centroid = (float(np.sum(dz * w * moment)) / volume,
                lay.y_axis + 0.5 * (lay.r_outer ** 2 - lay.r_inner ** 2) * area / volume,
                float(np.sum(dz * w * length * z)) / volume)
    return PaneProperties(volume, centroid)


def _section(a: np.ndarray, b: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The polygon's section at each height ``z`` (even–odd rule), as the starts and ends of its intervals,
    one row a height."""
    z1, z2 = a[:, 1], b[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = (z[:, None] - z1[None, :]) / (z2 - z1)[None, :]
    meets = (np.minimum(z1, z2)[None, :] <= z[:, None]) & (z[:, None] < np.maximum(z1, z2)[None, :])
    x = a[None, :, 0] + f * (b[:, 0] - a[:, 0])[None, :]
    # A node never lies at a vertex's height (they are the pieces' ends), so each row meets an even number
    # of edges; the rest sort to the end as a far sentinel, paired with itself (length 0).
    far = float(max(a[:, 0].max(), 0.0)) + 1.0
    x = np.where(meets, x, far)
    if x.shape[1] % 2:
        x = np.hstack([x, np.full((len(x), 1), far)])
    x = np.sort(x, axis=1)
    return x[:, 0::2], x[:, 1::2]


def _measure(start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Length and first moment in x of each row's intervals."""
    return (end - start).sum(axis=1), ((end ** 2 - start ** 2) / 2.0).sum(axis=1)


# -- solids --------------------------------------------------------------------------------------

@dataclass(eq=False)
class Solids:
    """What a build measured (volumes in m**3, lengths in m), and its STEP and STL files.

    The files are exported on first use, once: a caller that needs only the
    measurements (a dry run asking for the fit verdict) never pays for them.
    """

    pane_volume: float
    pane_centroid: tuple[float, float, float]
    assembly_volume: float
    build_seconds: float
    #: The OCC compound of every part, in mm.
    shape: object = field(repr=False, compare=False, default=None)
    export_seconds: float = 0.0
    _files: tuple[bytes, bytes] | None = field(default=None, repr=False, compare=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def files(self) -> tuple[bytes, bytes]:
        """(STEP, STL), exported now if they were not yet."""
        with self._lock:
            if self._files is None:
                from OCP.Standard import Standard_Failure

                t0 = time.perf_counter()
                try:
                    self._files = _export(self.shape)
                except Standard_Failure as exc:
                    raise BuildError(f"OCC failed to export: {exc}") from exc
                self.export_seconds = time.perf_counter() - t0
            return self._files

    @property
    def step(self) -> bytes:
        return self.files()[0]

    @property
    def stl(self) -> bytes:
        return self.files()[1]


class CacheInfo(NamedTuple):
    hits: int
    misses: int
    size: int
    maxsize: int


class BuildCache:
    """An in-process LRU of builds keyed by a stable hash of their geometric inputs."""

    def __init__(self, maxsize: int = 32) -> None:
        self.maxsize = maxsize
        self._items: OrderedDict[str, Solids] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: str) -> Solids | None:
        with self._lock:
            item = self._items.get(key)
            if item is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return item

    def put(self, key: str, value: Solids) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)

    def info(self) -> CacheInfo:
        with self._lock:
            return CacheInfo(self.hits, self.misses, len(self._items), self.maxsize)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self.hits = 0
            self.misses = 0


#: The process's build cache.
CACHE = BuildCache()


def geometry_key(lay: Layout) -> str:
    """A SHA-256 over every number the solids are made from."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(lay.ring, dtype="<f8").tobytes())
    nums = [lay.y_axis, lay.z_axis, lay.r_outer, lay.r_inner, lay.z_bottom, lay.overlap_top, *lay.chord]
    for arc in (*lay.channels, *lay.rails):
        nums += [arc.x, arc.phi_from, arc.phi_to]
    h.update(struct.pack(f"<{len(nums)}d", *nums))
    h.update(repr((CHANNEL_WALL_MM, CHANNEL_BASE_MM, CHANNEL_ENGAGEMENT_MM, CHANNEL_LIP_CLEARANCE_MM,
                   CHANNEL_EDGE_GAP_MM, RAIL_WIDTH_MM, RAIL_DEPTH_MM, RAIL_OFFSET_MM, STL_TOLERANCE_MM,
                   STL_ANGULAR_TOLERANCE)).encode())
    return h.hexdigest()


class BuildError(RuntimeError):
    """OCC could not build or export a valid solid."""


#: One CadQuery build at a time in a process: CadQuery's multimethod dispatch resolves a call's signature on
#: first use, and two threads doing that at once fail with DispatchError ("extrudeLinear: 0 methods found"),
#: as a model host's concurrent evaluations did; CadQuery holds the GIL, so serializing costs nothing.
_BUILD_LOCK = threading.Lock()


def build(lay: Layout) -> Solids:
    """The solids of ``lay``, from :data:`CACHE` when an identical build was made before."""
    key = geometry_key(lay)
    cached = CACHE.get(key)
    if cached is not None:
        return cached
    with _BUILD_LOCK:
        solids = _build(lay)
    CACHE.put(key, solids)
    return solids


def _build(lay: Layout) -> Solids:
    import cadquery as cq
    from OCP.Standard import Standard_Failure

    mm = 1000.0
    t0 = time.perf_counter()
    try:
        pane = _pane(cq, lay, mm)
        parts = [pane]
        for side, arc in zip((+1, -1), lay.channels):
            parts.append(_channel(cq, lay, arc, side, mm))
        for arc in lay.rails:
            parts.append(_rail(cq, lay, arc, mm))
        for part in parts:
            if not part.isValid() or part.Volume() <= 0:
                raise BuildError("OCC built an invalid solid")
        assembly = cq.Compound.makeCompound(parts)
        pane_volume = pane.Volume() / mm ** 3
        c = pane.Center()
        centroid = (c.x / mm, c.y / mm, c.z / mm)
        assembly_volume = assembly.Volume() / mm ** 3
    except Standard_Failure as exc:
        raise BuildError(f"OCC failed: {exc}") from exc
    return Solids(pane_volume, centroid, assembly_volume, time.perf_counter() - t0, shape=assembly)


def _pane(cq, lay: Layout, mm: float):
    """The cylindrical shell intersected with the prism of the outline (plus the below-belt band)."""
    y0 = lay.y_axis * mm
    depth = (lay.r_outer + 0.05) * mm
    ring = lay.ring * mm
    wire = cq.Wire.makePolygon([cq.Vector(x, y0, z) for x, z in ring], close=True)
    prism = cq.Solid.extrudeLinear(wire, [], cq.Vector(0, depth, 0))
    x_f, x_r = (v * mm for v in lay.chord)
    z_lo, z_hi = lay.z_bottom * mm, (lay.overlap_top + 1e-3) * mm
    if z_lo < lay.ring[:, 1].min() * mm - 1e-6:
        band = cq.Wire.makePolygon([cq.Vector(x_f, y0, z_lo), cq.Vector(x_r, y0, z_lo),
                                    cq.Vector(x_r, y0, z_hi), cq.Vector(x_f, y0, z_hi)], close=True)
        prism = prism.fuse(cq.Solid.extrudeLinear(band, [], cq.Vector(0, depth, 0))).clean()
    x_lo = float(min(ring[:, 0].min(), x_f)) - 10.0
    length = float(max(ring[:, 0].max(), x_r)) - x_lo + 20.0
    base = cq.Vector(x_lo, y0, lay.z_axis * mm)
    axis = cq.Vector(1, 0, 0)
    shell = cq.Solid.makeCylinder(lay.r_outer * mm, length, base, axis).cut(
        cq.Solid.makeCylinder(lay.r_inner * mm, length, base, axis))
    pane = shell.intersect(prism)
    solids = pane.Solids()
    if len(solids) != 1:
        raise BuildError(f"the trimmed pane is {len(solids)} pieces, not one")
    return solids[0]


def _revolve(cq, lay: Layout, profile_xr: list[tuple[float, float]], arc: Arc, mm: float):
    """Revolve a profile given as (x, radius) pairs in mm about the glass axis over ``arc``."""
    c, s = math.cos(arc.phi_from), math.sin(arc.phi_from)
    y0, z0 = lay.y_axis * mm, lay.z_axis * mm
    wire = cq.Wire.makePolygon([cq.Vector(x, y0 + r * c, z0 + r * s) for x, r in profile_xr], close=True)
    angle = math.degrees(arc.phi_to - arc.phi_from)
    return cq.Solid.revolve(wire, [], angle, cq.Vector(0, y0, z0), cq.Vector(1, y0, z0))


def _channel(cq, lay: Layout, arc: Arc, side: int, mm: float):
    """A U section around the pane edge at ``arc.x``; ``side`` +1 opens rearward (front channel)."""
    ro, ri = lay.r_outer * mm, lay.r_inner * mm
    lip, wall = CHANNEL_LIP_CLEARANCE_MM, CHANNEL_WALL_MM
    r_in_lo, r_in_hi = ri - lip, ro + lip
    r_out_lo, r_out_hi = r_in_lo - wall, r_in_hi + wall
    edge = arc.x * mm
    base_in = edge - side * CHANNEL_EDGE_GAP_MM
    base_out = base_in - side * CHANNEL_BASE_MM
    mouth = edge + side * CHANNEL_ENGAGEMENT_MM
    profile = [
        (base_out, r_out_lo), (mouth, r_out_lo), (mouth, r_in_lo), (base_in, r_in_lo),
        (base_in, r_in_hi), (mouth, r_in_hi), (mouth, r_out_hi), (base_out, r_out_hi),
    ]
    return _revolve(cq, lay, profile, arc, mm)


def _rail(cq, lay: Layout, arc: Arc, mm: float):
    r_hi = lay.r_inner * mm - RAIL_OFFSET_MM
    r_lo = r_hi - RAIL_DEPTH_MM
    x0, x1 = arc.x * mm - RAIL_WIDTH_MM / 2, arc.x * mm + RAIL_WIDTH_MM / 2
    return _revolve(cq, lay, [(x0, r_lo), (x1, r_lo), (x1, r_hi), (x0, r_hi)], arc, mm)


def _export(shape) -> tuple[bytes, bytes]:
    with tempfile.TemporaryDirectory(prefix="loom-glass-") as tmp:
        step_path, stl_path = os.path.join(tmp, "glass.step"), os.path.join(tmp, "glass.stl")
        status = shape.exportStep(step_path)
        if int(status) != 1:  # IFSelect_RetDone
            raise BuildError(f"STEP export failed with status {status}")
        if not shape.exportStl(stl_path, STL_TOLERANCE_MM, STL_ANGULAR_TOLERANCE, ascii=False, relative=False):
            raise BuildError("STL export failed")
        with open(step_path, "rb") as f:
            step = deterministic_step(f.read(), product="door glass subsystem")
        with open(stl_path, "rb") as f:
            stl = f.read()
    return step, stl
