"""One way every servicer ends a call that failed: :func:`rpc`, a decorator for each RPC method.

A Loom error raised by the domain becomes its gRPC status (code, message and
ErrorInfo, from :mod:`loom._status`); anything else is a bug, logged with its
traceback and reported as INTERNAL naming the RPC, so a call never ends with
OK and no result, nor with a stack trace on the wire.  Works for unary and
server-streaming methods alike.  With tracing on, each call is a SERVER span in
the caller's trace; a hop (``@rpc(hop=True)``, a model host's evaluation) only
carries the caller's context unless ``LOOM_TRACE_HOST_SPANS=true``.
"""

from __future__ import annotations

import functools
import inspect
import logging
import types
from collections.abc import Callable, Mapping
from typing import Any, TypeVar, overload

from loom import _telemetry
from loom._exceptions import LoomError
from loom._status import abort

log = logging.getLogger("loom.rpc")
F = TypeVar("F", bound=Callable[..., Any])


def _internal(name: str, exc: Exception) -> LoomError:
    log.exception("%s failed", name)
    return LoomError(f"{name} failed: {type(exc).__name__}: {exc}")


def _server_span(servicer: Any, name: str, request: Any, context: Any) -> Any:
    """A SERVER span of this call, child of the trace context the caller sent in its metadata (tracing on)."""
    span_name, attributes = _server_span_names(type(servicer), name, getattr(servicer, "name", ""))
    span = _telemetry.TRACER.server_span(span_name, context.invocation_metadata() or (), attributes)
    span.attributes["loom.request_bytes"] = request.ByteSize()  # (sampled or not: known after the call)
    return span


@functools.lru_cache(maxsize=256)
def _server_span_names(servicer: type, method: str, model: str) -> tuple[str, Mapping[str, Any]]:
    """A server span's name and the attributes that are the same at every call (the span's ``fixed``)."""
    attributes = {"rpc.system": "grpc", "rpc.service": servicer.__name__, "rpc.method": method}
    if model:
        attributes["loom.model"] = model
    return f"{servicer.__name__}/{method}", types.MappingProxyType(attributes)


def _traced_stream(method: Callable, name: str) -> Callable:
    """The server-streaming ``method`` run inside a server span, current in each step of the stream."""
    @functools.wraps(method)
    def stream(self, request, context):  # noqa: ANN001, ANN202
        span = _server_span(self, name, request, context)
        # Each step of the generator runs in a context of its own where the span is current, whichever
        # thread resumes it; nothing of it is left in the thread between steps.
        step = functools.partial(_telemetry.context_of(span).run, next, method(self, request, context))
        try:
            while True:
                try:
                    item = step()
                except StopIteration:
                    return
                yield item
        except BaseException as exc:
            span.fail(exc)
            raise
        finally:
            span.end()
    return stream


@overload
def rpc(method: F) -> F: ...
@overload
def rpc(*, hop: bool = ...) -> Callable[[F], F]: ...


def rpc(method: F | None = None, *, hop: bool = False) -> F | Callable[[F], F]:
    """Map the exceptions of one servicer method to gRPC statuses; with tracing on, a span of each call.

    ``hop=True`` (``@rpc(hop=True)``, a unary method): the call is the hop of a propagation, a model host's
    evaluation, which its caller's span already records.  Traced, the call then carries the caller's context
    (current while it runs, for its own calls and its log lines) but records a span of its own only when
    ``LOOM_TRACE_HOST_SPANS=true`` (:class:`loom._telemetry._Carried`).
    """
    if method is None:
        return functools.partial(rpc, hop=hop)
    name = method.__name__
    plain = method

    if inspect.isgeneratorfunction(method):
        if hop:
            raise TypeError(f"@rpc(hop=True) {name}: a hop is a unary call")
        traced = _traced_stream(plain, name)

        @functools.wraps(method)
        def stream(self, request, context):  # noqa: ANN001, ANN202
            try:
                if _telemetry.TRACER is None:
                    yield from plain(self, request, context)
                else:
                    yield from traced(self, request, context)
            except LoomError as exc:
                abort(context, exc)
            except Exception as exc:  # noqa: BLE001 - a bug: still a status, never a bare traceback
                if not context.is_active():
                    return
                abort(context, _internal(name, exc))
        return stream  # type: ignore[return-value]

    @functools.wraps(method)
    def unary(self, request, context):  # noqa: ANN001, ANN202
        try:
            tracer = _telemetry.TRACER
            if tracer is None:
                return plain(self, request, context)
            if hop and not tracer.host_spans:
                with tracer.carried(context.invocation_metadata() or ()):
                    return plain(self, request, context)
            with _server_span(self, name, request, context) as span:
                response = plain(self, request, context)
                span.attributes["loom.response_bytes"] = response.ByteSize()
                return response
        except LoomError as exc:
            abort(context, exc)
        except Exception as exc:  # noqa: BLE001
            abort(context, _internal(name, exc))
    return unary  # type: ignore[return-value]
