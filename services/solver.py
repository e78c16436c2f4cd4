"""The solver service: ``loom.v1.SolverService`` over one project.

    python -m loom.services.solver examples/loop/project.yaml --model sizing=127.0.0.1:50061 --port 50051

It connects to every model (the addresses of hosted models come from ``--model``
flags or ``LOOM_MODELS="name=host:port,..."``, usually passed by ``loom up``;
remote models use the address in the project file), binds the project against
their interfaces, opens the journal in the project's state folder, solves what
has no value yet, and serves.  The servicer only translates: request in, engine
call, response out; Loom errors become gRPC statuses in :mod:`loom._status`.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import logging
import queue
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import grpc
from grpc_health.v1 import health_pb2
from grpc_health.v1.health import HealthServicer

from loom import codec
from loom._exceptions import IncompatibleModel, LoomError, ModelTimeout, ModelUnavailable
from loom._status import status_proto
from loom.client import GrpcModelClient, ReplicatedModelClient
from loom.codec import duration, from_proto, to_proto
from loom.evaluation import ModelClient
from loom.events import Change, Committed, Event, LoopIteration, ModelFinished, ModelStarted, ValueChange
from loom.journal import Journal
from loom.project import bind, load_project
from loom.solver import Engine, explain_unbindable
from loom.types import ValueType
from loom.v1 import parameter_pb2 as pb
from loom.v1 import solver_pb2 as spb
from loom.v1 import solver_pb2_grpc

from ._pages import revision_page
from ._rpc import rpc
from ._server import add_common_flags, configure_logging, create_server, env_default, serve_until_signalled

log = logging.getLogger("loom.solver")

#: Worker threads of the solver's server (watch streams each hold one).
SOLVER_WORKERS = 64
#: Seconds the solver waits for every model to answer at start-up.
CONNECT_TIMEOUT = 60.0
_DONE = object()
SERVICE = spb.DESCRIPTOR.services_by_name["SolverService"].full_name


def value_to_proto(engine: Engine, path: str, value: Any, *, blob_data: bool = False) -> pb.ParameterValue:
    spec = engine.spec(path)
    return pb.ParameterValue(path=path, unit=spec.unit, value=to_proto(value, spec.type, blob_data=blob_data))


def change_to_proto(change: ValueChange, type: ValueType | None = None) -> spb.ValueChange:
    msg = spb.ValueChange(path=change.path, new_value=to_proto(change.new, type, blob_data=False), unit=change.unit)
    if change.old is not None:
        msg.old_value.CopyFrom(to_proto(change.old, type, blob_data=False))
    return msg



def committed_to_proto(engine: Engine, c: Committed) -> spb.PropagateResponse:
    return spb.PropagateResponse(committed=spb.Committed(
        revision=c.revision, dry_run=c.dry_run, duration=duration(c.seconds), evaluated_models=list(c.evaluated_models),
        changes=[change_to_proto(x, engine.spec(x.path).type) for x in c.changes]))


def event_to_proto(engine: Engine, event: Event) -> spb.PropagateResponse:
    """The wire form of one engine event."""
    if isinstance(event, ModelStarted):
        return spb.PropagateResponse(model_started=spb.ModelStarted(model=event.model, iteration=event.iteration))
    if isinstance(event, ModelFinished):
        return spb.PropagateResponse(model_finished=spb.ModelFinished(
            model=event.model, duration=duration(event.seconds), iteration=event.iteration,
            changed_outputs=[value_to_proto(engine, p, v) for p, v, _ in event.changed]))
    if isinstance(event, LoopIteration):
        return spb.PropagateResponse(loop_iteration=spb.LoopIteration(
            models=list(event.models), iteration=event.iteration, residual=event.residual,
            relaxation=event.relaxation))
    if isinstance(event, Committed):
        return committed_to_proto(engine, event)
    return spb.PropagateResponse(failed=status_proto(event.error))


def _changes_from_proto(changes) -> list[Change]:  # noqa: ANN001
    return [Change(c.path, from_proto(c.value), c.unit) for c in changes]


class SolverServicer(solver_pb2_grpc.SolverServiceServicer):
    """``loom.v1.SolverService`` over an :class:`Engine`: request in, engine call, response out."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def _revision_info(self, record, *, include_changes: bool) -> spb.RevisionInfo:  # noqa: ANN001
        info = spb.RevisionInfo(revision=record.revision, author=record.author, message=record.message,
                                change_count=record.change_count)
        info.commit_time.FromDatetime(record.committed_at)
        for c in record.change_set:  # the journal kept each value's kind, also of parameters gone since
            info.change_set.add(path=c.path, value=to_proto(c.value, c.type, blob_data=False), unit=c.unit)
            if c.typed:
                info.typed_changes[c.path] = c.typed
        for t in record.timings:
            info.timings.add(model=t.model, duration=duration(t.seconds), evaluations=t.evaluations)
        for model, stamp in sorted(record.models.items()):
            info.models.add(model=model, version=stamp.version, fingerprint=stamp.fingerprint)
        if include_changes:
            project = self.engine.project
            info.changes.extend(change_to_proto(ValueChange(c.path, c.old, c.new, project.spec(c.path).unit),
                                                project.spec(c.path).type)
                                for c in record.changes if project.has(c.path))
        return info

    @rpc
    def DescribeProject(self, request, context):  # noqa: N802, ANN001
        e = self.engine
        p = e.project
        s = p.project.settings
        return spb.DescribeProjectResponse(
            name=p.project.name, project_file=str(p.project.path), head_revision=e.head,
            free_inputs=list(p.free_inputs),
            models=[spb.ModelInfo(name=name, address=getattr(e.clients[name], "address", "in-process").split(",")[0],
                                  replica_addresses=getattr(e.clients[name], "address", "").split(",")
                                  if isinstance(e.clients[name], ReplicatedModelClient) else [],
                                  interface=codec.interface_to_proto(p.interfaces[name]),
                                  run=p.project.models[name].run or "",
                                  fingerprint=p.interfaces[name].fingerprint)
                    for name in p.project.models],
            connections=[spb.Connection(target=c.target, sources=list(c.sources),
                                        expression=c.expression_text or c.sources[0], scale=c.scale,
                                        offset=c.offset, line=c.line or 0) for c in p.connections],
            loops=[spb.Loop(models=list(lp)) for lp in e.loops],
            settings=spb.SolverSettings(tolerance=s.tolerance, max_iterations=s.max_iterations, aitken=s.aitken,
                                        model_timeout=duration(s.model_timeout), max_relaxation=s.max_relaxation),
        )

    @rpc
    def GetValues(self, request, context):  # noqa: N802, ANN001
        at = request.revision if request.HasField("revision") else None
        revision, values = self.engine.values(request.paths, revision=at)
        full = request.blob_view == spb.BLOB_VIEW_FULL
        return spb.GetValuesResponse(revision=revision, values=[
            value_to_proto(self.engine, p, v, blob_data=full) for p, v in values.items()])

    @rpc
    def Propagate(self, request, context):  # noqa: N802, ANN001
        engine = self.engine
        changes = _changes_from_proto(request.changes)
        options = dict(dry_run=request.dry_run, author=request.author or context.peer(), message=request.message,
                       base_revision=request.base_revision if request.HasField("base_revision") else None,
                       outputs=list(request.outputs))
        if request.event_view != spb.EVENT_VIEW_PROGRESS:  # only the result: run on this RPC's own thread
            last: list[Committed] = []
            engine.propagate(changes, emit=lambda e: last.append(e) if isinstance(e, Committed) else None, **options)
            yield committed_to_proto(engine, last[-1])
            return
        events: queue.Queue = queue.Queue()
        failure: list[Exception] = []

        def work() -> None:
            try:
                engine.propagate(changes, emit=events.put, **options)
            except Exception as exc:  # noqa: BLE001 - re-raised on the RPC's thread, where @rpc maps it
                failure.append(exc)
            finally:
                events.put(_DONE)

        threading.Thread(target=work, name="loom-propagate", daemon=True).start()
        while (event := events.get()) is not _DONE:
            yield event_to_proto(engine, event)
        if failure:
            raise failure[0]

    @rpc
    def WatchRevisions(self, request, context):  # noqa: N802, ANN001
        last = request.after_revision if request.HasField("after_revision") else self.engine.head
        while context.is_active():
            head = self.engine.wait_for_revision(last, timeout=1.0)
            while last < head and context.is_active():
                last += 1
                record = self.engine.journal.revision(last)
                yield spb.WatchRevisionsResponse(revision=self._revision_info(record, include_changes=True))

    @rpc
    def ListRevisions(self, request, context):  # noqa: N802, ANN001
        full = request.view == spb.REVISION_VIEW_FULL
        page = revision_page(self.engine, request.page_size, request.page_token)
        records = self.engine.journal.revisions(limit=page.size, include_changes=full, upto=page.upto) \
            if page.upto >= 1 else []
        oldest = records[-1].revision if records else 1
        return spb.ListRevisionsResponse(
            revisions=[self._revision_info(r, include_changes=full) for r in records],
            next_page_token=page.token_after(oldest) if oldest > 1 else "")

    @rpc
    def DiffRevisions(self, request, context):  # noqa: N802, ANN001
        e = self.engine
        changes = e.diff(request.from_revision, request.to_revision if request.HasField("to_revision") else e.head)
        return spb.DiffRevisionsResponse(changes=[change_to_proto(c, e.spec(c.path).type) for c in changes])

    @rpc
    def RevertRevision(self, request, context):  # noqa: N802, ANN001
        outcome = self.engine.revert(
            request.revision, author=request.author or context.peer(),
            base_revision=request.base_revision if request.HasField("base_revision") else None)
        if not outcome.changes:
            return spb.RevertRevisionResponse()
        record = self.engine.journal.revision(outcome.revision)
        return spb.RevertRevisionResponse(revision=self._revision_info(record, include_changes=True))


    @rpc
    def ResolveProject(self, request, context):  # noqa: N802, ANN001
        before = self.engine.head
        outcome = self.engine.resolve(
            author=request.author or context.peer(), message=request.message or "re-solve",
            base_revision=request.base_revision if request.HasField("base_revision") else None)
        if outcome.revision == before:
            return spb.ResolveProjectResponse()
        record = self.engine.journal.revision(outcome.revision)
        return spb.ResolveProjectResponse(revision=self._revision_info(record, include_changes=True))


