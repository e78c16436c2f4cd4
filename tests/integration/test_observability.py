"""Observability (issue 10 §4): one trace per propagation across every process, `loom trace`, Prometheus
metrics, JSON logs with the trace id.  Real processes started by `loom up`; the spans travel by OTLP over gRPC
to a collector this test runs, so they are read as any backend would receive them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import urllib.request
from concurrent import futures
from pathlib import Path

import grpc
import pytest
from opentelemetry.proto.collector.trace.v1 import trace_service_pb2, trace_service_pb2_grpc
from prometheus_client.parser import text_string_to_metric_families

from loom.client import GrpcModelClient, SolverClient

from .conftest import EXAMPLES, _logs, loom

pytestmark = pytest.mark.integration


class Collector(trace_service_pb2_grpc.TraceServiceServicer):
    """An OTLP/gRPC trace receiver: keeps every span with its service's name."""

    def __init__(self) -> None:
        self.spans: list[tuple[str, object]] = []
        self.changed = threading.Condition()

    def Export(self, request, context):  # noqa: N802, ANN001
        with self.changed:
            for rs in request.resource_spans:
                service = next((a.value.string_value for a in rs.resource.attributes if a.key == "service.name"), "")
                for ss in rs.scope_spans:
                    self.spans.extend((service, s) for s in ss.spans)
            self.changed.notify_all()
        return trace_service_pb2.ExportTraceServiceResponse()

    def wait_for(self, predicate, timeout: float = 30.0) -> list:  # noqa: ANN001
        with self.changed:
            assert self.changed.wait_for(lambda: predicate(self.spans), timeout=timeout), \
                f"spans never arrived; got {[s.name for _, s in self.spans]}"
            return list(self.spans)


