"""Who is calling: the identity every call to a secured server must prove, checked before any servicer runs.

:class:`Guard` is a server interceptor.  For each call it finds the caller's
identity — a bearer token (``authorization: Bearer ...``), else the common name
of the client certificate that TLS verified against the project CA — and
refuses the call as UNAUTHENTICATED when there is none, or PERMISSION_DENIED
when the server serves only some identities (a model host: the solver).  Then
the server's ``authorize(method, request, identity)`` decides whether that
identity may make that request (the solver: which parameters it writes, from
the project's roles, :class:`loom.access.Security`).  The health service answers
anyone, on every port; reflection anyone on TLS.  The servicer reads the
identity with :func:`caller` (the journal's author).

:class:`AsyncGuard` is the same for an asyncio server (``grpc.aio``), which
also needs every sync handler wrapped: it runs them in the server's thread
pool with :class:`SyncContext`, the sync server's context over the asyncio one.
"""

from __future__ import annotations

import asyncio
import contextvars
import inspect
from collections.abc import AsyncIterator, Callable, Collection, Iterator
from concurrent import futures
from typing import Any

import grpc

from loom._exceptions import LoomError, PermissionDenied, Unauthenticated
from loom._status import abort, status_of
from loom.access import Identity, TokenStore

#: ``authorize(method, request, identity)`` raises PermissionDenied for what ``identity`` may not ask.
Authorize = Callable[[str, Any, Identity], None]

_current: contextvars.ContextVar[Identity | None] = contextvars.ContextVar("loom_caller", default=None)

#: Services that answer without an identity: health on every port, reflection over TLS.
HEALTH = "/grpc.health.v1.Health/"
REFLECTION = ("/grpc.reflection.v1alpha.ServerReflection/", "/grpc.reflection.v1.ServerReflection/")


def caller() -> Identity | None:
    """The identity of the call this thread serves (None on a server without a Guard)."""
    return _current.get()


class Guard(grpc.ServerInterceptor):
    """Authenticate every call; serve only ``allow`` (certificate identities) if given."""

    def __init__(self, *, tokens: TokenStore | None = None, allow: Collection[str] | None = None,
                 serves: str = "this service", authorize: Authorize | None = None) -> None:
        self.tokens = tokens
        self.allow = frozenset(allow) if allow is not None else None
        self.serves = serves
        self.authorize = authorize

    def intercept_service(self, continuation, details):  # noqa: ANN001, ANN201
        handler = continuation(details)
        method = details.method
        if handler is None or method.startswith(HEALTH):
            return handler
        return _wrap(handler, self._checker(method, _bearer(details)))

    def _checker(self, method: str, token: str) -> Callable[[grpc.ServicerContext, Any], Identity | None]:
        def check(context: grpc.ServicerContext, request: Any) -> Identity | None:
            auth = context.auth_context()
            if auth.get("transport_security_type") != [b"ssl"]:
                raise Unauthenticated(f"{method}: this port serves only the health service; call over TLS")
            if method.startswith(REFLECTION):
                return None
            identity = self.identify(auth, token)
            if self.allow is not None and (identity.kind != "certificate" or identity.name not in self.allow):
                raise PermissionDenied(f"{identity} may not call {method}: {self.serves} serves only "
                                       f"{', '.join(sorted(self.allow))}",
                                       metadata={"identity": identity.name, "method": method})
            if self.authorize is not None and request is not None:
                self.authorize(method, request, identity)
            return identity
        return check

    def identify(self, auth: dict, token: str) -> Identity:
        if token:
            found = self.tokens.identify(token) if self.tokens is not None else None
            if found is None:
                raise Unauthenticated("the token is not valid here (revoked, or of another project)")
            return found
        names = auth.get("x509_common_name")
        if names:
            return Identity(names[0].decode(), "certificate")
        raise Unauthenticated("no identity: send a token (LOOM_TOKEN; `loom token create NAME --role ROLE`) "
                              "or call with a certificate of the project CA (--tls-cert/--tls-key)")


def _bearer(details: grpc.HandlerCallDetails) -> str:
    for key, value in details.invocation_metadata or ():
        if key == "authorization" and isinstance(value, str) and value.startswith("Bearer "):
            return value[len("Bearer "):]
    return ""


