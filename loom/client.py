"""The client SDK: talk to models and to the solver without touching gRPC.

Two seams, each with a gRPC implementation and an in-process one for tests:

- :class:`ModelClient` (the engine's port, in :mod:`loom.evaluation`) —
  ``describe()`` and ``evaluate(inputs)`` on one model.
  :class:`GrpcModelClient` calls a model service; ``LocalModelClient`` calls a
  :class:`loom.Model` instance directly through the same checks.
- :class:`SolverClient` — the project: describe, get, propagate, watch, log,
  diff, revert.  Values are Python values in each parameter's unit; a change
  may also be given with a unit as ``(4.5, "mm")`` or ``"4.5 mm"``.

Every gRPC error becomes a :class:`loom.LoomError` here (see :mod:`loom._status`).
"""

from __future__ import annotations

import json
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import grpc
from google.protobuf.message import DecodeError

from . import _telemetry, codec
from ._exceptions import InvalidReply, LoomError, ModelTimeout, ModelUnavailable
from ._status import from_status, to_exception
from .codec import from_proto, to_proto
from .credentials import Credentials
from .evaluation import ModelClient
from .events import Committed, Event, Failed, LoopIteration, ModelFinished, ModelStarted, ValueChange
from .paths import split_path
from .types import Interface, ValueType
from .units import UnitError, parse_quantity
from .v1 import model_pb2, model_pb2_grpc, solver_pb2, solver_pb2_grpc

