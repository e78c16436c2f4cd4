"""Tracing with OpenTelemetry, when the standard ``OTEL_*`` variables ask for it; nothing at all otherwise.

Off (the default) this module imports nothing of OpenTelemetry and :data:`TRACER` is None:
the engine and the clients test that one attribute and do no span work.  On, when

- ``OTEL_SDK_DISABLED`` is not ``true``, and
- ``OTEL_TRACES_EXPORTER`` names an exporter other than ``none`` (``otlp``, ``console``), or it is
  unset and ``OTEL_EXPORTER_OTLP_ENDPOINT`` or ``OTEL_EXPORTER_OTLP_TRACES_ENDPOINT`` is set,

:func:`configure` makes a :class:`Tracer` that exports through the OpenTelemetry SDK's exporters (OTLP over
gRPC from ``opentelemetry-exporter-otlp-proto-grpc``, which reads its endpoint, headers, TLS, timeout and
compression from the ``OTEL_EXPORTER_OTLP_*`` variables itself; or the console).

Why not the SDK's own tracer: a span of the SDK, with its context attached, the W3C propagators' inject and
extract and its span processor, costs about 70 µs on the caller's side of a hop and 100 µs on the host's
(measured on the 2-core machine), which is more than a third of a whole model call; issue 10 asks for ≤ 5 %.
So a span here is a small record made on the way — two ids, two clock readings, the attributes — and it is
exported afterwards, on a thread of its own, in batches.  To OTLP a batch is written in one pass as the bytes
of opentelemetry-proto's ``ExportTraceServiceRequest`` (:class:`_OtlpEncoder`), parsed once into that
message, which the SDK's own OTLP exporter sends (:func:`_otlp_exporter`: its ``_translate_data`` step is the
only part replaced; its channel, TLS, headers, timeout, compression and retries are the SDK's).  Building
the SDK's ``ReadableSpan`` and translating those took eight to twelve times as much CPU
(``benchmarks/bench_telemetry.py``); other exporters
(console, the tests' in-memory one) still get ``ReadableSpan``.  What reaches the collector is the same: the
same ids, parents, kinds, times, attributes, status and exception events, the resource with
``service.name``, the scope ``loom``.

Trace context travels as a W3C ``traceparent`` in gRPC metadata (:func:`inject`, :func:`extract`), written
and parsed here; ``tracestate`` of an incoming call is passed on to the calls made under it.  A server makes a
span of each call it serves (:class:`_Served`), except a hop — a model host's evaluation, which the solver's
span records — where it only carries the caller's context (:class:`_Carried`) unless ``LOOM_TRACE_HOST_SPANS``
is true.  Sampling follows
``OTEL_TRACES_SAMPLER`` (and ``_ARG``): ``parentbased_always_on`` (the default), ``parentbased_always_off``,
``parentbased_traceidratio``, ``always_on``, ``always_off``, ``traceidratio``, as the specification defines
them.  Batching follows ``OTEL_BSP_SCHEDULE_DELAY``, ``OTEL_BSP_MAX_EXPORT_BATCH_SIZE`` and
``OTEL_BSP_MAX_QUEUE_SIZE``.  Plain Python: no gRPC here, so that the engine may use it.
"""

from __future__ import annotations

import atexit
import contextvars
import functools
import logging
import os
import random
import re
import struct
import threading
import time
import types
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

from loom._exceptions import LoomError

log = logging.getLogger("loom.telemetry")

#: The tracer when tracing is on, else None.  Read it at the point of use (``_telemetry.TRACER``).
TRACER: Tracer | None = None

_MASK64 = (1 << 64) - 1
_TRACEPARENT = re.compile(r"([0-9a-f]{2})-([0-9a-f]{32})-([0-9a-f]{16})-([0-9a-f]{2})(-.*)?")


class Parent(NamedTuple):
    """A span's parent as far as its trace goes: ids, whether it is sampled, whether it came over the wire."""

    trace_id: int
    span_id: int
    sampled: bool
    remote: bool = True
    tracestate: str = ""


_NONE: Mapping[str, Any] = types.MappingProxyType({})


