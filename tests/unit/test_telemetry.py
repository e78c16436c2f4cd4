"""Tracing off costs nothing and imports nothing; on, the engine makes one span per propagation and per
model evaluation; JSON log lines carry the current trace id."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from typing import Any

import pytest

from loom import _telemetry


def test_off_by_default_and_importing_loom_loads_no_opentelemetry():
    code = ("import sys, loom, loom.solver, loom.client; from loom import _telemetry; "
            "print(_telemetry.TRACER is None, any(m.startswith('opentelemetry') for m in sys.modules))")
    env = {"PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.split() == ["True", "False"]


@pytest.mark.parametrize("env, on", [
    ({}, False),
    ({"OTEL_EXPORTER_OTLP_ENDPOINT": "http://x:4317"}, True),
    ({"OTEL_EXPORTER_OTLP_TRACES_ENDPOINT": "http://x:4317"}, True),
    ({"OTEL_EXPORTER_OTLP_ENDPOINT": "http://x:4317", "OTEL_SDK_DISABLED": "true"}, False),
    ({"OTEL_TRACES_EXPORTER": "none", "OTEL_EXPORTER_OTLP_ENDPOINT": "http://x:4317"}, False),
    ({"OTEL_TRACES_EXPORTER": "console"}, True),
])
def test_the_standard_variables_decide(env, on):
    assert _telemetry.wanted(env) is on


@pytest.fixture
def spans(monkeypatch):
    from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

    monkeypatch.delenv("LOOM_TRACE_HOST_SPANS", raising=False)  # the default, whatever the shell says

    exporter = InMemorySpanExporter()
    _telemetry.configure("test", exporter=exporter, simple=True)
    yield exporter
    _telemetry.shutdown()


def test_json_log_lines_carry_the_trace_id(spans):
    from loom.services._server import JsonFormatter

    record = logging.LogRecord("loom.test", logging.INFO, __file__, 1, "hello %s", ("there",), None)
    assert "trace_id" not in json.loads(JsonFormatter().format(record))
    with _telemetry.TRACER.start_as_current_span("work") as span:
        line = json.loads(JsonFormatter().format(record))
    assert line["message"] == "hello there" and line["trace_id"] == f"{span.trace_id:032x}"


def test_the_engine_makes_a_span_per_propagation_and_per_evaluation(spans, tmp_path):
    from test_solver import ROOT, engine

    e = engine(ROOT / "examples" / "pump" / "project.yaml", tmp_path)
    try:
        spans.clear()
        outcome = e.propagate({"pump.shutoff_head": 44.0})
        record = e.journal.revision(outcome.revision)
    finally:
        e.close()
    finished = spans.get_finished_spans()
    (root,) = [s for s in finished if s.name == "loom.propagate"]
    evaluations = [s for s in finished if s.name.startswith("loom.evaluate ")]
    assert root.attributes["loom.revision"] == outcome.revision
    assert {s.attributes["loom.model"] for s in evaluations} == {"pump", "pipe"}
    assert all(s.parent.span_id == root.context.span_id and s.context.trace_id == root.context.trace_id
               for s in evaluations)
    assert len(evaluations) == sum(n for _, n in outcome.timings.values())
    # the journal has each model's start offset, inside the propagation
    assert all(t.start is not None and 0 <= t.start <= outcome.seconds for t in record.timings)


def test_a_journal_without_start_offsets_gains_the_table_and_reads_as_before(tmp_path):
    import sqlite3

    from loom.journal import Journal

    path = tmp_path / "old.sqlite3"
    j = Journal(path)
    j.commit(changes=[("a.x", None, 1.0, "")], timings={"a": (0.5, 2)}, starts={"a": 0.1})
    j.close()
    with sqlite3.connect(path) as conn:  # as a journal written before the table existed
        conn.execute("DROP TRIGGER timing_starts_no_update")
        conn.execute("DROP TRIGGER timing_starts_no_delete")
        conn.execute("DROP TABLE timing_starts")
    j = Journal(path)
    try:
        assert j.revision(1).timings[0].start is None and j.revision(1).timings[0].seconds == 0.5
        j.commit(changes=[("a.x", 1.0, 2.0, "")], timings={"a": (0.25, 1)}, starts={"a": 0.0})
        assert j.revision(2).timings[0].start == 0.0
    finally:
        j.close()


def test_the_waterfall_orders_by_start_and_keeps_revisions_without_offsets():
    from datetime import datetime

    from loom.cli._trace import BAR, bar, waterfall
    from loom.client import Revision

    rev = Revision(3, datetime(2026, 1, 1), "cli", "", {}, [], {"b": 0.2, "a": 0.1, "c": 0.05}, 0,
                   evaluations={"a": 1, "b": 3, "c": 1}, starts={"a": 0.0, "b": 0.1})
    rows = waterfall(rev)
    assert [r["model"] for r in rows] == ["a", "b", "c"] and rows[1]["evaluations"] == 3 and rows[2]["start"] is None
    assert bar(0.0, 0.1, 0.3).startswith("█") and len(bar(0.1, 0.2, 0.3)) <= BAR and bar(None, 0.05, 0.3) == ""


# -- the spans Loom makes itself (W3C trace context, sampling, batches) ------------------------------------------
W3C_TRACE = "4bf92f3577b34da6a3ce929d0e0e4736"
W3C_SPAN = "00f067aa0ba902b7"


@pytest.mark.parametrize("header, parent", [
    (f"00-{W3C_TRACE}-{W3C_SPAN}-01", (int(W3C_TRACE, 16), int(W3C_SPAN, 16), True)),
    (f"00-{W3C_TRACE}-{W3C_SPAN}-00", (int(W3C_TRACE, 16), int(W3C_SPAN, 16), False)),
    (f"00-{W3C_TRACE.upper()}-{W3C_SPAN}-01", (int(W3C_TRACE, 16), int(W3C_SPAN, 16), True)),
    # a later version may append fields: read what version 00 defines (W3C trace context, §3.2.4)
    (f"cc-{W3C_TRACE}-{W3C_SPAN}-09-what-the-future-holds", (int(W3C_TRACE, 16), int(W3C_SPAN, 16), True)),
    (f"ff-{W3C_TRACE}-{W3C_SPAN}-01", None),  # version ff is invalid
    (f"00-{'0' * 32}-{W3C_SPAN}-01", None),  # all-zero trace id
    (f"00-{W3C_TRACE}-{'0' * 16}-01", None),  # all-zero parent id
    (f"00-{W3C_TRACE}-{W3C_SPAN}-01-extra", None),  # version 00 has exactly four fields
    (f"00-{W3C_TRACE[:-1]}-{W3C_SPAN}-01", None),
    ("00-xyz", None),
    ("x" * 100_000, None),
])
def test_traceparent_is_read_as_the_w3c_recommendation_says(spans, header, parent):
    got = _telemetry.extract([("traceparent", header), ("user-agent", "grpc")])
    assert (got[:3] if got else None) == parent


def test_a_span_sends_its_own_ids_and_its_children_keep_the_trace(spans):
    incoming = _telemetry.extract([("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-01"), ("tracestate", "ven=a1")])
    with _telemetry.TRACER.start_span("serve", parent=incoming, kind="server") as server:
        ((key, header), (state_key, state)) = _telemetry.inject()
        with _telemetry.TRACER.start_span("child") as child:
            assert child.parent.span_id == server.span_id
    assert (key, state_key, state) == ("traceparent", "tracestate", "ven=a1")
    assert header == f"00-{W3C_TRACE}-{server.span_id:016x}-01"
    assert _telemetry.inject() == ()  # nothing is current outside the with
    finished = {s.name: s for s in spans.get_finished_spans()}
    assert finished["serve"].parent.span_id == int(W3C_SPAN, 16) and finished["serve"].parent.is_remote
    assert finished["child"].parent.span_id == server.span_id and not finished["child"].parent.is_remote
    assert {s.context.trace_id for s in finished.values()} == {int(W3C_TRACE, 16)}
    assert finished["serve"].kind.name == "SERVER" and finished["serve"].end_time >= finished["child"].end_time


class _Metadata:
    """A caller's metadata that counts how often it is read."""

    def __init__(self, *pairs: tuple[str, str]) -> None:
        self.pairs, self.reads = pairs, 0

    def __iter__(self):  # noqa: ANN204
        self.reads += 1
        return iter(self.pairs)


