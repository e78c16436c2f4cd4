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
"""

from __future__ import annotations

import contextvars
from collections.abc import Callable, Collection
from typing import Any

import grpc

from loom._exceptions import LoomError, PermissionDenied, Unauthenticated
from loom._status import abort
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
        token = ""
        for key, value in details.invocation_metadata or ():
            if key == "authorization" and isinstance(value, str) and value.startswith("Bearer "):
                token = value[len("Bearer "):]
        check = self._checker(method, token)
        return _wrap(handler, check)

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