def _wrap(handler: grpc.RpcMethodHandler, check: Callable[[grpc.ServicerContext, Any], Identity | None]):  # noqa: ANN202
    """``handler`` with ``check`` run first; its identity is :func:`caller` while the servicer runs.

    A worker thread serves one call at a time and every guarded call sets the
    identity before its servicer runs, so it is never reset (a stream's generator
    may be closed from another thread, where a reset would fail).
    """

    def enter(context: grpc.ServicerContext, request: Any = None) -> None:
        try:
            _current.set(check(context, request))
        except LoomError as exc:
            abort(context, exc)

    if handler.unary_unary:
        inner = handler.unary_unary

        def unary_unary(request, context):  # noqa: ANN001, ANN202
            enter(context, request)
            return inner(request, context)
        return grpc.unary_unary_rpc_method_handler(unary_unary, handler.request_deserializer,
                                                   handler.response_serializer)
    if handler.unary_stream:
        inner_stream = handler.unary_stream

        def unary_stream(request, context):  # noqa: ANN001, ANN202
            enter(context, request)
            yield from inner_stream(request, context)
        return grpc.unary_stream_rpc_method_handler(unary_stream, handler.request_deserializer,
                                                    handler.response_serializer)
    if handler.stream_stream:
        inner_bidi = handler.stream_stream

        def stream_stream(requests, context):  # noqa: ANN001, ANN202
            enter(context)
            yield from inner_bidi(requests, context)
        return grpc.stream_stream_rpc_method_handler(stream_stream, handler.request_deserializer,
                                                     handler.response_serializer)
    inner_in = handler.stream_unary

    def stream_unary(requests, context):  # noqa: ANN001, ANN202
        enter(context)
        return inner_in(requests, context)
    return grpc.stream_unary_rpc_method_handler(stream_unary, handler.request_deserializer,
                                                handler.response_serializer)


# -- asyncio servers ---------------------------------------------------------------

_KINDS = {
    "unary_unary": grpc.unary_unary_rpc_method_handler,
    "unary_stream": grpc.unary_stream_rpc_method_handler,
    "stream_unary": grpc.stream_unary_rpc_method_handler,
    "stream_stream": grpc.stream_stream_rpc_method_handler,
}
_END = object()


class AsyncGuard(grpc.aio.ServerInterceptor):
    """:class:`Guard` on an asyncio server (``guard``, or None: no authentication), which runs sync handlers too.

    An asyncio server runs an ``async def`` handler on its event loop and gives any
    other to its thread pool — but with a context short of the sync server's
    (no ``is_active`` or ``abort_with_status``, and an ``abort`` that returns instead
    of ending the handler).  So every sync handler becomes an async one here that
    runs it in ``pool`` with a :class:`SyncContext`; async handlers stay on the loop.
    The identity check runs in the pool too (a token check may read the store);
    health answers unchecked, on the loop.
    """

    def __init__(self, pool: futures.Executor, guard: Guard | None = None) -> None:
        self.pool = pool
        self.guard = guard

    async def intercept_service(self, continuation, details):  # noqa: ANN001, ANN201
        handler = await continuation(details)
        if handler is None:
            return None
        check = None
        if self.guard is not None and not details.method.startswith(HEALTH):
            check = self.guard._checker(details.method, _bearer(details))
        return _wrap_async(handler, check, self.pool, asyncio.get_running_loop())


class SyncContext:
    """The sync server's ``ServicerContext`` over an asyncio call's, for a sync handler in the pool."""

    def __init__(self, context: grpc.aio.ServicerContext, loop: asyncio.AbstractEventLoop) -> None:
        self._context = context
        self._loop = loop

    def abort(self, code: grpc.StatusCode, details: str = "", trailing_metadata=()) -> None:  # noqa: ANN001
        """End the call with ``code``; raises, as the sync server's does, so the handler goes no further."""
        done = asyncio.run_coroutine_threadsafe(
            self._context.abort(code, details, tuple(trailing_metadata or ())), self._loop)
        raise done.exception() or RuntimeError("abort did not end the call")

    def abort_with_status(self, status: grpc.Status) -> None:
        self.abort(status.code, status.details, status.trailing_metadata)

    def is_active(self) -> bool:
        return not self._context.done()

    def send_initial_metadata(self, metadata) -> None:  # noqa: ANN001
        asyncio.run_coroutine_threadsafe(self._context.send_initial_metadata(tuple(metadata)), self._loop).result()

    def add_callback(self, callback: Callable[[], None]) -> bool:
        self._context.add_done_callback(lambda _context: callback())
        return True

    def __getattr__(self, name: str) -> Any:  # peer, auth_context, invocation_metadata, set_code, time_remaining...
        return getattr(self._context, name)