@pytest.mark.parametrize("asked_in_the_call", [False, True])
def test_a_server_span_reads_the_callers_context_after_the_call_unless_asked_and_the_ids_are_one(asked_in_the_call):
    """A server's span keeps the caller's metadata and reads the trace context from it when first needed: by
    the export thread after the call (nothing of it on the call's path), or in the call, by a child span or a
    log line.  Either way the exported span continues the caller's trace, and what the call saw is what left."""
    from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

    exporter = InMemorySpanExporter()
    tracer = _telemetry.Tracer("host", exporter, env={"OTEL_BSP_SCHEDULE_DELAY": "600000"})
    _telemetry.TRACER = tracer
    try:
        caller = _Metadata(("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-01"), ("tracestate", "ven=a1"),
                           ("user-agent", "grpc-python"))
        fixed = _telemetry.types.MappingProxyType({"rpc.method": "EvaluateModel"})
        seen = {}
        with tracer.server_span("ModelServicer/EvaluateModel", caller, fixed) as served:
            if asked_in_the_call:
                seen["ids"] = _telemetry.current_ids()
                seen["sent"] = _telemetry.inject()
                with tracer.start_span("child"):
                    pass
        assert caller.reads == (1 if asked_in_the_call else 0)  # not read on the call's path unless asked
        assert tracer.flush()
        assert caller.reads == 1
    finally:
        _telemetry.TRACER = None
        tracer.shutdown()
    finished = {s.name: s for s in exporter.get_finished_spans()}
    server = finished["ModelServicer/EvaluateModel"]
    assert server.kind.name == "SERVER" and server.attributes["rpc.method"] == "EvaluateModel"
    assert server.context.trace_id == int(W3C_TRACE, 16) and server.context.span_id == served.span_id
    assert server.parent.span_id == int(W3C_SPAN, 16) and server.parent.is_remote
    assert dict(server.context.trace_state) == {"ven": "a1"}
    assert server.start_time <= server.end_time
    if asked_in_the_call:
        span_hex = f"{server.context.span_id:016x}"
        assert seen["ids"] == (W3C_TRACE, span_hex)
        assert seen["sent"] == (("traceparent", f"00-{W3C_TRACE}-{span_hex}-01"), ("tracestate", "ven=a1"))
        assert finished["child"].parent.span_id == server.context.span_id
    else:
        assert set(finished) == {"ModelServicer/EvaluateModel"}


