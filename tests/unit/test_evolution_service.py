"""The evolution contract (loom.evolution.v1) as the servicer keeps it: pages, optional fields, typed artifacts.

No network: the servicer's methods are called directly with a stand-in for the gRPC
context, over a Workbench on a fake project (an in-process DoorForm's interface, dry
runs that report what the test says) and an SQLite store in a temporary folder.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from typing import Any

import grpc
import numpy as np
import pytest

from loom import ValidationError
from loom.evolution.v1 import evolution_pb2 as epb
from loom.models.evolution import DryRun, Generation, Workbench
from loom.services.evolution import EvolutionServicer, SqliteSessionStore
from loom.services import _pages
from loom.services.evolution._servicer import next_token, page
from tests.unit.evolution_fakes import Aborted, Context

GLB = "model/gltf-binary"
SPEC = """
name: t
phenotype: form
genes:
  - {path: form.b_pillar_scale, scale: 0.1, bounds: [0.8, 1.4]}
  - {path: "form.lattice[1,0,0,1]", scale: 0.01, bounds: [-0.05, 0.05]}
  - {path: "form.lattice[3,0,0,1]", scale: 0.01, bounds: [-0.05, 0.05]}
"""


class FakeNetwork:
    """A project of one form model at its defaults; dry runs answer ``verdict`` (or fail with ``error``)."""

    def __init__(self) -> None:
        from loom.models.form import DoorForm

        self.interface = DoorForm().interface
        self.error = ""
        self.revision = 0
        self.commits: list[Mapping[str, Any]] = []

    def interfaces(self):  # noqa: ANN201
        free = [f"form.{p.name}" for p in self.interface.inputs]
        return {"form": self.interface}, free, {"form": "loom.models.form:DoorForm"}

    def read(self, paths: Sequence[str]) -> tuple[int, dict[str, Any]]:
        return self.revision, {p: self.interface[p.split(".", 1)[1]].default for p in paths}

    def dry_run(self, change_sets: Sequence[Mapping[str, Any]], paths: Sequence[str]) -> list[DryRun]:
        if self.error:
            return [DryRun(None, {}, {}, self.error) for _ in change_sets]
        return [DryRun(self.revision, {}, {}) for _ in change_sets]

    def commit(self, changes: Mapping[str, Any], *, author: str, message: str) -> int:
        self.commits.append(dict(changes))
        return self.revision  # nothing changed: the head, here revision 0


@pytest.fixture
def service(tmp_path):  # noqa: ANN001, ANN201
    network = FakeNetwork()
    store = SqliteSessionStore.in_folder(tmp_path)
    servicer = EvolutionServicer(Workbench(network, store, scratch_dir=tmp_path))
    servicer.network = network
    yield servicer
    store.close()


def call(servicer: EvolutionServicer, method: str, **fields: Any) -> Any:
    request = getattr(epb, f"{method}Request")(**fields)
    return getattr(servicer, method)(request, Context())


def refused(servicer: EvolutionServicer, method: str, **fields: Any) -> str:
    """The message of an INVALID_ARGUMENT the call ends with."""
    with pytest.raises(Aborted) as caught:
        call(servicer, method, **fields)
    status = caught.value.args[0]
    assert status.code == grpc.StatusCode.INVALID_ARGUMENT, status
    return status.details


def start(servicer: EvolutionServicer, **fields: Any) -> epb.StartSessionResponse:
    return call(servicer, "StartSession", spec_yaml=SPEC, seed=1, **fields)


# -- page tokens -------------------------------------------------------------------------------------------------
def test_a_page_token_is_an_opaque_offset_bound_to_its_list():
    scope = "evolution.ListLineage:abc"
    token = _pages.encode(40, scope)
    assert "40" not in token and "=" not in token
    assert page(epb.ListLineageRequest(page_size=10, page_token=token), scope) == (40, 10)
    assert next_token(40, 10, 11, scope) == _pages.encode(50, scope) and next_token(40, 10, 10, scope) == ""
    for bad in [token, _pages.encode(-1, "evolution.ListLineage:abd"), "x", "not a token!", "A" * 300, token[:-2]]:
        with pytest.raises(ValidationError) as refused:
            page(epb.ListLineageRequest(page_token=bad), "evolution.ListLineage:abd")
        assert refused.value.problems == [f"page_token: {bad[:40]!r} is not a page token of this list; pass the "
                                          "next_page_token of the previous page, or none for the first"]
    with pytest.raises(ValidationError, match="page_token"):  # an offset never issued
        page(epb.ListLineageRequest(page_token=_pages.encode(-1, scope)), scope)


def test_page_size_zero_is_the_default_large_is_the_maximum_negative_is_refused():
    scope = "evolution.ListSessions"
    assert page(epb.ListSessionsRequest(), scope) == (0, 100)
    assert page(epb.ListSessionsRequest(page_size=10**6), scope) == (0, 1000)
    with pytest.raises(ValidationError, match=r"^page_size: -3 is below the minimum 0$"):
        page(epb.ListSessionsRequest(page_size=-3), scope)


# -- the List RPCs -----------------------------------------------------------------------------------------------
def pages(servicer: EvolutionServicer, method: str, items: str, **fields: Any) -> list[list[Any]]:
    out, token = [], ""
    while True:
        r = call(servicer, method, page_token=token, **fields)
        out.append(list(getattr(r, items)))
        token = r.next_page_token
        if not token:
            return out


def test_list_sessions_pages_oldest_first(service):
    ids = [start(service, variant_count=1).session.session_id for _ in range(5)]
    got = pages(service, "ListSessions", "sessions", page_size=2)
    assert [len(p) for p in got] == [2, 2, 1]
    assert [s.session_id for p in got for s in p] == ids
    assert all(s.create_time.seconds > 0 for p in got for s in p)
    whole = call(service, "ListSessions")
    assert [s.session_id for s in whole.sessions] == ids and whole.next_page_token == ""
    assert len(call(service, "ListSessions", page_size=10**6).sessions) == 5
    exact = call(service, "ListSessions", page_size=5)
    assert len(exact.sessions) == 5 and exact.next_page_token == ""  # no empty page after a full one


def test_list_lineage_and_operations_page_and_refuse_each_others_tokens(service):
    sid = start(service, variant_count=1).session.session_id
    for _ in range(4):
        call(service, "MutateGeneration", session_id=sid, variant_count=1)
    call(service, "UndoGeneration", session_id=sid, generation=2)
    got = pages(service, "ListLineage", "generations", session_id=sid, page_size=2)
    assert [[g.number for g in p] for p in got] == [[0, 1], [2, 3], [4]]
    first = call(service, "ListLineage", session_id=sid, page_size=2)
    assert first.head_generation == 2
    ops = pages(service, "ListOperations", "operations", session_id=sid, page_size=4)
    assert [[o.name for o in p] for p in ops] == [["start", "mutate", "mutate", "mutate"], ["mutate", "undo"]]
    assert [o.index for p in ops for o in p] == list(range(6)) and all(o.create_time.seconds for o in ops[0])

    other = start(service, variant_count=1).session.session_id
    message = refused(service, "ListLineage", session_id=other, page_token=first.next_page_token)
    assert message.startswith(f"page_token: {first.next_page_token[:40]!r} is not a page token of this list")
    assert "page_token" in refused(service, "ListOperations", session_id=sid, page_token=first.next_page_token)
    assert "page_token" in refused(service, "ListSessions", page_token=first.next_page_token)
    assert refused(service, "ListSessions", page_token="bogus").startswith("page_token: 'bogus' is not")
    assert refused(service, "ListLineage", session_id=sid, page_size=-1) == "page_size: -1 is below the minimum 0"
    assert refused(service, "ListOperations", session_id=sid, page_size=-1) == "page_size: -1 is below the minimum 0"


# -- no zero that means something else ---------------------------------------------------------------------------
def test_variant_count_unset_means_eight_and_zero_is_refused(service):
    r = start(service)
    sid = r.session.session_id
    assert len(r.generation.variants) == 8
    assert refused(service, "StartSession", spec_yaml=SPEC, variant_count=0) == "variant_count: 0 is below the minimum 1"
    assert refused(service, "StartSession", spec_yaml=SPEC, variant_count=25) == \
        "variant_count: 25 is above the maximum 24"
    for method, fields in [("MutateGeneration", {}), ("SteerGeneration", {"ranks": [epb.Rank(number=1, weight=0.5)]}),
                           ("SelectVariant", {"variant": "1"}), ("MateVariants", {"parents": ["1", "2"]})]:
        assert refused(service, method, session_id=sid, variant_count=0, **fields) == \
            "variant_count: 0 is below the minimum 1"
        assert refused(service, method, session_id=sid, variant_count=-2, **fields) == \
            "variant_count: -2 is below the minimum 1"
        g = call(service, method, session_id=sid, **fields).generation
        assert len(g.variants) == 8 and g.settings.variant_count == 8
        assert len(call(service, method, session_id=sid, variant_count=3, **fields).generation.variants) == 3
    assert len(call(service, "ListLineage", session_id=sid).generations) == 9  # nothing refused made a generation


def test_generation_zero_has_no_parent_and_a_commit_at_revision_zero_is_a_commit(service):
    r = start(service, variant_count=2)
    sid = r.session.session_id
    g0 = r.generation
    assert not g0.HasField("parent") and r.session.base_revision == 0
    assert not any(v.HasField("committed_revision") for v in [g0.origin, *g0.variants])
    g0_settings = g0.settings
    assert g0_settings.HasField("rate") and not g0_settings.HasField("momentum")
    g1 = call(service, "SteerGeneration", session_id=sid, ranks=[epb.Rank(number=1, weight=1.0)]).generation
    assert g1.HasField("parent") and g1.parent == 0 and g1.settings.HasField("momentum")
    mated = call(service, "MateVariants", session_id=sid, parents=["1", "2"],
                 mode=epb.MATING_MODE_WEIGHTED_AVERAGE).generation
    assert not mated.settings.HasField("rate") and not mated.settings.HasField("variant_count")

    committed = call(service, "CommitVariant", session_id=sid, variant="0.0")
    assert committed.revision == 0  # the fake project's head: nothing changed
    assert committed.variant.HasField("committed_revision") and committed.variant.committed_revision == 0
    again = call(service, "GetGeneration", session_id=sid, generation=0).generation
    assert again.origin.HasField("committed_revision") and not again.variants[0].HasField("committed_revision")


def test_a_dry_run_that_failed_has_no_revision_and_one_against_revision_zero_has_it(service):
    sid = start(service, variant_count=1).session.session_id
    checked = call(service, "CheckVariants", session_id=sid).generation
    assert checked.origin.verdict.HasField("revision") and checked.origin.verdict.revision == 0
    service.network.error = "form.lattice: folded"
    failed = call(service, "CheckVariants", session_id=sid, again=True).generation
    assert failed.origin.verdict.error == "form.lattice: folded" and not failed.origin.verdict.HasField("revision")


def test_a_gene_spec_message_leaves_sign_and_max_resamples_to_their_defaults_when_unset(service):
    genes = [epb.Gene(path="form.b_pillar_scale", scale=0.1, minimum=0.8, maximum=1.4),
             epb.Gene(path="form.lattice[1,0,0,0]", scale=0.01, minimum=-0.05, maximum=0.05, group="g"),
             epb.Gene(path="form.lattice[3,0,0,0]", scale=0.01, minimum=-0.05, maximum=0.05, group="g", sign=-1)]
    spec = epb.GeneSpec(name="m", phenotype="form", genes=genes, groups=[epb.GeneGroup(name="g", mirrored=True)])
    s = call(service, "StartSession", spec=spec, variant_count=1).session
    assert [g.sign for g in s.spec.genes] == [1.0, 1.0, -1.0] and all(g.HasField("sign") for g in s.spec.genes)
    assert s.spec.HasField("max_resamples") and s.spec.max_resamples == 4
    spec.max_resamples = 0
    assert call(service, "StartSession", spec=spec, variant_count=1).session.spec.max_resamples == 0
    spec.genes[0].sign = 0  # set, so not +1: refused
    assert "sign 0.0 is neither 1 nor -1" in refused(service, "StartSession", spec=spec)



def test_a_gene_spec_message_setting_an_array_is_refused_by_name(service):
    """set: takes numbers, truth values and text; an array value (found by the fuzzer) is refused, not a crash."""
    from loom.codec import to_proto
    from loom.v1 import parameter_pb2

    genes = [epb.Gene(path="form.b_pillar_scale", scale=0.1, minimum=0.8, maximum=1.4)]
    spec = epb.GeneSpec(name="m", phenotype="form", genes=genes, set_values=[
        parameter_pb2.ParameterValue(path="form.bevel_radius", value=to_proto(np.array([0.01, 0.02])))])
    assert refused(service, "StartSession", spec=spec) == (
        "gene spec: set: form.bevel_radius: a value is a number, a truth value or a short text")
    spec.set_values[0].value.CopyFrom(to_proto(0.01))
    assert call(service, "StartSession", spec=spec, variant_count=1).session.spec.set_values[0].path == \
        "form.bevel_radius"


# -- typed artifacts ---------------------------------------------------------------------------------------------
def test_the_full_view_carries_each_phenotype_as_a_glb_artifact_that_loads_as_a_mesh(service):
    import trimesh

    sid = start(service, variant_count=2).session.session_id
    basic = call(service, "ExpressVariants", session_id=sid)
    assert [p.variant_id for p in basic.phenotypes] == ["0.0", "0.1", "0.2"] and basic.generation == 0
    assert all(not p.artifacts and {v.path for v in p.values} == {"form.b_pillar_scale", "form.lattice"}
               for p in basic.phenotypes)
    assert not call(service, "ExpressVariants", session_id=sid, view=epb.PHENOTYPE_VIEW_BASIC).phenotypes[0].artifacts
    for full in (call(service, "ExpressVariants", session_id=sid, view=epb.PHENOTYPE_VIEW_FULL),
                 call(service, "ExpressVariants", session_id=sid, view=epb.PHENOTYPE_VIEW_FULL, media_types=[GLB])):
        for p in full.phenotypes:
            (artifact,) = p.artifacts
            assert artifact.media_type == GLB and artifact.size_bytes == len(artifact.data) > 0
            mesh = trimesh.load(io.BytesIO(artifact.data), file_type="glb", force="mesh")
            assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) > 0 and len(mesh.vertices) > 0
    meshes = [trimesh.load(io.BytesIO(p.artifacts[0].data), file_type="glb", force="mesh") for p in full.phenotypes]
    assert not np.allclose(meshes[0].vertices, meshes[1].vertices)  # each variant its own surface

    message = refused(service, "ExpressVariants", session_id=sid, view=epb.PHENOTYPE_VIEW_FULL,
                      media_types=["model/stl"])
    assert message == f"session {sid}: no artifact of media type model/stl (the phenotype model form makes {GLB})"
    assert refused(service, "ExpressVariants", session_id=sid, media_types=[GLB]).startswith(
        f"media_types: {GLB} asked for in the basic view")


def test_a_spec_without_a_phenotype_has_values_and_no_artifacts(service):
    sid = call(service, "StartSession", spec_yaml=SPEC.replace("phenotype: form", "phenotype: ''"),
               variant_count=1).session.session_id
    full = call(service, "ExpressVariants", session_id=sid, view=epb.PHENOTYPE_VIEW_FULL)
    assert all(p.values and not p.artifacts for p in full.phenotypes)
    assert "names no phenotype model" in refused(service, "ExpressVariants", session_id=sid,
                                                 view=epb.PHENOTYPE_VIEW_FULL, media_types=[GLB])


# -- documents written before the optional fields ----------------------------------------------------------------
def test_documents_of_the_first_format_read_zero_as_never_committed(service):
    r = start(service, variant_count=1)
    gen = service.workbench.session(r.session.session_id).generation(0)
    doc = json.loads(json.dumps(gen.to_dict()))
    assert doc["format"] == 2 and doc["origin"]["committed_revision"] is None
    del doc["format"]
    doc["origin"]["committed_revision"] = 0
    doc["variants"][0]["verdict"] = {"revision": 0, "values": {}, "units": {}, "error": "folded", "broken": []}
    old = Generation.from_dict(doc)
    assert old.origin.committed_revision is None and old.variants[0].verdict.revision is None
    doc["format"] = 2
    new = Generation.from_dict(doc)
    assert new.origin.committed_revision == 0 and new.variants[0].verdict.revision == 0
