"""Across real network boundaries: every model host in a network namespace of its own, mutual TLS on.

The solver runs in the root namespace (beside the test) and reaches each host over
a veth link of its own (tests/integration/netlab.py).  The faults are real: a link
set down while a model evaluates, packets dropped by nftables, a partition that
heals, connections reset under a call, a host that comes back on another interface.
After every fault the head revision and every value are read back and must be
exactly what they were: a propagation commits whole or not at all.  The module
counts what it tried and prints the tally at the end.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from loom import LoomError, ModelTimeout, ModelUnavailable, pki
from loom.client import GrpcModelClient, SolverClient
from loom.credentials import Credentials
from loom.events import Event, ModelStarted

from . import netlab

pytestmark = pytest.mark.integration

if reason := netlab.missing():
    pytest.skip(reason, allow_module_level=True)

#: The deadline of one model call: how long a call cut off mid-flight waits before its propagation fails.
MODEL_TIMEOUT = 3.0
#: Seconds b takes to evaluate when a test needs time to cut something under it.
STALL = 1.0

PROJECT = """\
name: netns
models:
  a: {{address: "{a}"}}
  b: {{address: "{b}"}}
connections:
  - b.x <- a.y
solver:
  model_timeout: {timeout} s
security:
  dir: ./security
  grants:
    tester: admin