@pytest.mark.parametrize("metadata, exported", [
    ((("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-00"),), False),  # the caller did not sample it
    ((("traceparent", "00-not-a-context"),), True),  # not W3C: a trace of its own, sampled as a root
    ((("user-agent", "grpc-go"),), True),  # no context: a root
])
def test_a_server_spans_sampling_is_the_callers_or_its_own_as_a_root(spans, metadata, exported):
    fixed = _telemetry.types.MappingProxyType({})
    with _telemetry.TRACER.server_span("S/M", metadata, fixed) as served:
        pass
    got = spans.get_finished_spans()
    assert len(got) == (1 if exported else 0)
    if exported:
        assert got[0].parent is None and got[0].context.trace_id == served.trace_id != int(W3C_TRACE, 16)
    else:
        assert served.trace_id == int(W3C_TRACE, 16) and not served.sampled


def test_an_unsampled_parent_makes_unsampled_children_that_say_so_and_are_not_exported(spans):
    incoming = _telemetry.extract([("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-00")])
    with _telemetry.TRACER.start_span("serve", parent=incoming) as span:
        assert _telemetry.inject() == (("traceparent", f"00-{W3C_TRACE}-{span.span_id:016x}-00"),)
    assert spans.get_finished_spans() == ()


def test_a_failure_is_the_span_status_and_an_exception_event(spans):
    with pytest.raises(KeyError), _telemetry.TRACER.start_span("work"):
        raise KeyError("glass.nothing")
    (span,) = spans.get_finished_spans()
    assert span.status.status_code.name == "ERROR" and "glass.nothing" in span.status.description
    assert span.events[0].name == "exception" and span.events[0].attributes["exception.type"] == "KeyError"


@pytest.mark.parametrize("sampler, arg, share", [
    ("always_on", "", 1.0), ("always_off", "", 0.0), ("parentbased_always_on", "", 1.0),
    ("parentbased_traceidratio", "0.25", 0.25), ("traceidratio", "0.5", 0.5),
])
def test_root_sampling_follows_otel_traces_sampler(sampler, arg, share):
    s = _telemetry._Sampler(sampler, arg)
    # trace ids whose lower 64 bits step evenly through [0, 2**64): the share sampled is the ratio, exactly
    n = 1000
    ids = [(7 << 64) | (k * (1 << 64) // n) for k in range(n)]
    assert sum(s.sampled(t, None) for t in ids) == round(share * n)


def test_a_bad_sampler_is_refused_by_name():
    with pytest.raises(ValueError, match="OTEL_TRACES_SAMPLER='sometimes'"):
        _telemetry._Sampler("sometimes", "")
    with pytest.raises(ValueError, match="OTEL_TRACES_SAMPLER_ARG='2'"):
        _telemetry._Sampler("traceidratio", "2")


def test_batches_leave_on_their_thread_and_shutdown_exports_the_rest():
    from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

    exporter = InMemorySpanExporter()
    batches: list[int] = []
    export = exporter.export
    exporter.export = lambda spans: (batches.append(len(spans)), export(spans))[1]
    env = {"OTEL_BSP_SCHEDULE_DELAY": "600000", "OTEL_BSP_MAX_EXPORT_BATCH_SIZE": "4", "OTEL_SERVICE_NAME": "b"}
    tracer = _telemetry.Tracer("batch", exporter, env=env)
    for k in range(10):
        tracer.start_span(f"s{k}").end()
    tracer.shutdown()
    names = [s.name for s in exporter.get_finished_spans()]
    assert sorted(names) == sorted(f"s{k}" for k in range(10)) and max(batches) <= 4
    assert {s.resource.attributes["service.name"] for s in exporter.get_finished_spans()} == {"b"}


def test_a_full_queue_drops_spans_and_never_blocks_the_traced_code():
    from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

    exporter = InMemorySpanExporter()
    env = {"OTEL_BSP_SCHEDULE_DELAY": "600000", "OTEL_BSP_MAX_EXPORT_BATCH_SIZE": "1000",
           "OTEL_BSP_MAX_QUEUE_SIZE": "1000"}
    tracer = _telemetry.Tracer("full", exporter, env=env)
    tracer.batch = 10**6  # never woken by size: the queue only fills
    for k in range(1500):
        tracer.start_span(f"s{k}").end()
    assert tracer.dropped == 500
    tracer.shutdown()
    assert len(exporter.get_finished_spans()) == 1000


# -- OTLP straight from the records (what a collector receives) --------------------------------------------------
TRACE_SERVICE = "opentelemetry.proto.collector.trace.v1.TraceService"


class Receiver:
    """An OTLP/gRPC trace endpoint on loopback that keeps each Export's request as the bytes that came over the
    wire (no deserializer: the test reads them with opentelemetry-proto's classes) and its metadata.
    ``fail_first``: answer that many calls UNAVAILABLE first, as a collector that is restarting."""

    def __init__(self, fail_first: int = 0) -> None:
        import queue
        from concurrent import futures

        import grpc

        self.calls: queue.Queue = queue.Queue()
        self.fail_first = fail_first

        def export(raw: bytes, context):  # noqa: ANN001
            self.calls.put((raw, dict(context.invocation_metadata())))
            if self.fail_first > 0:
                self.fail_first -= 1
                context.abort(grpc.StatusCode.UNAVAILABLE, "restarting")
            return b""  # an empty ExportTraceServiceResponse

        handler = grpc.method_handlers_generic_handler(TRACE_SERVICE, {"Export": grpc.unary_unary_rpc_method_handler(export)})
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=2), handlers=[handler])
        self.port = self.server.add_insecure_port("127.0.0.1:0")
        self.server.start()

    def next(self) -> tuple[Any, dict[str, str]]:
        """The next Export call's request, parsed from its bytes, and its metadata (waits up to 30 s)."""
        from opentelemetry.proto.collector.trace.v1.trace_service_pb2 import ExportTraceServiceRequest

        raw, metadata = self.calls.get(timeout=30)
        return ExportTraceServiceRequest.FromString(raw), metadata


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.server.stop(0)


