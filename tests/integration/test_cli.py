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


# -- what a newcomer trips on --------------------------------------------------------------------------------------
def test_a_model_timeout_names_the_setting_to_raise_and_its_value(up):
    run = up(PROJECTS / "timeout.yaml")
    proc = run.loom("set", "slow.seconds=2")
    children = json.loads((run.run_dir / "up.json").read_text())["children"]
    address = next(c["address"] for c in children if c["name"] == "slow")
    assert proc.returncode == 1 and proc.stderr.strip() == (
        f"loom set: slow: did not answer in time (at {address}); raise solver.model_timeout in the project file "
        "(now 0.5 s)")
    error = json.loads(run.loom("set", "slow.seconds=2", "--json").stderr)["error"]
    assert (error["code"], error["reason"]) == ("DEADLINE_EXCEEDED", "MODEL_TIMEOUT")
    assert error["metadata"] == {"model": "slow", "address": address, "setting": "solver.model_timeout",
                                 "model_timeout": "0.5 s"}
    assert run.client.head() == 1


def test_a_model_that_raised_names_the_log_that_holds_its_traceback(up):
    run = up(PROJECTS / "concurrent.yaml")
    log = run.run_dir / "logs" / "d.log"
    proc = run.loom("set", "a.x=-1")
    assert proc.returncode == 1 and proc.stderr.strip() == (
        f"loom set: d: evaluate() raised ZeroDivisionError: negative x; traceback in {log}")
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "ZeroDivisionError: negative x" in text
    error = json.loads(run.loom("set", "a.x=-1", "--json").stderr)["error"]
    assert error == {"code": "INTERNAL", "reason": "MODEL_FAILED",
                     "message": f"d: evaluate() raised ZeroDivisionError: negative x; traceback in {log}",
                     "metadata": {"model": "d", "log": str(log)}}
    # a model that says it cannot compute (AnalysisError) logs no traceback: nothing to point at
    assert run.loom("set", "a.x=60").stderr.strip() == "loom set: d: x = 480 is beyond what this model can compute"
    assert run.client.head() == 1


def test_a_scenario_step_whose_model_raised_names_the_log_too(up, tmp_path):
    run = up(PROJECTS / "concurrent.yaml")
    log = run.run_dir / "logs" / "d.log"
    boom = "steps:\n  - name: negative\n    set:\n      a.x: -1\n    expect:\n      d.y: {gt: 0 m}\n"
    scenario = tmp_path / "boom.yaml"
    scenario.write_text(boom)
    proc = run.loom("run", str(scenario))
    assert proc.returncode == 1
    assert proc.stdout.splitlines()[0] == (
        f"✗ step 1: negative — d: evaluate() raised ZeroDivisionError: negative x; traceback in {log}")
    suite = _suite(tmp_path, {"boom.yaml": boom})
    tests = _pytest(run.run_dir, suite, "--loom-from", "head")
    assert tests.returncode == 1
    assert (f"scenarios/boom.yaml:2: the step failed: d: evaluate() raised ZeroDivisionError: negative x; "
            f"traceback in {log}") in tests.stdout, tests.stdout


def test_a_loop_that_does_not_converge_names_the_settings(up):
    run = up(PROJECTS / "diverging.yaml")
    proc = run.loom("set", "grow.gain=1.5")
    assert proc.returncode == 1 and proc.stderr.strip() == (
        "loom set: loop grow -> echo: did not converge in 60 iterations (residual 0.333, tolerance 1e-09); "
        "raise solver.max_iterations or set solver.aitken: true in the project file")