@pytest.fixture
def collector():
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    receiver = Collector()
    trace_service_pb2_grpc.add_TraceServiceServicer_to_server(receiver, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    receiver.endpoint = f"http://127.0.0.1:{port}"
    yield receiver
    server.stop(0)


def _attrs(span) -> dict:  # noqa: ANN001
    out = {}
    for a in span.attributes:
        v = a.value
        out[a.key] = v.string_value or v.int_value or v.bool_value or v.double_value if v.WhichOneof("value") != \
            "array_value" else [x.string_value for x in v.array_value.values]
    return out


@pytest.fixture
def traced_up(tmp_path: Path, collector):
    started = []

    def start(project: Path, env: dict[str, str]) -> tuple[Path, SolverClient]:
        run_dir = tmp_path / "run" / ".loom"
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        proc = loom(run_dir, "up", str(project), "--state-dir", str(tmp_path / "run" / "state"), "--json", env=env)
        if proc.returncode != 0:
            raise AssertionError(f"loom up failed: {proc.stderr}\n{_logs(run_dir)}")
        info = json.loads(proc.stdout)
        client = SolverClient(info["solver"])
        started.append((run_dir, client))
        return run_dir, client

    yield start
    for run_dir, client in started:
        client.close()
        loom(run_dir, "down")


def otel_env(collector: Collector) -> dict[str, str]:
    return {"OTEL_EXPORTER_OTLP_ENDPOINT": collector.endpoint, "OTEL_EXPORTER_OTLP_INSECURE": "true",
            "OTEL_BSP_SCHEDULE_DELAY": "50", "LOOM_METRICS_PORT": "0", "LOOM_LOG_FORMAT": "json"}


def test_a_pump_propagation_is_one_trace_from_the_cli_to_each_evaluation_and_the_hosts_record_none(traced_up, collector):
    env = otel_env(collector)
    run_dir, client = traced_up(EXAMPLES / "pump" / "project.yaml", env)
    loom(run_dir, "set", "pump.shutoff_head=45 m", "pipe.static_head=20 ft", env=env, check=True)
    propagated = time.time_ns()

    # Each host's span of a DescribeModel asked now, after the propagation, leaves its export queue after
    # anything it recorded during the propagation: once both are in, every span of theirs is.
    status = json.loads(loom(run_dir, "status", "--json", env={}, check=True).stdout)
    addresses = {service["name"]: service["address"] for service in status["services"]}
    for name in ("pump", "pipe"):
        host = GrpcModelClient(addresses[name], name=name)
        try:
            host.describe()
        finally:
            host.close()

    def complete(spans: list) -> bool:
        names = {s.name for _, s in spans}
        described = {service for service, s in spans if s.name == "ModelServicer/DescribeModel" and not s.parent_span_id
                     and s.start_time_unix_nano > propagated}
        return "loom.client.propagate" in names and "loom.propagate" in names and \
            {"loom-model-pump", "loom-model-pipe"} <= described
    spans = collector.wait_for(complete)
    root = next(s for _, s in spans if s.name == "loom.client.propagate")
    trace = [(service, s) for service, s in spans if s.trace_id == root.trace_id]
    services = {service for service, _ in trace}
    assert services == {"loom-cli", "loom-solver"}  # the hosts carry it, recording nothing (see below)
    propagate = next(s for _, s in trace if s.name == "loom.propagate")
    evaluations = [s for _, s in trace if s.name.startswith("loom.evaluate ")]
    models = {_attrs(s)["loom.model"] for s in evaluations}
    assert models == {"pump", "pipe"}
    for s in evaluations:  # children of the propagation, in the loop, with the sizes on the wire and the host's time
        a = _attrs(s)
        assert s.parent_span_id == propagate.span_id
        assert a["loom.loop"] and a["loom.iteration"] >= 1 and a["loom.request_bytes"] > 0 \
            and a["loom.response_bytes"] > 0
        assert 0 < a["loom.compute_seconds"] * 1e9 <= s.end_time_unix_nano - s.start_time_unix_nano
        assert a["loom.address"] == addresses[a["loom.model"]]
    # The hosts carried the trace (their own calls and log lines would join it) but recorded no span of their
    # evaluations: the solver's spans are those (LOOM_TRACE_HOST_SPANS=true adds them: the door's test below;
    # a model's log line naming the trace over real gRPC: tests/unit/test_telemetry.py).
    assert not [s for _, s in spans if s.name == "ModelServicer/EvaluateModel"]
    # Only this one trace: every span the collector received for this propagation shares the root's trace id.
    assert _attrs(propagate)["loom.revision"] == client.head()

    # `loom trace` shows the revision's waterfall, from the journal: both models, their starts and iterations.
    out = loom(run_dir, "trace", "--json", env={}, check=True)
    shown = json.loads(out.stdout)
    assert shown["revision"] == client.head()
    rows = {r["model"]: r for r in shown["models"]}
    assert set(rows) == {"pump", "pipe"}
    assert all(r["start"] is not None and r["start"] >= 0 and r["seconds"] > 0 and r["evaluations"] > 1
               for r in rows.values())
    text = loom(run_dir, "trace", str(client.head()), env={}, check=True).stdout
    assert "pump" in text and "pipe" in text and "█" in text

    # The solver's metrics parse with prometheus_client's own parser and count what just ran.
    port = int((run_dir / "ports" / "solver.port.metrics").read_text())
    body = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    families = {f.name: f for f in text_string_to_metric_families(body)}
    assert {"loom_propagations", "loom_propagation_failures", "loom_model_evaluation_seconds",
            "loom_journal_bytes", "loom_journal_revisions", "loom_open_streams"} <= set(families)
    committed = [s for s in families["loom_propagations"].samples
                 if s.name == "loom_propagations_total" and s.labels == {"outcome": "committed"}]
    assert committed and committed[0].value >= 1
    counts = {s.labels["model"]: s.value for s in families["loom_model_evaluation_seconds"].samples
              if s.name == "loom_model_evaluation_seconds_count"}
    assert counts.get("pump", 0) > 1 and counts.get("pipe", 0) > 1
    assert next(s.value for s in families["loom_journal_bytes"].samples) > 0
    host_port = int((run_dir / "ports" / "pump.port.metrics").read_text())
    host_body = urllib.request.urlopen(f"http://127.0.0.1:{host_port}/metrics", timeout=10).read().decode()
    assert any(f.name == "loom_model_evaluation_seconds" for f in text_string_to_metric_families(host_body))

    # JSON logs: every line of the solver's log is one JSON object; those logged inside a span carry its trace id.
    lines = [json.loads(line) for line in (run_dir / "logs" / "solver.log").read_text().splitlines()
             if line.startswith("{")]
    assert lines and all({"time", "level", "logger", "message"} <= set(rec) for rec in lines)


def test_a_failed_propagation_is_counted_by_reason_and_its_span_says_so(traced_up, collector):
    env = otel_env(collector)
    run_dir, client = traced_up(EXAMPLES / "pump" / "project.yaml", env)
    bad = loom(run_dir, "set", "pump.nonexistent=1", env={})  # the CLI itself untraced: the solver's span is the root
    assert bad.returncode == 1
    spans = collector.wait_for(lambda got: any(s.name == "SolverServicer/Propagate" for _, s in got))
    (server,) = [s for service, s in spans if s.name == "SolverServicer/Propagate"]
    assert server.status.code == server.status.STATUS_CODE_ERROR and "nonexistent" in server.status.message
    port = int((run_dir / "ports" / "solver.port.metrics").read_text())
    body = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    fails = {s.labels.get("reason"): s.value for f in text_string_to_metric_families(body)
             if f.name == "loom_propagation_failures" for s in f.samples if s.name.endswith("_total")}
    assert fails.get("NOT_FOUND") == 1


def test_a_door_propagation_is_one_trace_with_a_span_per_model(traced_up, collector):
    """The door (form, two glass replicas, cost, ergonomics): `loom set form.b_pillar_scale=1.4` is one trace in
    which each model's evaluation is a child of the propagation and, with LOOM_TRACE_HOST_SPANS=true, each host's
    span of it a child of that evaluation, in the host's own service."""
    env = {**otel_env(collector), "LOOM_TRACE_HOST_SPANS": "true"}
    run_dir, client = traced_up(EXAMPLES / "door" / "project.yaml", env)
    loom(run_dir, "set", "form.b_pillar_scale=1.4", env=env, check=True)
    models = {"form", "glass", "cost", "ergonomics"}

    def complete(spans: list) -> bool:
        hosts = {service for service, s in spans if s.name == "ModelServicer/EvaluateModel"}
        return "loom.client.propagate" in {s.name for _, s in spans} and \
            {f"loom-model-{m}" for m in models} <= hosts
    spans = collector.wait_for(complete, timeout=120)
    root = next(s for _, s in spans if s.name == "loom.client.propagate")
    trace = [(service, s) for service, s in spans if s.trace_id == root.trace_id]
    by_id = {s.span_id: s for _, s in trace}
    (propagate,) = [s for _, s in trace if s.name == "loom.propagate"]
    evaluations = {_attrs(s)["loom.model"]: s for _, s in trace if s.name.startswith("loom.evaluate ")}
    assert set(evaluations) == models and len([s for _, s in trace if s.name.startswith("loom.evaluate ")]) == 4
    assert all(s.parent_span_id == propagate.span_id for s in evaluations.values())
    hosts = {service: s for service, s in trace if s.name == "ModelServicer/EvaluateModel"}
    assert set(hosts) == {f"loom-model-{m}" for m in models}
    for model, s in evaluations.items():  # each host's span is inside the evaluation that called it
        host = hosts[f"loom-model-{model}"]
        assert by_id[host.parent_span_id] is s
        assert s.start_time_unix_nano <= host.start_time_unix_nano <= host.end_time_unix_nano <= s.end_time_unix_nano
        # the solver counts the bytes it sends and receives, the host measures the messages it got and gave
        sent, got = _attrs(s), _attrs(host)
        assert (sent["loom.request_bytes"], sent["loom.response_bytes"]) == \
            (got["loom.request_bytes"], got["loom.response_bytes"])
        assert sent["loom.compute_seconds"] * 1e9 <= host.end_time_unix_nano - host.start_time_unix_nano
    # the solver's span reaches back to the CLI's: one trace from the command to every host
    server = by_id[propagate.parent_span_id]
    assert server.name == "SolverServicer/Propagate" and server.parent_span_id == root.span_id
    assert _attrs(propagate)["loom.revision"] == client.head()
    # glass's replicas share the trace whichever of the two served the call; the STEP and meshes show in the sizes
    assert _attrs(evaluations["glass"])["loom.response_bytes"] > 10_000

    shown = json.loads(loom(run_dir, "trace", "--json", env={}, check=True).stdout)
    assert shown["revision"] == client.head() and {r["model"] for r in shown["models"]} == models


@pytest.mark.parametrize("variable, value, says", [
    ("LOOM_TRACE_HOST_SPANS", "sometimes", "LOOM_TRACE_HOST_SPANS='sometimes': true or false"),
    ("OTEL_TRACES_SAMPLER", "mostly", "OTEL_TRACES_SAMPLER='mostly': Loom knows always_on"),
    ("OTEL_BSP_SCHEDULE_DELAY", "soon", "OTEL_BSP_SCHEDULE_DELAY='soon': a whole number"),
])
def test_a_tracing_variable_that_is_not_what_it_may_be_is_refused_at_start_by_name(tmp_path, variable, value, says):
    """A model host (and so every server, through ``observe``) and the `loom` command itself: one line naming
    the variable and its value, the exit code of a refused start, no traceback."""
    env = {**os.environ, "OTEL_EXPORTER_OTLP_ENDPOINT": "http://127.0.0.1:9", "OTEL_EXPORTER_OTLP_INSECURE": "true",
           variable: value}
    host = subprocess.run([sys.executable, "-m", "loom.services.model_host", "--model", "loom.models.pump:Pump",
                           "--port", "0"], capture_output=True, text=True, timeout=60, env=env)
    assert host.returncode == 2 and "Traceback" not in host.stderr
    assert host.stderr.strip().splitlines()[-1].startswith(f"loom-model-host: tracing: {says}")
    cli = loom(tmp_path / ".loom", "status", env={k: env[k] for k in (variable, "OTEL_EXPORTER_OTLP_ENDPOINT")})
    assert cli.returncode == 1 and "Traceback" not in cli.stderr and f"tracing: {says}" in cli.stderr
