"""Tracing with OpenTelemetry, when the standard ``OTEL_*`` variables ask for it; nothing at all otherwise.

Off (the default) this module imports nothing of OpenTelemetry and :data:`TRACER` is None:
the engine and the clients test that one attribute and do no span work.  On, when

- ``OTEL_SDK_DISABLED`` is not ``true``, and
- ``OTEL_TRACES_EXPORTER`` names an exporter other than ``none`` (``otlp``, ``console``), or it is
  unset and ``OTEL_EXPORTER_OTLP_ENDPOINT`` or ``OTEL_EXPORTER_OTLP_TRACES_ENDPOINT`` is set,

:func:`configure` installs a tracer provider with a batching processor and the OTLP exporter over gRPC
(``opentelemetry-exporter-otlp-proto-grpc``, which reads its endpoint, headers, TLS and timeout from the
``OTEL_EXPORTER_OTLP_*`` variables itself).  The service name is ``OTEL_SERVICE_NAME`` if set, else the
one the server gives (``loom-solver``, ``loom-model-glass``).

Trace context travels as W3C ``traceparent`` (the propagators of ``OTEL_PROPAGATORS``, by default
tracecontext and baggage) in gRPC metadata: :func:`inject` gives the pairs to send, :func:`extract`
reads them back.  Plain Python: no gRPC here, so that the engine may use it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

#: The tracer when tracing is on, else None.  Read it at the point of use (``_telemetry.TRACER``).
TRACER: Any = None
_PROVIDER: Any = None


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
    Calling it again replaces the provider (the previous one is shut down, flushing what it holds).
    """
    global TRACER, _PROVIDER
    if exporter is None and not wanted():
        return False
    from opentelemetry.sdk.resources import Resource
    from opentelemetry.sdk.trace import TracerProvider
    from opentelemetry.sdk.trace.export import BatchSpanProcessor, SimpleSpanProcessor

    if exporter is None:
        exporter = _exporter_from_env()
    provider = TracerProvider(resource=Resource.create(
        {"service.name": os.environ.get("OTEL_SERVICE_NAME") or service_name}))
    provider.add_span_processor(SimpleSpanProcessor(exporter) if simple else BatchSpanProcessor(exporter))
    if _PROVIDER is not None:
        _PROVIDER.shutdown()
    _PROVIDER = provider
    TRACER = provider.get_tracer("loom")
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
    from opentelemetry.exporter.otlp.proto.grpc.trace_exporter import OTLPSpanExporter

    return OTLPSpanExporter()


def shutdown() -> None:
    """Export what is pending and turn tracing off."""
    global TRACER, _PROVIDER
    if _PROVIDER is not None:
        _PROVIDER.shutdown()
    TRACER = _PROVIDER = None


def inject() -> tuple[tuple[str, str], ...]:
    """The current trace context as metadata pairs (empty when tracing is off or no span is current)."""
    if TRACER is None:
        return ()
    from opentelemetry import propagate

    carrier: dict[str, str] = {}
    propagate.inject(carrier)
    return tuple(carrier.items())


def extract(metadata: Iterable[tuple[str, Any]]) -> Any:
    """The trace context that ``metadata`` (gRPC's invocation metadata) carries, or None."""
    if TRACER is None:
        return None
    carrier = {k: v for k, v in metadata if isinstance(v, str) and k in ("traceparent", "tracestate", "baggage")}
    if "traceparent" not in carrier:
        return None
    from opentelemetry import propagate

    return propagate.extract(carrier)


def current_ids() -> tuple[str, str]:
    """(trace id, span id) in hex of the current span; ("", "") when there is none or tracing is off."""
    if TRACER is None:
        return "", ""
    from opentelemetry import trace

    ctx = trace.get_current_span().get_span_context()
    if not ctx.is_valid:
        return "", ""
    return f"{ctx.trace_id:032x}", f"{ctx.span_id:016x}"
