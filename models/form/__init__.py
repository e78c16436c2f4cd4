"""The door's form: a B-spline surface, its deformers, scan fitting, export and pictures.

``import loom.models.form`` loads neither OCP nor CadQuery nor matplotlib; the STEP
export and the renderers import them when called.
"""

from ._bspline import BSplineSurface
from ._ffd import Lattice
from ._geometry import FormGeometry
from ._model import DoorForm
from ._printable import export_form, parse_scale, thick_solid
from ._shapes import BaseSurface, archetype, door
from .render import render_before_after, render_door, render_grid
from .scan import FitResult, ScanError, fit_lattice, load_points
from ._step_read import StepSurfaceError, read_step_file, read_step_surface

__all__ = [
    "BSplineSurface",
    "BaseSurface",
    "DoorForm",
    "FitResult",
    "FormGeometry",
    "Lattice",
    "ScanError",
    "StepSurfaceError",
    "archetype",
    "door",
    "export_form",
    "fit_lattice",
    "load_points",
    "parse_scale",
    "read_step_file",
    "read_step_surface",
    "render_before_after",
    "render_door",
    "render_grid",
    "thick_solid",
]