def connect(project_path: str | Path, addresses: Mapping[str, Sequence[str]], *, state_dir: str | Path | None = None,
            timeout: float = CONNECT_TIMEOUT) -> tuple[Engine, dict[str, ModelClient]]:
    """Load the project, reach every model, bind, open the journal: a ready Engine.

    ``state_dir`` overrides the project file's state folder (where the journal is).
    """
    project = load_project(project_path)
    if state_dir:
        project = dataclasses.replace(project, state_dir=Path(state_dir).resolve())
    clients: dict[str, ModelClient] = {}
    for name, decl in project.models.items():
        served = list(addresses.get(name) or ([decl.address] if decl.address else []))
        if not served:
            raise LoomError(f"{project.path}: model {name} has no address (start it with `loom up`, or pass "
                            f"--model {name}=host:port)")
        clients[name] = GrpcModelClient(served[0], name=name) if len(served) == 1 else \
            ReplicatedModelClient(served, name=name)
    interfaces = {}
    deadline = time.monotonic() + timeout
    for name, client in clients.items():
        while True:
            try:
                interfaces[name] = client.describe(timeout=2.0)
                break
            except (ModelUnavailable, ModelTimeout):
                if time.monotonic() > deadline:
                    for c in clients.values():
                        c.close()
                    raise
                time.sleep(0.1)
    project.state_dir.mkdir(parents=True, exist_ok=True)
    journal = Journal(project.state_dir / "journal.sqlite3")
    try:
        bound = bind(project, interfaces)
    except LoomError as exc:
        error = explain_unbindable(journal, interfaces, {n: getattr(c, "address", "") for n, c in clients.items()},
                                   exc)
        journal.close()
        for c in clients.values():
            c.close()
        raise error from exc
    return Engine(bound, clients, journal), clients


