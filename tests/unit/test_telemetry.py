"""Tracing off costs nothing and imports nothing; on, the engine makes one span per propagation and per
model evaluation; JSON log lines carry the current trace id."""

from __future__ import annotations

import json
import logging
import subprocess
import sys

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
def spans():
    from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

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
