"""ExportVariant and seeded sessions (issue 12, items 6 and 7) as the servicer keeps them, without a network.

The servicer's methods are called directly over a Workbench on a fake project (an
in-process DoorForm's interface; dry runs record the change sets they are sent) and an
SQLite store in a temporary folder, as tests/unit/test_evolution_service.py does.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import grpc
import numpy as np
import pytest
import trimesh

from loom import Blob
from loom.evolution.v1 import evolution_pb2 as epb
from loom.models.evolution import DryRun, Workbench
from loom.models.form import DoorForm, read_step_surface
from loom.models.form._export import step_bytes
from loom.services.evolution import EvolutionServicer, SqliteSessionStore
from loom.v1 import parameter_pb2
from tests.unit.evolution_fakes import Aborted, Context

SPEC = """
name: t
phenotype: form
genes:
  - {path: form.b_pillar_scale, scale: 0.1, bounds: [0.8, 1.4]}
  - {path: "form.lattice[1,0,0,1]", scale: 0.01, bounds: [-0.05, 0.05]}
  - {path: "form.lattice[3,1,1,2]", scale: 0.01, bounds: [-0.05, 0.05]}
"""


class FakeNetwork:
    """A project of one form model at its defaults, but with a deformed lattice at its head."""

    def __init__(self) -> None:
        self.interface = DoorForm().interface
        self.sent: list[Mapping[str, Any]] = []
        self.commits: list[Mapping[str, Any]] = []
        self.head_lattice = np.full((5, 2, 2, 3), 0.01)

    def interfaces(self):  # noqa: ANN201
        free = [f"form.{p.name}" for p in self.interface.inputs]
        return {"form": self.interface}, free, {"form": "loom.models.form:DoorForm"}

    def read(self, paths: Sequence[str]) -> tuple[int, dict[str, Any]]:
        out = {p: self.interface[p.split(".", 1)[1]].default for p in paths}
        if "form.lattice" in out:
            out["form.lattice"] = self.head_lattice.copy()
        return 3, out

    def dry_run(self, change_sets: Sequence[Mapping[str, Any]], paths: Sequence[str]) -> list[DryRun]:
        self.sent.extend(change_sets)
        return [DryRun(3, {}, {}) for _ in change_sets]

    def commit(self, changes: Mapping[str, Any], *, author: str, message: str) -> int:
        self.commits.append(changes)
        return 4


@pytest.fixture
def service(tmp_path):  # noqa: ANN001, ANN201
    network = FakeNetwork()
    store = SqliteSessionStore.in_folder(tmp_path)
    servicer = EvolutionServicer(Workbench(network, store, scratch_dir=tmp_path))
    servicer.network, servicer.store = network, store
    yield servicer
    store.close()


def call(servicer: EvolutionServicer, method: str, request: Any) -> Any:
    return getattr(servicer, method)(request, Context())


def refused(servicer: EvolutionServicer, method: str, request: Any, code=grpc.StatusCode.INVALID_ARGUMENT) -> str:  # noqa: ANN001
    with pytest.raises(Aborted) as caught:
        call(servicer, method, request)
    status = caught.value.args[0]
    assert status.code == code, status
    return status.details


def start(servicer: EvolutionServicer, **fields: Any) -> epb.StartSessionResponse:
    return call(servicer, "StartSession", epb.StartSessionRequest(spec_yaml=SPEC, seed=1, check_verdicts=True,
                                                                  **fields))


# -- ExportVariant ---------------------------------------------------------------------------------------------------
def test_export_variant_sends_the_printable_solid_of_any_variant_and_commits_nothing(service) -> None:
    sid = start(service).session.session_id
    r = call(service, "ExportVariant", epb.ExportVariantRequest(session_id=sid, variant="0.5",
                                                               format=epb.EXPORT_FORMAT_STL, scale=0.1))
    assert r.variant_id == "0.5" and r.file.media_type == "model/stl" and r.file.size_bytes == len(r.file.data)
    mesh = trimesh.load(io.BytesIO(r.file.data), file_type="stl")
    assert mesh.is_watertight and mesh.volume > 0
    # the variant's own form: the session's values through an in-process DoorForm
    wb = service.workbench
    s = wb.session(sid)
    inputs = wb.phenotype(s).inputs(s, s.variant("0.5").genes)
    lo, hi = DoorForm().evaluate_outputs(inputs, ["bbox"])["bbox"] * 100.0
    assert mesh.extents[0] == pytest.approx((hi - lo)[0], abs=2.0 + 0.3)
    assert service.network.commits == []
    assert wb.session(sid).variant("0.5").committed_revision is None


def test_export_variant_names_what_is_wrong(service) -> None:
    sid = start(service).session.session_id
    assert refused(service, "ExportVariant", epb.ExportVariantRequest(session_id=sid, variant="0.1")) == (
        "format: EXPORT_FORMAT_UNSPECIFIED is not an export format; give EXPORT_FORMAT_STEP, EXPORT_FORMAT_STL or "
        "EXPORT_FORMAT_GLB")
    assert refused(service, "ExportVariant", epb.ExportVariantRequest(session_id=sid, variant="0.9",
                                                                      format=epb.EXPORT_FORMAT_STEP),
                   grpc.StatusCode.NOT_FOUND) == (f"session {sid}: generation 0 has no variant 9 (0 is its origin, "
                                                  f"1..8 its variants)")
    assert refused(service, "ExportVariant", epb.ExportVariantRequest(session_id="nope", variant="0.1",
                                                                      format=epb.EXPORT_FORMAT_STL),
                   grpc.StatusCode.NOT_FOUND) == "session nope: no such session"
    message = refused(service, "ExportVariant", epb.ExportVariantRequest(
        session_id=sid, variant="0.1", format=epb.EXPORT_FORMAT_STEP, scale=20.0))
    assert "scale: 20 is outside 0.001 to 10" in message and "format: step is the exact surface" in message
    assert refused(service, "ExportVariant", epb.ExportVariantRequest(
        session_id=sid, variant="0.1", format=epb.EXPORT_FORMAT_STL, printable=True, wall_thickness_mm=-1)) == (
        "thickness: -1 mm is not a positive number of millimetres")


# -- seeded sessions -------------------------------------------------------------------------------------------------
def _designer() -> Any:
    lattice = np.random.default_rng(8).uniform(-0.03, 0.03, (5, 2, 2, 3))
    return DoorForm().geometry(b_pillar_scale=1.3).surface(lattice)


def test_a_seeded_session_starts_at_the_seed_and_sends_it_with_every_change_set(service, tmp_path) -> None:
    designer = _designer()
    data = step_bytes(designer, name="designer")
    r = start(service, seed_surface=parameter_pb2.Blob(media_type="model/step", data=data))
    sid = r.session.session_id
    origin = r.generation.origin
    # the lattice and the bone undeformed (the head's lattice of 0.01 m is not applied to the seed)
    assert list(origin.genes) == [1.0, 0.0, 0.0]
    t = np.linspace(0.0, 1.0, DoorForm().resolution)
    samples = service.workbench.samples(sid, 0)
    assert np.abs(samples[0] - designer.grid(t, t)).max() < 1e-4  # within 0.1 mm at generation 0
    assert np.abs(samples[1] - designer.grid(t, t)).max() > 1e-4  # a mutant moves
    # the members, each with its own bone scale, sampled in one batch (DoorForm.sample_variants) are the surfaces
    # the form model evaluates for them one at a time
    session = service.workbench.session(sid)
    form = service.workbench.phenotype(session).form
    members = session.current.members
    assert len({float(v.genes[0]) for v in members}) == len(members)
    for k, v in enumerate(members):
        inputs = service.workbench.phenotype(session).inputs(session, v.genes)
        control = form.evaluate_outputs(inputs, ["control_net"])["control_net"]
        exact = form.base("seed", seed_surface=inputs["seed_surface"]).surface.with_control(control).grid(t, t)
        assert np.abs(samples[k] - exact).max() < 1e-9, v.id
    # every dry run (here: the check of generation 0) carried the seed
    assert len(service.network.sent) == 9
    for changes in service.network.sent:
        assert changes["form.shape"] == "seed" and changes["form.seed_surface"].data == data
    # the STEP export of the origin reads back as the seed
    step = call(service, "ExportVariant", epb.ExportVariantRequest(session_id=sid, variant="0.0",
                                                                  format=epb.EXPORT_FORMAT_STEP)).file.data
    assert np.abs(read_step_surface(step).grid(t, t) - designer.grid(t, t)).max() < 1e-9
    # and a restarted service reads the seed back from the store
    fresh = Workbench(service.network, service.store, scratch_dir=tmp_path)
    assert np.abs(fresh.samples(sid, 0)[0] - designer.grid(t, t)).max() < 1e-4
    assert fresh.session(sid).values(origin.genes)["form.seed_surface"] == Blob("model/step", data)


def test_a_bad_seed_is_refused_naming_seed_surface_and_starts_nothing(service) -> None:
    for blob, message in (
            (parameter_pb2.Blob(media_type="model/step", data=b"hello"),
             "seed_surface: is not a STEP file (it does not start with ISO-10303-21)"),
            (parameter_pb2.Blob(media_type="model/step", sha256="ab" * 32, size_bytes=10),
             "seed_surface: no bytes (sha256 abababababababab); send the STEP file itself, not its hash"),
            (parameter_pb2.Blob(media_type="image/png", data=step_bytes(_designer())),
             "seed_surface: media type 'image/png'; a seed surface is model/step")):
        assert refused(service, "StartSession", epb.StartSessionRequest(spec_yaml=SPEC, seed_surface=blob)) == message
    no_phenotype = SPEC.replace("phenotype: form", "phenotype: ''")
    assert refused(service, "StartSession", epb.StartSessionRequest(
        spec_yaml=no_phenotype, seed_surface=parameter_pb2.Blob(media_type="model/step", data=b"x"))) == (
        "seed_surface: the gene spec names no phenotype model to seed")
    # a spec that sets (or evolves) what the seed pins would be overridden in every change set: refused
    sets_shape = SPEC + "set:\n  form.shape: archetype\n"
    assert refused(service, "StartSession", epb.StartSessionRequest(
        spec_yaml=sets_shape, seed_surface=parameter_pb2.Blob(media_type="model/step", data=step_bytes(_designer())))
    ) == ("seed_surface: the gene spec evolves or sets form.shape, which a seeded session pins (shape 'seed' and "
          "this surface); take it out of the spec to seed")
    assert service.workbench.sessions() == []
