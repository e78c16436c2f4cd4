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
import asyncio
import collections
import contextlib
import contextvars
import dataclasses
import functools
import logging
import queue
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import grpc
from google.protobuf import any_pb2
from google.rpc import error_details_pb2, status_pb2
from grpc_health.v1 import health_pb2
from grpc_health.v1.health import HealthServicer
from grpc_status import rpc_status

from loom import _telemetry, codec
from loom.access import Identity, Security
from loom._exceptions import IncompatibleModel, LoomError, ModelTimeout, ModelUnavailable
from loom._status import DOMAIN, status_of, status_proto
from loom.client import GrpcModelClient, ReplicatedModelClient
from loom.codec import duration, from_proto, to_proto
from loom.credentials import Credentials
from loom.evaluation import ModelClient
from loom.events import Change, Committed, Event, LoopIteration, ModelFinished, ModelStarted, ValueChange
from loom.journal import Journal
from loom.project import Project, bind, load_project
from loom.solver import Engine, explain_unbindable
from loom.types import ValueType
from loom.v1 import parameter_pb2 as pb
from loom.v1 import solver_pb2 as spb
from loom.v1 import solver_pb2_grpc

from . import _metrics
from ._pages import revision_page
from ._rpc import rpc
from ._auth import Authorize, caller
from ._server import (
    Served,
    ServerSecurity,
    add_common_flags,
    add_token_flags,
    check_exposure,
    configure_logging,
    create_server,
    default_from_project,
    observe,
    env_default,
    security_from_args,
    serve_until_signalled,
)

log = logging.getLogger("loom.solver")

#: Worker threads of the solver's server: its unary calls and propagations (watch streams hold none).
SOLVER_WORKERS = 64
#: Revisions a watcher may leave unread (beyond what the connection holds) before its stream is ended.
WATCH_BUFFER = 256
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


def _author(request, context) -> str:  # noqa: ANN001
    """The journal's author: the authenticated identity; on an unsecured server what the request says (or the peer)."""
    identity = caller()
    if identity is not None:
        return identity.name
    return request.author or context.peer()


class WatcherTooSlow(Exception):
    """A watcher left more revisions unread than its buffer holds."""


class _Stopping(Exception):
    """The solver is stopping: the watch streams end."""


class _Watcher:
    """One WatchRevisions stream's revisions not yet sent."""

    def __init__(self, start: int) -> None:
        #: The feed's head when it subscribed: every later revision comes through :attr:`pending`.
        self.start = start
        self.pending: collections.deque[tuple[int, spb.WatchRevisionsResponse | None]] = collections.deque()
        self.dropped = False  # it fell a buffer behind
        self.ended = False  # the solver is stopping
        self.wakeup = asyncio.Event()


class RevisionFeed:
    """Every commit, once, to every WatchRevisions stream: one thread follows the engine, the streams wait on the loop.

    The thread waits for the engine's next commit, reads the revision from the journal
    and renders it once (when anyone watches), and hands it to the event loop, which
    appends it to each watcher's buffer.  A watcher holds no thread.  Its buffer holds
    at most ``buffer`` revisions beyond what the connection's flow control lets through;
    one more and the watcher is dropped: its buffer emptied at once, its stream ended
    with RESOURCE_EXHAUSTED after what is already in flight (docs/decisions.md).
    """

    def __init__(self, engine: Engine, render: Callable[[int], spb.WatchRevisionsResponse], *,
                 buffer: int = WATCH_BUFFER) -> None:
        self.engine = engine
        self.render = render
        self.buffer = max(1, buffer)
        #: The last revision handed to the watchers (changed on the loop only).
        self.head = engine.head
        self._watchers: set[_Watcher] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped = threading.Event()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        threading.Thread(target=self._follow, name="loom-revisions", daemon=True).start()

    def stop(self) -> None:
        """End every stream (the solver is stopping); from any thread."""
        self._stopped.set()
        if self._loop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._end_all)

    def _follow(self) -> None:
        last = self.head
        while not self._stopped.is_set():
            head = self.engine.wait_for_revision(last, timeout=1.0)
            for revision in range(last + 1, head + 1):
                message = None
                if self._watchers:  # else one that subscribes meanwhile reads it itself
                    try:
                        message = self.render(revision)
                    except Exception:  # noqa: BLE001 - each watcher reads it again, and reports what fails
                        log.exception("revision %d not read for the watchers", revision)
                try:
                    self._loop.call_soon_threadsafe(self._publish, revision, message)  # type: ignore[union-attr]
                except RuntimeError:  # the loop closed: the server stopped
                    return
            last = head

    # on the loop
    def _publish(self, revision: int, message: spb.WatchRevisionsResponse | None) -> None:
        self.head = revision
        for watcher in list(self._watchers):
            if len(watcher.pending) >= self.buffer:
                watcher.pending.clear()
                watcher.dropped = True
                self._watchers.discard(watcher)
            else:
                watcher.pending.append((revision, message))
            watcher.wakeup.set()

    def _end_all(self) -> None:
        for watcher in self._watchers:
            watcher.ended = True
            watcher.wakeup.set()

    @contextlib.contextmanager
    def subscribe(self) -> Iterator[_Watcher]:
        watcher = _Watcher(self.head)
        watcher.ended = self._stopped.is_set()
        self._watchers.add(watcher)
        try:
            yield watcher
        finally:
            self._watchers.discard(watcher)

    async def next(self, watcher: _Watcher) -> tuple[int, spb.WatchRevisionsResponse | None]:
        """The watcher's next revision (and its message, if the feed read it); waits for it."""
        while not watcher.pending:
            if watcher.dropped:
                raise WatcherTooSlow()
            if watcher.ended:
                raise _Stopping()
            watcher.wakeup.clear()
            await watcher.wakeup.wait()
        return watcher.pending.popleft()


