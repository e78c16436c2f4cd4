"""What every Loom server shares: a gRPC server with health and reflection,
settings from flags or environment variables, TLS and identities, and a graceful
stop on SIGTERM.

Security.  A server given ``--tls-cert/--tls-key/--tls-ca`` (or ``LOOM_TLS_*``)
serves mutual TLS on its port: every client presents a certificate of the
project CA, and a :class:`~loom.services._auth.Guard` makes the certificate's
name the caller's identity.  A server that people call (the solver, the
evolution service) can also open a token port (``--token-port``): TLS without
client certificates, where every call carries a bearer token instead — gRPC's
Python server cannot ask for a client certificate without requiring one, so
the two kinds of caller get a port each.  ``--health-port`` adds a plaintext
port that answers only the standard health service, for probes and `loom
status`.  Certificates are read again when their files change or on SIGHUP,
without a restart.  Without TLS a server binds loopback only, unless
``--insecure`` says otherwise.

Asynchronous.  ``create_server(asynchronous=True)`` (the solver) serves on
``grpc.aio`` instead, on an event loop of its own thread: a handler written as
``async def`` (a long-lived stream: WatchRevisions) runs on the loop and holds
no thread however many are open, every other handler runs as before in the pool
of ``workers``, and health answers on the loop, so neither streams nor a pool
busy with propagations keep it from answering.  :class:`Served` starts and
stops either kind the same way.
"""

from __future__ import annotations

import argparse
import asyncio
import faulthandler
import ipaddress
import json
import logging
import os
import select
import signal
import sys
import threading
import weakref
from collections.abc import Callable, Sequence
from concurrent import futures
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Generic, TypeVar

import grpc
from grpc_health.v1 import _async as health_async
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection, reflection_pb2, reflection_pb2_grpc

from loom import _telemetry
from loom._exceptions import LoomError
from loom import pki
from loom.access import TOKENS, TokenStore
from loom.client import CHANNEL_OPTIONS
from loom.credentials import Credentials

from ._auth import AsyncGuard, Authorize, Guard

#: Seconds in-flight calls get to finish after SIGTERM.
DEFAULT_GRACE = 5.0
#: Worker threads of a server.
DEFAULT_WORKERS = 16
#: Seconds after the grace period by which a stopping server has exited: past it, every thread's stack is
#: written to the log and the process exits (code 1).  A thread Python cannot interrupt (a model's evaluation
#: still running, a call into a library that hangs) would otherwise keep the process alive at exit.
STOP_MARGIN = 10.0

log = logging.getLogger("loom.server")
T = TypeVar("T")


def env_default(name: str, default: str) -> str:
    """``LOOM_<NAME>`` from the environment, else ``default``."""
    return os.environ.get(f"LOOM_{name.upper()}", default)