def any_value(value) -> Any:  # noqa: ANN001
    """An OTLP AnyValue as Python: the reader side, written from the .proto, not from Loom's encoder."""
    which = value.WhichOneof("value")
    if which is None:
        return None
    if which == "array_value":
        return [any_value(v) for v in value.array_value.values]
    if which == "kvlist_value":
        return {kv.key: any_value(kv.value) for kv in value.kvlist_value.values}
    return getattr(value, which)


def attributes(pb_attributes) -> dict[str, Any]:  # noqa: ANN001
    return {kv.key: any_value(kv.value) for kv in pb_attributes}


def some_records(tracer: _telemetry.Tracer) -> list[_telemetry.Span]:
    """A small trace as Loom makes one: a root with every attribute type, a client child, a server span under a
    remote parent with tracestate, and a failure."""
    records = []
    root = tracer.start_span("loom.propagate", parent=None, attributes={
        "loom.base_revision": 3, "loom.dry_run": False, "loom.changes": 2, "loom.inputs": ["a.x", "b.y"],
        "loom.message": "door: pillar ×1.4", "loom.ratio": 0.25, "loom.delta": -7, "loom.big": 2**62,
        "loom.none": None, "loom.blob": b"\x00\xff", "loom.map": {"k": 1, "s": "v"}, "loom.tuple": (1.5, 2.5)})
    with root:
        shared = {"loom.model": "form", "loom.loop": "", "loom.cache_hit": False}  # as the engine shares them
        for iteration in range(2):
            with tracer.start_span("loom.evaluate form", kind="client", attributes={"loom.iteration": iteration},
                                   fixed=shared) as client:
                client.set_attribute("loom.request_bytes", 120 + iteration)
            records.append(client)
        with tracer.start_span("loom.evaluate form", kind="client", fixed=shared) as again:
            again.set_attribute("loom.loop", "form -> cost")  # a shared attribute set on the span: the span's wins
        records.append(again)
        with tracer.server_span("ModelServicer/EvaluateModel", [
                ("traceparent", client.traceparent()), ("tracestate", "ven=a1,other=b2")],
                {"rpc.system": "grpc", "rpc.method": "EvaluateModel", "loom.model": "form"}) as server:
            pass
        records.append(server)
        with pytest.raises(ValueError), tracer.start_span("loom.evaluate cost", kind="client") as failed:
            raise ValueError("glass.thickness: 2 m is above the maximum 12 mm")
        records.append(failed)
        root.set_attribute("loom.revision", 4)
    records.append(root)
    return records


def test_otlp_is_encoded_from_the_records_and_sent_as_they_say(receiver, monkeypatch):
    import loom
    from opentelemetry.proto.trace.v1.trace_pb2 import Span as PbSpan
    from opentelemetry.proto.trace.v1.trace_pb2 import Status
    from opentelemetry.sdk.version import __version__ as sdk_version

    monkeypatch.setenv("OTEL_EXPORTER_OTLP_ENDPOINT", f"http://127.0.0.1:{receiver.port}")
    monkeypatch.setenv("OTEL_EXPORTER_OTLP_HEADERS", "x-loom-test=abc,x-tenant=door%20team")
    monkeypatch.setenv("OTEL_EXPORTER_OTLP_COMPRESSION", "gzip")
    monkeypatch.setenv("OTEL_RESOURCE_ATTRIBUTES", "deployment.environment=test,loom.site=lab")
    monkeypatch.setenv("OTEL_BSP_SCHEDULE_DELAY", "600000")  # one batch, at shutdown
    assert _telemetry.configure("loom-test")
    tracer = _telemetry.TRACER
    assert tracer.encoder is not None  # the OTLP exporter takes requests made straight from the records
    records = some_records(tracer)
    _telemetry.shutdown()

    request, metadata = receiver.next()
    assert metadata["x-loom-test"] == "abc" and metadata["x-tenant"] == "door team"
    (resource_spans,) = request.resource_spans
    resource = attributes(resource_spans.resource.attributes)
    assert {k: resource[k] for k in ("service.name", "deployment.environment", "loom.site", "telemetry.sdk.language",
                                     "telemetry.sdk.name", "telemetry.sdk.version")} == {
        "service.name": "loom-test", "deployment.environment": "test", "loom.site": "lab",
        "telemetry.sdk.language": "python", "telemetry.sdk.name": "opentelemetry", "telemetry.sdk.version": sdk_version}
    assert resource == dict(tracer.resource.attributes)
    (scope_spans,) = resource_spans.scope_spans
    assert (scope_spans.scope.name, scope_spans.scope.version) == ("loom", loom.__version__)
    got = {pb.span_id: pb for pb in scope_spans.spans}
    assert len(got) == len(records) == 6
    kinds = {"client": PbSpan.SPAN_KIND_CLIENT, "server": PbSpan.SPAN_KIND_SERVER, "internal": PbSpan.SPAN_KIND_INTERNAL}
    for record in records:
        pb = got[record.span_id.to_bytes(8, "big")]
        assert pb.trace_id == record.trace_id.to_bytes(16, "big") and pb.name == record.name
        assert pb.parent_span_id == (record.parent.span_id.to_bytes(8, "big") if record.parent else b"")
        assert pb.kind == kinds[record.kind]
        assert (pb.start_time_unix_nano, pb.end_time_unix_nano) == (record.start_ns, record.end_ns)
        expected = {k: list(v) if isinstance(v, tuple) else v for k, v in record.all_attributes().items()}
        assert attributes(pb.attributes) == expected
        remote = record.parent is not None and record.parent.remote
        assert pb.flags == 0x100 | (0x200 if remote else 0)  # SPAN_FLAGS_CONTEXT_HAS_IS_REMOTE, _IS_REMOTE
        assert pb.trace_state == record.tracestate
        assert pb.HasField("status") and not pb.links
        if record.error is None:
            assert (pb.status.code, pb.status.message, len(pb.events)) == (Status.STATUS_CODE_UNSET, "", 0)
        else:
            assert pb.status.code == Status.STATUS_CODE_ERROR and pb.status.message == f"ValueError: {record.error}"
            (event,) = pb.events
            assert (event.name, event.time_unix_nano) == ("exception", record.end_ns)
            assert attributes(event.attributes) == {"exception.type": "ValueError", "exception.message": str(record.error)}
    root = got[records[-1].span_id.to_bytes(8, "big")]
    assert attributes(root.attributes)["loom.revision"] == 4 and not root.parent_span_id
    assert got[records[3].span_id.to_bytes(8, "big")].trace_state == "ven=a1,other=b2"
    assert attributes(got[records[2].span_id.to_bytes(8, "big")].attributes) == {
        "loom.model": "form", "loom.loop": "form -> cost", "loom.cache_hit": False}