def _abort_status(code: grpc.StatusCode, reason: str, message: str, **metadata: str) -> grpc.Status:
    info = error_details_pb2.ErrorInfo(reason=reason, domain=DOMAIN, metadata=metadata)
    detail = any_pb2.Any()
    detail.Pack(info)
    return rpc_status.to_status(status_pb2.Status(code=code.value[0], message=message, details=[detail]))


class SolverServicer(solver_pb2_grpc.SolverServiceServicer):
    """``loom.v1.SolverService`` over an :class:`Engine`: request in, engine call, response out."""

    def __init__(self, engine: Engine, *, watch_buffer: int = WATCH_BUFFER) -> None:
        self.engine = engine
        #: Started by :func:`build_server` on the server's event loop.
        self.feed = RevisionFeed(engine, self._watched, buffer=watch_buffer)

    def _revision_info(self, record, *, include_changes: bool) -> spb.RevisionInfo:  # noqa: ANN001
        info = spb.RevisionInfo(revision=record.revision, author=record.author, message=record.message,
                                change_count=record.change_count)
        info.commit_time.FromDatetime(record.committed_at)
        for c in record.change_set:  # the journal kept each value's kind, also of parameters gone since
            info.change_set.add(path=c.path, value=to_proto(c.value, c.type, blob_data=False), unit=c.unit)
            if c.typed:
                info.typed_changes[c.path] = c.typed
        for t in record.timings:
            timing = info.timings.add(model=t.model, duration=duration(t.seconds), evaluations=t.evaluations)
            if t.start is not None:
                timing.start_offset.CopyFrom(duration(t.start))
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
        options = dict(dry_run=request.dry_run, author=_author(request, context), message=request.message,
                       base_revision=request.base_revision if request.HasField("base_revision") else None,
                       outputs=list(request.outputs))
        metrics = _metrics.ON
        if request.event_view != spb.EVENT_VIEW_PROGRESS:  # only the result: run on this RPC's own thread
            last: list[Committed] = []

            def keep(e: Event) -> None:
                if metrics is not None:
                    metrics.observe(e)
                if isinstance(e, Committed):
                    last.append(e)
            try:
                engine.propagate(changes, emit=keep, **options)
            except LoomError as exc:
                if metrics is not None:
                    metrics.failed(exc)
                raise
            yield committed_to_proto(engine, last[-1])
            return
        if metrics is not None:
            metrics.streams.labels("Propagate").inc()
        try:
            yield from self._progress(engine, changes, options, metrics)
        finally:
            if metrics is not None:
                metrics.streams.labels("Propagate").dec()

    def _progress(self, engine: Engine, changes: list[Change], options: dict, metrics: Any) -> Iterator:
        events: queue.Queue = queue.Queue()
        failure: list[Exception] = []

        def work() -> None:
            def put(e: Event) -> None:
                metrics.observe(e)
                events.put(e)
            try:
                engine.propagate(changes, emit=events.put if metrics is None else put, **options)
            except Exception as exc:  # noqa: BLE001 - re-raised on the RPC's thread, where @rpc maps it
                failure.append(exc)
            finally:
                events.put(_DONE)

        # The trace context of this call (tracing on) goes with the work to its thread.
        target = work if _telemetry.TRACER is None else functools.partial(contextvars.copy_context().run, work)
        threading.Thread(target=target, name="loom-propagate", daemon=True).start()
        while (event := events.get()) is not _DONE:
            yield event_to_proto(engine, event)
        if failure:
            if metrics is not None:
                metrics.failed(failure[0])
            raise failure[0]

    def _watched(self, revision: int) -> spb.WatchRevisionsResponse:
        record = self.engine.journal.revision(revision)
        return spb.WatchRevisionsResponse(revision=self._revision_info(record, include_changes=True))

    async def WatchRevisions(self, request, context) -> AsyncIterator[spb.WatchRevisionsResponse]:  # noqa: N802, ANN001
        """On the event loop, holding no thread (:class:`RevisionFeed`); the headers go as soon as it is subscribed."""
        loop = asyncio.get_running_loop()
        last = request.after_revision if request.HasField("after_revision") else self.engine.head
        metrics = _metrics.ON
        if metrics is not None:
            metrics.streams.labels("WatchRevisions").inc()
        try:
            with self.feed.subscribe() as watcher:
                await context.send_initial_metadata(())
                for revision in range(last + 1, watcher.start + 1):  # committed before it subscribed: the journal
                    yield await loop.run_in_executor(None, self._watched, revision)
                    last = revision
                while True:
                    revision, message = await self.feed.next(watcher)
                    if revision > last:
                        yield message or await loop.run_in_executor(None, self._watched, revision)
                        last = revision
        except WatcherTooSlow:
            unread = self.feed.head - last
            status = _abort_status(
                grpc.StatusCode.RESOURCE_EXHAUSTED, "WATCHER_TOO_SLOW",
                f"watcher too slow: {unread} revisions unread; watch again with after_revision={last}",
                unread=str(unread), after_revision=str(last))
        except _Stopping:
            status = _abort_status(grpc.StatusCode.UNAVAILABLE, "SOLVER_STOPPING", "the solver is stopping",
                                   after_revision=str(last))
        except LoomError as exc:
            status = status_of(exc)
        except Exception as exc:  # noqa: BLE001 - a bug: still a status, as @rpc does for the others
            if context.done():
                return
            log.exception("WatchRevisions failed")
            status = status_of(LoomError(f"WatchRevisions failed: {type(exc).__name__}: {exc}"))
        finally:
            if metrics is not None:
                metrics.streams.labels("WatchRevisions").dec()
        await context.abort(status.code, status.details, tuple(status.trailing_metadata))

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
            request.revision, author=_author(request, context),
            base_revision=request.base_revision if request.HasField("base_revision") else None)
        if not outcome.changes:
            return spb.RevertRevisionResponse()
        record = self.engine.journal.revision(outcome.revision)
        return spb.RevertRevisionResponse(revision=self._revision_info(record, include_changes=True))


    @rpc
    def ResolveProject(self, request, context):  # noqa: N802, ANN001
        before = self.engine.head
        outcome = self.engine.resolve(
            author=_author(request, context), message=request.message or "re-solve",
            base_revision=request.base_revision if request.HasField("base_revision") else None)
        if outcome.revision == before:
            return spb.ResolveProjectResponse()
        record = self.engine.journal.revision(outcome.revision)
        return spb.ResolveProjectResponse(revision=self._revision_info(record, include_changes=True))


