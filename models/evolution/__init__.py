"""Interactive evolution of product form, after Todd and Latham: the domain, without gRPC.

- :mod:`._spec` — the gene spec (:class:`GeneSpec`, :func:`load_spec`): genes on
  parameters or array elements of the project's models, scales, tolerance
  bounds, groups (mirrored or not), verdicts and constraints.
- :mod:`._operators` — :func:`mutate`, :func:`steer`, :func:`mate_select`,
  :func:`mate_average`: pure functions of numpy arrays.
- :mod:`._session` — :class:`Session`: a seeded tree of generations of
  :class:`Variant` s, each keeping its parents, operator and settings; undo.
- :mod:`._phenotype` — phenotypes of any model with BLOB outputs, and a DoorForm fast path (one GEMM a
  generation, GLB meshes), the contact sheet and the lineage drawing.
- :mod:`._workbench` — :class:`Workbench`: sessions driven through the
  :class:`Network` (dry runs, commits) and :class:`SessionStore` ports.

See docs/evolution.md.
"""

from ._operators import mate_average, mate_select, mutate, reflect, steer
from ._phenotype import FormPhenotype, ModelPhenotype, contact_sheet, lineage_png, sheet_side, verdict_label
from ._session import (
    DEFAULT_COUNT,
    DEFAULT_MOMENTUM,
    DEFAULT_RATE,
    MAX_COUNT,
    Generation,
    ResamplesExhausted,
    Session,
    Variant,
    Verdict,
    judge,
)
from ._spec import MAX_NAME_LENGTH, MAX_RESAMPLES, Constraint, Gene, GeneSpec, load_spec, parse_gene_path, spec_from_dict
from ._workbench import DryRun, Network, Phenotype, SessionStore, Workbench

__all__ = [
    "DEFAULT_COUNT",
    "DEFAULT_MOMENTUM",
    "DEFAULT_RATE",
    "MAX_COUNT",
    "MAX_NAME_LENGTH",
    "MAX_RESAMPLES",
    "Constraint",
    "DryRun",
    "FormPhenotype",
    "Gene",
    "GeneSpec",
    "Generation",
    "Network",
    "ModelPhenotype",
    "Phenotype",
    "ResamplesExhausted",
    "Session",
    "SessionStore",
    "Variant",
    "Verdict",
    "Workbench",
    "contact_sheet",
    "judge",
    "lineage_png",
    "load_spec",
    "mate_average",
    "mate_select",
    "mutate",
    "parse_gene_path",
    "reflect",
    "sheet_side",
    "spec_from_dict",
    "steer",
    "verdict_label",
]
