"""Seeding a session from a designer's surface (thesis §3.2.2, issue 12 item 7).

"Origin surfaces can be used directly as form archetypes. The surface can be associated
with a deformer. The deformer transformations constitute genotypes in this case."  A
seeded session sets its phenotype model's ``shape`` to ``"seed"`` and its
``seed_surface`` to the STEP file, in every change set (its dry runs and its commit) and
in every phenotype; the form builds its lattice around the seed's control net.  The
lattice and the bone start undeformed (displacements 0, scale 1), so generation 0's
origin is the seed surface itself.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from loom import Blob, Interface
from loom._exceptions import ValidationError

from ._spec import GeneSpec

STEP_MEDIA_TYPE = "model/step"


def seed_values(spec: GeneSpec, interfaces: Mapping[str, Interface], base: Mapping[str, Any], seed_surface: Blob,
                free: Sequence[str] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the session's starting values, its pinned values) for a session seeded with ``seed_surface``.

    ValidationError, naming ``seed_surface``, for a spec without a phenotype model, a phenotype model
    that cannot take a seed (no ``seed_surface`` input, no ``"seed"`` shape, or those inputs driven by
    connections), or bytes that are not one usable B-spline face in STEP.
    """
    from loom.models.form import read_step_surface

    who = "seed_surface"
    model = spec.phenotype
    if not model:
        raise ValidationError([f"{who}: the gene spec names no phenotype model to seed"])
    problems = []
    if seed_surface.media_type not in (STEP_MEDIA_TYPE, ""):
        problems.append(f"{who}: media type {seed_surface.media_type!r}; a seed surface is {STEP_MEDIA_TYPE}")
    if not seed_surface.data:
        problems.append(f"{who}: no bytes; send the STEP file itself")
    interface = interfaces.get(model)
    names = {p.name for p in interface.inputs} if interface is not None else set()
    if "seed_surface" not in names or "shape" not in names or "seed" not in (interface["shape"].choices or ()):
        problems.append(f"{who}: the phenotype model {model} takes no seed surface (it needs the inputs "
                        f"seed_surface and shape with the choice 'seed', as loom.models.form:DoorForm has)")
    elif free is not None:
        driven = [f"{model}.{n}" for n in ("shape", "seed_surface") if f"{model}.{n}" not in free]
        if driven:
            problems.append(f"{who}: {', '.join(driven)} is driven by a connection; a seed needs it free")
    touched = [p for p in (f"{model}.shape", f"{model}.seed_surface") if p in spec.parameters]
    if touched:  # a gene or a set: value there would be overridden by the seed in every change set
        problems.append(f"{who}: the gene spec evolves or sets {', '.join(touched)}, which a seeded session pins "
                        f"(shape 'seed' and this surface); take it out of the spec to seed")
    if problems:
        raise ValidationError(problems)
    read_step_surface(seed_surface.data, name=who)  # StepSurfaceError (a ValidationError) says what is wrong
    start = dict(base)
    lattice = f"{model}.lattice"
    if lattice in start:
        start[lattice] = np.zeros_like(np.asarray(start[lattice], dtype=float))
    if f"{model}.b_pillar_scale" in start:
        start[f"{model}.b_pillar_scale"] = 1.0
    pinned = {f"{model}.shape": "seed", f"{model}.seed_surface": Blob(STEP_MEDIA_TYPE, bytes(seed_surface.data))}
    return start, pinned