def watch_models(engine: Engine, health: HealthServicer | None = None) -> None:
    """Whenever a model's connection comes back, ask it for its interface again: the engine re-solves if it is
    another version, or refuses to propagate if the project cannot bind it — and the solver's health then says
    NOT_SERVING, until the model comes back right."""
    for name, client in engine.clients.items():
        watch = getattr(client, "watch_reconnects", None)
        if watch is not None:
            watch(functools.partial(_reconnected, engine, name, health))


def _serving(health: HealthServicer | None, serving: bool) -> None:
    status = health_pb2.HealthCheckResponse.SERVING if serving else health_pb2.HealthCheckResponse.NOT_SERVING
    if health is not None:
        for service in ("", SERVICE):
            health.set(service, status)


def _reconnected(engine: Engine, name: str, health: HealthServicer | None, client: ModelClient) -> None:
    try:
        interface = client.refresh()  # type: ignore[attr-defined]
        outcome = engine.model_changed(name, interface)
    except IncompatibleModel as exc:
        log.error("%s", exc.message)
        _serving(health, False)
        return
    except LoomError as exc:  # it went away again before it answered: the next reconnect asks again
        log.warning("%s", exc.message)
        return
    if engine.refusal is None:
        _serving(health, True)
    if outcome is not None:
        log.info("%s: revision %d", outcome.message, outcome.revision)