def test_with_json_every_command_s_error_is_one_json_line_on_stderr(up, tmp_path):
    run = up(EXAMPLES / "pump" / "project.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps:\n  - set:\n      pump.head: 3 m\n")
    cases = [
        (["describe", "valve"], "NOT_FOUND", "NOT_FOUND", "valve: no such model (the project has pump, pipe)"),
        (["get", "valve.x"], "NOT_FOUND", "NOT_FOUND", "valve.x: no model named 'valve' (the project has pipe, pump)"),
        (["set", "pump.shutoff_head=-3"], "INVALID_ARGUMENT", "INVALID_VALUES",
         "pump.shutoff_head: -3 m is below the minimum 0 m"),
        (["set", "pump.shutoff_head=45", "--base", "7"], "ABORTED", "STALE_BASE_REVISION",
         "base revision 7 is stale: the head is revision 1"),
        (["set", "pump.head"], "INVALID_ARGUMENT", "USAGE", "'pump.head': expected model.parameter=value"),
        (["run", str(bad)], "INVALID_ARGUMENT", "PROJECT_INVALID",
         f"{bad}:3: pump.head: is an output of pump; only free inputs can be set"),
        (["diff", "1", "9"], "NOT_FOUND", "NOT_FOUND", "revision 9: no such revision (the head is 1)"),
        (["revert", "9"], "NOT_FOUND", "NOT_FOUND", "revision 9: no such revision (the head is 1)"),
        (["replay", str(tmp_path / "missing.sqlite3")], "NOT_FOUND", "NOT_FOUND",
         f"{tmp_path / 'missing.sqlite3'}: no such journal"),
        (["graph", "-o", str(tmp_path / "g.gif")], "INVALID_ARGUMENT", "USAGE",
         f"{tmp_path / 'g.gif'}: the format is chosen by the suffix: .png, .svg or .pdf"),
        (["up", str(EXAMPLES / "pump" / "project.yaml")], "FAILED_PRECONDITION", "PROJECT_ALREADY_RUNNING",
         f"a project is already running in {run.run_dir}/ ({EXAMPLES / 'pump' / 'project.yaml'}); `loom down` first"),
    ]
    for argv, code, reason, message in cases:
        proc = run.loom(*argv, "--json")
        assert proc.returncode == 1 and proc.stdout == "", (argv, proc.stdout)
        assert len(proc.stderr.splitlines()) == 1, proc.stderr
        error = json.loads(proc.stderr)["error"]
        assert (error["code"], error["reason"], error["message"]) == (code, reason, message), argv
        assert isinstance(error["metadata"], dict)
    for argv in (["diff", "one"], ["log", "--limit", "-1"]):  # usage errors: exit code 2, JSON all the same
        usage = run.loom(*argv, "--json")
        assert usage.returncode == 2 and json.loads(usage.stderr)["error"]["reason"] == "USAGE", usage.stderr
    assert run.client.head() == 1


