"""Model hosts that are not Loom's SDK: the solver checks every EvaluateModel reply.

Two hosts serve the same model, "Sum" (a row of n pieces of length a: total = a * n,
span = [0, a * n]), written against the contract alone: one in Node.js
(hosts/node/host.js, @grpc/grpc-js), one in Python on the generated stubs
(hosts/bare_host.py). Each answers correctly while a is at its default, so the
initial solve at `loom up` succeeds, and once a is set breaks the contract as its
--mode says. A reply that breaks the interface must fail the propagation, naming
the model, the output and what is wrong, and commit nothing.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from loom.services import supervisor

from .conftest import HERE

pytestmark = pytest.mark.integration

HOSTS = HERE / "hosts"
A_DEFAULT, N_DEFAULT = 360.0, 2  # mm, pieces: the hosts' defaults
TOTAL_MAXIMUM = 1e6  # mm


def total(a: float, n: int) -> float:
    """The model's formula: the length of a row of n pieces of length a."""
    return a * n


def host_command(kind: str, mode: str, port_file: Path) -> list[str]:
    if kind == "node":
        node = shutil.which("node")
        if node is None:
            pytest.skip("node is not installed: the Node.js model host needs Node.js 18 or later")
        if not (HOSTS / "node" / "node_modules" / "@grpc" / "grpc-js").is_dir():
            pytest.fail("the Node.js model host's packages are not installed: run `make node-hosts`")
        return [node, str(HOSTS / "node" / "host.js"), "--mode", mode, "--port-file", str(port_file)]
    return [sys.executable, str(HOSTS / "bare_host.py"), "--mode", mode, "--port-file", str(port_file)]


@pytest.fixture
def host(tmp_path: Path) -> Iterator:
    """``host(kind, mode)`` starts a foreign host and returns its address; every host stops at teardown."""
    procs: list[subprocess.Popen] = []

    def start(kind: str, mode: str) -> str:
        port_file, log = tmp_path / f"{kind}-{mode}.port", tmp_path / f"{kind}-{mode}.log"
        with log.open("w") as out:
            proc = subprocess.Popen(host_command(kind, mode, port_file), stdout=out, stderr=subprocess.STDOUT)
        procs.append(proc)
        return f"127.0.0.1:{supervisor.Process(f'the {kind} host', proc, port_file, log).wait_serving(30)}"

    yield start
    for proc in procs:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def project(tmp_path: Path, address: str) -> Path:
    path = tmp_path / "foreign.yaml"
    path.write_text(f"name: foreign\nmodels:\n  sum:\n    address: {address}\n")
    return path


def get(run, *paths: str) -> tuple[int, dict]:  # noqa: ANN001
    data = json.loads(run.loom("get", *paths, "--json", check=True).stdout)
    return data["revision"], {p: v["value"] for p, v in data["values"].items()}


def revisions(run) -> list[int]:  # noqa: ANN001
    return [r["revision"] for r in json.loads(run.loom("log", "--json", check=True).stdout)]


KINDS = ["node", "bare"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_foreign_host_is_healthy_and_propagates(kind, host, up, tmp_path):  # noqa: ANN001
    run = up(project(tmp_path, host(kind, "ok")))
    status = json.loads(run.loom("status", "--json", check=True).stdout)
    assert {s["name"]: s["health"] for s in status["services"]}["sum"] == "SERVING"
    assert get(run, "sum.total") == (1, {"sum.total": total(A_DEFAULT, N_DEFAULT)})  # the initial solve

    run.loom("set", "sum.a=100", check=True)
    run.loom("set", "sum.n=5", check=True)
    run.loom("set", "sum.a=0.25 m", check=True)  # converted to the host's mm by the solver
    revision, values = get(run, "sum.a", "sum.n", "sum.total", "sum.span")
    assert revision == 4 and revisions(run) == [4, 3, 2, 1]
    assert values["sum.a"] == 250.0 and values["sum.n"] == 5
    assert values["sum.total"] == pytest.approx(total(250.0, 5), rel=1e-12)
    assert values["sum.span"] == pytest.approx([0.0, total(250.0, 5)], rel=1e-12)


# mode: (the path the error names, a pattern of what it says is wrong)
BAD_REPLIES = {
    "omit": ("sum.total", r"missing"),
    "text": ("sum.total", r"text"),
    "nan": ("sum.total", r"nan|finite"),
    "out_of_bounds": ("sum.total", r"maximum"),
    "unknown": ("sum.bogus", r"no such output|undeclared"),
    "wrong_shape": ("sum.span", r"shape"),
}


@pytest.mark.parametrize("mode", BAD_REPLIES)
@pytest.mark.parametrize("kind", KINDS)
def test_a_reply_that_breaks_the_interface_fails_and_commits_nothing(kind, mode, host, up, tmp_path):  # noqa: ANN001
    run = up(project(tmp_path, host(kind, mode)))
    length = total(A_DEFAULT, N_DEFAULT)
    initial = {"sum.a": A_DEFAULT, "sum.total": length, "sum.span": [0.0, length]}
    assert get(run, *initial) == (1, initial)  # the host answered the initial solve correctly

    failed = run.loom("set", "sum.a=100")
    assert failed.returncode != 0, f"the solver accepted the {mode} reply:\n{failed.stdout}"
    path, what = BAD_REPLIES[mode]
    assert re.search(r"\bsum: ", failed.stderr), failed.stderr  # the model, by its name in the project
    assert path in failed.stderr and re.search(what, failed.stderr, re.IGNORECASE), failed.stderr
    assert get(run, *initial) == (1, initial)
    assert revisions(run) == [1]
