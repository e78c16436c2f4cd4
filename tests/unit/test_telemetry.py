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
    assert line["message"] == "hello there" and line["trace_id"] == f"{span.get_span_context().trace_id:032x}"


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