def add_common_flags(parser: argparse.ArgumentParser, *, default_port: int = 0,
                     default_workers: int = DEFAULT_WORKERS) -> None:
    """--host, --port, --workers, --grace, --log-level; each also from LOOM_HOST, LOOM_PORT, ..."""
    parser.add_argument("--host", default=env_default("host", "127.0.0.1"),
                        help="address to bind (env LOOM_HOST; default loopback)")
    parser.add_argument("--port", type=int, default=int(env_default("port", str(default_port))),
                        help="port to bind, 0 for any free one (env LOOM_PORT)")
    parser.add_argument("--workers", type=int, default=int(env_default("workers", str(default_workers))),
                        help="worker threads (env LOOM_WORKERS)")
    parser.add_argument("--grace", type=float, default=float(env_default("grace", str(DEFAULT_GRACE))),
                        help="seconds in-flight calls get on SIGTERM (env LOOM_GRACE)")
    parser.add_argument("--log-level", default=env_default("log_level", "INFO"), help="env LOOM_LOG_LEVEL")
    parser.add_argument("--port-file", default=env_default("port_file", ""),
                        help="write the bound port to this file once serving (env LOOM_PORT_FILE); the health "
                             "and token ports, if any, to the same name + .health and .token")
    parser.add_argument("--metrics-port", type=int, default=int(env_default("metrics_port", "-1")),
                        help="serve Prometheus metrics at /metrics on this port of --host, over mutual TLS when the "
                             "server has TLS, else HTTP (0: any free "
                             "one, announced in the port file + .metrics; env LOOM_METRICS_PORT; default none)")
    tls = parser.add_argument_group("security")
    tls.add_argument("--tls-cert", default=env_default("tls_cert", ""),
                     help="this service's certificate, PEM (env LOOM_TLS_CERT; `loom certs issue NAME`)")
    tls.add_argument("--tls-key", default=env_default("tls_key", ""), help="its private key, PEM (env LOOM_TLS_KEY)")
    tls.add_argument("--tls-ca", default=env_default("tls_ca", ""),
                     help="the project CA's certificate: mutual TLS on, clients must hold one of its certificates "
                          "(env LOOM_TLS_CA)")
    tls.add_argument("--insecure", action="store_true", default=env_default("insecure", "") not in ("", "0"),
                     help="serve plaintext on a non-loopback address (env LOOM_INSECURE=1): anyone who reaches it "
                          "may call it")
    tls.add_argument("--health-port", type=int, default=int(env_default("health_port", "-1")),
                     help="also answer the health service, and only it, in plaintext on this port (0: any free "
                          "one; env LOOM_HEALTH_PORT; default none)")


def add_token_flags(parser: argparse.ArgumentParser) -> None:
    """--token-port and --tokens: a TLS port for people and CI, who prove who they are with a bearer token."""
    group = parser.add_argument_group("tokens")
    group.add_argument("--token-port", type=int, default=int(env_default("token_port", "-1")),
                       help="a TLS port where calls carry a bearer token instead of a client certificate "
                            "(0: any free one; env LOOM_TOKEN_PORT; default none)")
    group.add_argument("--tokens", default=env_default("tokens", ""),
                       help="the token store, tokens.json (env LOOM_TOKENS; `loom token create`)")


@dataclass(frozen=True)
class ServerSecurity:
    """TLS and identities of one server."""

    cert: str
    key: str
    ca: str
    #: The token store: tokens are accepted (on any TLS port) when set.
    tokens: str = ""
    #: Certificate identities this server serves (None: any of the CA's). A model host: the solver.
    allow: tuple[str, ...] | None = None
    #: What the server is, for messages ("the model host of glass").
    serves: str = "this service"
    #: What each identity may ask (the solver's roles); None: every authenticated identity may ask anything.
    authorize: Authorize | None = None

    @property
    def credentials(self) -> Credentials:
        """This service's own certificate, for the calls it makes to others."""
        return Credentials(ca=self.ca, cert=self.cert, key=self.key)

    def guard(self) -> Guard:
        return Guard(tokens=TokenStore(self.tokens) if self.tokens else None, allow=self.allow, serves=self.serves,
                     authorize=self.authorize)


def security_from_args(args: argparse.Namespace, *, tokens: str = "", allow: Sequence[str] | None = None,
                       serves: str = "this service") -> ServerSecurity | None:
    """The server's security from its flags (``tokens``, ``allow``: defaults the flags may override); None: off."""
    given = [bool(args.tls_cert), bool(args.tls_key), bool(args.tls_ca)]
    if not any(given):
        return None
    if not all(given):
        raise LoomError("TLS needs all three of --tls-cert, --tls-key and --tls-ca (or LOOM_TLS_CERT, LOOM_TLS_KEY, "
                        "LOOM_TLS_CA)")
    return ServerSecurity(args.tls_cert, args.tls_key, args.tls_ca, tokens=getattr(args, "tokens", "") or tokens,
                          allow=tuple(allow) if allow is not None else None, serves=serves)


