"""What every Loom server shares: a gRPC server with health and reflection,
settings from flags or environment variables, and a graceful stop on SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from collections.abc import Callable, Sequence
from concurrent import futures

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection, reflection_pb2, reflection_pb2_grpc

from loom.client import CHANNEL_OPTIONS

#: Seconds in-flight calls get to finish after SIGTERM.
DEFAULT_GRACE = 5.0
#: Worker threads of a server.
DEFAULT_WORKERS = 16

log = logging.getLogger("loom.server")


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
                        help="write the bound port to this file once serving (env LOOM_PORT_FILE)")


def create_server(
    address: str,
    register: Callable[[grpc.Server], Sequence[str]],
    *,
    workers: int = DEFAULT_WORKERS,
) -> tuple[grpc.Server, int, health.HealthServicer]:
    """A server bound to ``address`` with ``register``'s services, health and reflection.

    ``register`` adds the servicers and returns their full service names.
    Returns the server (not started), the bound port and the health servicer.
    """
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=workers), options=CHANNEL_OPTIONS)
    names = list(register(server))
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    for name in names:
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    health_servicer.set("", health_pb2.HealthCheckResponse.SERVING)
    enable_reflection([*names, health.SERVICE_NAME], server)
    port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"cannot bind {address}")
    return server, port, health_servicer


#: The reflection service's current name; its messages are those of v1alpha field for field.
REFLECTION_V1 = "grpc.reflection.v1.ServerReflection"


def enable_reflection(names: Sequence[str], server: grpc.Server) -> None:
    """Server reflection as ``grpc.reflection.v1`` and ``v1alpha``, so old and new tools (grpcurl) both work.

    grpcio-reflection implements v1alpha only; v1 is the same protocol under a new
    package (the messages are identical field for field), so the one servicer
    answers both, v1 through a generic handler with v1alpha's codecs.
    """
    listed = [*names, reflection.SERVICE_NAME, REFLECTION_V1]
    servicer = reflection.ReflectionServicer(listed)
    reflection_pb2_grpc.add_ServerReflectionServicer_to_server(servicer, server)
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(REFLECTION_V1, {
        "ServerReflectionInfo": grpc.stream_stream_rpc_method_handler(
            servicer.ServerReflectionInfo,
            request_deserializer=reflection_pb2.ServerReflectionRequest.FromString,
            response_serializer=reflection_pb2.ServerReflectionResponse.SerializeToString),
    }),))


def serve_until_signalled(
    server: grpc.Server,
    health_servicer: health.HealthServicer,
    *,
    grace: float,
    port: int,
    port_file: str = "",
    on_stop: Callable[[], None] | None = None,
) -> None:
    """Start ``server``, announce the port, and block until SIGTERM or SIGINT, then stop gracefully."""
    stopped = threading.Event()

    def _stop(signum, _frame) -> None:  # noqa: ANN001
        log.info("received %s, stopping within %.1f s", signal.Signals(signum).name, grace)
        stopped.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    server.start()
    if port_file:
        tmp = f"{port_file}.tmp"
        with open(tmp, "w") as f:
            f.write(f"{port}\n")
        os.replace(tmp, port_file)
    log.info("serving on port %d", port)
    stopped.wait()
    health_servicer.enter_graceful_shutdown()
    server.stop(grace).wait()
    if on_stop is not None:
        on_stop()
    log.info("stopped")


def configure_logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
