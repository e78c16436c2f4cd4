"""``loom.evolution.v1.EvolutionService`` over a :class:`loom.models.evolution.Workbench`.

Each RPC is request in, one workbench call, response out; the conversions
between the session model and the messages are the functions below, and the
List RPCs page with the services' page tokens (:mod:`loom.services._pages`).  Every method is wrapped by
:func:`loom.services._rpc.rpc`, so Loom's exceptions become gRPC statuses.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from typing import Any

import grpc
import numpy as np
from google.protobuf.timestamp_pb2 import Timestamp

from loom import Blob
from loom._exceptions import ValidationError
from loom.access import Identity, Security
from loom.codec import from_proto, to_proto
from loom.paths import split_path
from loom.evolution.v1 import evolution_pb2 as epb
from loom.evolution.v1 import evolution_pb2_grpc
from loom.models.evolution import (
    MAX_COUNT,
    MAX_NAME_LENGTH,
    Generation,
    GeneSpec,
    Phenotype,
    Session,
    Variant,
    Verdict,
    Workbench,
    load_spec,
    spec_from_dict,
)
from loom.v1 import parameter_pb2

from .. import _pages
from .._rpc import rpc
from .._auth import Authorize, caller
from .._server import Served, ServerSecurity, create_server

OPERATORS = {"start": epb.OPERATOR_START, "mutate": epb.OPERATOR_MUTATE, "steer": epb.OPERATOR_STEER,
             "select": epb.OPERATOR_SELECT, "mate-random": epb.OPERATOR_MATE_RANDOM,
             "mate-average": epb.OPERATOR_MATE_AVERAGE}
MODES = {epb.MATING_MODE_UNSPECIFIED: "random", epb.MATING_MODE_RANDOM_SELECTION: "random",
         epb.MATING_MODE_WEIGHTED_AVERAGE: "average"}
POLICIES = {"mark": epb.VIOLATION_POLICY_MARK, "resample": epb.VIOLATION_POLICY_RESAMPLE}
PNG = "image/png"
#: ExportVariant's formats (issue 12, item 6).
EXPORT_FORMATS = {epb.EXPORT_FORMAT_STEP: "step", epb.EXPORT_FORMAT_STL: "stl", epb.EXPORT_FORMAT_GLB: "glb"}


# -- conversions ----------------------------------------------------------------------------------------------------
def timestamp(seconds: float) -> Timestamp:
    t = Timestamp()
    t.FromNanoseconds(int(seconds * 1e9))
    return t


def spec_to_pb(spec: GeneSpec) -> epb.GeneSpec:
    return epb.GeneSpec(
        name=spec.name, phenotype=spec.phenotype,
        genes=[epb.Gene(path=g.path, name=g.name, scale=g.scale, minimum=g.minimum, maximum=g.maximum, group=g.group,
                        sign=g.sign, moves=[epb.GeneMove(path=p, weight=w) for p, w in g.moves])
               for g in spec.genes],  # every gene explicit, its sign too
        groups=[epb.GeneGroup(name=k, mirrored=v) for k, v in spec.groups.items()],
        verdicts=list(spec.verdicts), constraints=[c.text for c in spec.constraints],
        on_violation=POLICIES[spec.on_violation], max_resamples=spec.max_resamples, fixed=list(spec.fixed),
        set_values=[parameter_pb2.ParameterValue(path=k, value=to_proto(v)) for k, v in spec.set_values.items()])


def spec_from_pb(msg: epb.GeneSpec, *, who: str = "gene spec") -> GeneSpec:
    policy = {v: k for k, v in POLICIES.items()}.get(msg.on_violation, "mark")
    return spec_from_dict({
        "name": msg.name, "phenotype": msg.phenotype,
        "groups": {g.name: {"mirrored": g.mirrored} for g in msg.groups},
        "genes": [{"path": g.path, "name": g.name, "scale": g.scale, "bounds": [g.minimum, g.maximum],
                   "group": g.group, "sign": g.sign if g.HasField("sign") else 1.0,
                   **({"moves": {m.path: m.weight for m in g.moves}} if g.moves else {})} for g in msg.genes],
        "verdicts": list(msg.verdicts), "constraints": list(msg.constraints), "on_violation": policy,
        "fixed": list(msg.fixed), "set": {v.path: _plain(from_proto(v.value)) for v in msg.set_values},
        **({"max_resamples": msg.max_resamples} if msg.HasField("max_resamples") else {})}, who=who)


def _plain(value: Any) -> Any:
    """A set value as the spec keeps it: a number, a truth value or text (a numpy scalar as Python's); anything
    else, an array among them, is left for the spec to refuse by name."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def settings_to_pb(s: Mapping[str, Any]) -> epb.OperationSettings:
    ranks = [epb.Rank(number=int(str(r["variant"]).split(".")[-1]), weight=float(r["weight"]))
             for r in s.get("ranks", [])]
    mode = {"random": epb.MATING_MODE_RANDOM_SELECTION, "average": epb.MATING_MODE_WEIGHTED_AVERAGE}.get(
        s.get("mode", ""), epb.MATING_MODE_UNSPECIFIED)
    msg = epb.OperationSettings(ranks=ranks, mating_mode=mode, weights=[float(w) for w in s.get("weights", [])],
                                by_gene=bool(s.get("by_gene")), parents=list(s.get("parents", [])),
                                variant=str(s.get("variant", "")))
    if s.get("rate") is not None:
        msg.rate = float(s["rate"])
    if s.get("count") is not None:
        msg.variant_count = int(s["count"])
    if s.get("momentum") is not None:
        msg.momentum = float(s["momentum"])
    if s.get("backoff") is not None:
        msg.backoff = float(s["backoff"])
        msg.backoff_passed = bool(s.get("backoff_passed"))
    return msg


def verdict_to_pb(v: Verdict) -> epb.Verdict:
    msg = epb.Verdict(error=v.error, broken_constraints=list(v.broken), ok=v.ok,
                      values=[parameter_pb2.ParameterValue(path=p, value=to_proto(x), unit=v.units.get(p, ""))
                              for p, x in v.values.items()])
    if v.revision is not None:
        msg.revision = v.revision
    return msg


def variant_to_pb(v: Variant) -> epb.Variant:
    msg = epb.Variant(variant_id=v.id, generation=v.generation, number=v.number, genes=v.genes.tolist(),
                      operator=OPERATORS[v.operator], parents=list(v.parents), settings=settings_to_pb(v.settings),
                      resamples=v.resamples)
    if v.committed_revision is not None:
        msg.committed_revision = v.committed_revision
    if v.verdict is not None:
        msg.verdict.CopyFrom(verdict_to_pb(v.verdict))
    return msg


def generation_to_pb(g: Generation) -> epb.Generation:
    msg = epb.Generation(number=g.number, operator=OPERATORS[g.operator], settings=settings_to_pb(g.settings),
                         origin=variant_to_pb(g.origin), variants=[variant_to_pb(v) for v in g.variants],
                         direction=g.direction.tolist(), rate=g.rate, create_time=timestamp(g.created_at),
                         parents=[variant_to_pb(v) for v in g.parents])
    if g.parent >= 0:  # the session model's -1: generation 0 has no parent
        msg.parent = g.parent
    return msg


def session_to_pb(s: Session) -> epb.Session:
    return epb.Session(session_id=s.id, seed=s.seed, spec=spec_to_pb(s.spec), base_revision=s.base_revision,
                       author=s.author, check_verdicts=s.check, momentum=s.momentum,
                       create_time=timestamp(s.created_at), head_generation=s.head,
                       generation_count=len(s.generations), locked_genes=s.locked_names)


def blob_to_pb(b: Blob) -> parameter_pb2.Blob:
    return parameter_pb2.Blob(media_type=b.media_type, data=b.data, sha256=b.sha256, size_bytes=b.size_bytes)


def phenotype_to_pb(p: Phenotype, units: Mapping[str, str]) -> epb.Phenotype:
    return epb.Phenotype(variant_id=p.variant.id, artifacts=[blob_to_pb(a) for a in p.artifacts], values=[
        parameter_pb2.ParameterValue(path=k, value=to_proto(v), unit=units.get(k, "")) for k, v in p.values.items()])


def png_blob(data: bytes) -> parameter_pb2.Blob:
    return parameter_pb2.Blob(media_type=PNG, data=data, sha256=hashlib.sha256(data).hexdigest(),
                              size_bytes=len(data))


def _opt(msg: Any, field: str) -> Any:
    return getattr(msg, field) if msg.HasField(field) else None


def page(request: Any, scope: str) -> tuple[int, int]:
    """(offset, size) of the page a List request asks for: page_size and page_token checked (AIP-158).

    A token is the offset of the page's first item, bound to ``scope`` (the RPC and its session): the lists
    only grow at their end, so an offset names the same place in every later read.
    """
    size = _pages.page_size(request.page_size)
    if not request.page_token:
        return 0, size
    offset = _pages.decode(request.page_token, scope)
    if offset < 0:  # never issued: forged
        raise ValidationError([f"page_token: {request.page_token[:40]!r} is not a page token of this list; "
                               "pass the next_page_token of the previous page, or none for the first"])
    return offset, size


def next_token(offset: int, size: int, got: int, scope: str) -> str:
    """The next_page_token after a page of ``size`` from ``offset`` that found ``got`` items (size + 1 asked)."""
    return _pages.encode(offset + size, scope) if got > size else ""


def variant_count(request: Any) -> int | None:
    """The request's variant_count: None when unset (the default, 8); ValidationError outside 1..8."""
    if not request.HasField("variant_count"):
        return None
    n = request.variant_count
    if n < 1:
        raise ValidationError([f"variant_count: {n} is below the minimum 1"])
    if n > MAX_COUNT:
        raise ValidationError([f"variant_count: {n} is above the maximum {MAX_COUNT}"])
    return n


def media_types(request: epb.ExpressVariantsRequest, makes: Sequence[str]) -> list[str]:
    """The media types of the artifacts an ExpressVariantsRequest asks for (none in the basic view)."""
    view, wanted = request.view, list(request.media_types)
    if view == epb.PHENOTYPE_VIEW_FULL:
        return wanted or list(makes)
    if view not in (epb.PHENOTYPE_VIEW_UNSPECIFIED, epb.PHENOTYPE_VIEW_BASIC):
        raise ValidationError([f"view: {view} is not a PhenotypeView"])
    if wanted:
        raise ValidationError([f"media_types: {', '.join(wanted)} asked for in the basic view; artifacts come "
                               f"only with view PHENOTYPE_VIEW_FULL"])
    return []


# -- the servicer ---------------------------------------------------------------------------------------------------
class EvolutionServicer(evolution_pb2_grpc.EvolutionServiceServicer):
    """``loom.evolution.v1.EvolutionService`` over a Workbench."""

    def __init__(self, workbench: Workbench) -> None:
        self.workbench = workbench

    @rpc
    def StartSession(self, request, context):  # noqa: N802, ANN001
        kind = request.WhichOneof("spec_source")
        if len(request.spec_name) > MAX_NAME_LENGTH:
            raise ValidationError([f"spec_name: {len(request.spec_name)} characters, more than {MAX_NAME_LENGTH}"])
        who = request.spec_name or "gene spec"
        if kind == "spec":
            spec = spec_from_pb(request.spec, who=who)
        elif kind == "spec_yaml":
            spec = load_spec(who, text=request.spec_yaml)
        else:
            raise ValidationError(["StartSession: give a gene spec (spec or spec_yaml)"])
        count = variant_count(request)
        spec_to_pb(spec)  # the spec fits the wire before anything is stored
        s = self.workbench.start(spec, seed=_opt(request, "seed"), rate=request.rate if request.HasField("rate")
                                 else 1.0, count=count, check=request.check_verdicts,
                                 author=_author(request, context), momentum=_opt(request, "momentum"),
                                 seed_surface=seed_surface(request))
        return epb.StartSessionResponse(session=session_to_pb(s), generation=generation_to_pb(s.current))

    @rpc
    def GetSession(self, request, context):  # noqa: N802, ANN001
        s = self.workbench.session(request.session_id)
        return epb.GetSessionResponse(session=session_to_pb(s), generation=generation_to_pb(s.current))

    @rpc
    def ListSessions(self, request, context):  # noqa: N802, ANN001
        scope = "evolution.ListSessions"
        offset, size = page(request, scope)
        rows = self.workbench.sessions(offset=offset, limit=size + 1)
        return epb.ListSessionsResponse(sessions=[
            epb.SessionSummary(session_id=s["id"], name=s["name"], seed=s["seed"],
                               create_time=timestamp(s["created_at"]), head_generation=s["head"],
                               generation_count=s["generations"])
            for s in rows[:size]], next_page_token=next_token(offset, size, len(rows), scope))

    @rpc
    def MutateGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.mutate(request.session_id, rate=_opt(request, "rate"), count=variant_count(request))
        return epb.MutateGenerationResponse(generation=generation_to_pb(g))

    @rpc
    def SteerGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.steer(request.session_id, [(r.number, r.weight) for r in request.ranks],
                                 momentum=_opt(request, "momentum"), rate=_opt(request, "rate"),
                                 count=variant_count(request))
        return epb.SteerGenerationResponse(generation=generation_to_pb(g))

    @rpc
    def SelectVariant(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.select(request.session_id, request.variant, rate=_opt(request, "rate"),
                                  count=variant_count(request))
        return epb.SelectVariantResponse(generation=generation_to_pb(g))

    @rpc
    def MateVariants(self, request, context):  # noqa: N802, ANN001
        if request.mode not in MODES:
            raise ValidationError([f"mode: {request.mode} is not a MatingMode"])
        g = self.workbench.mate(request.session_id, list(request.parents), mode=MODES[request.mode],
                                weights=list(request.weights), by_gene=request.by_gene,
                                count=variant_count(request))
        return epb.MateVariantsResponse(generation=generation_to_pb(g))

    @rpc
    def UndoGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.undo(request.session_id, _opt(request, "generation"))
        return epb.UndoGenerationResponse(generation=generation_to_pb(g))

    @rpc
    def GetGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.session(request.session_id).generation(_opt(request, "generation"))
        return epb.GetGenerationResponse(generation=generation_to_pb(g))

    @rpc
    def ExpressVariants(self, request, context):  # noqa: N802, ANN001
        wanted = media_types(request, self.workbench.artifact_media_types(request.session_id))
        gen, phenotypes = self.workbench.express(request.session_id, _opt(request, "generation"), media_types=wanted)
        units = self._units(phenotypes)
        return epb.ExpressVariantsResponse(generation=gen.number,
                                           phenotypes=[phenotype_to_pb(p, units) for p in phenotypes])

    def _units(self, phenotypes: Sequence[Phenotype]) -> dict[str, str]:
        interfaces = self.workbench.interfaces()
        out = {}
        for path in (phenotypes[0].values if phenotypes else {}):
            model, param = split_path(path)
            out[path] = interfaces[model][param].unit
        return out

    @rpc
    def CheckVariants(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.check(request.session_id, _opt(request, "generation"), again=request.again)
        return epb.CheckVariantsResponse(generation=generation_to_pb(g))

    @rpc
    def CommitVariant(self, request, context):  # noqa: N802, ANN001
        author, message = request.author, request.message
        who = caller()
        if who is not None:  # the solver records the evolution service as the author: the message says for whom
            author = who.name
            message = message or f"evolution session {request.session_id}: variant {request.variant}, for {who.name}"
        revision, v = self.workbench.commit(request.session_id, request.variant, author=author, message=message)
        return epb.CommitVariantResponse(revision=revision, variant=variant_to_pb(v))

    @rpc
    def ListLineage(self, request, context):  # noqa: N802, ANN001
        scope = f"evolution.ListLineage:{request.session_id}"
        offset, size = page(request, scope)
        s = self.workbench.session(request.session_id)
        head, generations = s.head, s.generations[offset:offset + size + 1]
        return epb.ListLineageResponse(generations=[generation_to_pb(g) for g in generations[:size]],
                                       head_generation=head,
                                       next_page_token=next_token(offset, size, len(generations), scope))

    @rpc
    def ListOperations(self, request, context):  # noqa: N802, ANN001
        scope = f"evolution.ListOperations:{request.session_id}"
        offset, size = page(request, scope)
        rows = self.workbench.operations(request.session_id, offset=offset, limit=size + 1)
        ops = [epb.Operation(index=o["index"], name=o["operation"], settings_json=json.dumps(o["settings"]),
                             create_time=timestamp(o["at"])) for o in rows[:size]]
        return epb.ListOperationsResponse(operations=ops, next_page_token=next_token(offset, size, len(rows), scope))

    @rpc
    def RenderContactSheet(self, request, context):  # noqa: N802, ANN001
        data = self.workbench.contact_sheet(request.session_id, _opt(request, "generation"),
                                            check=request.check_verdicts)
        return epb.RenderContactSheetResponse(image=png_blob(data))

    @rpc
    def RenderLineage(self, request, context):  # noqa: N802, ANN001
        return epb.RenderLineageResponse(image=png_blob(self.workbench.lineage_png(request.session_id)))

    @rpc
    def LockGenes(self, request, context):  # noqa: N802, ANN001
        s = self.workbench.lock(request.session_id, list(request.lock), unlock=list(request.unlock))
        return epb.LockGenesResponse(session=session_to_pb(s))

    @rpc
    def ExportVariant(self, request, context):  # noqa: N802, ANN001
        fmt = EXPORT_FORMATS.get(request.format)
        if fmt is None:
            named = epb.ExportFormat.Name(request.format) if request.format in epb.ExportFormat.values() \
                else str(request.format)
            raise ValidationError([f"format: {named} is not an export format; give EXPORT_FORMAT_STEP, "
                                   f"EXPORT_FORMAT_STL or EXPORT_FORMAT_GLB"])
        v, blob = self.workbench.export(request.session_id, request.variant, format=fmt, printable=request.printable,
                                        scale=_opt(request, "scale"), thickness_mm=_opt(request, "wall_thickness_mm"),
                                        resolution=_opt(request, "resolution"))
        return epb.ExportVariantResponse(file=blob_to_pb(blob), variant_id=v.id)


def seed_surface(request: epb.StartSessionRequest) -> Blob | None:
    """The StartSessionRequest's seed surface (issue 12, item 7): None when unset; the bytes must travel."""
    if not request.HasField("seed_surface"):
        return None
    b = request.seed_surface
    if not b.data:
        raise ValidationError([f"seed_surface: no bytes (sha256 {b.sha256[:16] or 'none'}); send the STEP file "
                               f"itself, not its hash"])
    return Blob(b.media_type or "model/step", bytes(b.data))


def _author(request, context) -> str:  # noqa: ANN001
    """Who started a session: the authenticated identity, else what the request says (or the peer)."""
    who = caller()
    return who.name if who is not None else request.author or context.peer()


def authorizer(security: Security) -> Authorize:
    """Committing a variant needs the project's ``evolve`` permission; everything else ``read``."""

    def authorize(method: str, request: Any, identity: Identity) -> None:
        if method.endswith("/CommitVariant"):
            security.require(identity, "evolve", "commit an evolved variant")
        else:
            security.require(identity, "read", "evolve forms of the project")
    return authorize


def build_server(workbench: Workbench, *, address: str = "127.0.0.1:0", workers: int = 16,
                 security: ServerSecurity | None = None, insecure: bool = False, health_port: int = -1,
                 token_port: int = -1) -> Served:
    """A server of the workbench, not started."""
    servicer = EvolutionServicer(workbench)

    def register(server: grpc.Server) -> Sequence[str]:
        evolution_pb2_grpc.add_EvolutionServiceServicer_to_server(servicer, server)
        return [epb.DESCRIPTOR.services_by_name["EvolutionService"].full_name]

    return create_server(address, register, workers=workers, security=security, insecure=insecure,
                         health_port=health_port, token_port=token_port)
