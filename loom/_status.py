"""The one place where Loom's exceptions and gRPC status codes meet.

Servers call :func:`abort` to end an RPC with a canonical code, a one-line
message and a ``google.rpc.ErrorInfo`` whose ``reason`` is the exception's
UPPER_SNAKE_CASE reason and whose metadata holds every value the message
mentions.  Clients call :func:`to_exception` on a ``grpc.RpcError`` to get the
same Loom exception back, so gRPC errors never leak past the client SDK.
"""

from __future__ import annotations

import grpc
from google.protobuf import any_pb2
from google.rpc import error_details_pb2, status_pb2
from grpc_status import rpc_status

from . import _exceptions as E
from .units import UnitError

DOMAIN = "loom"

_CODES: list[tuple[type[E.LoomError], grpc.StatusCode]] = [
    (E.ValidationError, grpc.StatusCode.INVALID_ARGUMENT),
    (E.ProjectError, grpc.StatusCode.INVALID_ARGUMENT),
    (E.ExpressionError, grpc.StatusCode.INVALID_ARGUMENT),
    (E.DeclarationError, grpc.StatusCode.INVALID_ARGUMENT),
    (UnitError, grpc.StatusCode.INVALID_ARGUMENT),
    (E.NotFoundError, grpc.StatusCode.NOT_FOUND),
    (E.ConflictError, grpc.StatusCode.ABORTED),
    (E.ConvergenceError, grpc.StatusCode.FAILED_PRECONDITION),
    (E.DrivenValueError, grpc.StatusCode.FAILED_PRECONDITION),
    (E.JournalLocked, grpc.StatusCode.FAILED_PRECONDITION),
    (E.JournalError, grpc.StatusCode.INTERNAL),
    (E.IncompatibleModel, grpc.StatusCode.FAILED_PRECONDITION),
    (E.Unauthenticated, grpc.StatusCode.UNAUTHENTICATED),
    (E.PermissionDenied, grpc.StatusCode.PERMISSION_DENIED),
    (E.AnalysisError, grpc.StatusCode.FAILED_PRECONDITION),
    (E.InvalidReply, grpc.StatusCode.INTERNAL),
    (E.ModelUnavailable, grpc.StatusCode.UNAVAILABLE),
    (E.ModelTimeout, grpc.StatusCode.DEADLINE_EXCEEDED),
    (E.ModelError, grpc.StatusCode.INTERNAL),
]

_BY_REASON: dict[str, type[E.LoomError]] = {cls.reason: cls for cls, _ in _CODES}


def code_of(exc: E.LoomError) -> grpc.StatusCode:
    """The canonical gRPC code for a Loom exception."""
    for cls, code in _CODES:
        if isinstance(exc, cls):
            return code
    by_reason = _BY_REASON.get(exc.reason)  # a plain LoomError that came back over the wire keeps its reason
    if by_reason is not None:
        return code_of_class(by_reason)
    return grpc.StatusCode.INTERNAL  # a LoomError of no finer kind: a failure of Loom itself


def code_of_class(cls: type[E.LoomError]) -> grpc.StatusCode:
    return next(code for c, code in _CODES if issubclass(cls, c))


def status_proto(exc: E.LoomError) -> status_pb2.Status:
    """A ``google.rpc.Status`` for ``exc``: code, message and one ErrorInfo (reason, domain, metadata)."""
    info = error_details_pb2.ErrorInfo(reason=exc.reason, domain=DOMAIN, metadata=exc.metadata)
    detail = any_pb2.Any()
    detail.Pack(info)
    return status_pb2.Status(code=code_of(exc).value[0], message=exc.message, details=[detail])


def status_of(exc: E.LoomError) -> grpc.Status:
    """A rich ``grpc.Status`` for ``exc`` (code, message, ErrorInfo)."""
    return rpc_status.to_status(status_proto(exc))


def abort(context: grpc.ServicerContext, exc: E.LoomError) -> None:
    """End the RPC with ``exc``'s status; never returns."""
    context.abort_with_status(status_of(exc))


def _info_of(status: status_pb2.Status | None) -> error_details_pb2.ErrorInfo | None:
    if status is None:
        return None
    for detail in status.details:
        if detail.Is(error_details_pb2.ErrorInfo.DESCRIPTOR):
            info = error_details_pb2.ErrorInfo()
            detail.Unpack(info)
            return info
    return None


def error_info(error: grpc.RpcError) -> error_details_pb2.ErrorInfo | None:
    """The ErrorInfo detail of a failed call, if it has one."""
    try:
        status = rpc_status.from_call(error)  # type: ignore[arg-type]
    except ValueError:
        return None
    return _info_of(status)


_BY_CODE = {code.value[0]: code for code in grpc.StatusCode}


def to_exception(error: grpc.RpcError, *, model: str = "") -> E.LoomError:
    """The Loom exception a failed call stands for.

    ``model`` names the model when the call went to a model service, so that an
    unreachable or slow model is reported by name even without an ErrorInfo.
    """
    code = error.code()  # type: ignore[attr-defined]
    message = error.details() or code.name  # type: ignore[attr-defined]
    return _exception(code, message, error_info(error), model=model)


def from_status(status: status_pb2.Status) -> E.LoomError:
    """The Loom exception a ``google.rpc.Status`` (a Failed event) stands for."""
    code = _BY_CODE.get(status.code, grpc.StatusCode.UNKNOWN)
    return _exception(code, status.message or code.name, _info_of(status))


def _exception(code: grpc.StatusCode, message: str, info: error_details_pb2.ErrorInfo | None, *,
               model: str = "") -> E.LoomError:
    meta = dict(info.metadata) if info else {}
    cls = _BY_REASON.get(info.reason) if info else None
    who = meta.get("model", model)
    if cls is None:
        if code == grpc.StatusCode.UNAVAILABLE:
            return E.ModelUnavailable(who or "service", f"unreachable ({message})")
        if code == grpc.StatusCode.DEADLINE_EXCEEDED:  # gRPC's own words for it vary with timing: leave them out
            return E.ModelTimeout(who or "service", "did not answer in time")
        if code == grpc.StatusCode.NOT_FOUND:
            return E.NotFoundError(message)
        if code == grpc.StatusCode.ABORTED:
            return E.ConflictError(message)
        if code == grpc.StatusCode.INVALID_ARGUMENT:
            return E.ValidationError([message])
        if model:
            return E.ModelError(model, message)
        exc = E.LoomError(message, metadata=meta)
        if info and info.reason:
            exc.reason = info.reason
        return exc
    if issubclass(cls, E.ValidationError):
        problems = [meta[k] for k in sorted(meta, key=lambda k: int(k.split("_")[1])) if k.startswith("problem_")]
        return cls(problems or [message])
    if issubclass(cls, E.ModelError):
        exc = cls(who or "model", message)
        exc.metadata.update(meta)
        return exc
    if issubclass(cls, E.ProjectError):
        exc = E.LoomError(message, metadata=meta)
        exc.reason = cls.reason
        return exc
    return cls(message, metadata=meta)  # type: ignore[call-arg]