def default_from_project(args: argparse.Namespace, security_dir: Path | None, identity: str) -> None:
    """Fill the TLS flags and --tokens, when no TLS flag was given, from a secured project's security folder:
    ``certs/IDENTITY.crt`` and ``.key``, ``ca.crt``, ``tokens.json`` (``security_dir`` None: nothing to fill)."""
    if security_dir is None or args.tls_cert or args.tls_key or args.tls_ca:
        return
    files = pki.paths(security_dir, identity)
    args.tls_cert, args.tls_key, args.tls_ca = str(files.cert), str(files.key), str(files.ca)
    args.tokens = getattr(args, "tokens", "") or str(security_dir / TOKENS)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_exposure(host: str, security: ServerSecurity | None, insecure: bool) -> None:
    """Refuse to serve plaintext off loopback unless told to, in one line."""
    if security is None and not insecure and not is_loopback(host):
        raise LoomError(f"refusing to serve on {host} without TLS: give --tls-cert, --tls-key and --tls-ca "
                        "(`loom certs issue NAME`), or --insecure to serve plaintext to anyone who reaches it")


class Reloading(Generic[T]):
    """What a port makes of its certificate files, made again when they change (or on SIGHUP): rotation without a
    restart.

    The port asks :meth:`fetch` at every new TLS handshake; an answer of None keeps what it has.  A file caught
    half-written (or a key beside a certificate not its own, for the moment between ``loom certs issue``'s two
    writes) is tried again at the next handshake.  Ports: gRPC's (``load`` makes its configuration) and the
    metrics port's (an ``ssl.SSLContext``, :meth:`current`).
    """

    #: Every port's, for SIGHUP (:meth:`reload_all`).
    _every: ClassVar[weakref.WeakSet[Reloading]] = weakref.WeakSet()

    def __init__(self, cert: str, key: str, ca: str, load: Callable[[Path, Path, Path], T]) -> None:
        self.files = (Path(cert), Path(key), Path(ca))
        self.load = load
        self.forced = threading.Event()
        self._lock = threading.Lock()
        self._stamps = self._stat()
        self.initial = self.latest = load(*self.files)
        Reloading._every.add(self)

    @classmethod
    def reload_all(cls) -> None:
        """Read every port's certificates again at its next connection (SIGHUP)."""
        for r in list(cls._every):
            r.forced.set()

    def _stat(self) -> list[tuple[int, int]]:
        out = []
        for f in self.files:
            try:
                st = f.stat()
                out.append((st.st_mtime_ns, st.st_size))
            except OSError:
                out.append((0, 0))
        return out

    def fetch(self) -> T | None:
        stamps = self._stat()
        with self._lock:
            if stamps == self._stamps and not self.forced.is_set():
                return None
            try:
                made = self.load(*self.files)
            except (OSError, ValueError) as exc:  # ssl.SSLError is an OSError
                log.warning("certificates not reloaded: %s", exc)
                return None
            self._stamps = stamps
            self.forced.clear()
            self.latest = made
        log.info("certificates reloaded from %s", self.files[0])
        return made

    def current(self) -> T:
        """What the files make now: :meth:`fetch`'s new answer, else the last one made."""
        self.fetch()
        return self.latest


def _grpc_configuration(cert: Path, key: Path, ca: Path) -> grpc.ServerCertificateConfiguration:
    return grpc.ssl_server_certificate_configuration([(key.read_bytes(), cert.read_bytes())],
                                                     root_certificates=ca.read_bytes())


class _EventLoop:
    """An asyncio event loop on a thread of its own, where an asynchronous server runs."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="loom-aio", daemon=True)
        self.thread.start()

    def run(self, coroutine):  # noqa: ANN001, ANN201
        """Run ``coroutine`` on the loop and return its result; from the loop's own thread, only schedule it."""
        future = asyncio.run_coroutine_threadsafe(coroutine, self.loop)
        if threading.current_thread() is self.thread:
            return None
        return future.result()

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join()
        self.loop.close()


