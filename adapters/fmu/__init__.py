"""FMUs as Loom models (FMI 2.0 and 3.0, co-simulation and model exchange, through fmpy).

A project file's model entry ``fmu: path/to/model.fmu`` is hosted as
:class:`FmuModel` (``loom.adapters.fmu:FmuModel``); docs/interop.md ("FMU")
says how to use it and how FMI types and units map to Loom's.  fmpy is the
``fmu`` extra (``pip install 'loom-mdo[fmu]'``); it is imported when an FMU
model is built, so ``import loom.adapters.fmu`` needs nothing beyond Loom.
"""

from __future__ import annotations

from .description import Variable, pint_unit, variables
from .model import FmuModel

__all__ = ["FmuModel", "Variable", "pint_unit", "variables"]
