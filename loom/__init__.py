"""Loom: wire engineering models together.

The public names are re-exported here; the modules behind them are private.
``import loom`` stays light: it loads neither CadQuery nor the gRPC servers.
"""

from ._exceptions import (
    AnalysisError,
    ConflictError,
    ConvergenceError,
    DeclarationError,
    DrivenValueError,
    ExpressionError,
    IncompatibleModel,
    InvalidReply,
    JournalError,
    LoomError,
    ModelError,
    ModelTimeout,
    ModelUnavailable,
    NotFoundError,
    PermissionDenied,
    ProjectError,
    Unauthenticated,
    ValidationError,
)
from .function import func_model
from .model import Model
from .types import Blob, Causality, Interface, ParameterSpec, ValueType
from .units import UnitError

__all__ = [
    "AnalysisError",
    "Blob",
    "Causality",
    "ConflictError",
    "ConvergenceError",
    "DeclarationError",
    "DrivenValueError",
    "ExpressionError",
    "IncompatibleModel",
    "InvalidReply",
    "Interface",
    "JournalError",
    "LoomError",
    "Model",
    "ModelError",
    "ModelTimeout",
    "ModelUnavailable",
    "NotFoundError",
    "ParameterSpec",
    "PermissionDenied",
    "ProjectError",
    "Unauthenticated",
    "UnitError",
    "ValidationError",
    "ValueType",
    "func_model",
]


def __getattr__(name: str) -> str:
    """``loom.__version__``: the installed distribution's (``loom-mdo``), looked up on first use."""
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("loom-mdo")
        except PackageNotFoundError:  # imported from a tree that was never installed
            return "0+unknown"
    raise AttributeError(f"module 'loom' has no attribute {name!r}")