class _LoopHealth:
    """The asyncio health servicer behind the sync one's ``set`` and ``enter_graceful_shutdown``, from any thread."""

    def __init__(self, servicer: health_async.HealthServicer, loop: _EventLoop) -> None:
        self.servicer = servicer
        self._loop = loop

    def set(self, service: str, status: health_pb2.HealthCheckResponse.ServingStatus) -> None:
        self._loop.run(self.servicer.set(service, status))

    def enter_graceful_shutdown(self) -> None:
        self._loop.run(self.servicer.enter_graceful_shutdown())


@dataclass
class Served:
    """A server built by :func:`create_server`, not yet started."""

    server: grpc.Server | grpc.aio.Server
    #: The main port: mutual TLS when secured, else plaintext.
    port: int
    #: ``set(service, status)`` and ``enter_graceful_shutdown()``, from any thread.
    health: health.HealthServicer | _LoopHealth
    #: The plaintext health-only port and the token port (0: none).
    health_port: int = 0
    token_port: int = 0
    #: One per TLS port: each of gRPC's credentials keeps the configuration it last fetched.
    reloading: list[Reloading] = field(default_factory=list, repr=False)
    #: Called when the server starts to stop, before in-flight calls get their grace (end long-lived streams).
    stopping: list[Callable[[], None]] = field(default_factory=list, repr=False)
    #: An asynchronous server's event loop and the pool of its sync handlers.
    loop: _EventLoop | None = field(default=None, repr=False)
    pool: futures.ThreadPoolExecutor | None = field(default=None, repr=False)

    def start(self) -> None:
        if self.loop is not None:
            self.loop.run(self.server.start())
        else:
            self.server.start()

    def stop(self, grace: float | None) -> None:
        """Refuse new calls, give those in flight ``grace`` seconds, then cancel them; returns once stopped."""
        for callback in self.stopping:
            callback()
        if self.loop is None:
            self.server.stop(grace).wait()
            return
        self.loop.run(self.server.stop(grace))
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
        self.loop.close()


def create_server(
    address: str,
    register: Callable[[grpc.Server], Sequence[str]],
    *,
    workers: int = DEFAULT_WORKERS,
    security: ServerSecurity | None = None,
    insecure: bool = False,
    health_port: int = -1,
    token_port: int = -1,
    asynchronous: bool = False,
) -> Served:
    """A server bound to ``address`` with ``register``'s services, health and reflection.

    ``register`` adds the servicers and returns their full service names.  With
    ``security`` the port is mutual TLS and every call is authenticated; a
    ``health_port`` or ``token_port`` >= 0 opens that listener too (0: any free port).
    ``asynchronous``: a ``grpc.aio`` server on an event loop of its own (the module's docstring).
    """
    host = address.rpartition(":")[0]
    check_exposure(host, security, insecure)
    if token_port >= 0 and (security is None or not security.tokens):
        raise LoomError("--token-port needs TLS and a token store (--tokens)")
    loop: _EventLoop | None = None
    pool = futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="loom-rpc")
    health_servicer: health.HealthServicer | _LoopHealth
    options = [*CHANNEL_OPTIONS, ("grpc.so_reuseport", 0)]  # a port taken is an error, not a shared port
    if asynchronous:
        loop = _EventLoop()
        guard = AsyncGuard(pool, security.guard() if security is not None else None)

        async def build() -> grpc.aio.Server:  # the server belongs to the loop it is made on
            return grpc.aio.server(migration_thread_pool=pool, options=options, interceptors=[guard])
        server = loop.run(build())
        aio_health = health_async.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(aio_health, server)
        health_servicer = _LoopHealth(aio_health, loop)
    else:
        server = grpc.server(pool, options=options,
                             interceptors=[security.guard()] if security is not None else [])
        health_servicer = health.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    names = list(register(server))
    for name in names:
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    health_servicer.set("", health_pb2.HealthCheckResponse.SERVING)
    enable_reflection([*names, health.SERVICE_NAME], server)
    reloading: list[Reloading] = []

    def bind(where: str, *, client_certificates: bool | None = None) -> int:
        """Listen on ``where``: plaintext if ``client_certificates`` is None, else TLS requiring them or not."""
        try:
            if client_certificates is None:
                port = server.add_insecure_port(where)
            else:
                assert security is not None
                reloading.append(r := Reloading(security.cert, security.key, security.ca, _grpc_configuration))
                port = server.add_secure_port(where, grpc.dynamic_ssl_server_credentials(
                    r.initial, r.fetch, require_client_authentication=client_certificates))
        except RuntimeError:  # gRPC's "Failed to bind to address": the port is taken (no SO_REUSEPORT)
            port = 0
        if port == 0:
            raise OSError(f"cannot bind {where}: the address is in use or not this machine's")
        return port

    port = bind(address, client_certificates=True if security is not None else None)
    served = Served(server, port, health_servicer, reloading=reloading, loop=loop, pool=pool if loop else None)
    if token_port >= 0:
        # the same certificate, no client certificate asked for: the Guard then requires a token
        served.token_port = bind(f"{host}:{token_port}", client_certificates=False)
    if health_port >= 0:
        served.health_port = bind(f"{host}:{health_port}")
    return served