def test_an_unknown_unit_is_named(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    proc = run.loom("set", "pump.shutoff_head=3 mmm")
    assert proc.returncode == 1 and proc.stderr.strip() == "loom set: pump.shutoff_head: unknown unit 'mmm'"


def test_a_set_that_changes_nothing_says_so_and_commits_nothing(up):
    run = up(EXAMPLES / "pump" / "project.yaml")
    proc = run.loom("set", "pump.shutoff_head=40 m", "pipe.static_head=5", check=True)
    assert proc.stdout.strip() == "nothing changed: revision 1 already has these values"
    result = json.loads(run.loom("set", "pump.shutoff_head=4000 cm", "--json", check=True).stdout)
    assert (result["revision"], result["changed"], result["changes"]) == (1, False, [])
    changed = json.loads(run.loom("set", "pump.shutoff_head=41", "--json", check=True).stdout)
    assert (changed["revision"], changed["changed"]) == (2, True)
    assert [r["revision"] for r in json.loads(run.loom("log", "--json", check=True).stdout)] == [2, 1]


def test_a_scenario_from_the_defaults_repeats_and_writes_junit(up, tmp_path):
    import xml.etree.ElementTree as ET

    run = up(EXAMPLES / "pump" / "project.yaml")
    ok = str(HERE / "scenarios" / "pump_ok.yaml")
    run.loom("set", "pump.shutoff_head=45 m", check=True)
    assert run.loom("run", ok).returncode == 1  # from the head as it is, the baseline no longer holds
    head = run.client.head()
    first = run.loom("run", ok, "--from", "defaults", check=True).stdout.strip().splitlines()
    assert first[0] == f"↺ reverted to the defaults as revision {head + 1}"
    assert first[-1] == "2 passed, 0 failed"
    junit = tmp_path / "ci" / "loom.xml"
    again = run.loom("run", ok, "--from", "defaults", "--junit", str(junit), check=True).stdout.strip().splitlines()
    assert again[0] == f"↺ reverted to the defaults as revision {head + 3}" and again[-1] == "2 passed, 0 failed"
    root = ET.parse(junit).getroot()
    assert (root.tag, root.get("tests"), root.get("failures"), root.get("errors")) == ("testsuites", "2", "0", "0")
    assert [c.get("name") for c in root.iter("testcase")] == ["step 1: baseline operating point",
                                                              "step 2: a stronger pump"]
    one = run.loom("run", ok, "--from", str(head + 1), check=True).stdout.strip().splitlines()  # the defaults, again
    assert one[0] == f"↺ reverted to revision {head + 1} as revision {head + 5}"
    failing = run.loom("run", str(HERE / "scenarios" / "pump_fail.yaml"), "--from", "defaults", "--junit", str(junit))
    assert failing.returncode == 1
    root = ET.parse(junit).getroot()
    (failure,) = root.iter("failure")
    assert failure.get("message") == "pump.head: expected increased from 24.4408 m vs got 18.8863 m"
    assert failure.text.splitlines()[1] == "pipe.flow: expected < 1 m**3/h vs got 33.3302 m**3/h"


def test_a_scenario_that_does_not_fit_the_project_commits_nothing(up, tmp_path):
    import xml.etree.ElementTree as ET

    run = up(EXAMPLES / "pump" / "project.yaml")
    run.loom("set", "pump.shutoff_head=45 m", check=True)
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps:\n  - name: fine\n    set:\n      pump.shutoff_head: 30 m\n"
                   "  - name: not fine\n    set:\n      pipe.static_head: 2 kg\n"
                   "    expect:\n      pipe.flow: {gt: 3 bar}\n      pump.heed: {increased: true}\n")
    junit = tmp_path / "junit.xml"
    proc = run.loom("run", str(bad), "--from", "defaults", "--junit", str(junit))
    assert proc.returncode == 1 and proc.stderr.strip() == (
        f"loom run: {bad}:7: pipe.static_head: cannot convert kg ([mass]) to m ([length]); "
        f"{bad}:9: pipe.flow: cannot convert bar ([mass] / [length] / [time] ** 2) to m**3/h ([length] ** 3 / [time]); "
        f"{bad}:10: pump.heed: model pump has no parameter 'heed' (did you mean head?)")
    assert run.client.head() == 2  # neither the revert nor step 1
    (error,) = ET.parse(junit).getroot().iter("error")
    assert error.get("type") == "PROJECT_INVALID" and error.get("message") == proc.stderr.strip().removeprefix(
        "loom run: ")


def test_an_exported_journal_compares_arrays_and_blobs(up, tmp_path):
    first = up(PROJECTS / "shapes.yaml", name="first")
    first.loom("set", "profile.width=2 m", "profile.steps=6", check=True)
    first.loom("set", "profile.width=250 cm", check=True)
    exported = tmp_path / "recorded.yaml"
    first.loom("export", "-o", str(exported), check=True)
    text = exported.read_text()
    assert "not compared" not in text and "sha256:" in text
    assert "approx: [[0.0, 0.0], [0.5, 0.025], [1.0, 0.1], [1.5, 0.225], [2.0, 0.4], [2.5, 0.625]]" in text
    second = up(PROJECTS / "shapes.yaml", name="second")
    proc = second.loom("run", str(exported))
    assert proc.returncode == 0, proc.stdout
    assert proc.stdout.strip().splitlines()[-1] == "3 passed, 0 failed"
    tampered = tmp_path / "tampered.yaml"
    tampered.write_text(text.replace("[2.5, 0.625]", "[2.5, 0.626]"))
    proc = second.loom("run", str(tampered), "--from", "defaults")
    assert proc.returncode == 1
    assert ("✗ step 3: revision 3: change (cli) — profile.points: expected array 6x2 m ± 1e-7% vs got array 6x2 m "
            "(element [5, 1] is 0.625 m, expected 0.626 m)") in proc.stdout