def build_server(engine: Engine, *, address: str = "127.0.0.1:0", workers: int = SOLVER_WORKERS):
    servicer = SolverServicer(engine)

    def register(server: grpc.Server) -> Sequence[str]:
        solver_pb2_grpc.add_SolverServiceServicer_to_server(servicer, server)
        return [spb.DESCRIPTOR.services_by_name["SolverService"].full_name]

    return create_server(address, register, workers=workers)


def parse_addresses(items: Sequence[str]) -> dict[str, list[str]]:
    """{model: [address, ...]} from "name=host:port" items; a name given twice is a replicated model."""
    out: dict[str, list[str]] = {}
    for item in items:
        for part in filter(None, item.split(",")):
            name, sep, address = part.partition("=")
            if not sep or not name or ":" not in address:
                raise LoomError(f"--model {part!r}: expected name=host:port")
            out.setdefault(name.strip(), []).append(address.strip())
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="loom-solver", description=__doc__.split("\n\n")[0])
    parser.add_argument("project", nargs="?", default=env_default("project", ""), help="project file (env LOOM_PROJECT)")
    parser.add_argument("--model", action="append", default=[env_default("models", "")],
                        help="name=host:port of a hosted model; repeatable (env LOOM_MODELS, comma-separated)")
    parser.add_argument("--state-dir", default=env_default("state_dir", ""),
                        help="the journal's folder, instead of the project file's (env LOOM_STATE_DIR)")
    # Every WatchRevisions and streaming Propagate holds a worker for its life: room for many watchers.
    add_common_flags(parser, default_port=50051, default_workers=SOLVER_WORKERS)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    if not args.project:
        parser.error("a project file is required")
    try:
        engine, _ = connect(args.project, parse_addresses(args.model), state_dir=args.state_dir)
        for outcome in engine.catch_up():
            log.info("%s: revision %d, %d values", outcome.message, outcome.revision, len(outcome.changes))
        server, port, health = build_server(engine, address=f"{args.host}:{args.port}", workers=args.workers)
        watch_models(engine, health)
    except (LoomError, OSError) as exc:
        print(f"loom-solver: {exc}", file=sys.stderr)
        return 2
    serve_until_signalled(server, health, grace=args.grace, port=port, port_file=args.port_file,
                          on_stop=engine.close)
    return 0


if __name__ == "__main__":
    sys.exit(main())