class Span:
    """One operation: made by :meth:`Tracer.start_span`, ended by :meth:`end` (or by leaving its ``with``).

    Inside ``with span:`` it is the current span of this thread or task (what :func:`inject` sends on, what
    the JSON log lines name).  An unsampled span keeps its ids, so its children know, and is never exported.
    """

    __slots__ = ("_head", "_token", "attributes", "end_ns", "error", "fixed", "kind", "name", "parent", "sampled",
                 "span_id", "start_ns", "trace_id", "tracestate", "tracer")

    #: As the parent of another span (its ``parent``, as a :class:`Parent` is for a remote one): local.
    remote = False
    #: Queued when it ends even if not sampled: a server's span, which knows whether it is only afterwards.
    _queued_unsampled = False

    def __init__(self, tracer: Tracer, name: str, trace_id: int, parent: Parent | Span | None, sampled: bool,
                 kind: str, attributes: dict[str, Any], fixed: Mapping[str, Any] = _NONE) -> None:
        self.tracer = tracer
        self.name = name
        self.trace_id = trace_id
        self.span_id = random.getrandbits(64) or 1
        self.parent = parent
        self.tracestate = parent.tracestate if parent is not None else ""
        #: ``traceparent``'s first part, ``00-<trace id>-``: made once a trace in a process, kept by its spans.
        self._head = parent._head if parent is not None and not parent.remote else None
        self.sampled = sampled
        self.kind = kind
        self.attributes = attributes
        #: Attributes shared with other spans, before ``attributes`` (see :meth:`Tracer.start_span`).
        self.fixed = fixed
        self.error: BaseException | None = None
        self.start_ns = time.time_ns()
        self.end_ns = 0
        self._token: contextvars.Token | None = None

    @property
    def recording(self) -> bool:
        return self.sampled

    def set_attribute(self, key: str, value: Any) -> None:
        self.attributes[key] = value

    def all_attributes(self) -> dict[str, Any]:
        """The shared attributes and the span's own, which win."""
        return {**self.fixed, **self.attributes} if self.fixed else self.attributes

    def fail(self, exc: BaseException) -> None:
        """Mark the span as ended by ``exc`` (status ERROR and an ``exception`` event)."""
        self.error = exc

    def end(self) -> None:
        if self.end_ns:
            return
        self.end_ns = time.time_ns()
        if self._queued_unsampled or self.sampled:
            self.tracer._ended(self)

    def traceparent(self) -> str:
        head = self._head
        if head is None:
            head = self._head = f"00-{self.trace_id:032x}-"
        return f"{head}{self.span_id:016x}-{'01' if self.sampled else '00'}"

    def metadata(self) -> tuple[tuple[str, str], ...]:
        """This span as the parent of a call: the gRPC metadata pairs (what :func:`inject` sends under it)."""
        if self.tracestate:
            return ("traceparent", self.traceparent()), ("tracestate", self.tracestate)
        return (("traceparent", self.traceparent()),)

    def ids(self) -> tuple[str, str]:
        head = self._head
        return head[3:35] if head is not None else f"{self.trace_id:032x}", f"{self.span_id:016x}"

    def __enter__(self) -> Span:
        self._token = _CURRENT.set(self)
        return self

    def __exit__(self, kind, exc, tb) -> None:  # noqa: ANN001
        if exc is not None:
            self.fail(exc)
        if self._token is not None:
            _CURRENT.reset(self._token)
            self._token = None
        self.end()


class _Served(Span):
    """The span a server makes of a call it serves, its trace context read when first needed.

    On the host's side of a hop the span is made, made current and ended with nothing but two clock readings:
    the caller's metadata is kept as gRPC gave it, and ``trace_id``, ``span_id``, ``parent``, ``sampled`` and
    ``tracestate`` are worked out from it at their first reading — by the export thread, once the call has
    been answered, unless the call's own code asks first (a call it makes under the span, a log line naming
    the trace).  So the span is always queued when it ends, and the export drops it there if it is not
    sampled.  Measured, reading the context at once cost the host about 20 µs a call on the 2-core machine.
    """

    __slots__ = ("_metadata",)

    _queued_unsampled = True  # the export reads the context, and drops the span if it is not sampled

    def __init__(self, tracer: Tracer, name: str, metadata: Iterable[tuple[str, Any]],
                 fixed: Mapping[str, Any]) -> None:  # (Span.__init__ is not called: the ids come later)
        self.tracer = tracer
        self.name = name
        self._metadata = metadata
        self.kind = "server"
        self.attributes = {}
        self.fixed = fixed
        self.error = None
        self.end_ns = 0
        self._token = None
        self._head = None
        self.start_ns = time.time_ns()

    def __getattr__(self, key: str) -> Any:  # only for a slot not yet set: the trace context, at its first use
        if key not in _SERVED_LATER:
            raise AttributeError(key)
        parent = _parent_of(self._metadata)
        self.parent = parent
        self.trace_id = parent.trace_id if parent is not None else (random.getrandbits(128) or 1)
        self.span_id = random.getrandbits(64) or 1
        self.tracestate = parent.tracestate if parent is not None else ""
        self.sampled = self.tracer.sampler.sampled(self.trace_id, parent)
        return getattr(self, key)


_SERVED_LATER = frozenset(("parent", "trace_id", "span_id", "tracestate", "sampled"))