"""


@dataclass
class Tally:
    tried: int = 0
    committed: int = 0
    failed: int = 0
    partial: int = 0
    failures: list[str] = field(default_factory=list)


@dataclass
class Net:
    lab: netlab.Lab
    work: Path
    pki_dir: Path
    a: netlab.Node
    b: netlab.Node
    hosts: dict[str, netlab.Service]
    solver: netlab.Service | None = None
    client: SolverClient | None = None
    tally: Tally = field(default_factory=Tally)

    def start_solver(self, *overrides: str) -> None:
        """The solver of the project, in the root namespace; ``overrides``: ``name=host:port`` of moved models."""
        if self.client is not None:
            self.client.close()
        if self.solver is not None:
            self.solver.stop()
        port_file = self.work / "solver.port"
        port_file.unlink(missing_ok=True)
        argv = [sys.executable, "-m", "loom.services.solver", str(self.work / "project.yaml"),
                "--host", "127.0.0.1", "--port", "0", "--port-file", str(port_file),
                "--state-dir", str(self.work / "state"), "--grace", "0",
                *(f"--model={o}" for o in overrides)]
        self.solver = self.lab.spawn("solver", argv)
        self.solver.output.wait(r"serving on port")
        tester = pki.paths(self.pki_dir, "tester")
        self.client = SolverClient(f"127.0.0.1:{port_file.read_text().strip()}", timeout=60,
                                   credentials=Credentials(ca=str(tester.ca), cert=str(tester.cert),
                                                           key=str(tester.key)))

    def state(self) -> tuple[int, dict[str, Any]]:
        """(head revision, every value), read back from the solver."""
        assert self.client is not None
        revision, values = self.client.get_values()
        return revision, {path: value for path, (value, _) in values.items()}

    def propagate(self, changes: dict[str, Any], *, on_event=None) -> int:  # noqa: ANN001
        """A propagation that must commit: the new head, checked to be one past the old, with the change in it."""
        assert self.client is not None
        before, _ = self.state()
        self.tally.tried += 1
        result = self.client.propagate(changes, on_event=on_event)
        self.tally.committed += 1
        head, values = self.state()
        assert result.revision == head == before + 1
        assert all(values[p] == v for p, v in changes.items())
        self.check_consistent(head)
        return head

    def fails(self, changes: dict[str, Any], *, on_event=None, during=None) -> LoomError:  # noqa: ANN001
        """A propagation that must fail: the error, after checking that nothing at all was committed.

        ``during(event)`` is called with every event, on the stream's thread (to cut something mid-way).
        """
        assert self.client is not None
        before = self.state()
        log_before = len(self.client.log())
        self.tally.tried += 1
        with pytest.raises(LoomError) as failed:
            self.client.propagate(changes, on_event=during)
        self.tally.failed += 1
        self.tally.failures.append(f"{type(failed.value).__name__}: {failed.value.message}")
        after = self.state()
        if after != before or len(self.client.log()) != log_before:
            self.tally.partial += 1
        assert after == before, "a failed propagation changed the project"
        assert len(self.client.log()) == log_before
        return failed.value

    def check_consistent(self, revision: int) -> None:
        """The revision's values obey the project's equations: b.x = a.y = 2 a.x and b.y = 2 b.x."""
        assert self.client is not None
        v = self.client.get(revision=revision)
        assert v["b.x"] == v["a.y"] == 2 * v["a.x"] and v["b.y"] == 2 * v["b.x"], v


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Iterator[Net]:
    """Two nodes, a and b, each a model host in its namespace; the solver in the root namespace."""
    work = tmp_path_factory.mktemp("netns")
    lab = netlab.Lab(work)
    net: Net | None = None
    try:
        a, b = lab.node("a"), lab.node("b")
        pki_dir = work / "security"
        pki.init_ca(pki_dir, project="netns")
        for name, ips in (("solver", []), ("tester", []), ("a", [a.ip]), ("b", [b.ip])):
            pki.issue(pki_dir, name, ips=ips)
        (work / "project.yaml").write_text(PROJECT.format(a=a.address, b=b.address, timeout=MODEL_TIMEOUT))
        hosts = {"a": a.serve("a", "netmodels:Stall", pki_dir), "b": b.serve("b", "netmodels:Stall", pki_dir)}
        net = Net(lab, work, pki_dir, a, b, hosts)
        net.start_solver()
        yield net
    finally:
        if net is not None and net.client is not None:
            net.client.close()
        lab.close()
        if net is not None:
            _report(request, net.tally, work)


def _report(request: pytest.FixtureRequest, t: Tally, work: Path) -> None:
    line = (f"namespace propagations: {t.tried} tried, {t.committed} committed, {t.failed} failed cleanly, "
            f"{t.partial} partial commits")
    (work / "tally.txt").write_text("\n".join([line, *t.failures]) + "\n")
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if reporter is not None and capture is not None:
        with capture.global_and_fixture_disabled():  # past pytest's capture, as a summary line
            reporter.write_line(f"\n{line}")
            for failure in t.failures:
                reporter.write_line(f"  failed: {failure}")


def _started(model: str, then) -> tuple[threading.Event, Any]:  # noqa: ANN001
    """An on_event that calls ``then()`` once, when ``model`` starts."""
    seen = threading.Event()

    def on_event(event: Event) -> None:
        if isinstance(event, ModelStarted) and event.model == model and not seen.is_set():
            seen.set()
            then()
    return seen, on_event


def test_propagations_commit_across_the_namespaces(net: Net) -> None:
    head = net.propagate({"a.x": 1.5})
    assert net.client.get(["b.y"], revision=head)["b.y"] == 6.0
    info = net.client.describe(refresh=True)
    assert info.addresses == {"a": net.a.address, "b": net.b.address}


def test_a_link_set_down_while_a_model_evaluates_fails_the_propagation_and_commits_nothing(net: Net) -> None:
    net.propagate({"b.seconds": STALL})
    mark = net.hosts["b"].output.mark()

    def cut() -> None:  # once b's host says it is evaluating: its reply can no longer come back
        net.hosts["b"].output.wait(r"evaluating x=4 ", after=mark, timeout=30)
        net.b.set_link(False)

    seen, on_event = _started("b", cut)
    try:
        error = net.fails({"a.x": 2.0}, during=on_event)
    finally:
        net.b.set_link(True)
    assert seen.is_set()
    assert isinstance(error, (ModelTimeout, ModelUnavailable)) and error.model == "b", error
    # the link is back: the same change commits, the very next time
    net.propagate({"a.x": 2.0})
    net.propagate({"b.seconds": 0.0})


def test_packets_dropped_by_nftables_fail_cleanly_and_the_healed_partition_commits(net: Net) -> None:
    net.propagate({"a.x": 3.0})
    net.b.drop()  # b's host neither hears nor answers the solver
    try:
        assert "drop" in net.b.rules()
        first = net.fails({"a.x": 3.5})  # on the connection that was up: no answer within the deadline
        assert first.model == "b" and isinstance(first, (ModelTimeout, ModelUnavailable)), first
        again = net.fails({"a.x": 3.5})  # on a fresh connection: it cannot be made
        assert again.model == "b" and isinstance(again, (ModelTimeout, ModelUnavailable)), again
        assert net.a.peers(), "a is not partitioned: its connection stays up"
    finally:
        net.b.heal()
    assert "loomtest" not in net.b.rules()
    net.propagate({"a.x": 3.5})


def test_a_partition_of_the_first_model_fails_before_anything_downstream_runs(net: Net) -> None:
    net.a.drop()
    events: list[Event] = []
    try:
        error = net.fails({"a.x": 4.5}, during=events.append)
    finally:
        net.a.heal()
    assert error.model == "a", error
    assert not any(isinstance(e, ModelStarted) and e.model == "b" for e in events)
    net.propagate({"a.x": 4.5})


def test_connections_reset_while_a_model_evaluates_are_retried_by_grpc_and_the_propagation_commits(net: Net) -> None:
    """b's host drops every connection (a reset to the solver) while it evaluates: EvaluateModel fails UNAVAILABLE,
    gRPC's retry policy sends it again on a new connection, b evaluates a second time, and the propagation commits
    as if nothing happened.  Without the retry policy this propagation fails."""
    net.propagate({"b.seconds": 0.5})
    mark = net.hosts["b"].output.mark()
    old = net.b.peers()

    def reset() -> None:
        net.hosts["b"].output.wait(r"evaluating x=11 ", after=mark, timeout=30)
        net.b.kill_connections()

    seen, on_event = _started("b", reset)
    head = net.propagate({"a.x": 5.5}, on_event=on_event)
    assert seen.is_set()
    evaluations = [line for line in net.hosts["b"].output.lines[mark:] if "evaluating x=11 " in line]
    assert len(evaluations) == 2, evaluations  # once cut off, once retried
    assert net.client.get(["b.y"], revision=head)["b.y"] == 22.0
    assert set(net.b.peers()) - set(old)  # the retry went on a new connection
    net.propagate({"b.seconds": 0.0})


def test_a_host_back_on_another_interface_fails_by_name_and_address_until_the_solver_is_told(net: Net) -> None:
    net.propagate({"a.x": 6.0})
    old = net.b.address
    net.hosts["b"].stop()
    net.b.add_link()
    net.b.remove_link(0)  # the machine is on another network now: the old address is gone with its interface
    assert net.b.address != old
    net.hosts["b"] = net.b.serve("b", "netmodels:Stall", net.pki_dir)
    error = net.fails({"a.x": 6.5})
    assert isinstance(error, ModelUnavailable) and error.model == "b", error
    assert error.message.startswith("b: unreachable") and old in error.message, error.message
    # Loom does not go looking for a model: the project (or --model) says where it is; told, the solver
    # reopens the same journal at the same head and the change commits
    before = net.state()
    net.start_solver(f"b={net.b.address}")
    assert net.state() == before
    assert net.client.describe(refresh=True).addresses["b"] == net.b.address
    net.propagate({"a.x": 6.5})


def test_a_host_far_away_is_reached_whatever_the_round_trip(net: Net) -> None:
    """A host 300 ms of round trip away (TCP, then TLS, then HTTP/2 settings take several of them): the model
    client connects and evaluates.  gRPC's min_reconnect_backoff_ms is also the time a connection attempt
    may take; at 100 ms such a host could never be reached."""
    solver = pki.paths(net.pki_dir, "solver")
    link = netlab.SlowLink(net.a.address, delay=0.15)
    client = GrpcModelClient(link.address, name="a", credentials=Credentials(
        ca=str(solver.ca), cert=str(solver.cert), key=str(solver.key)))
    try:
        assert client.evaluate({"x": 2.0, "seconds": 0.0}, timeout=20) == {"y": 4.0}
    finally:
        client.close()
        link.close()