class Requests:
    """An exporter that keeps the requests it is given (the seam the OTLP exporter has)."""

    takes_otlp_requests = True

    def __init__(self) -> None:
        self.requests: list = []

    def export(self, request) -> None:  # noqa: ANN001
        self.requests.append(request)

    def shutdown(self) -> None:
        pass


def test_the_request_is_what_the_sdk_made_of_the_same_spans(monkeypatch):
    """The collector receives what it received when the SDK's ReadableSpans were built and translated."""
    from opentelemetry.exporter.otlp.proto.common.trace_encoder import encode_spans

    monkeypatch.setenv("OTEL_RESOURCE_ATTRIBUTES", "deployment.environment=test")
    tracer = _telemetry.Tracer("loom-test", Requests(), simple=True)
    records = some_records(tracer)
    direct = tracer.encoder.request(records)
    via_sdk = encode_spans([tracer._readable(r) for r in records])
    assert direct == via_sdk and direct.SerializeToString() == via_sdk.SerializeToString()
    assert len(tracer.exporter.requests) == len(records)  # simple: one request a span, as each ended
    tracer.shutdown()


def test_cached_attribute_values_encode_as_uncached_ones_do(caplog, monkeypatch):
    """Values equal in Python but not in OTLP (True, 1, 1.0; 0.0 and -0.0), long strings, more values than the
    cache holds, and values the SDK cannot encode (left out with a log line, the rest kept) — twice each, so the
    second pass is read from the cache."""
    from opentelemetry.exporter.otlp.proto.common.trace_encoder import encode_spans

    tracer = _telemetry.Tracer("loom-test", Requests(), simple=True)
    tracer.encoder.CACHE = 8
    values = [True, 1, 1.0, "1", 0.0, -0.0, False, 0, "", "x" * 1000, 2**70, object(), -(2**63), float("inf"),
              5e-324, 1e-9] + list(range(20))
    records = []
    for _ in range(2):
        for k, v in enumerate(values):
            span = tracer.start_span("s", parent=None, attributes={"v": v, f"k{k % 3}": k})
            span.end_ns = span.start_ns + 1  # ended by hand: kept here, not exported
            records.append(span)
    with caplog.at_level(logging.ERROR):
        direct = tracer.encoder.request(records)
    assert direct == encode_spans([tracer._readable(r) for r in records])
    pb = direct.resource_spans[0].scope_spans[0].spans
    assert [attributes(s.attributes).get("v", "left out") for s in pb[:6]] == [True, 1, 1.0, "1", 0.0, -0.0]
    assert [str(attributes(s.attributes)["v"]) for s in pb[4:6]] == ["0.0", "-0.0"]
    assert attributes(pb[10].attributes) == {"k1": 10} and "Failed to encode key v" in caplog.text
    assert [attributes(s.attributes)["v"] for s in pb[13:16]] == [float("inf"), 5e-324, 1e-9]
    assert tracer.encoder.serialized(records) == encode_spans([tracer._readable(r) for r in records]).SerializeToString()
    # floats the fast path leaves to the SDK (a key that is not a non-empty str, or will not encode), and NaN,
    # which no message compares equal: the bytes are the SDK's
    odd = [tracer.start_span("s", parent=None, attributes=a) for a in (
        {"v": float("nan")}, {"": 1.5, "w": 2.5}, {"\ud800": 1.5, "w": 2.5})]
    for span in odd:
        span.end_ns = span.start_ns + 1
    # (the SDK's log line would carry the lone surrogate, which pytest-xdist cannot send back from its worker)
    monkeypatch.setattr(logging.getLogger("opentelemetry.exporter.otlp.proto.common._internal"), "disabled", True)
    assert tracer.encoder.serialized(odd) == encode_spans([tracer._readable(r) for r in odd]).SerializeToString()
    assert [attributes(s.attributes) for s in tracer.encoder.request(odd).resource_spans[0].scope_spans[0].spans][1:] \
        == [{"": 1.5, "w": 2.5}, {"w": 2.5}]  # an empty key is kept, one that will not encode left out