class _Carried:
    """The caller's trace context, current while a server serves a call that it records no span of.

    That is a model host's evaluation, the hop of every propagation, unless ``LOOM_TRACE_HOST_SPANS=true``:
    the solver's span of the same evaluation already has its model, iteration, loop, sizes and times, and the
    model's own time from the answer (``loom.compute_seconds``).  The context still reaches the host's code:
    a span started in the call is a child of the caller's span (:meth:`Tracer.start_span` takes
    :attr:`parent`), a call made in it sends the caller's context on, unchanged (:meth:`metadata`), and a log
    line names the caller's trace and span (:meth:`ids`).  Nothing of it is recorded: it reads as a span that
    is not recording (``set_attribute`` and ``fail`` do nothing).  Like a server span's, the context is read
    from the metadata only when first needed, and then once.
    """

    __slots__ = ("_metadata", "_parent", "_token")

    #: Not a span: nothing is recorded of it (a model call under it sends the context and counts no sizes).
    recording = False
    remote = True

    def __init__(self, metadata: Iterable[tuple[str, Any]]) -> None:
        self._metadata = metadata
        self._token: contextvars.Token | None = None

    @property
    def parent(self) -> Parent | None:
        """The caller's span, None when the call came with no valid context."""
        try:
            return self._parent
        except AttributeError:
            self._parent = _parent_of(self._metadata)
            return self._parent

    @property
    def trace_id(self) -> int:
        """The caller's trace (0 when it sent none)."""
        parent = self.parent
        return parent.trace_id if parent is not None else 0

    @property
    def span_id(self) -> int:
        """The caller's span (0 when it sent none)."""
        parent = self.parent
        return parent.span_id if parent is not None else 0

    @property
    def sampled(self) -> bool:
        """Whether the caller's span is sampled (its children are, by the default sampler)."""
        parent = self.parent
        return parent is not None and parent.sampled

    def set_attribute(self, key: str, value: Any) -> None:
        """Nothing: there is no span of this call to record it on."""

    def fail(self, exc: BaseException) -> None:
        """Nothing: the caller's span records the call's failure."""

    def metadata(self) -> tuple[tuple[str, str], ...]:
        """The caller's ``traceparent`` and ``tracestate``, to send on as they came (none if not valid)."""
        if self.parent is None:
            return ()
        header, state = None, None
        for key, value in self._metadata:
            if key == "traceparent" and isinstance(value, str):
                header = value  # the last one, as _parent_of reads it
            elif key == "tracestate" and isinstance(value, str):
                state = value
        return (("traceparent", header),) if not state else (("traceparent", header), ("tracestate", state))

    def ids(self) -> tuple[str, str]:
        parent = self.parent
        return ("", "") if parent is None else (f"{parent.trace_id:032x}", f"{parent.span_id:016x}")

    def __enter__(self) -> _Carried:
        self._token = _CURRENT.set(self)
        return self

    def __exit__(self, kind, exc, tb) -> None:  # noqa: ANN001
        if self._token is not None:
            _CURRENT.reset(self._token)
            self._token = None


_CURRENT: contextvars.ContextVar[Span | _Carried | None] = contextvars.ContextVar("loom_span", default=None)
#: The default of ``parent=``: the current span.
CURRENT: Any = object()


def context_of(span: Span) -> contextvars.Context:
    """A copy of the current context in which ``span`` is the current span: ``context_of(span).run(f)`` runs
    ``f`` under it, in any thread."""
    context = contextvars.copy_context()
    context.run(_CURRENT.set, span)
    return context


def current() -> Span | _Carried | None:
    """The current span, or the caller's context a server carries through a call it records no span of
    (:class:`_Carried`); None when there is none or tracing is off."""
    return _CURRENT.get()


class _Sampler:
    """``OTEL_TRACES_SAMPLER`` as the specification defines it, for the decision of a span's start."""

    KINDS = ("always_on", "always_off", "traceidratio", "parentbased_always_on", "parentbased_always_off",
             "parentbased_traceidratio")

    def __init__(self, name: str, arg: str) -> None:
        name = (name or "parentbased_always_on").strip().lower()
        if name not in self.KINDS:
            raise ValueError(f"OTEL_TRACES_SAMPLER={name!r}: Loom knows {', '.join(self.KINDS)}")
        self.parent_based = name.startswith("parentbased_")
        root = name.removeprefix("parentbased_")
        ratio = 1.0 if root == "always_on" else 0.0 if root == "always_off" else None
        if ratio is None:
            try:
                ratio = float(arg) if arg.strip() else 1.0
            except ValueError:
                raise ValueError(f"OTEL_TRACES_SAMPLER_ARG={arg!r}: a ratio between 0 and 1") from None
            if not 0.0 <= ratio <= 1.0:
                raise ValueError(f"OTEL_TRACES_SAMPLER_ARG={arg!r}: a ratio between 0 and 1")
        # TraceIdRatioBased: sampled when the trace id's lower 64 bits are below ratio * 2**64.
        self.bound = round(ratio * (_MASK64 + 1))

    def sampled(self, trace_id: int, parent: Parent | None) -> bool:
        if parent is not None and self.parent_based:
            return parent.sampled
        return (trace_id & _MASK64) < self.bound


