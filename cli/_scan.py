"""``loom scan fit POINTS``: fit the form's lattice to a scanned point cloud, write the surface as STEP.

    loom scan fit scan.csv -o door.step [--unit mm] [--lattice 5x2x2] [--shape door|archetype] [--json]

POINTS is a text file of points (``.xyz .txt .csv .pts .asc``: one point a line, its first
three numbers separated by spaces, tabs or commas, ``#`` comments, one optional header
line of names) or a mesh or point cloud trimesh reads (``.ply .stl .obj``: its vertices).
The fit is :func:`loom.models.form.fit_lattice` (docs/form.md, Scan import); the STEP
holds the fitted surface as one exact B-spline face in metres, which `loom evolve start
--seed-step` or a gene spec's ``seed_step`` can take as a session's origin.  The table
lists the fit residuals: each used point's distance to the fitted surface.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from loom._exceptions import LoomError

#: Units a point file may be in, as metres per unit.
UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254}


def _lattice_shape(text: str) -> tuple[int, int, int]:
    parts = text.lower().replace(",", "x").split("x")
    try:
        shape = tuple(int(p) for p in parts)
    except ValueError:
        shape = ()
    if len(shape) != 3 or min(shape) < 2:
        raise LoomError(f"--lattice: {text!r} is not three node counts of at least 2, e.g. 5x2x2")
    return shape  # type: ignore[return-value]


def cmd_fit(args) -> int:  # noqa: ANN001
    from loom.models.form import DoorForm, fit_lattice, load_points
    from loom.models.form._export import step_bytes
    from loom.models.form.scan import _project

    from . import _show

    shape = _lattice_shape(args.lattice)
    points = load_points(args.points) * UNITS[args.unit]
    form = DoorForm(lattice_shape=shape)
    try:
        fit = fit_lattice(points, shape=args.shape, model=form)
    except ValueError as exc:
        raise LoomError(f"{args.points}: {str(exc).removeprefix('fit_lattice: ')}") from exc
    geo = form.geometry(args.shape)
    surface = geo.surface(fit.displacements)
    inside = np.ones(len(points), dtype=bool)
    inside[fit.outside] = False
    used = points[inside]
    dist = np.linalg.norm(used - surface.points(_project(surface, used, fit.uv, steps=16)), axis=1)
    out = Path(args.output or Path(args.points).with_suffix(".step"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(step_bytes(surface, name=out.stem))
    mm = dist * 1e3
    figures = {"points": len(points), "used": fit.used, "outside the lattice box": int(fit.outside.size),
               "iterations": fit.iterations, "converged": fit.converged,
               "rms (mm)": float(np.sqrt(np.mean(mm**2))), "mean (mm)": float(mm.mean()),
               "median (mm)": float(np.median(mm)), "90th percentile (mm)": float(np.percentile(mm, 90)),
               "max (mm)": float(mm.max())}
    if args.json:
        _show.print_json({"step": str(out), "lattice_shape": list(shape), "shape": args.shape,
                          "residuals": figures, "displacements": fit.displacements.tolist()})
        return 0
    rows = [[k, f"{v:.4f}" if isinstance(v, float) else str(v)] for k, v in figures.items()]
    _show.console.print(f"fitted {args.points} ({args.unit}) with a {'x'.join(map(str, shape))} lattice on the "
                        f"{args.shape}")
    _show.table("residuals: each used point's distance to the fitted surface", ["", "value"], rows)
    if fit.outside.size:
        _show.console.print(fit.summary())
    _show.console.print(f"wrote the fitted surface (one B-spline face, metres) to {out}")
    return 0


def register(sub) -> None:  # noqa: ANN001
    """Add ``loom scan`` to the CLI's subcommands."""
    p = sub.add_parser("scan", help="scan import: fit the form to a point cloud", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    scan = p.add_subparsers(dest="scan_command", metavar="SCAN_COMMAND", required=True)
    f = scan.add_parser("fit", help="fit the lattice to POINTS and write the surface as STEP")
    f.set_defaults(func=cmd_fit)
    f.add_argument("points", help="the point file: .xyz/.txt/.csv/.pts/.asc text, or .ply/.stl/.obj")
    f.add_argument("-o", "--output", default="", help="the STEP file (default: POINTS with the suffix .step)")
    f.add_argument("--unit", choices=sorted(UNITS), default="m", help="the unit of the point file (default m)")
    f.add_argument("--lattice", default="5x2x2", help="lattice nodes along x, y, z (default 5x2x2)")
    f.add_argument("--shape", choices=["door", "archetype"], default="door", help="the base surface fitted")
    f.add_argument("--json", action="store_true", help="machine-readable output")
