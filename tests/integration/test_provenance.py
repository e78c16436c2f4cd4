"""The journal knows which models produced it: versions and interfaces, on restart and on reconnect."""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from loom import IncompatibleModel

pytestmark = pytest.mark.integration

PROJECT = """name: provenance
models:
  v: {{run: 'testmodels:Versioned', options: {{file: '{file}'}}}}
  e: {{run: 'testmodels:Echo'}}
connections:
  - e.x <- v.y
"""


def _project(tmp_path: Path, model: str) -> tuple[Path, Path]:
    version_file = tmp_path / "v.version"
    version_file.write_text(model)
    project = tmp_path / "provenance.yaml"
    project.write_text(PROJECT.format(file=version_file))
    return project, version_file


def _next_revision(client, after: int, timeout: float = 60.0):  # noqa: ANN001, ANN202
    """The first revision committed after ``after``, as the solver's watch stream delivers it."""
    got: list = []

    def read() -> None:
        for revision in client.watch(after_revision=after):
            got.append(revision)
            return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout)
    assert got, f"no revision after {after} within {timeout:g} s"
    return got[0]


def test_a_new_model_version_on_restart_re_solves_as_a_revision_of_its_own(up, tmp_path: Path):
    project, version_file = _project(tmp_path, "1 2")
    run = up(project)
    run.client.propagate({"v.x": 3.0})
    assert run.client.get(["v.y", "e.y"]) == {"v.y": 6.0, "e.y": 6.0}
    stamped = run.client.log(limit=1)[0].models
    assert stamped["v"][0] == "1" and len(stamped["v"][1]) == 64
    run.loom("down", check=True)
    version_file.write_text("2 5")  # the formula was edited and the version bumped
    again = up(project)
    head = again.client.log(limit=1, include_changes=True)[0]
    assert (head.revision, head.message, head.author) == (3, "re-solve: v 1 → 2", "loom")
    assert again.client.get(["v.x", "v.y", "e.y"]) == {"v.x": 3.0, "v.y": 15.0, "e.y": 15.0}
    assert head.models["v"][0] == "2" and head.models["v"][1] != stamped["v"][1]
    assert {c.path for c in head.changes} == {"v.y", "e.x", "e.y"}
    again.loom("down", check=True)
    third = up(project)  # nothing changed since: no new revision
    assert third.client.head() == 3


def test_loom_resolve_forces_one(up, tmp_path: Path):
    project, _ = _project(tmp_path, "1 2")
    run = up(project)
    revision = run.client.resolve(author="alice")
    assert revision is not None and revision.revision == 2 and revision.message == "re-solve"
    assert revision.author == "alice" and revision.changes == [] and set(revision.models) == {"v", "e"}


def test_a_model_restarted_as_a_new_version_is_re_solved_when_it_reconnects(up, tmp_path: Path):
    project, version_file = _project(tmp_path, "1 2")
    run = up(project)
    run.client.propagate({"v.x": 3.0})
    version_file.write_text("2 7")
    os.kill(run.pid("v"), signal.SIGKILL)  # the launcher restarts it on the same port, now version 2
    revision = _next_revision(run.client, after=2)
    assert (revision.revision, revision.message) == (3, "re-solve: v 1 → 2")
    assert run.client.get(["v.y", "e.y"]) == {"v.y": 21.0, "e.y": 21.0}


def test_a_model_back_with_an_interface_the_project_cannot_bind_is_refused_by_name(up, tmp_path: Path):
    project, version_file = _project(tmp_path, "1 2")
    run = up(project)
    address = run.address("v")
    version_file.write_text("3 2 z")  # its output is called z now; the connection reads v.y
    with grpc.insecure_channel(run.solver) as channel:
        watch = health_pb2_grpc.HealthStub(channel).Watch(health_pb2.HealthCheckRequest(service=""), timeout=60)
        assert next(watch).status == health_pb2.HealthCheckResponse.SERVING
        os.kill(run.pid("v"), signal.SIGKILL)
        assert next(watch).status == health_pb2.HealthCheckResponse.NOT_SERVING
        watch.cancel()
    with pytest.raises(IncompatibleModel) as err:
        run.client.propagate({"v.x": 2.0})
    assert err.value.message.startswith(f"v at {address} changed (1 → 3: removed output y; added output z) and "
                                        "the project no longer binds it: ")
    assert "e.x <- v.y" in err.value.message or "v.y" in err.value.message
    proc = run.loom("set", "v.x=2")
    assert proc.returncode == 1 and f"v at {address} changed (1 → 3" in proc.stderr
    assert run.client.head() == 1


def test_loom_resolve_and_loom_journal_on_the_command_line(up, tmp_path: Path):
    project, version_file = _project(tmp_path, "1 2")
    run = up(project)
    run.loom("set", "v.x=4", check=True)
    resolved = json.loads(run.loom("resolve", "--json", check=True).stdout)
    assert resolved == {"revision": 3, "changes": []}
    head = run.client.log(limit=1)[0]
    assert (head.message, head.author) == ("re-solve", "cli")
    stats = json.loads(run.loom("journal", "stats", "--json", check=True).stdout)
    assert stats["revisions"] == 3 and stats["used_bytes"] > 0
    pruned = run.loom("journal", "prune", "--keep-revisions", "1", check=True)
    assert "every value is kept" in pruned.stdout
    missing = run.loom("journal", "stats", str(tmp_path / "nowhere.sqlite3"))
    assert missing.returncode == 1 and f"{tmp_path / 'nowhere.sqlite3'}: no such journal" in missing.stderr