def test_a_collector_that_is_restarting_gets_the_same_request_again():
    """The SDK exporter's retry (UNAVAILABLE, then back-off) sends the request encoded once, whole."""
    receiver = Receiver(fail_first=1)
    try:
        exporter = _telemetry._otlp_exporter(endpoint=f"127.0.0.1:{receiver.port}", insecure=True)
        tracer = _telemetry.Tracer("loom-test", exporter, env={"OTEL_BSP_SCHEDULE_DELAY": "600000"})
        records = some_records(tracer)
        tracer.shutdown()
        first, _ = receiver.next()
        again, _ = receiver.next()
        assert first == again and {s.span_id for s in first.resource_spans[0].scope_spans[0].spans} == {
            r.span_id.to_bytes(8, "big") for r in records}
        assert receiver.calls.empty()
    finally:
        receiver.server.stop(0)


@pytest.mark.parametrize("n", [0, 1, 127, 128, 300, 16383, 16384, 2**21 - 1, 2**21, 2**35 + 7, 2**63 - 1, 2**64 - 1])
def test_the_wire_encoders_varints_and_fields_are_protobufs(n):
    """The encoder writes lengths and tags itself: each as protobuf's own encoder writes it."""
    from google.protobuf.internal import encoder as pb_encoder
    from opentelemetry.proto.common.v1.common_pb2 import AnyValue

    expected = bytearray()
    pb_encoder._EncodeVarint(expected.extend, n)
    assert _telemetry._varint(n) == bytes(expected)
    payload = b"\x00" * (n % 20_000)  # a field of every length class up to three length bytes
    assert _telemetry._field(7, payload) == AnyValue(bytes_value=payload).SerializeToString()


class _Context:
    """What a servicer method sees of gRPC's context: the caller's metadata."""

    def __init__(self, metadata) -> None:  # noqa: ANN001
        self.metadata = metadata

    def invocation_metadata(self):  # noqa: ANN201
        return self.metadata


def test_a_served_call_is_a_server_span_current_in_each_step_of_its_stream_and_in_its_unary_code(spans):
    """services/_rpc.py's wrapping: the caller's trace continued, the span current while the method's code runs
    (a stream's steps resumed from two threads in turn), nothing of it left in the thread between steps."""
    import threading

    from loom._exceptions import LoomError
    from loom.services._rpc import rpc
    from loom.v1 import model_pb2

    seen = []

    class Servicer:
        name = "form"

        @rpc
        def Watch(self, request, context):  # noqa: N802, ANN001, ANN202
            for k in range(4):
                seen.append(_telemetry.current())
                yield model_pb2.DescribeModelResponse()
                if k == 2 and request.outputs:
                    raise LoomError("form.b_pillar_scale: 2.1 is above the maximum 2.0")

        @rpc
        def Evaluate(self, request, context):  # noqa: N802, ANN001, ANN202
            seen.append(_telemetry.current())
            if request.outputs == ["x"]:
                raise LoomError("form.b_pillar_scale: 2.2 is above the maximum 2.0")
            return model_pb2.EvaluateModelResponse()

    caller = f"00-{W3C_TRACE}-{W3C_SPAN}-01"
    context = _Context((("traceparent", caller), ("user-agent", "grpc")))
    steps = Servicer().Watch(model_pb2.EvaluateModelRequest(), context)
    for k in range(5):  # four items and the end, each step from another thread than the one before
        box = []
        worker = threading.Thread(target=lambda: box.append(next(steps, None)))
        worker.start()
        worker.join()
        assert _telemetry.current() is None  # this thread never had it
        assert (box[0] is None) == (k == 4)
    served = seen[0]
    assert seen == [served] * 4 and served.kind == "server" and served.end_ns
    assert (served.trace_id, served.parent.span_id, served.parent.remote) == (int(W3C_TRACE, 16), int(W3C_SPAN, 16), True)
    (exported,) = [s for s in spans.get_finished_spans() if s.name == "Servicer/Watch"]
    assert exported.attributes["loom.model"] == "form" and exported.attributes["rpc.method"] == "Watch"
    assert exported.attributes["loom.request_bytes"] == 0

    Servicer().Evaluate(model_pb2.EvaluateModelRequest(outputs=["b_pillar_scale"]), context)
    (unary,) = [s for s in spans.get_finished_spans() if s.name == "Servicer/Evaluate"]
    assert seen[-1].span_id == unary.context.span_id and _telemetry.current() is None
    request_bytes = len(model_pb2.EvaluateModelRequest(outputs=["b_pillar_scale"]).SerializeToString())
    assert unary.attributes["loom.request_bytes"] == request_bytes and unary.attributes["loom.response_bytes"] == 0

    class Aborted(Exception):
        pass

    class Failing:
        def abort_with_status(self, status):  # noqa: ANN001, ANN201
            raise Aborted(status.details)

        invocation_metadata = context.invocation_metadata

    with pytest.raises(Aborted, match="above the maximum"):
        list(Servicer().Watch(model_pb2.EvaluateModelRequest(outputs=["x"]), Failing()))
    failed = [s for s in spans.get_finished_spans() if s.name == "Servicer/Watch"][-1]
    assert not failed.status.is_ok and "above the maximum" in failed.status.description
    with pytest.raises(Aborted, match="2.2 is above the maximum"):  # a unary call's failure: its span's too
        Servicer().Evaluate(model_pb2.EvaluateModelRequest(outputs=["x"]), Failing())
    failed = [s for s in spans.get_finished_spans() if s.name == "Servicer/Evaluate"][-1]
    assert not failed.status.is_ok and "2.2 is above the maximum" in failed.status.description
    assert "loom.response_bytes" not in failed.attributes and _telemetry.current() is None


