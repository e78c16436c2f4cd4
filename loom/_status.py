"""The one place where Loom's exceptions and gRPC status codes meet.

Servers call :func:`abort` to end an RPC with a canonical code, a one-line
message and a ``google.rpc.ErrorInfo`` whose ``reason`` is the exception's
UPPER_SNAKE_CASE reason and whose metadata holds every value the message
mentions.  Clients call :func:`to_exception` on a ``grpc.RpcError`` to get the
same Loom exception back, so gRPC errors never leak past the client SDK.
"""

from __future__ import annotations

import re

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


#: Bounds of an error on the wire, in UTF-8 bytes.  The message travels twice in the trailers (grpc-message,
#: percent-encoded, and inside grpc-status-details-bin, base64), so a status stays near 6 kB at worst,
#: well under the 8 kB gRPC allows for metadata by default.
MAX_MESSAGE_BYTES = 1024
MAX_METADATA_BYTES = 2048
MAX_METADATA_VALUE_BYTES = 256


_MORE = re.compile(r"and (\d+) more")


def _cut(text: str, limit: int) -> str:
    """``text`` in at most ``limit`` UTF-8 bytes, ending in "..." when cut."""
    data = text.encode()
    if len(data) <= limit:
        return text
    return data[:limit - 3].decode(errors="ignore") + "..."


def bounded_message(message: str) -> str:
    """``message`` within MAX_MESSAGE_BYTES; a list of "; "-separated entries keeps whole entries and counts
    the rest ("...; and 80 more")."""
    if len(message.encode()) <= MAX_MESSAGE_BYTES:
        return message
    entries = message.split("; ")
    counted = _MORE.fullmatch(entries[-1])
    already = int(counted.group(1)) if counted else 0
    if counted:
        entries.pop()
    kept: list[str] = []
    for i, entry in enumerate(entries):
        tail = f"; and {len(entries) - i + already} more"
        if len("; ".join([*kept, entry]).encode()) + len(tail) > MAX_MESSAGE_BYTES:
            return "; ".join(kept) + tail if kept else _cut(message, MAX_MESSAGE_BYTES)
        kept.append(entry)
    return "; ".join(kept) + (f"; and {already} more" if already else "")


def bounded_metadata(metadata: dict[str, str]) -> dict[str, str]:
    """``metadata`` within MAX_METADATA_BYTES: at most MAX_LISTED ``problem_N`` entries, each value cut to
    MAX_METADATA_VALUE_BYTES; ``more`` counts the problems left out."""
    out: dict[str, str] = {}
    size, left_out = 0, 0
    more = int(metadata["more"]) if str(metadata.get("more", "")).isdigit() else 0
    listed = 0
    for key, value in metadata.items():
        if key == "more":
            continue
        key, value = _cut(str(key), MAX_METADATA_VALUE_BYTES), _cut(str(value), MAX_METADATA_VALUE_BYTES)
        problem = key.startswith("problem_")
        cost = len(key.encode()) + len(value.encode()) + 4
        if (problem and listed >= E.MAX_LISTED) or size + cost > MAX_METADATA_BYTES - 32:  # room for "more"
            left_out += 1
            continue
        listed += problem
        out[key] = value
        size += cost
    if more + left_out:
        out["more"] = str(more + left_out)
    return out


def status_proto(exc: E.LoomError) -> status_pb2.Status:
    """A ``google.rpc.Status`` for ``exc``: code, message and one ErrorInfo (reason, domain, metadata),
    bounded in size (:func:`bounded_message`, :func:`bounded_metadata`)."""
    info = error_details_pb2.ErrorInfo(reason=exc.reason, domain=DOMAIN, metadata=bounded_metadata(exc.metadata))
    detail = any_pb2.Any()
    detail.Pack(info)
    return status_pb2.Status(code=code_of(exc).value[0], message=bounded_message(exc.message), details=[detail])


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
        keys = [k for k in meta if k.startswith("problem_") and k[len("problem_"):].isdigit()]
        problems = [meta[k] for k in sorted(keys, key=lambda k: int(k[len("problem_"):]))]
        more = int(meta["more"]) if meta.get("more", "").isdigit() else 0
        return cls(problems, omitted=more) if problems else cls([message])
    if issubclass(cls, E.ModelError):
        exc = cls(who or "model", message)
        exc.metadata.update(meta)
        return exc
    if issubclass(cls, E.ProjectError):
        exc = E.LoomError(message, metadata=meta)
        exc.reason = cls.reason
        return exc
    return cls(message, metadata=meta)  # type: ignore[call-arg]
