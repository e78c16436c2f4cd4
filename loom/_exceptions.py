"""Loom's exceptions, one hierarchy for every layer.

    LoomError
    ├── ProjectError        a project or scenario file is wrong (file, line, what)
    ├── DeclarationError    a model's declared interface is wrong (programming error)
    ├── ExpressionError     a connection expression does not parse or names unknown things
    ├── ValidationError     a change set or a model's inputs are bad; lists every bad entry
    ├── NotFoundError       an unknown model, parameter or revision
    ├── ConflictError       a stale base revision (compare-and-set failed)
    ├── ConvergenceError    a coupled loop did not converge
    ├── DrivenValueError    a connection drives an input outside what its spec allows
    ├── JournalError        the journal cannot be used or cannot record (not a journal, disk full)
    │   └── JournalLocked       another process holds the journal for writing (a second solver)
    ├── IncompatibleModel   a model came back with an interface the project cannot bind
    ├── Unauthenticated     a call to a secured service carries no identity it can verify
    ├── PermissionDenied    an identity may not do what it asked
    └── ModelError          a model failed while evaluating
        ├── AnalysisError       the model cannot compute for these inputs (recoverable)
        ├── InvalidReply        the model's host replied with what its interface does not declare
        ├── ModelUnavailable    the model's process is down or unreachable
        └── ModelTimeout        the model took longer than the solver's timeout

Every message starts with who raised it: a parameter path ("glass.thickness: ..."),
a model name, or a file and line ("door.yaml:12: ...").  gRPC status codes are
mapped in exactly one place, :mod:`loom._status`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping


class LoomError(Exception):
    """Base of every error Loom raises on purpose."""

    #: UPPER_SNAKE_CASE machine-readable cause, carried in gRPC ErrorInfo.
    reason = "LOOM_ERROR"

    def __init__(self, message: str, *, metadata: Mapping[str, str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.metadata: dict[str, str] = dict(metadata or {})


class ProjectError(LoomError):
    """A project or scenario file is wrong; the message names the file and line."""

    reason = "PROJECT_INVALID"

    def __init__(self, file: str, line: int | None, what: str) -> None:
        where = f"{file}:{line}" if line else file
        super().__init__(f"{where}: {what}", metadata={"file": file, "line": str(line or 0)})
        self.file = file
        self.line = line
        self.what = what


class DeclarationError(LoomError):
    """A model's declared interface is inconsistent (a programming error)."""

    reason = "DECLARATION_INVALID"


class ExpressionError(LoomError):
    """A connection expression does not parse, or names something unknown."""

    reason = "EXPRESSION_INVALID"


#: The most bad entries an error lists in its message and metadata; the rest are counted ("and 80 more").
MAX_LISTED = 20


class ValidationError(LoomError):
    """Bad values; ``problems`` holds one line per bad entry, each starting with its path.

    The message and the metadata (``problem_0`` ...) list the first :data:`MAX_LISTED`;
    ``more`` counts the rest, and ``omitted`` those a sender already left out.
    """

    reason = "INVALID_VALUES"

    def __init__(self, problems: Iterable[str], *, omitted: int = 0) -> None:
        self.problems = list(problems)
        shown = self.problems[:MAX_LISTED]
        self.more = len(self.problems) - len(shown) + omitted
        metadata = {f"problem_{i}": p for i, p in enumerate(shown)}
        if self.more:
            metadata["more"] = str(self.more)
        super().__init__("; ".join(shown) + (f"; and {self.more} more" if self.more else ""), metadata=metadata)


class NotFoundError(LoomError):
    """An unknown model, parameter or revision."""

    reason = "NOT_FOUND"


class ConflictError(LoomError):
    """The change set's base revision is not the head any more."""

    reason = "STALE_BASE_REVISION"


class ConvergenceError(LoomError):
    """A coupled loop did not converge within its iteration limit."""

    reason = "LOOP_NOT_CONVERGED"


class JournalError(LoomError):
    """The journal file cannot be used (not a journal, a newer schema, corrupt) or cannot record."""

    reason = "JOURNAL_FAILED"


class JournalLocked(JournalError):
    """Another process (a solver) holds the journal for writing; the message says who, where and since when."""

    reason = "JOURNAL_LOCKED"


class DrivenValueError(LoomError):
    """A connection drives an input to a value its spec refuses (out of bounds, wrong shape)."""

    reason = "DRIVEN_INPUT_INVALID"


class IncompatibleModel(LoomError):
    """A model's host describes an interface the project no longer binds (it was changed under the journal)."""

    reason = "MODEL_INTERFACE_INCOMPATIBLE"

    @classmethod
    def of(cls, model: str, address: str, what: str, why: str) -> IncompatibleModel:
        return cls(f"{model} at {address} changed ({what}) and the project no longer binds it: {why}",
                   metadata={"model": model, "address": address, "change": what})


class Unauthenticated(LoomError):
    """A call to a secured service that carries no identity it can verify (no certificate, no valid token)."""

    reason = "UNAUTHENTICATED"


class PermissionDenied(LoomError):
    """An authenticated identity may not do what it asked; the message names the identity and what."""

    reason = "PERMISSION_DENIED"


class ModelError(LoomError):
    """A model failed during a propagation; ``model`` names it."""

    reason = "MODEL_FAILED"

    def __init__(self, model: str, message: str, *, metadata: Mapping[str, str] | None = None) -> None:
        meta = {"model": model, **(metadata or {})}
        named = message.startswith((f"{model}: ", f"{model}."))  # already starts with the model or one of its paths
        super().__init__(message if named else f"{model}: {message}", metadata=meta)
        self.model = model


class AnalysisError(ModelError):
    """The model cannot compute for these inputs: a recoverable failure, not a bug.

    Raise it from ``Model.evaluate`` with the model name as ``model``; the message
    should name the inputs that caused it.
    """

    reason = "ANALYSIS_FAILED"


class InvalidReply(ModelError):
    """A model's host replied with outputs its interface does not declare: missing, unknown,
    of the wrong type or shape, out of bounds, not finite.  A fault of the host, whoever wrote it."""

    reason = "MODEL_REPLY_INVALID"


class ModelUnavailable(ModelError):
    """The model's service is down or unreachable."""

    reason = "MODEL_UNAVAILABLE"


class ModelTimeout(ModelError):
    """The model did not answer within the solver's timeout."""

    reason = "MODEL_TIMEOUT"