@pytest.mark.parametrize("host_spans", [False, True])
def test_a_hop_carries_the_callers_context_and_is_a_span_of_its_own_only_if_asked(host_spans):
    """``@rpc(hop=True)``, a model host's EvaluateModel: traced, the caller's context is current while the call
    runs — a log line names the caller's trace, a call made in it sends the context on, a span started in it
    continues the caller's trace — and the host records a span of the call itself only with
    LOOM_TRACE_HOST_SPANS=true.  Without, the metadata is not even read unless the call asks."""
    from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

    from loom.services._rpc import rpc
    from loom.v1 import model_pb2

    seen: list[dict[str, Any]] = []

    class Servicer:
        name = "form"

        @rpc(hop=True)
        def EvaluateModel(self, request, context):  # noqa: N802, ANN001, ANN202
            if request.outputs:  # asks for the context
                _telemetry.current().set_attribute("model.note", "the model's code may set one, span or not")
                with _telemetry.TRACER.start_span("inside") as inside:
                    pass
                seen.append({"ids": _telemetry.current_ids(), "sent": _telemetry.inject(), "inside": inside})
            return model_pb2.EvaluateModelResponse()

    exporter = InMemorySpanExporter()
    env = {"LOOM_TRACE_HOST_SPANS": "true"} if host_spans else {"LOOM_TRACE_HOST_SPANS": "false"}
    tracer = _telemetry.Tracer("host", exporter, simple=True, env=env)
    _telemetry.TRACER = tracer
    asking = model_pb2.EvaluateModelRequest(outputs=["area"])
    try:
        quiet = _Metadata(("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-01"))
        Servicer().EvaluateModel(model_pb2.EvaluateModelRequest(), _Context(quiet))
        caller = _Metadata(("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-01"), ("tracestate", "ven=a1"))
        Servicer().EvaluateModel(asking, _Context(caller))
        Servicer().EvaluateModel(asking, _Context((("user-agent", "grpc-go"),)))  # no context: a trace of its own
        assert _telemetry.current() is None
    finally:
        _telemetry.TRACER = None
        tracer.shutdown()
    finished = exporter.get_finished_spans()
    served = [s for s in finished if s.name == "Servicer/EvaluateModel"]
    with_context, without = seen
    inside = next(s for s in finished if s.context.span_id == with_context["inside"].span_id)
    assert inside.context.trace_id == int(W3C_TRACE, 16) and dict(inside.context.trace_state) == {"ven": "a1"}
    if not host_spans:
        assert served == [] and quiet.reads == 0  # nothing recorded, nothing read on the quiet call's path
        assert with_context["ids"] == (W3C_TRACE, W3C_SPAN)  # the log lines name the caller's span
        assert with_context["sent"] == (("traceparent", f"00-{W3C_TRACE}-{W3C_SPAN}-01"), ("tracestate", "ven=a1"))
        assert inside.parent.span_id == int(W3C_SPAN, 16) and inside.parent.is_remote
        assert without["ids"] == ("", "") and without["sent"] == ()
        assert without["inside"].parent is None and without["inside"].trace_id != int(W3C_TRACE, 16)
    else:
        assert len(served) == 3 and quiet.reads == 1
        server = next(s for s in served if s.context.span_id == inside.parent.span_id)
        assert server.parent.span_id == int(W3C_SPAN, 16) and server.parent.is_remote
        assert with_context["ids"] == (W3C_TRACE, f"{server.context.span_id:016x}")
        assert without["ids"][0] == f"{without['inside'].trace_id:032x}" != W3C_TRACE