class Tracer:
    """Makes spans and exports the sampled ones through an OpenTelemetry SDK exporter, in batches on a thread."""

    def __init__(self, service_name: str, exporter: Any, *, simple: bool = False,
                 env: Mapping[str, str] = os.environ) -> None:
        from opentelemetry.sdk.resources import Resource
        from opentelemetry.sdk.util.instrumentation import InstrumentationScope

        from loom import __version__

        self.resource = Resource.create({"service.name": env.get("OTEL_SERVICE_NAME") or service_name})
        self.scope = InstrumentationScope("loom", __version__)
        self.exporter = exporter
        #: OTLP straight from the records when the exporter takes a request (:func:`_otlp_exporter`'s does).
        self.encoder = _OtlpEncoder(self.resource, self.scope) if getattr(exporter, "takes_otlp_requests", False) \
            else None
        self.sampler = _Sampler(env.get("OTEL_TRACES_SAMPLER", ""), env.get("OTEL_TRACES_SAMPLER_ARG", ""))
        #: Whether a server records a span of each hop it serves too (``@rpc(hop=True)``: a model host's
        #: evaluations), beneath the caller's span of it; by default it only carries the caller's context.
        self.host_spans = _env_bool(env, "LOOM_TRACE_HOST_SPANS")
        self.simple = simple
        self.delay = _env_int(env, "OTEL_BSP_SCHEDULE_DELAY", 5000) / 1000.0
        self.batch = max(1, _env_int(env, "OTEL_BSP_MAX_EXPORT_BATCH_SIZE", 512))
        self.queue: deque[Span] = deque()
        self.limit = max(self.batch, _env_int(env, "OTEL_BSP_MAX_QUEUE_SIZE", 2048))
        self.dropped = 0
        self._wake = threading.Condition()
        self._closed = False
        self._idle = threading.Event()
        self._idle.set()
        self._thread: threading.Thread | None = None
        if not simple:
            self._thread = threading.Thread(target=self._work, name="loom-span-export", daemon=True)
            self._thread.start()

    # -- making spans ----------------------------------------------------------------
    def start_span(self, name: str, *, parent: Any = CURRENT, kind: str = "internal",
                   attributes: dict[str, Any] | None = None, fixed: Mapping[str, Any] | None = None) -> Span:
        """A span, child of ``parent`` (a :class:`Span`, a :class:`Parent` from :func:`extract`, None for a
        new trace; by default the current span); ``kind``: internal, server or client.

        ``attributes`` are copied.  ``fixed``: attributes that many spans share (a model's name, an RPC's
        method), kept by reference and never changed — the caller makes the mapping once; the OTLP encoder
        writes each such mapping once too.  The span's own attributes come after them and win."""
        if parent is CURRENT:
            parent = _CURRENT.get()
        if parent.__class__ is _Carried:  # a server's call with no span of its own: the caller's span is the parent
            parent = parent.parent
        trace_id = parent.trace_id if parent is not None else (random.getrandbits(128) or 1)
        return Span(self, name, trace_id, parent, self.sampler.sampled(trace_id, parent), kind,
                    dict(attributes) if attributes else {}, fixed or _NONE)

    def server_span(self, name: str, metadata: Iterable[tuple[str, Any]], fixed: Mapping[str, Any]) -> Span:
        """``start_span(name, parent=extract(metadata), kind="server", fixed=fixed)``, with the trace context read
        from ``metadata`` only when first needed (:class:`_Served`): the span a server makes of every call it
        serves (``services/_rpc.py``).  Whether it is sampled is known after the call; its attributes are
        kept either way."""
        return _Served(self, name, metadata, fixed)

    def carried(self, metadata: Iterable[tuple[str, Any]]) -> _Carried:
        """The caller's trace context in ``metadata``, to make current (``with``) while a server serves a call
        it records no span of: see :class:`_Carried`."""
        return _Carried(metadata)

    #: A span made current by its ``with``: the same object (the name the SDK gives this use).
    start_as_current_span = start_span

    # -- exporting -------------------------------------------------------------------
    def _ended(self, span: Span) -> None:
        if self.simple:
            self._export([span])
            return
        queue = self.queue
        if len(queue) >= self.limit:
            self.dropped += 1
            return
        queue.append(span)
        if len(queue) >= self.batch:
            with self._wake:
                self._wake.notify()

    def _work(self) -> None:
        while True:
            with self._wake:
                if not self.queue and not self._closed:
                    self._wake.wait(self.delay)
                closed = self._closed
            self._drain()
            if closed:
                return

    def _drain(self) -> None:
        self._idle.clear()
        try:
            while self.queue:
                batch = [self.queue.popleft() for _ in range(min(self.batch, len(self.queue)))]
                self._export(batch)
            if self.dropped:
                log.warning("tracing: %d spans dropped, the export queue (OTEL_BSP_MAX_QUEUE_SIZE=%d) was full",
                            self.dropped, self.limit)
                self.dropped = 0
        finally:
            self._idle.set()

    def _export(self, spans: list[Span]) -> None:
        spans = [span for span in spans if span.sampled]  # a server's span is queued before it knows
        if not spans:
            return
        try:
            if self.encoder is not None:
                payload: Any = self.encoder.request(spans)
            else:
                payload = []
                for k, span in enumerate(spans, start=1):
                    payload.append(self._readable(span))
                    if k % 32 == 0:
                        time.sleep(0)  # let a thread that serves calls have the interpreter between spans
            self.exporter.export(payload)
        except Exception:  # noqa: BLE001 - an exporter's failure never reaches the traced code
            log.exception("tracing: exporting %d spans failed", len(spans))

    def _readable(self, span: Span) -> Any:
        from opentelemetry.sdk.trace import Event, ReadableSpan
        from opentelemetry.trace import SpanContext, SpanKind, Status, StatusCode, TraceFlags, TraceState

        state = TraceState.from_header([span.tracestate]) if span.tracestate else None
        context = SpanContext(span.trace_id, span.span_id, is_remote=False, trace_flags=TraceFlags(1),
                              trace_state=state)
        parent = None
        if span.parent is not None:
            parent = SpanContext(span.parent.trace_id, span.parent.span_id, is_remote=span.parent.remote,
                                 trace_flags=TraceFlags(1 if span.parent.sampled else 0), trace_state=state)
        status, events = Status(StatusCode.UNSET), ()
        if span.error is not None:
            exc = span.error
            status = Status(StatusCode.ERROR, f"{type(exc).__name__}: {exc}")
            events = (Event("exception", {"exception.type": type(exc).__qualname__, "exception.message": str(exc)},
                            timestamp=span.end_ns),)
        kind = {"server": SpanKind.SERVER, "client": SpanKind.CLIENT}.get(span.kind, SpanKind.INTERNAL)
        return ReadableSpan(name=span.name, context=context, parent=parent, resource=self.resource,
                            attributes=span.all_attributes(), events=events, kind=kind, status=status,
                            start_time=span.start_ns, end_time=span.end_ns, instrumentation_scope=self.scope)

    def flush(self, timeout: float = 10.0) -> bool:
        """Export what is queued now; whether it was done within ``timeout`` seconds."""
        if self.simple:
            return True
        deadline = time.monotonic() + timeout
        while self.queue or not self._idle.is_set():
            with self._wake:
                self._wake.notify()
            if not self._idle.wait(max(0.0, deadline - time.monotonic())) or time.monotonic() > deadline:
                return not self.queue
            if self.queue:
                time.sleep(0.001)
        return True

    def shutdown(self) -> None:
        """Export what is queued, stop the thread and shut the exporter down."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        if self._thread is not None:
            self._thread.join(timeout=30)
        else:
            self._drain()
        try:
            self.exporter.shutdown()
        except Exception:  # noqa: BLE001
            log.exception("tracing: shutting the exporter down failed")


def _env_int(env: Mapping[str, str], key: str, default: int) -> int:
    raw = env.get(key, "").strip()
    if not raw:
        return default
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"{key}={raw!r}: a whole number") from None


def _env_bool(env: Mapping[str, str], key: str) -> bool:
    raw = env.get(key, "").strip().lower()
    if raw in ("", "false", "0", "no", "off"):
        return False
    if raw in ("true", "1", "yes", "on"):
        return True
    raise ValueError(f"{key}={env[key]!r}: true or false")


def wanted(env: Mapping[str, str] = os.environ) -> bool:
    """Whether the ``OTEL_*`` variables ask for traces to be exported."""
    if env.get("OTEL_SDK_DISABLED", "").strip().lower() == "true":
        return False
    exporter = env.get("OTEL_TRACES_EXPORTER", "").strip().lower()
    if exporter:
        return exporter != "none"
    return bool(env.get("OTEL_EXPORTER_OTLP_ENDPOINT") or env.get("OTEL_EXPORTER_OTLP_TRACES_ENDPOINT"))


def configure(service_name: str, *, exporter: Any = None, simple: bool = False) -> bool:
    """Turn tracing on if the environment asks for it (or ``exporter`` is given: tests pass an in-memory one).

    Returns whether tracing is on.  ``simple``: export each span as it ends instead of in batches.
    Calling it again replaces the tracer (the previous one is shut down, exporting what it holds).
    A variable that is not what it may be is a :class:`LoomError` naming it and its value.
    """
    global TRACER
    if exporter is None and not wanted():
        return False
    try:
        if exporter is None:
            exporter = _exporter_from_env()
        tracer = Tracer(service_name, exporter, simple=simple)
    except ValueError as exc:  # an OTEL_* or LOOM_TRACE_* variable: the message names it
        raise LoomError(f"tracing: {exc}") from None
    if TRACER is not None:
        TRACER.shutdown()
    else:
        atexit.register(shutdown)
    TRACER = tracer
    return True


def _exporter_from_env() -> Any:
    kind = os.environ.get("OTEL_TRACES_EXPORTER", "otlp").strip().lower() or "otlp"
    if kind == "console":
        from opentelemetry.sdk.trace.export import ConsoleSpanExporter

        return ConsoleSpanExporter()
    if kind != "otlp":
        raise ValueError(f"OTEL_TRACES_EXPORTER={kind!r}: Loom exports traces with otlp or console")
    protocol = (os.environ.get("OTEL_EXPORTER_OTLP_TRACES_PROTOCOL")
                or os.environ.get("OTEL_EXPORTER_OTLP_PROTOCOL") or "grpc").strip().lower()
    if protocol != "grpc":
        raise ValueError(f"OTLP protocol {protocol!r}: Loom ships the OTLP exporter over gRPC only (protocol grpc)")
    return _otlp_exporter()


_OTLP_EXPORTER: type | None = None


def _otlp_exporter(**kwargs: Any) -> Any:
    """The SDK's OTLP/gRPC span exporter, taking a ready ``ExportTraceServiceRequest`` as well as ReadableSpans.

    Everything but the translate step is the SDK's ``OTLPSpanExporter``: the ``OTEL_EXPORTER_OTLP_*`` (and
    ``_TRACES_*``) endpoint, insecure, certificates, headers, timeout and compression; the channel; the retries
    with back-off on UNAVAILABLE and the other transient codes.  ``kwargs`` go to its constructor.
    """
    global _OTLP_EXPORTER
    if _OTLP_EXPORTER is None:
        from opentelemetry.exporter.otlp.proto.grpc.trace_exporter import OTLPSpanExporter
        from opentelemetry.proto.collector.trace.v1.trace_service_pb2 import ExportTraceServiceRequest

        class LoomOTLPSpanExporter(OTLPSpanExporter):
            """``OTLPSpanExporter`` whose ``export`` also takes a request :class:`_OtlpEncoder` built."""

            takes_otlp_requests = True

            def _translate_data(self, data: Any) -> Any:
                if isinstance(data, ExportTraceServiceRequest):
                    return data  # encoded once, before the first attempt: a retry sends the same request
                return super()._translate_data(data)

            def _count_data(self, data: Any) -> int:
                if isinstance(data, ExportTraceServiceRequest):
                    return sum(len(scope.spans) for rs in data.resource_spans for scope in rs.scope_spans)
                return super()._count_data(data)

        _OTLP_EXPORTER = LoomOTLPSpanExporter
    return _OTLP_EXPORTER(**kwargs)


class _OtlpEncoder:
    """Loom's span records as one OTLP ``ExportTraceServiceRequest``, written in protobuf's wire format in one
    pass: field for field, byte for byte, what the SDK's ``encode_spans`` makes of the ``ReadableSpan``s
    :meth:`Tracer._readable` would build (``tests/unit/test_telemetry.py`` compares the two, as messages and as
    bytes).

    Most of the SDK's cost is one ``KeyValue`` and one ``AnyValue`` message made per attribute, and making a
    generated ``Span`` message with its fields costs about as much again.  Here a span is the concatenation
    of its fields' bytes, in field-number order as protobuf serializes them: the ids and the times packed
    with :mod:`struct`, the name's field kept per name.  An attribute whose value is a str
    (up to :data:`CACHED_STR` characters), an int or a bool is serialized once, as the ``attributes`` field
    holding that one attribute, and kept (up to :data:`CACHE` of them; then the cache starts again): a
    repeated field is the concatenation of its elements.  A float, new on every span (a model's compute
    time), is written here each time, its key's bytes kept.  Other values (lists, None, …), and the resource,
    the scope and an exception's event, are encoded by the SDK's own encoders.  The bytes are parsed once
    into the request the exporter sends (in C: about a tenth of what writing them costs).
    """

    CACHE = 4096
    CACHED_STR = 256

    def __init__(self, resource: Any, scope: Any) -> None:
        from opentelemetry.exporter.otlp.proto.common._internal import (
            _encode_attributes,
            _encode_instrumentation_scope,
            _encode_resource,
        )
        from opentelemetry.proto.collector.trace.v1.trace_service_pb2 import ExportTraceServiceRequest
        from opentelemetry.proto.common.v1.common_pb2 import InstrumentationScope
        from opentelemetry.proto.resource.v1.resource_pb2 import Resource
        from opentelemetry.proto.trace.v1.trace_pb2 import Span as PbSpan
        from opentelemetry.proto.trace.v1.trace_pb2 import SpanFlags
        from opentelemetry.trace import StatusCode

        self._parse = ExportTraceServiceRequest.FromString
        self._attributes = _encode_attributes
        self._pb_span = PbSpan
        # ResourceSpans: resource (1), scope_spans (2), schema_url (3); ScopeSpans: scope (1), spans (2), schema_url (3)
        self._resource = _field(1, Resource.SerializeToString(_encode_resource(resource)))
        self._resource_schema = _field(3, resource.schema_url.encode()) if resource.schema_url else b""
        self._scope = _field(1, InstrumentationScope.SerializeToString(_encode_instrumentation_scope(scope)))
        self._scope_schema = _field(3, scope.schema_url.encode()) if scope.schema_url else b""
        # Span: kind (6), start and end (7, 8: fixed64), status (15), flags (16: fixed32)
        self._kinds = {kind: b"\x30" + _varint(value) for kind, value in (
            ("server", PbSpan.SPAN_KIND_SERVER), ("client", PbSpan.SPAN_KIND_CLIENT))}
        self._internal = b"\x30" + _varint(PbSpan.SPAN_KIND_INTERNAL)
        local = SpanFlags.SPAN_FLAGS_CONTEXT_HAS_IS_REMOTE_MASK
        self._local = b"\x85\x01" + _FIXED32(local)
        self._remote = b"\x85\x01" + _FIXED32(local | SpanFlags.SPAN_FLAGS_CONTEXT_IS_REMOTE_MASK)
        self._unset = b"\x7a\x00"  # UNSET: the SDK sends an empty status, not none
        self._error = _varint(StatusCode.ERROR.value)
        self._names: dict[str, bytes] = {}
        self._fixed: dict[int, tuple[Mapping[str, Any], bytes]] = {}
        self._cache: dict[tuple[str, Any, type], bytes] = {}
        self._keys: dict[str, bytes] = {}

    def request(self, spans: Iterable[Span]) -> Any:
        return self._parse(self.serialized(spans))

    def serialized(self, spans: Iterable[Span]) -> bytes:
        """The request's bytes."""
        out = []
        kinds, internal, local, remote, unset = self._kinds, self._internal, self._local, self._remote, self._unset
        names, times, ids, child_ids, mask = self._names, _TIMES, _IDS, _CHILD_IDS, _MASK64
        for k, span in enumerate(spans, start=1):
            parent, trace_id = span.parent, span.trace_id
            name = names.get(span.name)
            if name is None:
                if len(names) >= self.CACHE:
                    names.clear()
                name = names[span.name] = _field(5, span.name.encode())
            if parent is None:
                head = ids(0x0A, 16, trace_id >> 64, trace_id & mask, 0x12, 8, span.span_id)
            else:
                head = child_ids(0x0A, 16, trace_id >> 64, trace_id & mask, 0x12, 8, span.span_id, 0x22, 8,
                                 parent.span_id)
            if span.tracestate:  # trace_state (3) goes between span_id (2) and parent_span_id (4)
                state = _trace_state(span.tracestate)
                if state:
                    head = head[:28] + _field(3, state.encode()) + head[28:]
            body = b"".join((head, name, kinds.get(span.kind, internal), times(0x39, span.start_ns, 0x41, span.end_ns),
                             self._attributes_of(span) if span.attributes or span.fixed else b"",
                             unset if span.error is None else self._failure(span),
                             remote if parent is not None and parent.remote else local))
            out += (b"\x12", _varint(len(body)), body)
            if k % 32 == 0:
                time.sleep(0)  # let a thread that serves calls have the interpreter between spans
        scope_spans = b"".join((self._scope, *out, self._scope_schema))
        resource_spans = b"".join((self._resource, _field(2, scope_spans), self._resource_schema))
        return _field(1, resource_spans)

    def _failure(self, span: Span) -> bytes:
        """An ended-by-exception span's events (11: the ``exception`` event) and status (15: message, ERROR)."""
        exc = span.error
        event = self._pb_span.Event(name="exception", time_unix_nano=span.end_ns, attributes=self._attributes(
            {"exception.type": type(exc).__qualname__, "exception.message": str(exc)})).SerializeToString()
        status = _field(2, f"{type(exc).__name__}: {exc}".encode()) + b"\x18" + self._error
        return _field(11, event) + _field(15, status)

    def _attributes_of(self, span: Span) -> bytes:
        fixed = span.fixed
        if not fixed:
            return self._encoded(span.attributes)
        if not fixed.keys().isdisjoint(span.attributes):  # a shared attribute set again on the span
            return self._encoded(span.all_attributes())
        kept = self._fixed.get(id(fixed))
        if kept is None or kept[0] is not fixed:  # (an id may be reused once a mapping is gone: the object says)
            if len(self._fixed) >= self.CACHE:
                self._fixed.clear()
            kept = self._fixed[id(fixed)] = (fixed, self._encoded(fixed))
        return kept[1] + self._encoded(span.attributes) if span.attributes else kept[1]

    def _encoded(self, attributes: Mapping[str, Any]) -> bytes:
        cache = self._cache
        parts = []
        for key, value in attributes.items():
            if value.__class__ is float and key.__class__ is str and key:  # a time or a ratio, new every span
                try:
                    pair = self._key(key) + _DOUBLE(0x12, 9, 0x21, value)  # KeyValue: key (1), value (2): double (4)
                except UnicodeEncodeError:  # (a lone surrogate) the SDK's encoder says so and leaves it out
                    pass
                else:
                    parts += (b"\x4a", _varint(len(pair)), pair)  # Span.attributes (9)
                    continue
            entry = (key, value, value.__class__)
            try:
                parts.append(cache[entry])
                continue
            except (KeyError, TypeError):  # not yet, or a list (unhashable): never cached
                pass
            kind = entry[2]
            part = self._pb_span(attributes=self._attributes({key: value})).SerializeToString()
            if part and (kind is int or kind is bool or (kind is str and len(value) <= self.CACHED_STR)):
                if len(cache) >= self.CACHE:  # (an int beyond int64 is left out, with the SDK's log line, each time)
                    cache.clear()
                cache[entry] = part
            parts.append(part)
        return b"".join(parts)

    def _key(self, key: str) -> bytes:
        """``KeyValue.key`` (1) holding ``key``, kept."""
        field = self._keys.get(key)
        if field is None:
            if len(self._keys) >= self.CACHE:
                self._keys.clear()
            field = self._keys[key] = _field(1, key.encode())
        return field