def _is_async(function: Callable) -> bool:
    return inspect.iscoroutinefunction(function) or inspect.isasyncgenfunction(function)


async def _in_pool(pool: futures.Executor, context: contextvars.Context, function: Callable, *args: Any) -> Any:
    return await asyncio.wrap_future(pool.submit(context.run, function, *args))


def _sync_requests(requests: AsyncIterator, loop: asyncio.AbstractEventLoop) -> Iterator:
    """The asyncio server's request stream as the iterator a sync handler reads (in the pool)."""
    it = requests.__aiter__()

    async def receive() -> Any:
        return await it.__anext__()
    while True:
        try:
            yield asyncio.run_coroutine_threadsafe(receive(), loop).result()
        except StopAsyncIteration:
            return


def _wrap_async(handler: grpc.RpcMethodHandler, check: Callable[[Any, Any], Identity | None] | None,
                pool: futures.Executor, loop: asyncio.AbstractEventLoop) -> grpc.RpcMethodHandler:
    """``handler`` as an async handler, ``check`` (if any) run first; :func:`caller` is its identity."""
    kind = next(k for k in _KINDS if getattr(handler, k) is not None)
    inner = getattr(handler, kind)
    streams_in, streams_out = kind.startswith("stream"), kind.endswith("stream")
    if _is_async(inner):
        if check is None:
            return handler
        wrapped = _guarded_async(inner, check, pool, streams_in)
    else:
        wrapped = _sync_in_pool(inner, check, pool, loop, streams_in, streams_out)
    return _KINDS[kind](wrapped, handler.request_deserializer, handler.response_serializer)


def _guarded_async(inner: Callable, check: Callable, pool: futures.Executor, streams_in: bool) -> Callable:
    async def identify(request: Any, context: grpc.aio.ServicerContext) -> None:
        try:
            identity = await _in_pool(pool, contextvars.copy_context(), check, context,
                                      None if streams_in else request)
        except LoomError as exc:
            status = status_of(exc)
            await context.abort(status.code, status.details, tuple(status.trailing_metadata))
        _current.set(identity)  # this call's own task, so its own context

    if inspect.isasyncgenfunction(inner):
        async def stream(request, context):  # noqa: ANN001, ANN202
            await identify(request, context)
            responses = inner(request, context)
            try:
                async for response in responses:
                    yield response
            finally:
                await responses.aclose()
        return stream

    async def call(request, context):  # noqa: ANN001, ANN202
        await identify(request, context)
        return await inner(request, context)
    return call


def _sync_in_pool(inner: Callable, check: Callable | None, pool: futures.Executor, loop: asyncio.AbstractEventLoop,
                  streams_in: bool, streams_out: bool) -> Callable:
    """A sync handler as an async one that runs it in ``pool``, each call in a context (identity) of its own."""

    def start(request: Any, context: SyncContext) -> Any:
        if check is not None:
            try:
                _current.set(check(context, None if streams_in else request))
            except LoomError as exc:
                abort(context, exc)  # raises
        return inner(_sync_requests(request, loop) if streams_in else request, context)

    if not streams_out:
        async def call(request, context):  # noqa: ANN001, ANN202
            return await _in_pool(pool, contextvars.copy_context(), start, request, SyncContext(context, loop))
        return call

    async def stream(request, context):  # noqa: ANN001, ANN202
        local = contextvars.copy_context()
        responses: list[Iterator] = []

        def first(request: Any, context: SyncContext) -> Any:  # the call and its first item in one trip to the pool
            responses.append(iter(start(request, context)))
            return next(responses[0], _END)

        step: futures.Future = pool.submit(local.run, first, request, SyncContext(context, loop))
        try:
            while True:  # one item at a time, each in the pool: between items the call holds no thread
                response = await asyncio.wrap_future(step)
                if response is _END:
                    return
                yield response
                step = pool.submit(local.run, next, responses[0], _END)
        finally:
            def finish(_step: futures.Future) -> None:  # once the item under way (if cancelled) is done
                close = getattr(responses[0], "close", None) if responses else None
                if close is not None:
                    try:
                        pool.submit(local.run, close)
                    except RuntimeError:  # the pool has shut down: the server stopped
                        pass
            step.add_done_callback(finish)
    return stream