#: The reflection service's current name; its messages are those of v1alpha field for field.
REFLECTION_V1 = "grpc.reflection.v1.ServerReflection"


def enable_reflection(names: Sequence[str], server: grpc.Server | grpc.aio.Server) -> None:
    """Server reflection as ``grpc.reflection.v1`` and ``v1alpha``, so old and new tools (grpcurl) both work.

    grpcio-reflection implements v1alpha only; v1 is the same protocol under a new
    package (the messages are identical field for field), so the one servicer
    answers both, v1 through a generic handler with v1alpha's codecs.  An asyncio
    server gets the asyncio servicer, which holds no thread for a stream.
    """
    listed = [*names, reflection.SERVICE_NAME, REFLECTION_V1]
    servicer = reflection.aio.ReflectionServicer(listed) if isinstance(server, grpc.aio.Server) \
        else reflection.ReflectionServicer(listed)
    reflection_pb2_grpc.add_ServerReflectionServicer_to_server(servicer, server)
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(REFLECTION_V1, {
        "ServerReflectionInfo": grpc.stream_stream_rpc_method_handler(
            servicer.ServerReflectionInfo,
            request_deserializer=reflection_pb2.ServerReflectionRequest.FromString,
            response_serializer=reflection_pb2.ServerReflectionResponse.SerializeToString),
    }),))


def _announce(path: str, port: int) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        f.write(f"{port}\n")
    os.replace(tmp, path)


def wait_for_signals(done: threading.Event) -> None:
    """Block the main thread until a signal's handler sets ``done``, whichever thread the signal lands on.

    Python runs a handler in the main thread, but the kernel gives a process's signal to any of its threads
    that does not block it (gRPC's do not), and Python's own part of the handler, in that thread, only
    marks it pending: a main thread blocked in ``Event.wait()`` is not woken, and the handler waits with it.
    A solver once served on after the kernel's SIGTERM of its launcher's death, with nobody left to stop it.
    That part also writes each signal's number to the wakeup fd (:func:`signal.set_wakeup_fd`), from any
    thread: the main thread waits on that, and runs the handler when it wakes.
    """
    read, write = os.pipe()
    os.set_blocking(read, False)
    os.set_blocking(write, False)
    previous = signal.set_wakeup_fd(write, warn_on_full_buffer=False)
    try:
        while not done.is_set():  # (is_set, a Python call, runs the handlers pending first)
            select.select([read], [], [])
            try:
                os.read(read, 512)
            except BlockingIOError:
                pass
    finally:
        signal.set_wakeup_fd(previous)
        os.close(read)
        os.close(write)


