"""``loom.evolution.v1.EvolutionService`` over a :class:`loom.models.evolution.Workbench`.

Each RPC is request in, one workbench call, response out; the conversions
between the session model and the messages are the functions below.  Loom's
exceptions become gRPC statuses in :func:`loom._status.abort`.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import grpc
from google.protobuf.timestamp_pb2 import Timestamp

from loom._exceptions import LoomError, ValidationError
from loom._status import abort
from loom.models.evolution import (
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
from loom.evolution.v1 import evolution_pb2 as epb
from loom.evolution.v1 import evolution_pb2_grpc
from loom.v1 import parameter_pb2
from loom.codec import to_proto

from .._server import create_server

OPERATORS = {"start": epb.OPERATOR_START, "mutate": epb.OPERATOR_MUTATE, "steer": epb.OPERATOR_STEER,
             "select": epb.OPERATOR_SELECT, "mate-random": epb.OPERATOR_MATE_RANDOM,
             "mate-average": epb.OPERATOR_MATE_AVERAGE}
MODES = {epb.MATING_MODE_UNSPECIFIED: "random", epb.MATING_MODE_RANDOM_SELECTION: "random",
         epb.MATING_MODE_WEIGHTED_AVERAGE: "average"}
POLICIES = {"mark": epb.VIOLATION_POLICY_MARK, "resample": epb.VIOLATION_POLICY_RESAMPLE}
PNG = "image/png"


# -- conversions ----------------------------------------------------------------------------------------------------
def timestamp(seconds: float) -> Timestamp:
    t = Timestamp()
    t.FromNanoseconds(int(seconds * 1e9))
    return t


def spec_to_pb(spec: GeneSpec) -> epb.GeneSpec:
    return epb.GeneSpec(
        name=spec.name, phenotype=spec.phenotype,
        genes=[epb.Gene(path=g.path, name=g.name, scale=g.scale, minimum=g.minimum, maximum=g.maximum, group=g.group,
                        sign=g.sign) for g in spec.genes],
        groups=[epb.GeneGroup(name=k, mirrored=v) for k, v in spec.groups.items()],
        verdicts=list(spec.verdicts), constraints=[c.text for c in spec.constraints],
        on_violation=POLICIES[spec.on_violation], max_resamples=spec.max_resamples)


def spec_from_pb(msg: epb.GeneSpec, *, who: str = "gene spec") -> GeneSpec:
    policy = {v: k for k, v in POLICIES.items()}.get(msg.on_violation, "mark")
    return spec_from_dict({
        "name": msg.name, "phenotype": msg.phenotype,
        "groups": {g.name: {"mirrored": g.mirrored} for g in msg.groups},
        "genes": [{"path": g.path, "name": g.name, "scale": g.scale, "bounds": [g.minimum, g.maximum],
                   "group": g.group, "sign": g.sign or 1.0} for g in msg.genes],
        "verdicts": list(msg.verdicts), "constraints": list(msg.constraints), "on_violation": policy,
        "max_resamples": msg.max_resamples}, who=who)


def settings_to_pb(s: Mapping[str, Any]) -> epb.OperationSettings:
    ranks = [epb.Rank(number=int(str(r["variant"]).split(".")[-1]), weight=float(r["weight"]))
             for r in s.get("ranks", [])]
    mode = {"random": epb.MATING_MODE_RANDOM_SELECTION, "average": epb.MATING_MODE_WEIGHTED_AVERAGE}.get(
        s.get("mode", ""), epb.MATING_MODE_UNSPECIFIED)
    return epb.OperationSettings(rate=float(s.get("rate", 0.0)), variant_count=int(s.get("count", 0)),
                                 momentum=float(s.get("momentum", 0.0)), ranks=ranks, mating_mode=mode,
                                 weights=[float(w) for w in s.get("weights", [])], by_gene=bool(s.get("by_gene")),
                                 parents=list(s.get("parents", [])), variant=str(s.get("variant", "")))


def verdict_to_pb(v: Verdict) -> epb.Verdict:
    return epb.Verdict(revision=v.revision, error=v.error, broken_constraints=list(v.broken), ok=v.ok,
                       values=[parameter_pb2.ParameterValue(path=p, value=to_proto(x), unit=v.units.get(p, ""))
                               for p, x in v.values.items()])


def variant_to_pb(v: Variant) -> epb.Variant:
    msg = epb.Variant(variant_id=v.id, generation=v.generation, number=v.number, genes=v.genes.tolist(),
                      operator=OPERATORS[v.operator], parents=list(v.parents), settings=settings_to_pb(v.settings),
                      resamples=v.resamples, committed_revision=v.committed_revision)
    if v.verdict is not None:
        msg.verdict.CopyFrom(verdict_to_pb(v.verdict))
    return msg


def generation_to_pb(g: Generation) -> epb.Generation:
    return epb.Generation(number=g.number, parent=g.parent, operator=OPERATORS[g.operator],
                          settings=settings_to_pb(g.settings), origin=variant_to_pb(g.origin),
                          variants=[variant_to_pb(v) for v in g.variants], direction=g.direction.tolist(),
                          rate=g.rate, created_at=timestamp(g.created_at))


def session_to_pb(s: Session) -> epb.Session:
    return epb.Session(session_id=s.id, seed=s.seed, spec=spec_to_pb(s.spec), base_revision=s.base_revision,
                       author=s.author, check_verdicts=s.check, momentum=s.momentum,
                       created_at=timestamp(s.created_at), head_generation=s.head,
                       generation_count=len(s.generations))


def phenotype_to_pb(p: Phenotype, units: Mapping[str, str]) -> epb.Phenotype:
    msg = epb.Phenotype(variant_id=p.variant.id, values=[
        parameter_pb2.ParameterValue(path=k, value=to_proto(v), unit=units.get(k, "")) for k, v in p.values.items()])
    if p.mesh is not None:
        msg.mesh_glb.CopyFrom(parameter_pb2.Blob(media_type=p.mesh.media_type, data=p.mesh.data,
                                                 sha256=p.mesh.sha256, size_bytes=p.mesh.size_bytes))
    return msg


def png_blob(data: bytes) -> parameter_pb2.Blob:
    import hashlib

    return parameter_pb2.Blob(media_type=PNG, data=data, sha256=hashlib.sha256(data).hexdigest(),
                              size_bytes=len(data))


def _opt(msg: Any, field: str) -> Any:
    return getattr(msg, field) if msg.HasField(field) else None


def _rpc(empty: Callable[[], Any]) -> Callable:
    """End the RPC with the status of any LoomError its body raises."""

    def wrap(method: Callable) -> Callable:
        @functools.wraps(method)
        def run(self, request, context):  # noqa: ANN001, ANN202
            try:
                return method(self, request, context)
            except LoomError as exc:
                abort(context, exc)
                return empty()

        return run

    return wrap


# -- the servicer ---------------------------------------------------------------------------------------------------
class EvolutionServicer(evolution_pb2_grpc.EvolutionServiceServicer):
    """``loom.evolution.v1.EvolutionService`` over a Workbench."""

    def __init__(self, workbench: Workbench) -> None:
        self.workbench = workbench

    @_rpc(epb.StartSessionResponse)
    def StartSession(self, request, context):  # noqa: N802, ANN001
        kind = request.WhichOneof("spec_source")
        who = request.spec_name or "gene spec"
        if kind == "spec":
            spec = spec_from_pb(request.spec, who=who)
        elif kind == "spec_yaml":
            spec = load_spec(who, text=request.spec_yaml)
        else:
            raise ValidationError(["StartSession: give a gene spec (spec or spec_yaml)"])
        s = self.workbench.start(spec, seed=_opt(request, "seed"), rate=request.rate if request.HasField("rate")
                                 else 1.0, count=request.variant_count or None, check=request.check_verdicts,
                                 author=request.author or context.peer(), momentum=_opt(request, "momentum"))
        return epb.StartSessionResponse(session=session_to_pb(s), generation=generation_to_pb(s.current))

    @_rpc(epb.GetSessionResponse)
    def GetSession(self, request, context):  # noqa: N802, ANN001
        s = self.workbench.session(request.session_id)
        return epb.GetSessionResponse(session=session_to_pb(s), generation=generation_to_pb(s.current))

    @_rpc(epb.ListSessionsResponse)
    def ListSessions(self, request, context):  # noqa: N802, ANN001
        return epb.ListSessionsResponse(sessions=[
            epb.SessionSummary(session_id=s["id"], name=s["name"], seed=s["seed"], created_at=timestamp(s["created_at"]),
                               head_generation=s["head"], generation_count=s["generations"])
            for s in self.workbench.sessions()])

    @_rpc(epb.MutateGenerationResponse)
    def MutateGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.mutate(request.session_id, rate=_opt(request, "rate"), count=request.variant_count or None)
        return epb.MutateGenerationResponse(generation=generation_to_pb(g))

    @_rpc(epb.SteerGenerationResponse)
    def SteerGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.steer(request.session_id, [(r.number, r.weight) for r in request.ranks],
                                 momentum=_opt(request, "momentum"), rate=_opt(request, "rate"),
                                 count=request.variant_count or None)
        return epb.SteerGenerationResponse(generation=generation_to_pb(g))

    @_rpc(epb.SelectVariantResponse)
    def SelectVariant(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.select(request.session_id, request.variant, rate=_opt(request, "rate"),
                                  count=request.variant_count or None)
        return epb.SelectVariantResponse(generation=generation_to_pb(g))

    @_rpc(epb.MateVariantsResponse)
    def MateVariants(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.mate(request.session_id, list(request.parents), mode=MODES[request.mode],
                                weights=list(request.weights), by_gene=request.by_gene,
                                count=request.variant_count or None)
        return epb.MateVariantsResponse(generation=generation_to_pb(g))

    @_rpc(epb.UndoGenerationResponse)
    def UndoGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.undo(request.session_id, _opt(request, "generation"))
        return epb.UndoGenerationResponse(generation=generation_to_pb(g))

    @_rpc(epb.GetGenerationResponse)
    def GetGeneration(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.session(request.session_id).generation(_opt(request, "generation"))
        return epb.GetGenerationResponse(generation=generation_to_pb(g))

    @_rpc(epb.ExpressVariantsResponse)
    def ExpressVariants(self, request, context):  # noqa: N802, ANN001
        number = _opt(request, "generation")
        phenotypes = self.workbench.express(request.session_id, number, meshes=request.include_meshes)
        units = self._units(phenotypes)
        gen = phenotypes[0].variant.generation if phenotypes else -1
        return epb.ExpressVariantsResponse(generation=gen, phenotypes=[phenotype_to_pb(p, units) for p in phenotypes])

    def _units(self, phenotypes: Sequence[Phenotype]) -> dict[str, str]:
        interfaces = self.workbench.interfaces()
        out = {}
        for path in (phenotypes[0].values if phenotypes else {}):
            model, _, param = path.partition(".")
            out[path] = interfaces[model][param].unit
        return out

    @_rpc(epb.CheckVariantsResponse)
    def CheckVariants(self, request, context):  # noqa: N802, ANN001
        g = self.workbench.check(request.session_id, _opt(request, "generation"), again=request.again)
        return epb.CheckVariantsResponse(generation=generation_to_pb(g))

    @_rpc(epb.CommitVariantResponse)
    def CommitVariant(self, request, context):  # noqa: N802, ANN001
        revision, v = self.workbench.commit(request.session_id, request.variant, author=request.author,
                                            message=request.message)
        return epb.CommitVariantResponse(revision=revision, variant=variant_to_pb(v))

    @_rpc(epb.ListLineageResponse)
    def ListLineage(self, request, context):  # noqa: N802, ANN001
        s = self.workbench.session(request.session_id)
        ops = [epb.Operation(index=o["index"], name=o["operation"], settings_json=json.dumps(o["settings"]),
                             at=timestamp(o["at"])) for o in self.workbench.operations(s.id)]
        return epb.ListLineageResponse(generations=[generation_to_pb(g) for g in s.generations],
                                       head_generation=s.head, operations=ops)

    @_rpc(epb.RenderContactSheetResponse)
    def RenderContactSheet(self, request, context):  # noqa: N802, ANN001
        data = self.workbench.contact_sheet(request.session_id, _opt(request, "generation"),
                                            check=request.check_verdicts)
        return epb.RenderContactSheetResponse(image=png_blob(data))

    @_rpc(epb.RenderLineageResponse)
    def RenderLineage(self, request, context):  # noqa: N802, ANN001
        return epb.RenderLineageResponse(image=png_blob(self.workbench.lineage_png(request.session_id)))


def build_server(workbench: Workbench, *, address: str = "127.0.0.1:0", workers: int = 16):
    """(server, port, health) serving the workbench; the caller starts it."""
    servicer = EvolutionServicer(workbench)

    def register(server: grpc.Server) -> Sequence[str]:
        evolution_pb2_grpc.add_EvolutionServiceServicer_to_server(servicer, server)
        return [epb.DESCRIPTOR.services_by_name["EvolutionService"].full_name]

    return create_server(address, register, workers=workers)