def connect(project_path: str | Path | Project, addresses: Mapping[str, Sequence[str]], *,
            state_dir: str | Path | None = None, timeout: float = CONNECT_TIMEOUT,
            credentials: Credentials | None = None) -> tuple[Engine, dict[str, ModelClient]]:
    """Load the project, reach every model, bind, open the journal: a ready Engine.

    ``state_dir`` overrides the project file's state folder (where the journal is).
    ``credentials`` (the solver's certificate and the project CA) make every model call mutual TLS.
    """
    project = project_path if isinstance(project_path, Project) else load_project(project_path)
    if state_dir:
        project = dataclasses.replace(project, state_dir=Path(state_dir).resolve())
    project.state_dir.mkdir(parents=True, exist_ok=True)
    # the one writer: first, so that a second solver on this journal fails at once, naming the one that holds it
    journal = Journal(project.state_dir / "journal.sqlite3", exclusive=True)
    try:
        return _bind(project, addresses, journal, timeout, credentials)
    except BaseException:
        journal.close()
        raise


def _bind(project: Project, addresses: Mapping[str, Sequence[str]], journal: Journal, timeout: float,
          credentials: Credentials | None) -> tuple[Engine, dict[str, ModelClient]]:
    """Reach every model of ``project`` and bind it against their interfaces, over the opened ``journal``."""
    clients: dict[str, ModelClient] = {}
    for name, decl in project.models.items():
        served = list(addresses.get(name) or ([decl.address] if decl.address else []))
        if not served:
            raise LoomError(f"{project.path}: model {name} has no address (start it with `loom up`, or pass "
                            f"--model {name}=host:port)")
        clients[name] = GrpcModelClient(served[0], name=name, credentials=credentials) if len(served) == 1 else \
            ReplicatedModelClient(served, name=name, credentials=credentials)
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
    try:
        bound = bind(project, interfaces)
    except LoomError as exc:
        error = explain_unbindable(journal, interfaces, {n: getattr(c, "address", "") for n, c in clients.items()},
                                   exc)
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


