"""``GlassSubsystem``: the door's moveable glass, as CadQuery solids, and whether it fits.

The numbers (the fit, the pane's mass and centroid, the loads) are worked out without CadQuery —
the pane's volume and centroid by quadrature over the same trimmed shell (``_geometry.pane_properties``,
equal to OCC's measure of the built solid to 1e-11) — so a dry run that asks only for them builds no
solid; the solids are built, and measured by OCC in the tests, when the STEP or STL is asked for.

The pane is a cylindrical shell (outer radius ``glass_radius``, thickness
``thickness``) about an axis parallel to x, trimmed by the prism of the window
outline and extended ``belt_overlap`` below the beltline, where the regulator's
lift plate holds it.  It drops into the door by rotating about its own axis,
guided by front and rear run channels; two regulator rails follow the same arc.

Formulas (docs/models.md gives each constant's source)::

    travel            = z_top - (beltline - seal_clearance)
    available_travel  = drop of the top point when the pane's bottom reaches beltline - cavity_depth
    clearance         = inner_panel_gap + r_i * (cos(phi_i_low) - cos(phi_i_belt)), at most inner_panel_gap
    fits_in_door      = travel <= available_travel and clearance >= min_clearance
    friction_force    = channel_friction * seal_preload * (2 * edges_engaged + 2 * belt_length)
    lift_force        = pane_mass * g * max(cos(phi_centroid)) over the travel + friction_force
    regulator_load    = lift_force / regulator_efficiency
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

from loom import AnalysisError, Blob, Model, ValueType

from . import _geometry
from ._outline import OutlineError, polygon_xz, simplify

#: Standard gravity, m/s**2 (CGPM 1901).
G = 9.80665

_OUTLINE = ("window_outline",)
_PANE = ("window_outline", "beltline_height", "glass_radius", "thickness", "tangent_depth", "belt_overlap")
_GEOMETRY = (*_PANE, "cavity_depth")
_TRAVEL = ("window_outline", "beltline_height", "seal_clearance")
_AVAILABLE = (*_PANE, "cavity_depth", "seal_clearance")
_CLEARANCE = (*_PANE, "seal_clearance", "inner_panel_gap")
_FIT = tuple(dict.fromkeys((*_TRAVEL, *_AVAILABLE, *_CLEARANCE, "min_clearance")))
_FRICTION = (*_PANE, "channel_friction", "seal_preload")
_LOAD = (*_FRICTION, "density", "seal_clearance", "regulator_efficiency")


class GlassSubsystem(Model):
    """The moveable glass subsystem of a car door: pane, run channels, regulator rails.

    Checks that the pane drops into the door and works out the regulator's load with plain numpy; builds
    the solids with CadQuery (imported on first need, never at import) only for the STEP and STL files.
    """

    name = "glass"
    version = "2"  # 2: the pane's volume and centroid by quadrature, not by measuring the CadQuery solid

    def setup(self) -> None:
        # -- from the form ---------------------------------------------------------------------
        self.add_input("window_outline", type=ValueType.ARRAY, unit="m", shape=(-1, 3),
                       default=_DEFAULT_OUTLINE,
                       description="Closed polyline (N, 3) of the window opening in the door frame "
                                   "(x rearward from the hinge, y outboard, z up from the door bottom); "
                                   "last point equal to the first.")
        self.add_input("beltline_height", unit="m", default=0.66, minimum=0.0,
                       description="z of the beltline, where the glass enters the door.")
        self.add_input("cavity_depth", unit="m", default=0.58, minimum=0.0,
                       description="Vertical space below the beltline for the glass to drop into.")
        self.add_input("glass_radius", unit="m", default=1.90, minimum=0.1, maximum=100.0,
                       description="Radius of the glass cylinder (outer surface), in the y-z plane.")
        # -- the glass ---------------------------------------------------------------------------
        self.add_input("thickness", unit="mm", default=4.0, minimum=3.0, maximum=6.0,
                       description="Pane thickness; tempered automotive side glass is 3-6 mm.")
        self.add_input("density", unit="kg/m**3", default=2500.0, minimum=2000.0, maximum=3000.0,
                       description="Density of soda-lime glass.")
        # -- the door ----------------------------------------------------------------------------
        self.add_input("tangent_depth", unit="m", default=0.15, minimum=-0.3, maximum=0.8,
                       description="Depth below the beltline at which the glass surface is vertical "
                                   "(the height of the glass cylinder's axis).")
        self.add_input("belt_overlap", unit="m", default=0.03, minimum=0.01, maximum=0.2,
                       description="Glass below the beltline when the window is closed, held by the "
                                   "regulator's lift plate.")
        self.add_input("seal_clearance", unit="m", default=0.005, minimum=0.0, maximum=0.05,
                       description="How far below the beltline the top edge must drop to clear the belt seal.")
        self.add_input("inner_panel_gap", unit="m", default=0.06, minimum=0.0, maximum=0.3,
                       description="Lateral clear space between the glass's inner surface at the beltline "
                                   "and the door's inner panel (taken as a vertical plane).")
        self.add_input("min_clearance", unit="mm", default=5.0, minimum=0.0,
                       description="Least running clearance to the inner panel for the pane to fit.")
        # -- the drive ---------------------------------------------------------------------------
        self.add_input("channel_friction", default=0.35, minimum=0.0, maximum=2.0,
                       description="Friction coefficient of the glass on the flocked seal lips.")
        self.add_input("seal_preload", unit="N/m", default=60.0, minimum=0.0,
                       description="Normal force per metre of one seal lip on the glass.")
        self.add_input("regulator_efficiency", default=0.75, minimum=0.05, maximum=1.0,
                       description="Efficiency of the regulator mechanism (cable, pulleys, guide shoes).")

        self.add_output("pane_area", unit="m**2", depends_on=_PANE,
                        description="Area of the pane (volume / thickness).")
        self.add_output("pane_mass", unit="kg", depends_on=(*_PANE, "density"))
        self.add_output("pane_height", unit="m", depends_on=("window_outline", "beltline_height", "belt_overlap"),
                        description="Vertical extent of the pane, from its bottom below the beltline to its top.")
        self.add_output("travel", unit="m", depends_on=_TRAVEL,
                        description="Drop the pane needs: its top must pass below the belt seal.")
        self.add_output("available_travel", unit="m", depends_on=_AVAILABLE,
                        description="Drop the door allows before the pane's bottom reaches the cavity floor.")
        self.add_output("clearance", unit="mm", depends_on=_CLEARANCE,
                        description="Least lateral clearance of the pane to the inner panel along the drop "
                                    "path; negative means interference.")
        self.add_output("fits_in_door", type=ValueType.BOOLEAN, depends_on=_FIT)
        self.add_output("fit_reason", type=ValueType.TEXT, depends_on=_FIT,
                        description="Why the pane fits or does not, in words with the numbers.")
        self.add_output("friction_force", unit="N", depends_on=_FRICTION,
                        description="Seal drag on the pane in the run channels and belt seals.")
        self.add_output("regulator_load", unit="N", depends_on=_LOAD,
                        description="Force the regulator must deliver, referred to the glass: "
                                    "(weight along the path + seal drag) / efficiency.")
        self.add_output("channel_length", unit="m", depends_on=_GEOMETRY,
                        description="Total length of the front and rear run channels.")
        self.add_output("pane_thickness", unit="mm", depends_on=("thickness",))
        self.add_output("glass_step", type=ValueType.BLOB, media_type="model/step", depends_on=_GEOMETRY,
                        description="Pane, channels and rails as a STEP file, in millimetres.")
        self.add_output("glass_stl", type=ValueType.BLOB, media_type="model/stl", depends_on=_GEOMETRY,
                        description="Pane, channels and rails as a binary STL, in millimetres.")

    # -- the build cache, for benchmarks and tests -----------------------------------------------
    @staticmethod
    def cache_info() -> _geometry.CacheInfo:
        """Hits, misses and size of the in-process build cache."""
        return _geometry.CACHE.info()

    @staticmethod
    def cache_clear() -> None:
        """Empty the build cache and reset its counters."""
        _geometry.CACHE.clear()

    # -- evaluation ------------------------------------------------------------------------------
    def evaluate(self, inputs: Mapping[str, Any]) -> dict[str, Any]:
        return self.evaluate_outputs(inputs, None)

    def evaluate_outputs(self, inputs: Mapping[str, Any], outputs: Collection[str] | None) -> dict[str, Any]:
        """Like :meth:`evaluate`; the solids are built, and the STEP and STL exported, only when ``outputs`` asks."""
        who = self._who
        outline = inputs["window_outline"]
        try:
            ring = simplify(polygon_xz(outline))
        except OutlineError as exc:
            raise AnalysisError(who, f"{who}: window_outline {exc}") from exc
        t = inputs["thickness"] / 1000.0
        try:
            lay = _geometry.layout(
                outline, ring, beltline=inputs["beltline_height"], cavity_depth=inputs["cavity_depth"],
                radius=inputs["glass_radius"], thickness=t, tangent_depth=inputs["tangent_depth"],
                belt_overlap=inputs["belt_overlap"], seal_clearance=inputs["seal_clearance"],
                inner_panel_gap=inputs["inner_panel_gap"],
            )
        except _geometry.LayoutError as exc:
            raise AnalysisError(who, f"{who}: {exc}", metadata={"inputs": ",".join(exc.inputs)}) from exc
        pane = _geometry.pane_properties(lay)  # by quadrature: the verdict and the load need no solid
        mass = pane.volume * inputs["density"]
        _, yc, zc = pane.centroid
        phi_c = math.atan2(zc - lay.z_axis, yc - lay.y_axis)
        weight_along_path = mass * G * lay.max_weight_factor(phi_c)
        friction = inputs["channel_friction"] * inputs["seal_preload"] * (2 * lay.edges_engaged + 2 * lay.belt_length)
        load = (weight_along_path + friction) / inputs["regulator_efficiency"]

        clearance_mm = lay.clearance * 1000.0
        travel_ok = lay.travel <= lay.available_travel
        clear_ok = clearance_mm >= inputs["min_clearance"]
        result: dict[str, Any] = {
            "pane_area": pane.volume / t,
            "pane_mass": mass,
            "pane_height": lay.pane_height,
            "travel": lay.travel,
            "available_travel": lay.available_travel,
            "clearance": clearance_mm,
            "fits_in_door": travel_ok and clear_ok,
            "fit_reason": _reason(lay, clearance_mm, inputs, travel_ok, clear_ok),
            "friction_force": friction,
            "regulator_load": load,
            "channel_length": lay.channel_length,
            "pane_thickness": float(inputs["thickness"]),
        }
        if outputs is None or {"glass_step", "glass_stl"} & set(outputs):
            try:
                step, stl = _geometry.build(lay).files()
            except _geometry.BuildError as exc:
                raise AnalysisError(
                    who, f"{who}: cannot build the pane, channels and rails from window_outline, glass_radius and "
                         f"thickness: {exc}", metadata={"inputs": "window_outline,glass_radius,thickness"}) from exc
            result["glass_step"], result["glass_stl"] = Blob("model/step", step), Blob("model/stl", stl)
        return result


def _reason(lay: _geometry.Layout, clearance_mm: float, inputs: Mapping[str, Any], travel_ok: bool,
            clear_ok: bool) -> str:
    parts = []
    if travel_ok:
        parts.append(f"travel {lay.travel * 1000:.0f} mm within the {lay.available_travel * 1000:.0f} mm the "
                     f"cavity allows")
    else:
        parts.append(f"the pane needs {lay.travel * 1000:.0f} mm of travel but the {inputs['cavity_depth'] * 1000:.0f}"
                     f" mm cavity allows only {lay.available_travel * 1000:.0f} mm")
    if clear_ok:
        parts.append(f"clearance to the inner panel {clearance_mm:.1f} mm (at least {inputs['min_clearance']:g} mm)")
    else:
        parts.append(f"along the drop path the curved pane comes within {clearance_mm:.1f} mm of the inner panel "
                     f"(at least {inputs['min_clearance']:g} mm needed)")
    verdict = "fits" if travel_ok and clear_ok else "does not fit"
    return f"{verdict}: " + "; ".join(parts)


def _default_outline() -> np.ndarray:
    """A representative front-door window opening (m): beltline 0.66 m, 0.49 m tall at the B-pillar."""
    pts = [(0.22, 0.66), (1.01, 0.66), (1.01, 1.15), (0.62, 1.10), (0.40, 0.99), (0.22, 0.76)]
    ring = [(x, 0.0, z) for x, z in pts]
    return np.array([*ring, ring[0]], dtype=float)


_DEFAULT_OUTLINE = _default_outline()
