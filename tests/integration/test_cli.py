"""The `loom` command as people use it, against real projects, and stock gRPC tools against every service."""

from __future__ import annotations

import json
import subprocess

import pytest
from PIL import Image

from .conftest import EXAMPLES, HERE, PROJECTS, loom, tool

pytestmark = pytest.mark.integration


def test_up_reports_every_service_serving_and_down_stops_them(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    status = json.loads(run.loom("status", "--json", check=True).stdout)
    assert {s["name"]: s["health"] for s in status["services"]} == {
        "pump": "SERVING", "pipe": "SERVING", "solver": "SERVING"}
    table = run.loom("status", check=True).stdout
    assert "SERVING" in table and "solver" in table
    pids = [s["pid"] for s in status["services"]]
    run.loom("down", check=True)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            import os

            os.kill(pid, 0)
    assert run.loom("status").returncode == 1


@pytest.mark.parametrize(("project", "message"), [
    (PROJECTS / "bad_syntax.yaml",
     r"bad_syntax.yaml:5: .*does not parse"),
    (PROJECTS / "bad_dimension.yaml",
     r"bad_dimension.yaml:6: .*pump.curve"),
])
def test_up_refuses_a_bad_project_with_one_line_naming_file_and_line(tmp_path, project, message):
    proc = loom(tmp_path / ".loom", "up", str(project), "--state-dir", str(tmp_path / "state"))
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert lines[0].startswith("loom up: ")
    import re

    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / ".loom" / "up.json").exists()