def authorizer(security: Security) -> Authorize:
    """What each identity may ask of the solver, by the project's roles (docs/security.md)."""

    def authorize(method: str, request: Any, identity: Identity) -> None:
        name = method.rpartition("/")[2]
        if name == "Propagate" and not request.dry_run:
            security.require_write(identity, [c.path for c in request.changes])
        elif name == "RevertRevision":
            security.require(identity, "revert", f"revert to revision {request.revision}")
        elif name == "ResolveProject":
            security.require(identity, "resolve", "re-solve the project")
        else:  # describe, get, watch, log, diff, and dry runs
            security.require(identity, "read", "read the project")
    return authorize


def build_server(engine: Engine, *, address: str = "127.0.0.1:0", workers: int = SOLVER_WORKERS,
                 security: ServerSecurity | None = None, insecure: bool = False, health_port: int = -1,
                 token_port: int = -1, watch_buffer: int = WATCH_BUFFER) -> Served:
    """The solver's server: asynchronous, so that watchers hold no thread and health answers whatever runs."""
    servicer = SolverServicer(engine, watch_buffer=watch_buffer)

    def register(server: grpc.Server) -> Sequence[str]:
        solver_pb2_grpc.add_SolverServiceServicer_to_server(servicer, server)
        return [spb.DESCRIPTOR.services_by_name["SolverService"].full_name]

    served = create_server(address, register, workers=workers, security=security, insecure=insecure,
                           health_port=health_port, token_port=token_port, asynchronous=True)
    assert served.loop is not None
    servicer.feed.start(served.loop.loop)
    served.stopping.append(servicer.feed.stop)
    return served


def server_security(args: argparse.Namespace, project: Project) -> ServerSecurity | None:
    """The solver's TLS and roles: its flags, else the project's security folder (certs/solver.crt, tokens.json)."""
    sec = project.security
    if sec is not None:
        default_from_project(args, project.security_dir, sec.solver)
    security = security_from_args(args, serves="the solver")
    if security is None:
        if sec is not None:
            raise LoomError(f"{project.file}: the project is secured (security:) but the solver has no certificate")
        return None
    if sec is None:
        raise LoomError("the solver has TLS flags but the project file has no security: section saying who may "
                        "do what")
    return dataclasses.replace(security, authorize=authorizer(sec))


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
    # Every unary call and propagation holds a worker while it runs; watchers hold none.
    add_common_flags(parser, default_port=50051, default_workers=SOLVER_WORKERS)
    parser.add_argument("--watch-buffer", type=int, default=int(env_default("watch_buffer", str(WATCH_BUFFER))),
                        help="revisions a watcher may leave unread before its stream is ended with "
                             "RESOURCE_EXHAUSTED (env LOOM_WATCH_BUFFER)")
    add_token_flags(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    if not args.project:
        parser.error("a project file is required")
    try:
        project = load_project(args.project)
        if args.state_dir:
            project = dataclasses.replace(project, state_dir=Path(args.state_dir).resolve())
        security = server_security(args, project)
        observe(args, "loom-solver")  # with the TLS files the project gave, for the metrics port
        check_exposure(args.host, security, args.insecure)
        engine, _ = connect(project, parse_addresses(args.model), state_dir=args.state_dir,
                            credentials=security.credentials if security else None)
        for outcome in engine.catch_up():
            log.info("%s: revision %d, %d values", outcome.message, outcome.revision, len(outcome.changes))
        served = build_server(engine, address=f"{args.host}:{args.port}", workers=args.workers, security=security,
                              insecure=args.insecure, health_port=args.health_port, token_port=args.token_port,
                              watch_buffer=args.watch_buffer)
        watch_models(engine, served.health)
        if _metrics.ON is not None:
            _metrics.ON.watch_journal(engine.journal)
        engine.journal.announce(f"{args.host}:{served.port}")  # for whoever finds the journal held
    except (LoomError, OSError) as exc:
        print(f"loom-solver: {exc}", file=sys.stderr)
        return 2
    serve_until_signalled(served, grace=args.grace, port_file=args.port_file, on_stop=engine.close)
    return 0


if __name__ == "__main__":
    sys.exit(main())
