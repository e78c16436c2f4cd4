"""The evolution service through real services: the door project by `loom up`, the service in its own process."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import grpc
import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image

from loom import ValidationError
from loom.evolution.v1 import evolution_pb2 as epb
from loom.evolution.v1 import evolution_pb2_grpc
from loom.models.evolution import load_spec
from loom.services import supervisor
from loom.services.evolution import EvolutionClient

from .conftest import EXAMPLES, tool

pytestmark = pytest.mark.integration

GENES = EXAMPLES / "door" / "genes.yaml"
ARCHETYPE = EXAMPLES / "door" / "genes-archetype.yaml"
PROJECT = EXAMPLES / "door" / "project.yaml"
GLB = "model/gltf-binary"


def lattice_of(spec, genes, shape) -> np.ndarray:  # noqa: ANN001
    """The lattice a gene vector stands for, from the spec alone: plain genes set their element, each styling
    handle adds its weight times its value to the elements it moves (docs/evolution.md)."""
    lattice = np.zeros(shape)
    for g, value in zip(spec.genes, genes):
        if g.is_handle:
            for path, weight in g.moves:
                lattice[tuple(int(i) for i in path[path.index("[") + 1:-1].split(","))] += weight * value
    for g, value in zip(spec.genes, genes):
        if not g.is_handle and g.parameter == "form.lattice":
            lattice[g.index] += value
    return lattice


class Service:
    """``python -m loom.services.evolution`` in its own process, stopped with SIGTERM."""

    def __init__(self, solver: str, state_dir: Path, log: Path) -> None:
        self.solver, self.state_dir, self.log = solver, state_dir, log
        self.process: supervisor.Process | None = None
        self.client: EvolutionClient | None = None

    def start(self) -> EvolutionClient:
        self.process = supervisor.start("the evolution service", [
            sys.executable, "-m", "loom.services.evolution", "--solver", self.solver,
            "--state-dir", str(self.state_dir)], port_file=self.state_dir.parent / "evolution.port", log=self.log)
        self.client = EvolutionClient(f"127.0.0.1:{self.process.wait_serving(60)}")
        self.client.wait_ready()
        return self.client

    def stop(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.process is not None:
            assert self.process.stop(30) == 0
        self.process = None


@pytest.fixture
def evolution(tmp_path):  # noqa: ANN001, ANN201
    services: list[Service] = []

    def start(solver: str) -> Service:
        s = Service(solver, tmp_path / "evolution", tmp_path / "evolution.log")
        services.append(s)
        s.start()
        return s

    yield start
    for s in services:
        s.stop()


def genes_of(generation) -> np.ndarray:  # noqa: ANN001
    return np.array([list(v.genes) for v in [generation.origin, *generation.variants]])


def test_a_session_from_start_to_a_committed_revision_survives_a_restart_and_repeats_by_seed(up, evolution):
    run = up(PROJECT)
    head = run.client.head()
    service = evolution(run.solver)
    client = service.client
    spec = load_spec(GENES)

    started = client.start(GENES.read_text(), spec_name="genes.yaml", seed=42, rate=1.0, author="test")
    sid = started.session.session_id
    g0 = started.generation
    assert started.session.base_revision == head and len(g0.variants) == 8 and not g0.HasField("parent")
    assert all(spec.check_mirrored(np.array(v.genes)) == [] for v in [g0.origin, *g0.variants])
    g1 = client.steer(sid, [(3, 0.5), (5, -0.5)])
    assert list(g1.origin.parents) == ["0.0", "0.3", "0.5"] and g1.parent == 0

    # Phenotypes: the whole generation in the service's process, a GLB artifact each, a mesh with faces.
    expressed = client.express(sid)
    assert [p.variant_id for p in expressed.phenotypes] == [f"1.{k}" for k in range(9)]
    for p in expressed.phenotypes:
        (artifact,) = p.artifacts
        assert artifact.media_type == GLB and artifact.data[:4] == b"glTF"
        mesh = trimesh.load(io.BytesIO(artifact.data), file_type="glb", force="mesh")
        assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) > 0
    assert all(not p.artifacts and p.values for p in client.express(sid, artifacts=False).phenotypes)
    # Verdicts by dry runs: every member judged, nothing committed.
    checked = client.check(sid)
    for v in [checked.origin, *checked.variants]:
        values = {p.path: p for p in v.verdict.values}
        assert v.verdict.error == "" and {"glass.fits_in_door", "cost.unit_cost"} <= set(values)
        assert v.verdict.ok == (not v.verdict.broken_constraints)
    assert run.client.head() == head

    # A restart of the service in the middle of the session: it carries on from SQLite.
    service.stop()
    client = service.start()
    resumed = client.session(sid)
    assert resumed.session.head_generation == 1 and resumed.session.seed == 42
    assert np.array_equal(genes_of(resumed.generation), genes_of(g1))
    assert all(v.HasField("verdict") for v in resumed.generation.variants)

    # The same seed and the same operations give the same variants.
    again = client.start(GENES.read_text(), spec_name="genes.yaml", seed=42, rate=1.0)
    assert np.array_equal(genes_of(again.generation), genes_of(g0))
    assert np.array_equal(genes_of(client.steer(again.session.session_id, [(3, 0.5), (5, -0.5)])), genes_of(g1))

    mated = client.mate(sid, ["2", "7"])
    assert mated.number == 2 and all(list(v.parents) == ["1.2", "1.7"] for v in mated.variants)
    assert client.undo(sid).number == 1
    g3 = client.mutate(sid, rate=0.5)
    assert g3.number == 3 and g3.parent == 1 and g3.rate == 0.5

    committed = client.commit(sid, "4", author="test")
    assert committed.revision == head + 1 == run.client.head()
    assert committed.variant.HasField("committed_revision") and committed.variant.committed_revision == committed.revision
    values = run.client.get(["form.lattice", "form.b_pillar_scale"])
    chosen = np.array(g3.variants[3].genes)
    assert values["form.b_pillar_scale"] == chosen[spec.resolve(["b_pillar_height"])[0]]
    assert np.allclose(values["form.lattice"], lattice_of(spec, chosen, values["form.lattice"].shape), atol=1e-15)
    assert run.client.log(limit=1)[0].author == "test"

    assert [g.number for g in client.iter_lineage(sid)] == [0, 1, 2, 3]
    assert client.list_lineage(sid).head_generation == 3
    assert [o.name for o in client.iter_operations(sid)] == ["start", "steer", "mate", "undo", "mutate", "commit"]
    sheet = Image.open(io.BytesIO(client.contact_sheet(sid, 1)))
    assert sheet.format == "PNG" and sheet.size[0] > 600
    assert Image.open(io.BytesIO(client.lineage_png(sid))).format == "PNG"


def test_loom_evolve_from_serve_to_commit(up):
    run = up(PROJECT)
    head = run.client.head()
    try:
        served = json.loads(run.loom("evolve", "serve", "--json", check=True).stdout)
        assert json.loads((run.run_dir / "evolution.json").read_text())["address"] == served["address"]
        probe, grpcurl = tool("grpc-health-probe"), tool("grpcurl")  # stock tools see it like any other service
        assert subprocess.run([probe, f"-addr={served['address']}"], capture_output=True, timeout=30).returncode == 0
        listed = subprocess.run([grpcurl, "-plaintext", served["address"], "list"], capture_output=True, text=True,
                                timeout=30).stdout
        assert "loom.evolution.v1.EvolutionService" in listed and "grpc.health.v1.Health" in listed
        started = json.loads(run.loom("evolve", "start", str(GENES), "--seed", "5", "--json", check=True).stdout)
        assert started["seed"] == 5 and len(started["members"]) == 9
        ranked = json.loads(run.loom("evolve", "rank", "3+", "5-", "--json", check=True).stdout)
        assert ranked["generation"] == 1 and ranked["members"][0]["parents"] == ["0.0", "0.3", "0.5"]
        checked = json.loads(run.loom("evolve", "check", "--json", check=True).stdout)
        assert all(m["verdict"] is not None for m in checked["members"])
        assert "1.0 (origin)" in run.loom("evolve", "show", check=True).stdout
        sheet = run.run_dir.parent / "sheet.png"
        run.loom("evolve", "sheet", "-o", str(sheet), check=True)
        with Image.open(sheet) as image:
            assert image.format == "PNG"
        bad = run.loom("evolve", "rank", "9+")
        assert bad.returncode == 1 and "generation 1 has no variant 9 to rank (1..8)" in bad.stderr
        locked = json.loads(run.loom("evolve", "lock", "beltline_wedge", "tumblehome", "--json", check=True).stdout)
        assert locked["locked"] == ["beltline_wedge", "tumblehome"]
        unknown = run.loom("evolve", "lock", "beltline")
        assert unknown.returncode == 1 and "no gene or group named 'beltline'" in unknown.stderr
        mutated = json.loads(run.loom("evolve", "mutate", "--rate", "3", "--count", "12", "--json", check=True).stdout)
        spec = load_spec(GENES)
        k = spec.resolve(["beltline_wedge", "tumblehome"])
        assert len(mutated["members"]) == 13
        assert all(np.array_equal(np.array(m["genes"])[k], np.array(ranked["members"][0]["genes"])[k])
                   for m in mutated["members"])
        assert json.loads(run.loom("evolve", "unlock", "tumblehome", "--json", check=True).stdout)["locked"] == [
            "beltline_wedge"]
        run.loom("evolve", "undo", check=True)
        committed = json.loads(run.loom("evolve", "commit", "2", "--json", check=True).stdout)
        assert committed["revision"] == head + 1 == run.client.head()
        lineage = json.loads(run.loom("evolve", "lineage", "--json", check=True).stdout)
        assert [o["operation"] for o in lineage["operations"]] == ["start", "steer", "lock", "mutate", "lock", "undo",
                                                                  "commit"]
    finally:
        run.loom("evolve", "stop")


def test_the_contract_pages_refuses_an_ambiguous_zero_and_types_its_artifacts(up, evolution):
    run = up(PROJECT)
    client = evolution(run.solver).client
    text = GENES.read_text()

    # variant_count: unset means 8; 0 is refused, naming the field, and makes nothing.
    with pytest.raises(ValidationError) as refused:
        client.start(text, count=0)
    assert refused.value.problems == ["variant_count: 0 is below the minimum 1"]
    assert client.sessions() == []
    ids = [client.start(text, seed=k, count=1).session.session_id for k in range(4)]
    first = client.session(ids[0])
    assert len(first.generation.variants) == 1
    with pytest.raises(ValidationError, match="^variant_count: 0 is below the minimum 1$"):
        client.mutate(ids[0], count=0)
    for _ in range(4):
        client.mutate(ids[0], count=1)
    assert len(client.mutate(ids[0]).variants) == 8

    # Sessions a page at a time, oldest first; the convenience reads every page.
    page = client.list_sessions(page_size=3)
    assert [s.session_id for s in page.sessions] == ids[:3] and page.next_page_token
    last = client.list_sessions(page_size=3, page_token=page.next_page_token)
    assert [s.session_id for s in last.sessions] == ids[3:] and last.next_page_token == ""
    assert [s.session_id for s in client.iter_sessions(page_size=1)] == ids == [s.session_id for s in client.sessions()]
    assert len(client.list_sessions(page_size=10**6).sessions) == 4
    # The lineage and the log likewise.
    assert [g.number for g in client.iter_lineage(ids[0], page_size=2)] == [0, 1, 2, 3, 4, 5]
    pages = client.list_lineage(ids[0], page_size=4)
    assert len(pages.generations) == 4 and pages.head_generation == 5 and pages.next_page_token
    assert [o.name for o in client.iter_operations(ids[0], page_size=2)] == ["start"] + ["mutate"] * 5

    # A bad token or page size is INVALID_ARGUMENT naming it, on the wire as through the client.
    with pytest.raises(ValidationError, match=r"^page_token: 'nope' is not a page token of this list"):
        client.list_sessions(page_token="nope")
    with pytest.raises(ValidationError, match="^page_token: .* is not a page token of this list"):
        client.list_lineage(ids[1], page_token=pages.next_page_token)  # another session's
    with pytest.raises(ValidationError, match="^page_size: -1 is below the minimum 0$"):
        client.list_lineage(ids[0], page_size=-1)
    with grpc.insecure_channel(client.address) as channel:
        stub = evolution_pb2_grpc.EvolutionServiceStub(channel)
        with pytest.raises(grpc.RpcError) as raw:
            stub.ListOperations(epb.ListOperationsRequest(session_id=ids[0], page_token="nope"), timeout=30)
        assert raw.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "page_token: 'nope'" in raw.value.details()

    # Artifacts by media type: the form's GLB, a mesh with faces; a media type the form does not make is refused.
    (artifact,) = client.express(ids[0], 0, media_types=[GLB]).phenotypes[1].artifacts
    mesh = trimesh.load(io.BytesIO(artifact.data), file_type="glb", force="mesh")
    assert artifact.media_type == GLB and len(mesh.faces) > 0 and mesh.vertices.shape[1] == 3
    with pytest.raises(ValidationError, match="no artifact of media type model/step"):
        client.express(ids[0], media_types=["model/step"])


def test_steering_with_fits_in_door_as_a_constraint_gives_an_origin_that_passes(up, evolution):
    """The issue's session: after ranking, the new origin failed fits_in_door.  With the constraint set the
    service backs the origin off along V_dir until a dry run passes; the solver, asked directly, agrees."""
    run = up(PROJECT)
    client = evolution(run.solver).client
    data = yaml.safe_load(GENES.read_text())
    data["constraints"] = ["glass.fits_in_door == true"]
    spec_text = yaml.safe_dump(data)
    spec = load_spec("constrained", text=spec_text)
    k = spec.resolve(["b_pillar_height"])[0]
    sid = (started := client.start(spec_text, spec_name="constrained", seed=3, rate=1.0)).session.session_id
    g0 = started.generation
    tallest = int(np.argmax([v.genes[k] for v in g0.variants])) + 1
    # four times the tallest variant's step: the bone at its 1.4 bound, which no longer fits (scenarios/b_pillar.yaml)
    steered = client.steer(sid, [(tallest, 4.0)])
    f = steered.settings.backoff
    assert steered.settings.HasField("backoff") and steered.settings.backoff_passed and 0.0 < f < 1.0
    assert steered.origin.verdict.ok and steered.origin.verdict.error == ""
    origin = np.array(steered.origin.genes)
    state = np.array(g0.origin.genes)
    full = np.clip(state + np.array(steered.direction) / f, spec.lower, spec.upper)
    assert np.allclose(origin, np.clip(state + np.array(steered.direction), spec.lower, spec.upper))

    def fits(genes: np.ndarray) -> bool:
        """glass.fits_in_door after a dry run through the solver (the client SDK, not the service)."""
        changes = {"form.lattice": lattice_of(spec, genes, (5, 2, 3, 3)), "form.b_pillar_scale": float(genes[k])}
        result = run.client.propagate(changes, dry_run=True, outputs=["glass.fits_in_door"])
        try:
            return bool(result.value("glass.fits_in_door"))
        except KeyError:  # unchanged: the head's
            return bool(run.client.get(["glass.fits_in_door"])["glass.fits_in_door"])

    assert fits(origin) and not fits(full)
    # resample: a generation made only of variants that pass, or none and a report
    data["on_violation"], data["max_resamples"] = "resample", 6
    resampled = client.start(yaml.safe_dump(data), spec_name="resample", seed=3, rate=3.0).generation
    assert all(v.verdict.ok for v in [resampled.origin, *resampled.variants])


def test_the_bevel_box_archetype_runs_in_the_door_project(up, evolution):
    run = up(PROJECT)
    client = evolution(run.solver).client
    started = client.start(ARCHETYPE.read_text(), spec_name="genes-archetype.yaml", seed=1, rate=2.0)
    checked = client.check(started.session.session_id)
    for v in [checked.origin, *checked.variants]:
        values = {p.path: p for p in v.verdict.values}
        assert v.verdict.error == "", v.verdict.error
        assert {"glass.fits_in_door", "cost.unit_cost", "form.surface_area"} <= set(values)
    assert run.client.get(["form.shape"])["form.shape"] == "door"  # nothing committed: the head is the door
    committed = client.commit(started.session.session_id, "3")
    assert run.client.get(["form.shape"])["form.shape"] == "archetype" and committed.revision == run.client.head()
    assert run.client.get(["form.glass_radius"])["form.glass_radius"] == 100.0


def test_a_locked_group_stays_identical_over_five_generations_of_every_operator(up, evolution):
    run = up(PROJECT)
    client = evolution(run.solver).client
    sid = client.start(GENES.read_text(), seed=8, rate=2.5).session.session_id
    client.mutate(sid)
    session = client.lock(sid, ["beltline_wedge", "a_pillar_rake", "form.lattice[2,1,2,1]"])
    spec = load_spec(GENES)
    k = spec.resolve(list(session.locked_genes))
    assert list(session.locked_genes) == ["beltline_wedge", "a_pillar_rake", "form.lattice[2,1,2,1]"]
    before = np.array(client.generation(sid).origin.genes)[k]
    made = []
    for _ in range(5):
        made.append(client.mutate(sid, rate=4.0))
        made.append(client.steer(sid, [(1, 0.7), (4, -0.3)]))
        made.append(client.select(sid, "2"))
        made.append(client.mate(sid, ["1", "3", "5"]))
        made.append(client.mate(sid, ["2", "6"], mode="average", weights=[1, 3]))
        made.append(client.select(sid, "1"))
    for g in made:
        for v in [g.origin, *g.variants]:
            assert np.array_equal(np.array(v.genes)[k], before)
    mated = made[3]
    assert [v.variant_id for v in mated.parents] == [mated.origin.variant_id, *list(mated.variants[0].parents)[1:]]
    with pytest.raises(ValidationError, match="no gene or group named 'rake'"):
        client.lock(sid, ["rake"])
    assert list(client.session(sid).session.locked_genes) == list(session.locked_genes)


class _Terminal:
    """``loom`` on a pseudo-terminal, so that readline edits lines as it does for a person."""

    def __init__(self, run, *args: str) -> None:  # noqa: ANN001
        import os
        import pty

        from .conftest import cli_env

        env = cli_env(run.run_dir) | {"TERM": "xterm", "COLUMNS": "160"}
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: become `loom ...` in the project's folder
            os.chdir(run.run_dir.parent)
            os.execve(sys.executable, [sys.executable, "-m", "loom", *args], env)
        self.seen = ""

    def until(self, text: str, count: int, timeout: float = 60.0) -> str:
        """Read until ``text`` has appeared ``count`` times in all output so far."""
        import os
        import select
        import time

        deadline = time.monotonic() + timeout
        while self.seen.count(text) < count:
            left = deadline - time.monotonic()
            assert left > 0, f"no {text!r} #{count} within {timeout:g} s; output so far:\n{self.seen[-2000:]}"
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                self.seen += os.read(self.fd, 65536).decode(errors="replace")
        return self.seen

    def type(self, keys: str) -> None:
        import os

        os.write(self.fd, keys.encode())

    def wait(self) -> int:
        import os

        return os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])


def test_the_interactive_loop_starts_a_session_and_recalls_lines_with_the_arrow_keys(up):
    run = up(PROJECT)
    try:
        run.loom("evolve", "serve", check=True)
        term = _Terminal(run, "evolve", "--no-sheet")
        term.until("evolve> ", 1)
        term.type(f"start {GENES} --seed 5\r")
        term.until("evolve> ", 2)
        term.type("mutate --rate 0.5\r")
        term.until("evolve> ", 3)
        term.type("\x1b[A\r")  # the up arrow recalls the last line: a second mutation
        term.until("evolve> ", 4)
        term.type("quit\r")
        assert term.wait() == 0
        assert "session " in term.seen and "(seed 5)" in term.seen
        sessions = json.loads(run.loom("evolve", "sessions", "--json", check=True).stdout)
        assert len(sessions) == 1 and sessions[0]["head"] == 2  # start, mutate, and the recalled mutate
        history = (run.run_dir / "evolve_history").read_text().splitlines()
        assert history[-3:] == [f"start {GENES} --seed 5", "mutate --rate 0.5", "quit"]  # a repeat is kept once
    finally:
        run.loom("evolve", "stop")