def test_over_real_grpc_a_models_log_line_names_the_callers_span_and_the_host_records_none(spans):
    """A model host and a model client in this process, talking gRPC on loopback: the JSON line the model
    logs while it evaluates names the trace and the span of the evaluation that called it (the context
    crossed the wire in the metadata), the evaluation's span has the host's time, and the host exported no
    span of the call (LOOM_TRACE_HOST_SPANS unset)."""
    from loom.client import GrpcModelClient
    from loom.function import func_model
    from loom.services._server import JsonFormatter
    from loom.services.model_host import build_server

    lines: list[dict[str, Any]] = []

    class Lines(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:  # formatted as it is logged, in the host's thread
            lines.append(json.loads(JsonFormatter().format(record)))

    logger = logging.getLogger("loom.test.double")

    def double(x: float = 0.0) -> float:
        """y = 2 x."""
        logger.warning("doubling %s", x)
        return 2 * x

    handler = Lines()
    logger.addHandler(handler)
    served = build_server(func_model(double, name="Double").input("x").output("y").build()(), name="double")
    served.server.start()
    client = GrpcModelClient(f"127.0.0.1:{served.port}", name="double")
    try:
        client.describe()
        with _telemetry.TRACER.start_span("loom.evaluate double", kind="client") as span:
            assert client.evaluate({"x": 1.5}) == {"y": 3.0}
    finally:
        client.close()
        served.server.stop(0)
        logger.removeHandler(handler)
    (line,) = lines
    assert line["message"] == "doubling 1.5"
    assert (line["trace_id"], line["span_id"]) == (f"{span.trace_id:032x}", f"{span.span_id:016x}")
    names = [s.name for s in spans.get_finished_spans()]
    assert "loom.evaluate double" in names and "ModelServicer/EvaluateModel" not in names
    assert 0 < span.attributes["loom.compute_seconds"] * 1e9 <= span.end_ns - span.start_ns


def test_a_hop_under_an_unsampled_caller_sends_it_on_unsampled_and_a_failing_one_leaves_no_context(spans):
    from loom._exceptions import LoomError
    from loom.services._rpc import rpc
    from loom.v1 import model_pb2

    seen = []

    class Servicer:
        @rpc(hop=True)
        def EvaluateModel(self, request, context):  # noqa: N802, ANN001, ANN202
            carried, sent = _telemetry.current(), _telemetry.inject()
            with _telemetry.TRACER.start_span("inside") as inside:
                pass
            seen.append((sent, carried.sampled, inside.sampled, carried.trace_id, carried.span_id))
            if request.outputs:
                raise LoomError("form.b_pillar_scale: 2.2 is above the maximum 2.0")
            return model_pb2.EvaluateModelResponse()

    class Aborted(Exception):
        pass

    class Failing(_Context):
        def abort_with_status(self, status):  # noqa: ANN001, ANN201
            raise Aborted(status.details)

    unsampled = f"00-{W3C_TRACE}-{W3C_SPAN}-00"
    Servicer().EvaluateModel(model_pb2.EvaluateModelRequest(), _Context((("traceparent", unsampled),)))
    with pytest.raises(Aborted, match="2.2 is above the maximum"):
        Servicer().EvaluateModel(model_pb2.EvaluateModelRequest(outputs=["x"]), Failing((("traceparent", unsampled),)))
    assert _telemetry.current() is None  # the failed call's context is gone too
    assert seen == [((("traceparent", unsampled),), False, False, int(W3C_TRACE, 16), int(W3C_SPAN, 16))] * 2
    assert spans.get_finished_spans() == ()  # nothing sampled, nothing exported


def test_a_hop_is_unary_and_the_host_spans_setting_is_true_or_false():
    from loom.services._rpc import rpc

    with pytest.raises(TypeError, match=r"@rpc\(hop=True\) Watch: a hop is a unary call"):
        class Servicer:
            @rpc(hop=True)
            def Watch(self, request, context):  # noqa: N802, ANN001, ANN202
                yield request
    with pytest.raises(ValueError, match="LOOM_TRACE_HOST_SPANS='sometimes': true or false"):
        _telemetry.Tracer("host", exporter=None, simple=True, env={"LOOM_TRACE_HOST_SPANS": "sometimes"})


def test_a_traced_model_call_counts_the_bytes_on_the_wire_and_names_the_model_when_they_do_not_parse(spans):
    """Traced, the model client serializes the request and parses the answer itself (the sizes are those
    bytes); an answer that is not an EvaluateModelResponse is the model's invalid reply, as it is untraced."""
    from concurrent import futures

    import grpc
    from google.protobuf import duration_pb2

    from loom._exceptions import InvalidReply, LoomError
    from loom.client import GrpcModelClient
    from loom.v1 import model_pb2, parameter_pb2

    answer = model_pb2.EvaluateModelResponse(outputs={"area": parameter_pb2.Value(real=1.25)},
                                             compute_duration=duration_pb2.Duration(seconds=2, nanos=123_456_789))
    replies = [answer.SerializeToString(), b"\xff\xff\xff\xff"]

    def evaluate(request: bytes, context) -> bytes:  # noqa: ANN001
        return replies.pop(0)

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler("loom.v1.ModelService", {
        "EvaluateModel": grpc.unary_unary_rpc_method_handler(evaluate)}),))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    client = GrpcModelClient(f"127.0.0.1:{port}", name="form")
    request = model_pb2.EvaluateModelRequest(outputs=["area"])
    try:
        with _telemetry.TRACER.start_span("loom.evaluate form", kind="client") as span:
            assert client._call("EvaluateModel", request, 10) == answer
        assert (span.attributes["loom.request_bytes"], span.attributes["loom.response_bytes"]) == \
            (len(request.SerializeToString()), len(answer.SerializeToString()))
        assert span.attributes["loom.compute_seconds"] == pytest.approx(2.123456789, abs=1e-12)  # 2 s 123456789 ns
        with _telemetry.TRACER.start_span("loom.evaluate form", kind="client"), \
                pytest.raises(InvalidReply, match=rf"^form: its answer to EvaluateModel is not .* at 127\.0\.0\.1:{port}$"):
            client._call("EvaluateModel", request, 10)
        replies.append(b"\xff\xff\xff\xff")
        with pytest.raises(LoomError, match="form"):  # untraced, gRPC's own deserializer refuses it
            client._call("EvaluateModel", request, 10)
    finally:
        client.close()
        server.stop(0)
