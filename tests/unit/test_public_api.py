"""The public names of ``import loom``, pinned; and what importing it costs."""

from __future__ import annotations

import subprocess
import sys

import loom


def test_the_public_names_are_pinned():
    assert loom.__all__ == [
        "AnalysisError", "Blob", "Causality", "ConflictError", "ConvergenceError", "DeclarationError",
        "DrivenValueError", "ExpressionError", "IncompatibleModel", "InvalidReply", "Interface", "JournalError", "LoomError", "Model",
        "ModelError", "ModelTimeout", "ModelUnavailable", "NotFoundError", "ParameterSpec", "PermissionDenied",
        "ProjectError", "Unauthenticated", "UnitError",
        "ValidationError", "ValueType", "func_model",
    ]
    assert all(hasattr(loom, name) for name in loom.__all__)


def test_import_loom_loads_neither_cadquery_nor_grpc_servers_nor_matplotlib():
    code = ("import sys, loom, loom.models.form, loom.models.glass; "
            "print(sorted(m for m in ('cadquery', 'OCP', 'matplotlib', 'grpc') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
