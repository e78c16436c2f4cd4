"""Prometheus metrics of a Loom server, on a port of its own (``--metrics-port``, env ``LOOM_METRICS_PORT``).

Off (the default, port -1) nothing of prometheus_client is imported and :data:`ON` is None: the servicers
test that one name and record nothing.  On, :func:`start` serves ``/metrics`` from a thread of its own: over
plain HTTP on a server without TLS (loopback), over mutual TLS on a server with TLS — its own certificate,
and the scraper must present one of the project CA (``loom certs issue prometheus``), as every other caller
off loopback does.  The certificates are read again when their files change, as the gRPC ports' are.

prometheus_client makes the page (``make_wsgi_app``); the server around it is the standard library's, not
prometheus_client's own ``start_http_server``: that one makes the TLS handshake on the thread that accepts
connections, so one connection that never speaks holds the port for every scraper, and it reads its
certificate once.  Here each connection has a thread of its own, the handshake included, and
:data:`._metrics_http.CONNECTION_TIMEOUT` on every read and write.  What each server records:

- the solver: ``loom_propagations_total{outcome}`` (committed, unchanged, dry_run),
  ``loom_propagation_failures_total{reason}`` (the error's reason, e.g. MODEL_FAILED, LOOP_NOT_CONVERGED),
  ``loom_model_evaluation_seconds{model}`` (a histogram of each evaluation as the solver timed it, the wire
  included), ``loom_journal_bytes`` and ``loom_journal_revisions``, ``loom_open_streams{method}``;
- a model host: ``loom_model_evaluation_seconds{model}`` (the computation alone) and
  ``loom_model_evaluation_failures_total{model,reason}``.
"""

from __future__ import annotations

from typing import Any

#: The metrics when the server exports them, else None.
ON: Any = None

#: Seconds: from a cached sub-millisecond model to a CAD rebuild.
BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)


class Metrics:
    def __init__(self, registry: Any = None) -> None:
        from prometheus_client import REGISTRY, Counter, Gauge, Histogram

        self.registry = registry if registry is not None else REGISTRY
        r = self.registry
        self.propagations = Counter("loom_propagations", "Propagations that ended well, by outcome",
                                    ["outcome"], registry=r)
        self.failures = Counter("loom_propagation_failures", "Propagations that failed, by the error's reason",
                                ["reason"], registry=r)
        self.evaluations = Histogram("loom_model_evaluation_seconds", "Seconds of each model evaluation",
                                     ["model"], buckets=BUCKETS, registry=r)
        self.evaluation_failures = Counter("loom_model_evaluation_failures", "Evaluations that failed, by reason",
                                           ["model", "reason"], registry=r)
        self.streams = Gauge("loom_open_streams", "Server streams open now, by method", ["method"], registry=r)
        self.journal_bytes = Gauge("loom_journal_bytes", "Bytes of the journal's files (database and WAL)",
                                   registry=r)
        self.journal_revisions = Gauge("loom_journal_revisions", "The journal's head revision", registry=r)

    def observe(self, event: Any) -> None:
        """Record one event of a propagation (loom.events)."""
        from loom.events import Committed, ModelFinished

        if isinstance(event, ModelFinished):
            self.evaluations.labels(event.model).observe(event.seconds)
        elif isinstance(event, Committed):
            outcome = "dry_run" if event.dry_run else "committed" if event.changes else "unchanged"
            self.propagations.labels(outcome).inc()

    def failed(self, error: BaseException) -> None:
        """Count a failed propagation (whether it failed validating the change set or evaluating)."""
        self.failures.labels(getattr(error, "reason", "LOOM_ERROR")).inc()

    def watch_journal(self, journal: Any) -> None:
        """Report ``journal``'s size and head at each scrape."""
        from pathlib import Path

        def size() -> float:
            total = 0
            for suffix in ("", "-wal"):
                try:
                    total += Path(f"{journal.path}{suffix}").stat().st_size
                except OSError:
                    pass
            return float(total)
        self.journal_bytes.set_function(size)
        self.journal_revisions.set_function(lambda: float(journal.head()))


def start(port: int, host: str = "", *, cert: str = "", key: str = "", ca: str = "") -> int:
    """Serve ``/metrics`` on ``port`` (0: any free one) of ``host``; the port bound.  Turns :data:`ON` on.

    With ``cert``, ``key`` and ``ca``: HTTPS, and a client certificate of ``ca`` required; the files are read
    again when they change.  OSError if the port cannot be bound or the certificates not read."""
    global ON
    from prometheus_client import make_wsgi_app

    from ._metrics_http import serve

    if ON is None:
        ON = Metrics()
    return serve(make_wsgi_app(ON.registry), port, host, cert=cert, key=key, ca=ca)
