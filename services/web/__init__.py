"""`loom web`: the workbench in the browser (docs/web.md).

A Starlette app on uvicorn that talks to the running project's solver and evolution
service over gRPC (:class:`Backend`), serves three pages and three.js from local files,
and pushes live events to the pages by server-sent events.  :func:`serve` binds
loopback by default and refuses any other address without TLS.
"""

from __future__ import annotations

import socket
import ssl
from collections.abc import Callable
from pathlib import Path

from loom._exceptions import LoomError

from .._server import is_loopback
from ._app import THREE, create_app
from ._backend import Backend, FieldError

__all__ = ["Backend", "FieldError", "bind", "check_bind", "create_app", "serve"]


def check_bind(host: str, tls_cert: str, tls_key: str) -> None:
    """Refuse, in one line, to serve anything but loopback without TLS (a certificate and its key)."""
    if bool(tls_cert) != bool(tls_key):
        raise LoomError("--https-cert and --https-key go together")
    if not tls_cert and not is_loopback(host):
        raise LoomError(f"refusing to serve the workbench on {host} without TLS: give --https-cert and --https-key "
                        f"(`loom certs issue web --ip ...`), or bind 127.0.0.1")


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (port 0: any free one); LoomError if the port is taken."""
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    # a restarted server may take its port back from connections in TIME_WAIT (Linux still refuses a second listener)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
    except OSError as exc:
        sock.close()
        raise LoomError(f"cannot bind {host}:{port}: {exc.strerror}") from None
    sock.listen(128)
    return sock


def serve(backend: Backend, *, host: str = "127.0.0.1", port: int = 0, tls_cert: str = "", tls_key: str = "",
          announce: Callable[[str], None] = print) -> None:
    """Serve until SIGINT or SIGTERM; ``announce(url)`` once the socket listens."""
    check_bind(host, tls_cert, tls_key)
    if not THREE.is_dir():
        raise LoomError(f"three.js is not installed in {THREE.parent} (run `make web-assets`, i.e. npm ci there)")
    if tls_cert:
        try:  # read now, to fail in one line before anything listens
            ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(tls_cert, tls_key)
        except (OSError, ssl.SSLError) as exc:
            raise LoomError(f"cannot use the certificate {tls_cert} and key {tls_key}: {exc}") from None
    import uvicorn

    sock = bind(host, port)
    bound = sock.getsockname()[1]
    scheme = "https" if tls_cert else "http"
    names = ["localhost", "127.0.0.1"] if is_loopback(host) else [host.strip("[]")]
    shown = f"[{host.strip('[]')}]" if ":" in host.strip("[]") else host
    origins = [f"{scheme}://{n}:{bound}" for n in [*names, shown]]
    app = create_app(backend, allowed_hosts=[*names, shown], origins=origins)
    config = uvicorn.Config(app, log_level="warning", ssl_certfile=tls_cert or None, ssl_keyfile=tls_key or None,
                            timeout_graceful_shutdown=2, lifespan="on")
    server = uvicorn.Server(config)
    announce(f"{scheme}://{shown}:{bound}/")
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
        backend.close()


def static_root() -> Path:
    return THREE.parent