def serve_until_signalled(
    served: Served,
    *,
    grace: float,
    port_file: str = "",
    on_stop: Callable[[], None] | None = None,
) -> None:
    """Start the server, announce its ports, and block until SIGTERM or SIGINT, then stop gracefully.

    A stop cannot hang: :data:`STOP_MARGIN` seconds after the grace period, the
    process writes every thread's stack to stderr (its log) and exits.  SIGUSR1
    writes the stacks at any time, without stopping.  SIGHUP reads the
    certificates again.  The port file is written last, so that whoever waits
    for it finds the health and token port files already there.
    """
    stopped = threading.Event()

    def _stop(signum, _frame) -> None:  # noqa: ANN001
        if stopped.is_set():
            return
        log.info("received %s, stopping within %.1f s (exiting at %.1f s whatever still runs)",
                 signal.Signals(signum).name, grace, grace + STOP_MARGIN)
        faulthandler.dump_traceback_later(grace + STOP_MARGIN, exit=True, file=sys.stderr)
        stopped.set()

    def _reload(_signum, _frame) -> None:  # noqa: ANN001
        Reloading.reload_all()  # the gRPC ports' and the metrics port's
        log.info("SIGHUP: certificates are read again at the next connection")

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGHUP, _reload)
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    port = served.port
    served.start()
    if port_file:
        for suffix, extra in ((".health", served.health_port), (".token", served.token_port)):
            if extra:
                _announce(port_file + suffix, extra)
        _announce(port_file, port)
    log.info("serving on port %d%s%s%s", port, " (mutual TLS)" if served.reloading else "",
             f", tokens on {served.token_port}" if served.token_port else "",
             f", health on {served.health_port}" if served.health_port else "")
    wait_for_signals(stopped)
    served.health.enter_graceful_shutdown()
    served.stop(grace)
    if on_stop is not None:
        on_stop()
    log.info("stopped")


class JsonFormatter(logging.Formatter):
    """One JSON object a line: time, level, logger, message, and the trace and span ids when a span is current."""

    def format(self, record: logging.LogRecord) -> str:
        out = {"time": self.formatTime(record, "%Y-%m-%dT%H:%M:%S") + f".{int(record.msecs):03d}",
               "level": record.levelname, "logger": record.name, "message": record.getMessage(),
               "pid": record.process, "thread": record.threadName}
        trace_id, span_id = _telemetry.current_ids()
        if trace_id:
            out["trace_id"], out["span_id"] = trace_id, span_id
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, ensure_ascii=False)


def configure_logging(level: str) -> None:
    """Logs to stderr as text, or as JSON lines with ``LOOM_LOG_FORMAT=json``."""
    fmt = os.environ.get("LOOM_LOG_FORMAT", "text").strip().lower()
    if fmt == "json":
        handler = logging.StreamHandler()
        handler.setFormatter(JsonFormatter())
        logging.basicConfig(level=level.upper(), handlers=[handler])
    else:
        logging.basicConfig(level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")


def observe(args: argparse.Namespace, service: str) -> int:
    """Tracing if the ``OTEL_*`` variables ask for it (service name ``service``) and metrics if
    ``--metrics-port`` says; the metrics port bound (0 when none), also written to the port file + .metrics."""
    if _telemetry.configure(service):
        log.info("tracing on: %s exports OTLP spans", service)
    if args.metrics_port < 0:
        return 0
    from . import _metrics

    tls = bool(args.tls_cert and args.tls_key and args.tls_ca)
    try:
        port = _metrics.start(args.metrics_port, args.host, **(
            {"cert": args.tls_cert, "key": args.tls_key, "ca": args.tls_ca} if tls else {}))
    except OSError as exc:
        raise LoomError(f"--metrics-port {args.metrics_port}: cannot serve metrics on {args.host}: {exc}") from None
    if args.port_file:
        _announce(args.port_file + ".metrics", port)
    log.info("metrics on %s://%s:%d/metrics%s", "https" if tls else "http", args.host, port,
             " (mutual TLS: a certificate of the project CA)" if tls else "")
    return port