def test_graph_of_a_project_file_needs_nothing_running(tmp_path):
    out = tmp_path / "door-graph" / "pump.png"
    proc = loom(tmp_path / ".loom", "graph", "--project", str(EXAMPLES / "pump" / "project.yaml"), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    with Image.open(out) as image:
        assert image.format == "PNG"
    assert not (tmp_path / ".loom").exists()


def test_graph_writes_svg_by_its_suffix(up, tmp_path):
    import xml.etree.ElementTree as ET

    run = up(EXAMPLES / "sellar" / "project.yaml")
    out = tmp_path / "graph.svg"
    run.loom("graph", "-o", str(out), check=True)
    assert ET.parse(out).getroot().tag == "{http://www.w3.org/2000/svg}svg"


# -- scenarios inside a user's own test suite: the pytest plugin ---------------------------------------------------
def _suite(tmp_path, files: dict[str, str]):  # noqa: ANN202
    suite = tmp_path / "suite"
    (suite / "scenarios").mkdir(parents=True)
    for name, text in files.items():
        (suite / "scenarios" / name).write_text(text)
    return suite


def _pytest(run_dir, suite, *args: str) -> subprocess.CompletedProcess[str]:
    import sys

    from .conftest import cli_env

    return subprocess.run([sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", *args],
                          capture_output=True, text=True, env=cli_env(run_dir), cwd=suite, timeout=300)


def test_the_pytest_plugin_runs_each_step_as_a_test_item(up, tmp_path):
    import xml.etree.ElementTree as ET

    run = up(EXAMPLES / "pump" / "project.yaml")
    run.loom("set", "pump.shutoff_head=45 m", check=True)  # the plugin starts every file from the defaults
    suite = _suite(tmp_path, {"pump_ok.yaml": (HERE / "scenarios" / "pump_ok.yaml").read_text(),
                              "pump_fail.yaml": (HERE / "scenarios" / "pump_fail.yaml").read_text()})
    (suite / "notes.yaml").write_text("not: a scenario\n")  # outside scenarios/: not collected
    proc = _pytest(tmp_path / "elsewhere", suite, "--loom-solver", run.solver, "--junitxml", "junit.xml")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    out = proc.stdout
    for item, outcome in [("pump_fail.yaml::step 1: a weaker pump", "FAILED"),
                          ("pump_fail.yaml::step 2: back to normal", "PASSED"),
                          ("pump_ok.yaml::step 1: baseline operating point", "PASSED"),
                          ("pump_ok.yaml::step 2: a stronger pump", "PASSED")]:
        assert f"scenarios/{item} {outcome}" in out, out
    assert "scenarios/pump_fail.yaml:6: pump.head: expected increased from 24.4408 m vs got 18.8863 m" in out
    assert "scenarios/pump_fail.yaml:7: pipe.flow: expected < 1 m**3/h vs got 33.3302 m**3/h" in out
    assert "1 failed, 3 passed" in out
    cases = {c.get("name"): c for c in ET.parse(suite / "junit.xml").getroot().iter("testcase")}
    assert cases["step 1: a weaker pump"].find("failure") is not None
    assert cases["step 2: a stronger pump"].find("failure") is None


def test_the_pytest_plugin_finds_the_running_project_and_refuses_a_bad_scenario(up, tmp_path):
    run = up(EXAMPLES / "pump" / "project.yaml")
    suite = _suite(tmp_path, {"pump_ok.yaml": (HERE / "scenarios" / "pump_ok.yaml").read_text(),
                              "bad.yaml": "steps:\n  - name: one\n    set:\n      pump.shutoff_head: 30 m\n"
                                          "  - name: two\n    expect:\n      pump.heed: {gt: 1 m}\n"})
    head = run.client.head()
    proc = _pytest(run.run_dir, suite, "--loom-from", "head")  # the run folder of `loom up`, through LOOM_RUN_DIR
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "scenarios/pump_ok.yaml::step 1: baseline operating point PASSED" in proc.stdout
    assert "scenarios/bad.yaml::step 1: one FAILED" in proc.stdout and "scenarios/bad.yaml::step 2: two FAILED" in \
        proc.stdout
    assert (f"step 1: one (scenarios/bad.yaml:2) did not run: {suite / 'scenarios' / 'bad.yaml'}:7: pump.heed: "
            "model pump has no parameter 'heed' (did you mean head?)") in proc.stdout
    assert run.client.head() == head + 1  # pump_ok's step 2 committed; nothing of bad.yaml did