_FIXED32 = struct.Struct("<I").pack
_DOUBLE = struct.Struct("<BBBd").pack  # a tag, a length and a tag, and a double
_TIMES = struct.Struct("<BQBQ").pack  # a tag and a fixed64, twice
_IDS = struct.Struct(">BBQQBBQ").pack  # trace_id (1) and span_id (2): tag, length, the bytes
_CHILD_IDS = struct.Struct(">BBQQBBQBBQ").pack  # and parent_span_id (4)


def _varint(n: int) -> bytes:
    """``n`` (≥ 0) as a protobuf varint."""
    if n < 0x80:
        return bytes((n,))
    if n < 0x4000:  # a span's length: two bytes
        return bytes((n & 0x7F | 0x80, n >> 7))
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field: its tag, its length, ``payload``."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


@functools.lru_cache(maxsize=64)
def _trace_state(header: str) -> str:
    """``tracestate`` as the SDK sends it: parsed by its rules (an invalid one is sent empty), joined again."""
    from opentelemetry.trace import TraceState

    return ",".join(f"{key}={value}" for key, value in TraceState.from_header([header]).items())


def shutdown() -> None:
    """Export what is pending and turn tracing off."""
    global TRACER
    tracer, TRACER = TRACER, None
    if tracer is not None:
        tracer.shutdown()