#: Seconds a call to the solver may take unless the caller says otherwise.
DEFAULT_TIMEOUT = 120.0
#: Revisions asked for per page when reading the journal.
LOG_PAGE = 1000
MAX_MESSAGE_BYTES = 256 * 1024 * 1024
CHANNEL_OPTIONS = [
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    # A restarted service (the launcher brings a dead one back within a second) is
    # reached again quickly instead of after gRPC's default backoff of up to two minutes.
    ("grpc.initial_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 2000),
    # Despite its name, the time one connection attempt (TCP, TLS, HTTP/2 settings) may take: at 100 ms a
    # host more than about 100 ms of round trip away could never be reached.  gRPC's default; a call's own
    # deadline still bounds how long it waits for a connection.
    ("grpc.min_reconnect_backoff_ms", 20000),
    # No retries on the solver's channel (and the servers, which share these options): Propagate,
    # Revert and Resolve are not idempotent, so a call that failed is the caller's to repeat or not.
    ("grpc.enable_retries", 0),
    # Each channel its own connection: a fresh channel must not inherit the backoff of another's.
    ("grpc.use_local_subchannel_pool", 1),
]

#: How a model call is retried: by gRPC, on UNAVAILABLE only, within the call's deadline.  Models are
#: stateless (principle 1), so EvaluateModel and DescribeModel are idempotent and another attempt is safe;
#: an answer the model gave (INVALID_ARGUMENT, an analysis error, ...) is never retried, nor is a call
#: that ran out of time.  Two retries, after about 0.05 and 0.1 s: a connection that broke under a call
#: (reset, closed by a middlebox, a host's graceful shutdown) is replaced and the call goes again; a host
#: that is down fails the call within about 0.15 s, well before the launcher has restarted it, so that a
#: model that died fails its propagation by name.  docs/decisions.md says why these numbers.
MODEL_RETRY_POLICY = {
    "maxAttempts": 3,
    "initialBackoff": "0.05s",
    "maxBackoff": "0.1s",
    "backoffMultiplier": 2,
    "retryableStatusCodes": ["UNAVAILABLE"],
}
MODEL_SERVICE = "loom.v1.ModelService"
MODEL_SERVICE_CONFIG = {"methodConfig": [{
    "name": [{"service": MODEL_SERVICE, "method": "EvaluateModel"},
             {"service": MODEL_SERVICE, "method": "DescribeModel"}],
    "retryPolicy": MODEL_RETRY_POLICY,
}]}
MODEL_CHANNEL_OPTIONS = [
    *(option for option in CHANNEL_OPTIONS if option[0] != "grpc.enable_retries"),
    ("grpc.enable_retries", 1),
    ("grpc.service_config", json.dumps(MODEL_SERVICE_CONFIG)),
    # this configuration, never one published in DNS for the host's name
    ("grpc.service_config_disable_resolution", 1),
    # gRPC keeps what it sent for a retry only up to this size (256 KiB by default) and sends a bigger
    # request once: up to the message limit, so that a model's blob inputs are retried like the rest.
    ("grpc.per_rpc_retry_buffer_size", MAX_MESSAGE_BYTES),
]
#: A model at ``dns:///host:port`` (replicas behind one name: a compose service, a headless Service): the
#: same retries, and gRPC's round_robin over every address the name resolves to, so that calls are spread
#: over the replicas and a retry goes to another one; the name is resolved again at most once a second.
MODEL_DNS_SERVICE_CONFIG = {**MODEL_SERVICE_CONFIG, "loadBalancingConfig": [{"round_robin": {}}]}
MODEL_DNS_CHANNEL_OPTIONS = [
    *(option for option in MODEL_CHANNEL_OPTIONS if option[0] != "grpc.service_config"),
    ("grpc.service_config", json.dumps(MODEL_DNS_SERVICE_CONFIG)),
    ("grpc.dns_min_time_between_resolutions_ms", 1000),
]


def channel(address: str, credentials: Credentials | None = None, *, server_name: str = "",
            options: Sequence[tuple[str, Any]] = CHANNEL_OPTIONS) -> grpc.Channel:
    """A channel to ``address`` with Loom's message limits: TLS when ``credentials`` has a CA, else plaintext.

    ``server_name`` is the identity the server must prove (its certificate's name: ``solver``, a model's
    name), whatever address it is reached at; empty: the host of ``address``.  ``options``: the channel's
    options, :data:`CHANNEL_OPTIONS` (no retries) unless given (:data:`MODEL_CHANNEL_OPTIONS` for a model).
    """
    if credentials is None or not credentials.tls:
        return grpc.insecure_channel(address, options=list(options))
    ca, key, cert = credentials.read()
    creds = grpc.ssl_channel_credentials(root_certificates=ca, private_key=key, certificate_chain=cert)
    if credentials.token:
        creds = grpc.composite_channel_credentials(creds, grpc.access_token_call_credentials(credentials.token))
    options = [*options, *([("grpc.ssl_target_name_override", server_name)] if server_name else [])]
    return grpc.secure_channel(address, creds, options=options)


# -- models ------------------------------------------------------------------------
#: What each model method answers, for a traced call that reads the answer's bytes itself.
_MODEL_RESPONSES = {"DescribeModel": model_pb2.DescribeModelResponse, "EvaluateModel": model_pb2.EvaluateModelResponse}


def _traced_call(stub, method: str, request, timeout: float | None):  # noqa: ANN001, ANN202
    """``method`` with the trace context in its metadata and, on the current span, the sizes and the time the
    model says it computed (``loom.compute_seconds``, from an evaluation's answer).

    The sizes are those of the bytes gRPC sends and receives: the request is serialized here and the answer
    parsed here, on a raw method of the same channel, instead of by the stub's codecs (``ByteSize`` would
    serialize each message once more, which costs a door's meshes a copy a call).
    """
    span = _telemetry.current()
    if span is None or not span.recording:
        return getattr(stub, method)(request, timeout=timeout, metadata=_telemetry.inject())
    raw = stub._loom_raw.get(method)
    if raw is None:  # made once per channel, registered as the stub's own methods are
        raw = stub._loom_raw[method] = stub._loom_channel.unary_unary(
            f"/loom.v1.ModelService/{method}", _registered_method=True)
    data = request.SerializeToString()
    answer = raw(data, timeout=timeout, metadata=span.metadata())
    attributes = span.attributes
    attributes["loom.request_bytes"] = len(data)
    attributes["loom.response_bytes"] = len(answer)
    reply = _MODEL_RESPONSES[method].FromString(answer)
    if method == "EvaluateModel" and reply.HasField("compute_duration"):  # the host's own time, the rest the wire's
        spent = reply.compute_duration
        attributes["loom.compute_seconds"] = spent.seconds + spent.nanos * 1e-9
    return reply


class GrpcModelClient(ModelClient):
    """A model service at ``address``."""

    def __init__(self, address: str, *, name: str = "", credentials: Credentials | None = None) -> None:
        self.address = address
        self.name = name or address
        #: The solver's own certificate, with the project CA; the host must prove it is the model ``name``.
        self.credentials = credentials
        self._channel = self._connect()
        self._stub = self._stub_of(self._channel)
        self._interface: Interface | None = None
        #: Channels watching the host for reconnection, each with the reconnections under way on it.
        self._watchers: list[tuple[grpc.Channel, list[grpc.Future]]] = []
        #: Channels replaced by fresh ones, kept open until replaced once more: calls may still run on them.
        self._retired: list[grpc.Channel] = []
        self._renew_lock = threading.Lock()

    def _call(self, method: str, request, timeout: float | None):  # noqa: ANN001, ANN202
        """``method`` on the host, retried by gRPC on UNAVAILABLE (:data:`MODEL_RETRY_POLICY`) within ``timeout``.

        A call that fails for want of the host (UNAVAILABLE after its retries, or out of time)
        leaves its channel suspect: waiting out a reconnection backoff, or on a connection
        that a dead link left half-open.  The next call goes on a fresh channel, which
        connects at once: a host the launcher restarted, or a link that came back, is
        reached by the very next call.  Nothing is retried here; only the channel is renewed.
        """
        stub = self._stub
        try:
            if _telemetry.TRACER is not None:  # the trace context to the host, the sizes on the evaluation's span
                return _traced_call(stub, method, request, timeout)
            return getattr(stub, method)(request, timeout=timeout)
        except DecodeError as exc:  # a traced call parses the answer itself (_traced_call)
            raise InvalidReply(self.name, f"its answer to {method} is not a {method}Response ({exc}), "
                                          f"at {self.address}") from exc
        except grpc.RpcError as exc:
            code = exc.code()  # type: ignore[attr-defined]
            if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
                self._renew(stub)
            error = to_exception(exc, model=self.name)
            if isinstance(error, ModelTimeout):  # where: the solver's setting it missed, the CLI's hint names
                error = ModelTimeout(self.name, f"did not answer in time (at {self.address})",
                                     metadata={**error.metadata, "address": self.address})
            elif isinstance(error, ModelUnavailable) and self.address not in error.message:
                error = ModelUnavailable(self.name, f"{error.message.removeprefix(f'{self.name}: ')} at {self.address}",
                                         metadata={**error.metadata, "address": self.address})
            raise error from exc

    def _renew(self, failed) -> None:  # noqa: ANN001
        with self._renew_lock:
            if self._stub is failed:  # the first caller to find it failing renews it for the others
                for old in self._retired:
                    old.close()
                self._retired = [self._channel]
                self._channel = self._connect()
                self._stub = self._stub_of(self._channel)

    @staticmethod
    def _stub_of(chan: grpc.Channel) -> model_pb2_grpc.ModelServiceStub:
        stub = model_pb2_grpc.ModelServiceStub(chan)
        stub._loom_channel = chan  # the raw methods of a traced call are made on it (_traced_call), and kept
        stub._loom_raw = {}
        return stub

    def _connect(self) -> grpc.Channel:
        return channel(self.address, self.credentials, server_name=self.name if self.credentials else "",
                       options=MODEL_DNS_CHANNEL_OPTIONS if self.address.startswith("dns:") else MODEL_CHANNEL_OPTIONS)

    def describe(self, *, timeout: float | None = 10.0) -> Interface:
        if self._interface is None:
            resp = self._call("DescribeModel", model_pb2.DescribeModelRequest(), timeout)
            self._interface = codec.interface_from_proto(resp.interface, who=self.name)
        return self._interface

    def refresh(self, *, timeout: float | None = 10.0) -> Interface:
        """The interface, asked for again (the host may have restarted as another version)."""
        self._interface = None
        return self.describe(timeout=timeout)

    def watch_reconnects(self, callback: Callable[[GrpcModelClient], None]) -> None:
        """Call ``callback(self)``, on a thread of its own, whenever the connection comes back after it was lost.

        A host that went away and came back may be another version of the model:
        the solver then asks for its interface again and re-solves if it changed.
        A channel of its own watches the host and reconnects as soon as it is lost,
        so this happens when the host is back, not at the next propagation; the
        calls' channel is left alone, so its reconnection backoff never delays a call
        to a host that is back.
        """
        _quiet_closed_channel_polls()
        watcher = self._connect()
        ready = {"once": False, "lost": False}
        lost_states = (grpc.ChannelConnectivity.IDLE, grpc.ChannelConnectivity.TRANSIENT_FAILURE)
        waiting: list[grpc.Future] = []  # the reconnection under way, cancelled by close()

        def reconnect() -> None:
            future = grpc.channel_ready_future(watcher)
            waiting.append(future)
            try:
                future.result()
            except (grpc.FutureCancelledError, ValueError):  # the channel was closed
                pass
            finally:
                waiting.remove(future)

        def on_state(state: grpc.ChannelConnectivity) -> None:
            if state is grpc.ChannelConnectivity.READY:
                if ready["lost"]:
                    ready["lost"] = False
                    threading.Thread(target=callback, args=(self,), name=f"loom-reconnected-{self.name}",
                                     daemon=True).start()
                ready["once"] = True
            elif state in lost_states and ready["once"] and not ready["lost"]:
                ready["lost"] = True
                threading.Thread(target=reconnect, name=f"loom-reconnect-{self.name}", daemon=True).start()

        watcher.subscribe(on_state, try_to_connect=True)
        self._watchers.append((watcher, waiting))

    def evaluate(self, inputs, *, timeout=None, outputs=()):  # noqa: ANN001
        interface = self.describe()
        request = model_pb2.EvaluateModelRequest(inputs=codec.encode_values(interface, inputs),
                                                 outputs=list(outputs))
        return codec.decode_values(self._call("EvaluateModel", request, timeout).outputs)

    def close(self) -> None:
        """Close every channel, and end the reconnections under way."""
        for watcher, waiting in self._watchers:
            for future in list(waiting):  # its thread waits no more
                future.cancel()
            watcher.close()
        for old in self._retired:
            old.close()
        self._channel.close()


def _quiet_closed_channel_polls() -> None:
    """Keep gRPC's connectivity-polling thread from printing a traceback when a watched channel is closed.

    The thread checks the channel's state once more after a subscription asked it
    to connect, and a channel closed in between raises ``ValueError: Cannot invoke
    RPC: Channel closed!`` there (grpc/grpc#18995): a thread of gRPC's own, whose
    subscription ended with the close, so there is nothing to handle.  Installed
    once; every other uncaught thread exception goes to the hook there was before.
    """
    previous = threading.excepthook
    if getattr(previous, "loom_quiet_polls", False):
        return

    def hook(args: threading.ExceptHookArgs) -> None:
        if args.exc_type is ValueError and "Channel closed" in str(args.exc_value) and any(
                frame.f_code.co_name == "_poll_connectivity" for frame, _ in traceback.walk_tb(args.exc_traceback)):
            return
        previous(args)

    hook.loom_quiet_polls = True  # type: ignore[attr-defined]
    threading.excepthook = hook


class ReplicatedModelClient(ModelClient):
    """One model served by several processes: each call goes to the replica with the fewest calls in flight.

    Models are stateless, so an evaluation that finds its replica unreachable is sent
    to the next one; the model fails only when every replica is unreachable.
    """

    def __init__(self, addresses: Sequence[str], *, name: str = "", credentials: Credentials | None = None) -> None:
        if not addresses:
            raise ValueError("a replicated model needs at least one address")
        self.name = name or addresses[0]
        self.replicas = [GrpcModelClient(a, name=self.name, credentials=credentials) for a in addresses]
        self.address = ",".join(addresses)
        self._busy = [0] * len(self.replicas)
        self._lock = threading.Lock()

    def describe(self, *, timeout: float | None = 10.0) -> Interface:
        """The interface, from the first replica that answers."""
        last: LoomError | None = None
        for replica in self.replicas:
            try:
                return replica.describe(timeout=timeout)
            except (ModelUnavailable, ModelTimeout) as exc:
                last = exc
        assert last is not None
        raise last

    def refresh(self, *, timeout: float | None = 10.0) -> Interface:
        """The interface, asked for again of every replica; the first that answers says it."""
        for replica in self.replicas:
            replica._interface = None
        return self.describe(timeout=timeout)

    def watch_reconnects(self, callback: Callable[[ReplicatedModelClient], None]) -> None:
        """``callback(self)`` whenever any replica's connection comes back (see GrpcModelClient)."""
        for replica in self.replicas:
            replica.watch_reconnects(lambda _replica: callback(self))

    def evaluate(self, inputs, *, timeout=None, outputs=()):  # noqa: ANN001
        with self._lock:
            order = sorted(range(len(self.replicas)), key=lambda i: self._busy[i])
        last: ModelUnavailable | None = None
        for i in order:
            with self._lock:
                self._busy[i] += 1
            try:
                return self.replicas[i].evaluate(inputs, timeout=timeout, outputs=outputs)
            except ModelUnavailable as exc:
                last = exc
            finally:
                with self._lock:
                    self._busy[i] -= 1
        assert last is not None
        raise ModelUnavailable(self.name, f"every replica is unreachable ({last.message.removeprefix(self.name + ': ')})")

    def close(self) -> None:
        for replica in self.replicas:
            replica.close()


# -- the solver --------------------------------------------------------------------
@dataclass(frozen=True)
class Revision:
    """A committed revision as the solver reports it."""

    revision: int
    commit_time: datetime
    author: str
    message: str
    change_set: dict[str, Any]
    changes: list[ValueChange]
    timings: dict[str, float]
    change_count: int
    #: model -> (version, interface fingerprint) of every model that produced this revision's values.
    models: dict[str, tuple[str, str]] = field(default_factory=dict)
    #: path -> the change as its author wrote it, for entries given in another unit ("45 ft").
    typed: dict[str, str] = field(default_factory=dict)
    #: model -> evaluations in the propagation, and model -> seconds from its start to the model's first
    #: evaluation (absent for revisions recorded without start offsets).
    evaluations: dict[str, int] = field(default_factory=dict)
    starts: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class PropagationResult:
    """What a propagation did: the revision (the base one for a dry run) and every change."""

    revision: int
    dry_run: bool
    changes: list[ValueChange]
    seconds: float
    evaluated_models: list[str]
    events: list[Event] = field(default_factory=list)

    def value(self, path: str) -> Any:
        """The new value of ``path`` if it changed; KeyError otherwise."""
        for c in self.changes:
            if c.path == path:
                return c.new
        raise KeyError(path)


@dataclass(frozen=True)
class ProjectInfo:
    name: str
    project_file: str
    models: dict[str, Interface]
    addresses: dict[str, str]
    runs: dict[str, str]
    connections: list[solver_pb2.Connection]
    loops: list[tuple[str, ...]]
    free_inputs: list[str]
    head_revision: int
    settings: solver_pb2.SolverSettings

    def spec(self, path: str):  # noqa: ANN201
        """The spec of "model.parameter"; KeyError if the project has no such parameter."""
        found = self.find(path)
        if found is None:
            raise KeyError(path)
        return found

    def find(self, path: str):  # noqa: ANN201
        """The spec of "model.parameter", or None if the project has no such parameter."""
        model, param = split_path(path)
        interface = self.models.get(model)
        return interface[param] if interface is not None and param in interface else None


def _change_from_proto(c: solver_pb2.ValueChange) -> ValueChange:
    old = from_proto(c.old_value) if c.HasField("old_value") else None
    return ValueChange(c.path, old, from_proto(c.new_value), c.unit)


def event_from_proto(event: solver_pb2.PropagateResponse) -> Event:
    """The plain event a wire event stands for (see :mod:`loom.events`)."""
    kind = event.WhichOneof("event")
    if kind == "model_started":
        return ModelStarted(event.model_started.model, event.model_started.iteration)
    if kind == "model_finished":
        e = event.model_finished
        return ModelFinished(e.model, codec.seconds(e.duration), e.iteration,
                             tuple((p.path, from_proto(p.value), p.unit) for p in e.changed_outputs))
    if kind == "loop_iteration":
        e = event.loop_iteration
        return LoopIteration(tuple(e.models), e.iteration, e.residual, e.relaxation)
    if kind == "committed":
        e = event.committed
        return Committed(e.revision, e.dry_run, tuple(_change_from_proto(c) for c in e.changes),
                         codec.seconds(e.duration), tuple(e.evaluated_models))
    return Failed(from_status(event.failed))


def _revision_from_proto(r: solver_pb2.RevisionInfo) -> Revision:
    return Revision(
        revision=r.revision, commit_time=r.commit_time.ToDatetime(), author=r.author, message=r.message,
        change_set={c.path: from_proto(c.value) for c in r.change_set},
        changes=[_change_from_proto(c) for c in r.changes],
        timings={t.model: codec.seconds(t.duration) for t in r.timings}, change_count=r.change_count,
        models={m.model: (m.version, m.fingerprint) for m in r.models}, typed=dict(r.typed_changes),
        evaluations={t.model: t.evaluations for t in r.timings},
        starts={t.model: codec.seconds(t.start_offset) for t in r.timings if t.HasField("start_offset")},
    )


class SolverClient:
    """The solver of a running project at ``address``."""

    def __init__(self, address: str, *, timeout: float = DEFAULT_TIMEOUT, credentials: Credentials | None = None,
                 server_name: str = "solver") -> None:
        """``credentials``: the project CA and a token or certificate, for a secured project (None: plaintext)."""
        self.address = address
        self.timeout = timeout
        self.credentials = credentials
        self.server_name = server_name
        self._channel = channel(address, credentials, server_name=server_name)
        self._stub = solver_pb2_grpc.SolverServiceStub(self._channel)
        self._project: ProjectInfo | None = None
        self._lock = threading.Lock()

    def __enter__(self) -> SolverClient:
        return self

    def another(self) -> SolverClient:
        """A client of the same solver with the same credentials, on a channel of its own."""
        return SolverClient(self.address, timeout=self.timeout, credentials=self.credentials,
                            server_name=self.server_name)

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def _call(self, method: Callable, request, **kw):  # noqa: ANN001, ANN202
        try:
            return method(request, timeout=kw.pop("timeout", self.timeout), **kw)
        except grpc.RpcError as exc:
            raise to_exception(exc) from exc

    # -- reading -------------------------------------------------------------------
    def describe(self, *, refresh: bool = False) -> ProjectInfo:
        with self._lock:
            if self._project is None or refresh:
                r = self._call(self._stub.DescribeProject, solver_pb2.DescribeProjectRequest())
                self._project = ProjectInfo(
                    name=r.name, project_file=r.project_file,
                    models={m.name: codec.interface_from_proto(m.interface) for m in r.models},
                    addresses={m.name: m.address for m in r.models}, runs={m.name: m.run for m in r.models},
                    connections=list(r.connections), loops=[tuple(lp.models) for lp in r.loops],
                    free_inputs=list(r.free_inputs), head_revision=r.head_revision, settings=r.settings,
                )
            return self._project

    def head(self) -> int:
        return self.describe(refresh=True).head_revision

    def get_values(self, paths: Sequence[str] = (), *, revision: int | None = None,
                   blob_data: bool = False) -> tuple[int, dict[str, tuple[Any, str]]]:
        """(revision, {path: (value, unit)}) at the head, or at ``revision`` (0: the defaults)."""
        request = solver_pb2.GetValuesRequest(
            paths=list(paths), blob_view=solver_pb2.BLOB_VIEW_FULL if blob_data else solver_pb2.BLOB_VIEW_BASIC)
        if revision is not None:
            request.revision = revision
        r = self._call(self._stub.GetValues, request)
        return r.revision, {v.path: (from_proto(v.value), v.unit) for v in r.values}

    def get(self, paths: Sequence[str] = (), *, revision: int | None = None,
            blob_data: bool = False) -> dict[str, Any]:
        """{path: value} in each parameter's unit, at the head or at ``revision``."""
        return {p: v for p, (v, _) in self.get_values(paths, revision=revision, blob_data=blob_data)[1].items()}

    def log(self, *, limit: int = 0, include_changes: bool = False) -> list[Revision]:
        """The journal, newest first: at most ``limit`` revisions (0: all), read a page at a time."""
        out: list[Revision] = []
        token = ""
        view = solver_pb2.REVISION_VIEW_FULL if include_changes else solver_pb2.REVISION_VIEW_BASIC
        while True:
            want = min(limit - len(out), LOG_PAGE) if limit else LOG_PAGE
            r = self._call(self._stub.ListRevisions, solver_pb2.ListRevisionsRequest(
                page_size=want, page_token=token, view=view))
            out.extend(_revision_from_proto(x) for x in r.revisions)
            token = r.next_page_token
            if not token or (limit and len(out) >= limit):
                return out

    def diff(self, from_revision: int, to_revision: int | None = None) -> list[ValueChange]:
        """Every value that differs from ``from_revision`` (0: the defaults) to ``to_revision`` (None: the head)."""
        request = solver_pb2.DiffRevisionsRequest(from_revision=from_revision)
        if to_revision is not None:
            request.to_revision = to_revision
        r = self._call(self._stub.DiffRevisions, request)
        return [_change_from_proto(c) for c in r.changes]

    def watch(self, after_revision: int | None = None) -> Iterator[Revision]:
        """Revisions as they commit (after ``after_revision``; None: only new ones); iterate in a thread,
        cancel with ``close()``."""
        request = solver_pb2.WatchRevisionsRequest()
        if after_revision is not None:
            request.after_revision = after_revision
        stream = self._stub.WatchRevisions(request)
        try:
            for r in stream:
                yield _revision_from_proto(r.revision)
        except grpc.RpcError as exc:
            if exc.code() == grpc.StatusCode.CANCELLED:  # type: ignore[attr-defined]
                return
            raise to_exception(exc) from exc
        finally:
            stream.cancel()

    # -- writing -------------------------------------------------------------------
    def change(self, path: str, value: Any) -> solver_pb2.Change:
        """The wire form of one change; ``value`` in the parameter's unit, or with one.

        ``(4.5, "mm")`` and ``"4.5 mm"`` carry their unit; a plain number or
        array is in the parameter's own unit.  Unknown paths are left for the
        solver to report with the others.
        """
        spec = self.describe().find(path)
        vtype = spec.type if spec is not None else None
        unit = ""
        if isinstance(value, tuple) and len(value) == 2 and isinstance(value[1], str):
            value, unit = value
        elif isinstance(value, str) and vtype in (ValueType.REAL, ValueType.INTEGER, None):
            try:
                value, unit = parse_quantity(value)
            except UnitError:
                return solver_pb2.Change(path=path, value=to_proto(value))  # text: the solver names it with the rest
            if vtype is ValueType.INTEGER and float(value).is_integer():
                value = int(value)
        elif isinstance(value, str) and vtype is ValueType.BOOLEAN and value.lower() in ("true", "false"):
            value = value.lower() == "true"
        return solver_pb2.Change(path=path, value=to_proto(value, vtype), unit=unit)

    def propagate(
        self,
        changes: Mapping[str, Any],
        *,
        author: str = "",
        message: str = "",
        dry_run: bool = False,
        base_revision: int | None = None,
        on_event: Callable[[Event], None] | None = None,
        timeout: float | None = None,
        outputs: Sequence[str] = (),
    ) -> PropagationResult:
        """Propagate a change set; raises the LoomError of a failed propagation.

        ``on_event`` is called with each event (:mod:`loom.events`) as it arrives.
        ``outputs`` (dry runs only) names the outputs needed: models compute just what
        they need, and the result holds only those.
        """
        request = solver_pb2.PropagateRequest(
            changes=[self.change(p, v) for p, v in changes.items()], dry_run=dry_run, author=author,
            message=message, outputs=list(outputs),
            event_view=solver_pb2.EVENT_VIEW_RESULT if on_event is None else solver_pb2.EVENT_VIEW_PROGRESS)
        if base_revision is not None:
            request.base_revision = base_revision
        events: list[Event] = []
        started = time.perf_counter()
        if _telemetry.TRACER is not None:  # the root of the propagation's trace, its context to the solver
            with _telemetry.TRACER.start_span("loom.client.propagate", kind="client", attributes={
                    "loom.changes": len(request.changes), "loom.dry_run": dry_run}):
                return self._propagate(request, events, started, on_event, timeout, _telemetry.inject())
        return self._propagate(request, events, started, on_event, timeout, ())

    def _propagate(self, request, events: list[Event], started: float, on_event: Callable[[Event], None] | None,
                   timeout: float | None, metadata: Sequence[tuple[str, str]]) -> PropagationResult:  # noqa: ANN001
        try:
            for message_ in self._stub.Propagate(request, timeout=timeout or self.timeout, metadata=metadata or None):
                event = event_from_proto(message_)
                events.append(event)
                if on_event is not None:
                    on_event(event)
        except grpc.RpcError as exc:
            raise to_exception(exc) from exc
        last = events[-1] if events else None
        if not isinstance(last, Committed):
            raise LoomError("the solver ended the propagation without a result")
        return PropagationResult(
            revision=last.revision, dry_run=last.dry_run, changes=list(last.changes),
            seconds=last.seconds or time.perf_counter() - started, evaluated_models=list(last.evaluated_models),
            events=events)

    def revert(self, revision: int, *, author: str = "", base_revision: int | None = None) -> Revision | None:
        request = solver_pb2.RevertRevisionRequest(revision=revision, author=author)
        if base_revision is not None:
            request.base_revision = base_revision
        r = self._call(self._stub.RevertRevision, request)
        return _revision_from_proto(r.revision) if r.HasField("revision") else None

    def resolve(self, *, author: str = "", message: str = "", base_revision: int | None = None) -> Revision | None:
        """Evaluate every model again from the head's free inputs; the new revision, None if nothing changed."""
        request = solver_pb2.ResolveProjectRequest(author=author, message=message)
        if base_revision is not None:
            request.base_revision = base_revision
        r = self._call(self._stub.ResolveProject, request)
        return _revision_from_proto(r.revision) if r.HasField("revision") else None

    def wait_ready(self, *, timeout: float = 30.0) -> None:
        """Block until the solver answers; ModelUnavailable-like LoomError after ``timeout``."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError as exc:
            raise LoomError(f"solver at {self.address} did not come up within {timeout:g} s") from exc