def test_set_shows_events_and_a_table_then_get_reads_back(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    proc = run.loom("set", "pump.shutoff_head=45 m", "pipe.static_head=20 ft", check=True)
    assert "✓ pump" in proc.stdout and "↻ loop pump ⇄ pipe" in proc.stdout
    assert "● committed revision 2" in proc.stdout
    assert "pump.shutoff_head" in proc.stdout and "45 m" in proc.stdout
    got = json.loads(run.loom("get", "pump", "--json", check=True).stdout)
    assert got["revision"] == 2
    assert got["values"]["pump.shutoff_head"] == {"value": 45.0, "unit": "m"}
    earlier = json.loads(run.loom("get", "pump.shutoff_head", "--revision", "1", "--json", check=True).stdout)
    assert earlier["values"]["pump.shutoff_head"]["value"] == 40.0


def test_bad_values_from_the_cli_are_one_line_and_change_nothing(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    before = run.loom("get", "--json", check=True).stdout
    proc = run.loom("set", "pump.shutoff_head=-3", "pipe.static_head=3 kg", "valve.x=1")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (
        "loom set: valve.x: no model named 'valve' (the project has pipe, pump); "
        "pump.shutoff_head: -3 m is below the minimum 0 m; "
        "pipe.static_head: cannot convert kg ([mass]) to m ([length])")
    assert run.loom("get", "--json", check=True).stdout == before
    assert run.loom("set", "pump.head").stderr.strip() == "loom set: 'pump.head': expected model.parameter=value"


def test_a_scenario_runs_with_a_line_per_step_and_a_closing_count(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    ok = run.loom("run", str(HERE / "scenarios" / "pump_ok.yaml"))
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert ok.stdout.strip().splitlines()[-1] == "2 passed, 0 failed"
    bad = run.loom("run", str(HERE / "scenarios" / "pump_fail.yaml"))
    assert bad.returncode == 1
    lines = bad.stdout.strip().splitlines()
    assert lines[-1] == "1 passed, 1 failed"
    assert lines[0] == ("✗ step 1: a weaker pump — pump.head: expected increased from 27.7053 m vs got 19.3735 m; "
                        "pipe.flow: expected < 1 m**3/h vs got 32.5915 m**3/h")


def test_a_bad_scenario_file_names_its_line(up, tmp_path):
    run = up(EXAMPLES / "pump" / "project.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps:\n  - name: x\n    expect:\n      pump.head: {bigger: 3}\n")
    proc = run.loom("run", str(bad))
    assert proc.returncode == 1
    assert proc.stderr.strip() == (f"loom run: {bad}:4: pump.head: unknown comparison 'bigger' (expected one of "
                                   "equals, approx, gt, ge, lt, le, between, increased, decreased, unchanged, sha256)")


def test_an_exported_journal_replays_as_a_passing_scenario_and_replay_finds_no_difference(up, tmp_path):
    first = up(EXAMPLES / "pump" / "project.yaml", name="first")
    first.loom("set", "pump.shutoff_head=45 m", check=True)
    first.loom("set", "pipe.resistance=0.02", "pump.curve=4e-5", check=True)
    exported = tmp_path / "recorded.yaml"
    first.loom("export", "-o", str(exported), check=True)
    second = up(EXAMPLES / "pump" / "project.yaml", name="second")
    proc = second.loom("run", str(exported))
    assert proc.returncode == 0, proc.stdout
    assert proc.stdout.strip().splitlines()[-1] == "3 passed, 0 failed"
    third = up(EXAMPLES / "pump" / "project.yaml", name="third")
    replay = third.loom("replay", str(first.state_dir / "journal.sqlite3"), "--json")
    report = json.loads(replay.stdout)
    assert replay.returncode == 0 and report["replayed"] == 3 and report["differences"] == []


def test_replay_lists_values_that_differ_and_needs_a_fresh_project(up):
    first = up(EXAMPLES / "pump" / "project.yaml", name="first")
    first.loom("set", "pump.shutoff_head=45 m", check=True)
    journal = str(first.state_dir / "journal.sqlite3")
    refused = first.loom("replay", journal)  # into the project that wrote it, now elsewhere: refused
    assert refused.returncode == 1 and refused.stderr.strip() == (
        f"loom replay: {journal}: replay starts where the journal started, but the project is elsewhere: "
        "pump.shutoff_head is 45 m, the journal began at 40 m; replay into a freshly started project "
        "(`loom up PROJECT --state-dir NEW_FOLDER`) or `loom revert 1` first")
    assert first.client.head() == 2  # nothing was appended
    leakier = up(PROJECTS / "pump_leakier.yaml", name="leakier")  # the same models, a 3 % leak instead of 2 %
    replay = leakier.loom("replay", journal, "--json")
    report = json.loads(replay.stdout)
    assert replay.returncode == 1 and report["replayed"] == 2
    assert {d["path"] for d in report["differences"]} >= {"pump.head", "pipe.flow", "pump.flow"}


def test_log_diff_and_revert_from_the_cli(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    run.loom("set", "pump.shutoff_head=45 m", "-m", "stronger", check=True)
    log = json.loads(run.loom("log", "--json", check=True).stdout)
    assert [r["revision"] for r in log] == [2, 1] and log[0]["message"] == "stronger"
    diff = json.loads(run.loom("diff", "1", "2", "--json", check=True).stdout)
    assert {d["path"] for d in diff} == {"pump.shutoff_head", "pump.head", "pump.flow", "pipe.head", "pipe.flow"}
    proc = run.loom("revert", "1", check=True)
    assert "revision 3: reverted to 1" in proc.stdout
    assert json.loads(run.loom("get", "pump.shutoff_head", "--json").stdout)["values"]["pump.shutoff_head"][
        "value"] == 40.0


def test_graph_writes_a_png_of_the_models(up, tmp_path):
    run = up(EXAMPLES / "sellar" / "project.yaml")
    out = tmp_path / "graph.png"
    run.loom("graph", "-o", str(out), check=True)
    with Image.open(out) as image:
        assert image.format == "PNG" and image.width >= 600 and image.height >= 400


def test_stock_grpc_tools_see_health_reflection_and_the_contract(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    probe, grpcurl = tool("grpc-health-probe"), tool("grpcurl")
    for name in ("solver", "pump", "pipe"):
        ok = subprocess.run([probe, f"-addr={run.address(name)}"], capture_output=True, text=True, timeout=30)
        assert ok.returncode == 0 and "SERVING" in ok.stdout + ok.stderr
    listed = subprocess.run([grpcurl, "-plaintext", run.solver, "list"], capture_output=True, text=True, timeout=30)
    assert "loom.v1.SolverService" in listed.stdout and "grpc.health.v1.Health" in listed.stdout
    assert {"grpc.reflection.v1.ServerReflection", "grpc.reflection.v1alpha.ServerReflection"} <= set(
        listed.stdout.split())
    assert "loom.v1.SolverService" in _reflection_v1_services(run.solver)
    models = subprocess.run([grpcurl, "-plaintext", run.address("pump"), "list"], capture_output=True, text=True)
    assert "loom.v1.ModelService" in models.stdout
    described = subprocess.run([grpcurl, "-plaintext", run.solver, "loom.v1.SolverService/DescribeProject"],
                               capture_output=True, text=True, timeout=30)
    assert json.loads(described.stdout)["name"] == "pump"
    bad = subprocess.run([grpcurl, "-plaintext", "-d",
                          '{"changes": [{"path": "pump.shutoff_head", "value": {"real": -5}}]}',
                          run.solver, "loom.v1.SolverService/Propagate"], capture_output=True, text=True, timeout=30)
    assert bad.returncode != 0
    assert "InvalidArgument" in bad.stderr and "pump.shutoff_head: -5 m is below the minimum 0 m" in bad.stderr
    evaluated = subprocess.run([grpcurl, "-plaintext", "-d", '{"inputs": {"flow": {"real": 100}}}',
                                run.address("pump"), "loom.v1.ModelService/EvaluateModel"],
                               capture_output=True, text=True, timeout=30)
    assert json.loads(evaluated.stdout)["outputs"]["head"]["real"] == pytest.approx(40 - 3.75e-5 * 100 ** 2)


def _reflection_v1_services(address: str) -> list[str]:
    """The services the v1 reflection service lists, asked over a raw channel (v1's messages are v1alpha's)."""
    import grpc
    from grpc_reflection.v1alpha import reflection_pb2

    with grpc.insecure_channel(address) as channel:
        call = channel.stream_stream("/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
                                     request_serializer=reflection_pb2.ServerReflectionRequest.SerializeToString,
                                     response_deserializer=reflection_pb2.ServerReflectionResponse.FromString)
        replies = list(call(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=10))
    return [s.name for s in replies[0].list_services_response.service]
