"""The metrics port over real sockets: a silent connection holds nobody, certificates rotate without a restart.

A CA and certificates are made with ``loom.pki`` (as ``loom certs`` makes them); the scraper is Python's ssl
module and reads the page with prometheus_client's own parser.
"""

from __future__ import annotations

import logging
import os
import socket
import ssl
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from loom import pki
from loom.services import _metrics, _metrics_http
from loom.services._server import Reloading


@pytest.fixture
def ca(tmp_path: Path) -> Path:
    pki.init_ca(tmp_path / "pki", project="metrics")
    pki.issue(tmp_path / "pki", "solver")
    pki.issue(tmp_path / "pki", "prometheus")
    return tmp_path / "pki"


def _start_tls(ca: Path) -> int:
    server = pki.paths(ca, "solver")
    return _metrics.start(0, "127.0.0.1", cert=str(server.cert), key=str(server.key), ca=str(server.ca))


def _scraper(ca: Path, name: str | None = "prometheus") -> ssl.SSLContext:
    context = ssl.create_default_context(cafile=str(pki.paths(ca, "solver").ca))
    if name is not None:
        issued = pki.paths(ca, name)
        context.load_cert_chain(issued.cert, issued.key)
    return context


def _get(port: int, context: ssl.SSLContext | None = None) -> tuple[bytes, bytes | None]:
    """GET /metrics: the reply, and the certificate the server showed (DER), None over plain HTTP."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, \
            (context.wrap_socket(raw, server_hostname="solver") if context is not None else raw) as conn:
        shown = conn.getpeercert(binary_form=True) if context is not None else None
        conn.sendall(b"GET /metrics HTTP/1.0\r\nHost: solver\r\n\r\n")
        reply = b""
        while chunk := conn.recv(65536):
            reply += chunk
        return reply, shown


def _families(reply: bytes) -> set[str]:
    head, _, body = reply.partition(b"\r\n\r\n")
    assert head.split(b" ")[1] == b"200", head
    return {f.name for f in text_string_to_metric_families(body.decode())}


def _served_by(port: int, ca: Path) -> bytes:
    reply, shown = _get(port, _scraper(ca))
    assert "loom_model_evaluation_seconds" in _families(reply)
    assert shown is not None
    return shown


def _der(path: Path) -> bytes:
    return ssl.PEM_cert_to_DER_cert(path.read_text())


@pytest.mark.parametrize("secured", [True, False], ids=["mutual TLS", "plain HTTP"])
def test_a_connection_that_never_speaks_holds_no_scrape_and_is_closed_at_the_timeout(
        ca: Path, secured: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_metrics_http, "CONNECTION_TIMEOUT", 0.5)
    port = _start_tls(ca) if secured else _metrics.start(0, "127.0.0.1")
    context = _scraper(ca) if secured else None
    with socket.create_connection(("127.0.0.1", port), timeout=30) as silent:
        # the scrape is answered while the silent connection waits (prometheus_client's own server handshakes
        # on its accepting thread: there this scrape timed out)
        assert "loom_model_evaluation_seconds" in _families(_get(port, context)[0])
        # and the server lets the silent one go at its timeout: an end of stream, well inside the 30 s here
        try:
            assert silent.recv(1) == b""
        except ConnectionResetError:
            pass


def test_only_a_certificate_of_the_ca_is_answered(ca: Path, tmp_path: Path) -> None:
    port = _start_tls(ca)
    with pytest.raises((ssl.SSLError, ConnectionResetError, BrokenPipeError)):
        _get(port, _scraper(ca, name=None))  # no certificate of its own
    pki.init_ca(tmp_path / "other", project="other")
    pki.issue(tmp_path / "other", "prometheus")
    stranger = _scraper(ca, name=None)
    other = pki.paths(tmp_path / "other", "prometheus")
    stranger.load_cert_chain(other.cert, other.key)
    with pytest.raises((ssl.SSLError, ConnectionResetError, BrokenPipeError)):
        _get(port, stranger)  # a certificate, of another CA
    try:
        reply, _ = _get(port)  # plain HTTP to the TLS port: no HTTP answer
    except ConnectionResetError:
        reply = b""
    assert not reply.startswith(b"HTTP/"), reply[:80]
    assert "loom_model_evaluation_seconds" in _families(_get(port, _scraper(ca))[0])  # and it still serves


def test_a_renewed_certificate_is_served_at_the_next_connection_and_a_broken_one_never(
        ca: Path, caplog: pytest.LogCaptureFixture) -> None:
    files = pki.paths(ca, "solver")
    port = _start_tls(ca)
    assert _served_by(port, ca) == _der(files.cert)
    first = files.cert.read_bytes()
    files.cert.write_bytes(first[: len(first) // 2])  # caught half-written
    with caplog.at_level(logging.WARNING, logger="loom.server"):
        assert _served_by(port, ca) == ssl.PEM_cert_to_DER_cert(first.decode())  # the last good one
    assert any("certificates not reloaded" in r.getMessage() for r in caplog.records)
    pki.issue(ca, "solver", dns=["solver.example"])  # renewed: a new key and certificate
    renewed = _der(files.cert)
    assert renewed != ssl.PEM_cert_to_DER_cert(first.decode())
    assert _served_by(port, ca) == renewed


def test_sighup_reads_the_files_again_when_their_stamps_did_not_change(ca: Path) -> None:
    """A rewrite can keep a file's size and time to the nanosecond (a copy with ``cp -p``): SIGHUP's
    ``Reloading.reload_all()`` then makes the port read them anyway."""
    files = pki.paths(ca, "solver")
    for f in (files.cert, files.key):  # room for the renewed files to take the same sizes
        f.write_bytes(f.read_bytes() + b"\n" * 200)
    stamps = {f: f.stat() for f in (files.cert, files.key)}
    port = _start_tls(ca)
    old = _served_by(port, ca)
    pki.issue(ca, "solver")
    for f, st in stamps.items():
        data = f.read_bytes()
        f.write_bytes(data + b"\n" * (st.st_size - len(data)))
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
        assert (f.stat().st_size, f.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    assert _served_by(port, ca) == old  # nothing the port could see
    Reloading.reload_all()
    assert _served_by(port, ca) == _der(files.cert) != old