def inject() -> tuple[tuple[str, str], ...]:
    """The current trace context as metadata pairs (empty when tracing is off or no span is current)."""
    span = _CURRENT.get() if TRACER is not None else None
    return () if span is None else span.metadata()


def extract(metadata: Iterable[tuple[str, Any]]) -> Parent | None:
    """The trace context that ``metadata`` (gRPC's invocation metadata) carries, or None (none, or not valid
    W3C trace context: the call then starts a trace of its own)."""
    return None if TRACER is None else _parent_of(metadata)


def _parent_of(metadata: Iterable[tuple[str, Any]]) -> Parent | None:
    """:func:`extract`, whether tracing is on or not (a :class:`_Served` span reads it after the call)."""
    header, state = None, ""
    for key, value in metadata:
        if key == "traceparent" and isinstance(value, str):
            header = value
        elif key == "tracestate" and isinstance(value, str):
            state = value[:512]
    if header is None:
        return None
    if len(header) == 55 and _VERSION_00.fullmatch(header):  # what every W3C tracer sends, read at once
        trace, span = header[3:35], header[36:52]
        if trace == _ZERO_TRACE or span == _ZERO_SPAN:
            return None
        return Parent(int(trace, 16), int(span, 16), header[54] in _SAMPLED, True, state)
    if len(header) > 512:
        return None
    match = _TRACEPARENT.fullmatch(header.strip().lower())
    if match is None:
        return None
    version, trace, span, flags, rest = match.groups()
    if version == "ff" or (version == "00" and rest) or trace == _ZERO_TRACE or span == _ZERO_SPAN:
        return None
    return Parent(int(trace, 16), int(span, 16), bool(int(flags, 16) & 1), True, state)


_VERSION_00 = re.compile(r"00-[0-9a-f]{32}-[0-9a-f]{16}-[0-9a-f]{2}")
_ZERO_TRACE, _ZERO_SPAN = "0" * 32, "0" * 16
_SAMPLED = frozenset("13579bdf")  # the flags' last hex digit when its lowest bit, sampled, is set


def current_ids() -> tuple[str, str]:
    """(trace id, span id) in hex of the current span; ("", "") when there is none or tracing is off."""
    span = _CURRENT.get() if TRACER is not None else None
    return span.ids() if span is not None else ("", "")
