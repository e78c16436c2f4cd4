"""The metrics port's HTTP server: a thread per connection, TLS made on it, certificates read again.

The standard library's ``WSGIServer`` with ``ThreadingMixIn``, around the page prometheus_client makes
(``services/_metrics.py`` says why not prometheus_client's own server).  A module of its own so that a
server with metrics off imports none of ``wsgiref`` (about 30 ms at start).
"""

from __future__ import annotations

import logging
import socket
import ssl
import threading
from collections.abc import Callable
from pathlib import Path
from socketserver import ThreadingMixIn
from typing import Any
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

from ._server import Reloading

#: Seconds a connection to the metrics port may keep it waiting at each step: the handshake, the request,
#: each write.  A scrape takes milliseconds; Prometheus's own timeout is 10 s.
CONNECTION_TIMEOUT = 10.0

log = logging.getLogger("loom.metrics")


def serve(app: Callable, port: int, host: str = "", *, cert: str = "", key: str = "", ca: str = "") -> int:
    """Serve the WSGI ``app`` on ``port`` (0: any free one) of ``host`` from a thread of its own; the port
    bound.  With ``cert``, ``key`` and ``ca``: mutual TLS, the files read again when they change."""
    tls = Reloading(cert, key, ca, _context) if cert else None
    infos = socket.getaddrinfo(host or "127.0.0.1", port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    family, address = infos[0][0], infos[0][4][0]
    server = make_server(address, port, app, server_class=type("_Bound", (_Server,), {"address_family": family}),
                         handler_class=_Quiet)
    server.tls = tls
    threading.Thread(target=server.serve_forever, name="loom-metrics", daemon=True).start()
    return server.server_port


def _context(cert: Path, key: Path, ca: Path) -> ssl.SSLContext:
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH, cafile=str(ca))
    context.verify_mode = ssl.CERT_REQUIRED
    context.load_cert_chain(str(cert), str(key))
    return context


class _Server(ThreadingMixIn, WSGIServer):
    """A thread per connection; with TLS, the handshake made on that thread, under the connection's timeout."""

    daemon_threads = True
    tls: Reloading[ssl.SSLContext] | None = None

    def finish_request(self, request: socket.socket, client_address: Any) -> None:
        request.settimeout(CONNECTION_TIMEOUT)
        if self.tls is None:
            super().finish_request(request, client_address)
            return
        try:
            secured = self.tls.current().wrap_socket(request, server_side=True)
        except OSError as exc:  # no certificate of the CA, plain HTTP, silence past the timeout (SSLError too)
            log.debug("metrics: a connection from %s refused: %s", client_address[0], exc)
            return
        try:
            super().finish_request(secured, client_address)
        finally:
            try:
                secured.shutdown(socket.SHUT_WR)
            except OSError:
                pass
            secured.close()


class _Quiet(WSGIRequestHandler):
    timeout = None  # the socket's own, set by _Server.finish_request

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - a scrape is not news
        pass
