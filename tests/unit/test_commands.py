"""The `loom` command without a running project: errors as one line or as JSON, what to do about them, the log
of a failed model, `loom log`'s units, `loom graph` from a project file alone."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from loom import LoomError, ModelError, ModelTimeout, ProjectError, ValidationError
from loom.cli import error_code, main, set_text
from loom.cli._show import event_line
from loom.cli._up import explain, traceback_log
from loom.events import Committed
from loom.units import UnitError

ROOT = Path(__file__).resolve().parents[2]
PUMP = ROOT / "examples" / "pump" / "project.yaml"


@pytest.fixture
def nothing_running(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    run_dir = tmp_path / ".loom"
    monkeypatch.setenv("LOOM_RUN_DIR", str(run_dir))
    monkeypatch.delenv("LOOM_SOLVER", raising=False)
    return run_dir


def test_with_json_an_error_is_one_json_line_on_stderr_and_exit_code_1(nothing_running: Path, capsys):
    assert main(["get", "pump.head", "--json"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1
    assert json.loads(err) == {"error": {
        "code": "FAILED_PRECONDITION", "reason": "PROJECT_NOT_RUNNING",
        "message": f"no project is running in {nothing_running}/ (start one with `loom up PROJECT`, or pass "
                   "--solver host:port)", "metadata": {}}}
    assert main(["get", "pump.head"]) == 1  # without --json: the same, as text
    assert capsys.readouterr().err == (f"loom get: no project is running in {nothing_running}/ (start one with "
                                       "`loom up PROJECT`, or pass --solver host:port)\n")


@pytest.mark.parametrize("argv", [["set", "pump.head", "--json"], ["revert", "1", "--json"],
                                  ["export", "--json"], ["graph", "-o", "g.gif", "--json"]])
def test_every_command_takes_json_for_its_errors(nothing_running: Path, capsys, argv: list[str]):
    assert main(argv) == 1
    error = json.loads(capsys.readouterr().err)["error"]
    assert set(error) == {"code", "reason", "message", "metadata"} and error["code"] in (
        "INVALID_ARGUMENT", "FAILED_PRECONDITION")


def test_a_usage_error_with_json_is_json_and_exit_code_2(nothing_running: Path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["diff", "one", "--json"])
    assert exit_.value.code == 2
    assert json.loads(capsys.readouterr().err) == {"error": {
        "code": "INVALID_ARGUMENT", "reason": "USAGE",
        "message": "loom diff: argument from_revision: invalid int value: 'one'", "metadata": {}}}
    with pytest.raises(SystemExit):
        main(["run", "s.yaml", "--from", "tail", "--json"])
    assert json.loads(capsys.readouterr().err)["error"]["message"] == (
        "loom run: argument --from: 'tail': a scenario starts from head, defaults or a revision number")


def test_error_codes_are_the_solver_s_for_each_reason():
    over_the_wire = LoomError("door.yaml:3: bad")  # how the client gives back a ProjectError
    over_the_wire.reason = ProjectError.reason
    assert error_code(over_the_wire) == "INVALID_ARGUMENT"
    assert error_code(ModelTimeout("slow", "did not answer in time")) == "DEADLINE_EXCEEDED"
    assert error_code(ModelError("d", "evaluate() raised")) == "INTERNAL"
    assert error_code(ValidationError(["a.b: bad"])) == "INVALID_ARGUMENT"
    assert error_code(UnitError("unknown unit 'mmm'")) == "INVALID_ARGUMENT"
    assert error_code(LoomError("something")) == "INTERNAL"


# -- what to do about a model that timed out or raised -------------------------------------------------------------
def _run_file(run_dir: Path, children: list[dict], project: Path = PUMP) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "up.json").write_text(json.dumps({"project": str(project), "name": "x", "launcher_pid": 0,
                                                 "solver": "", "children": children}))


def _args(run_dir: Path):  # noqa: ANN202
    import argparse

    return argparse.Namespace(run_dir=str(run_dir), solver="")


def test_a_model_timeout_names_the_setting_and_its_value(tmp_path: Path, nothing_running: Path):
    _run_file(nothing_running, [], ROOT / "tests" / "integration" / "projects" / "timeout.yaml")
    hint, meta = explain(ModelTimeout("slow", "did not answer in time (Deadline Exceeded)"), _args(nothing_running))
    assert hint == "raise solver.model_timeout in the project file (now 0.5 s)"
    assert meta == {"setting": "solver.model_timeout", "model_timeout": "0.5 s"}
    # the caller's own deadline (no model named) is not the solver's setting
    assert explain(ModelTimeout("service", "did not answer in time"), _args(nothing_running)) == ("", {})


def test_a_model_that_raised_names_the_log_of_the_replica_that_holds_the_traceback(nothing_running: Path):
    logs = nothing_running / "logs"
    logs.mkdir(parents=True)
    message = "glass: evaluate() raised ZeroDivisionError: negative x"
    (logs / "glass.log").write_text("INFO glass (m:Glass) on 127.0.0.1:1\n")
    (logs / "glass~2.log").write_text(f"ERROR glass: {message}\nTraceback (most recent call last):\n  ...\n")
    (logs / "cost.log").write_text(f"ERROR cost: {message}\n")
    _run_file(nothing_running, [{"name": n, "model": m, "log": str(logs / f"{n}.log")}
                                for n, m in [("glass", "glass"), ("glass~2", "glass"), ("cost", "cost")]])
    assert traceback_log(nothing_running, "glass", message) == str(logs / "glass~2.log")
    hint, meta = explain(ModelError("glass", message), _args(nothing_running))
    assert hint == f"traceback in {logs / 'glass~2.log'}" and meta == {"log": str(logs / "glass~2.log")}
    (logs / "glass.log").write_text(f"ERROR glass: {message}\nTraceback (most recent call last):\n")
    newer = (logs / "glass~2.log").stat().st_mtime + 10  # set, not waited for: the mtime clock may be coarse
    os.utime(logs / "glass.log", (newer, newer))
    assert traceback_log(nothing_running, "glass", message) == str(logs / "glass.log")  # the newest of the two
    # a failure no log holds (a connection of the model's outputs), or of a model `loom up` does not run: no hint
    assert explain(ModelError("glass", "glass: connection to cost.x (line 9) failed: division by zero"),
                   _args(nothing_running)) == ("", {})
    assert explain(ModelError("remote", "remote: evaluate() raised"), _args(nothing_running)) == ("", {})


def test_a_relative_log_path_is_found_in_the_run_folder(tmp_path: Path, nothing_running: Path):
    (nothing_running / "logs").mkdir(parents=True)
    (nothing_running / "logs" / "d.log").write_text("ERROR d: d: evaluate() raised KeyError: 'x'\n")
    _run_file(nothing_running, [{"name": "d", "model": "d", "log": "elsewhere/.loom/logs/d.log"}])
    assert traceback_log(nothing_running, "d", "d: evaluate() raised KeyError: 'x'") == str(
        nothing_running / "logs" / "d.log")


# -- loom set that changes nothing, loom log in the unit typed ------------------------------------------------------
def test_a_commit_of_nothing_has_no_event_line():
    assert event_line(Committed(revision=6, dry_run=False, changes=(), seconds=0.0001, evaluated_models=())) == ""
    assert event_line(Committed(revision=6, dry_run=True, changes=(), seconds=0.0001, evaluated_models=())) == (
        "  ● dry run against revision 6 in 0.1 ms, 0 values changed")


def test_log_shows_a_set_value_as_it_was_typed_when_that_was_in_another_unit():
    assert set_text("pipe.static_head", 6.096, "m") == "pipe.static_head=6.096 m"
    assert set_text("pipe.static_head", 6.096, "m", "20 ft") == "pipe.static_head=20 ft"
    assert set_text("cost.regulator", "dual-rail", "", "") == "cost.regulator=dual-rail"


# -- loom graph from a project file, nothing running ---------------------------------------------------------------


def test_graph_of_a_project_file_with_nothing_running(tmp_path: Path, nothing_running: Path, capsys):
    from PIL import Image

    out = tmp_path / "pump.png"
    assert main(["graph", "--project", str(PUMP), "-o", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote the graph of 2 models to {out}"
    with Image.open(out) as image:
        assert image.format == "PNG"
    assert not nothing_running.exists()  # no project was started for it


@pytest.mark.parametrize(("suffix", "magic"), [(".svg", b"<svg"), (".pdf", b"%PDF")])
def test_graph_writes_the_format_of_its_suffix(tmp_path: Path, nothing_running: Path, suffix: str, magic: bytes):
    out = tmp_path / f"pump{suffix}"
    assert main(["graph", "--project", str(PUMP), "-o", str(out)]) == 0
    assert magic in out.read_bytes()[:400]
