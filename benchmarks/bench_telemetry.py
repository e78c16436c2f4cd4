"""Telemetry benchmarks: the CPU it takes to export a batch of Loom's span records, every figure a ratio
against a floor measured in the same run.

    .venv/bin/python benchmarks/bench_telemetry.py                 # all three cases, about 40 s
    .venv/bin/python benchmarks/bench_telemetry.py --only export   # encoding alone, in this process
    .venv/bin/python benchmarks/bench_telemetry.py --quick         # smoke run, seconds

1. export — a batch of 512 records as a hop makes them (half the solver's ``loom.evaluate MODEL`` CLIENT spans,
            half the hosts' ``ModelServicer/EvaluateModel`` SERVER spans under a remote parent, with their
            attributes), turned into the bytes of one OTLP ``ExportTraceServiceRequest``:
            old — the SDK's ``ReadableSpan`` built from each record, then the SDK's ``encode_spans``;
            new — ``_OtlpEncoder.request`` straight from the records (warm: its attribute cache as a running
                  process has it; cold: its caches emptied before each batch, the worst case).
            Floor: making and ending the same 512 records (``Tracer.start_span`` + ``end``), the part a hop
            pays on its own thread.  CPU time of this thread (``time.thread_time``), per span.
2. send   — the same batch through the exporter to a sink process (``_otlp_sink.py``, OTLP/gRPC on loopback):
            the SDK's ``OTLPSpanExporter`` given ReadableSpans vs Loom's subclass given the request; CPU time of
            this process (gRPC's threads included), per span.  Floor: the bare ``Export`` call of an already
            encoded request on the same channel.

3. header — what carrying the trace context costs gRPC itself: a bare unary round trip to an echo process
            (``_common.py echo``, 32 bytes each way) with no metadata (the floor), with one ``traceparent``
            header of the same value every call, and with a fresh one every call (what tracing sends: a new
            span id each hop, so HPACK cannot index it).  Wall time per call, the three cases alternated in
            every round.

No figure is asserted; see benchmarks/README.md ("Tracing on vs off") for the figures.
"""

from __future__ import annotations

import argparse
import platform
import random
import sys
import time
import types
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402
from loom import _telemetry  # noqa: E402

BATCH = 512
MODELS = [f"m{k}" for k in range(10)]


class Keep:
    """An exporter that keeps nothing and says it takes OTLP requests (so the tracer has an encoder)."""

    takes_otlp_requests = True

    def export(self, batch: object) -> None:
        pass

    def shutdown(self) -> None:
        pass


#: The attributes the spans of each model share, made once as a running solver and host make them.
SHARED = ({model: types.MappingProxyType({"loom.model": model, "loom.loop": "", "loom.cache_hit": False,
                                          "loom.address": f"127.0.0.1:{40001 + k}"})
           for k, model in enumerate(MODELS)},
          {model: types.MappingProxyType({"rpc.system": "grpc", "rpc.service": "ModelServicer",
                                          "rpc.method": "EvaluateModel", "loom.model": model}) for model in MODELS})


def hop_records(tracer: _telemetry.Tracer, rng: random.Random) -> list[_telemetry.Span]:
    """BATCH records as hops make them (``loom/solver.py``, ``services/_rpc.py``): a CLIENT span of the
    solver, the host's SERVER span beneath it (``LOOM_TRACE_HOST_SPANS=true``), each with the attributes it
    shares with its kind (``fixed``) and its own: the sizes, and on the solver's the model's compute time."""
    records = []
    root = tracer.start_span("loom.propagate", parent=None)
    evaluate, served = SHARED
    for k in range(BATCH // 2):
        model = MODELS[k % len(MODELS)]
        client = tracer.start_span(f"loom.evaluate {model}", parent=root, kind="client",
                                   attributes={"loom.iteration": 0}, fixed=evaluate[model])
        client.attributes["loom.request_bytes"] = rng.randrange(100, 200)
        client.attributes["loom.response_bytes"] = rng.randrange(30, 60)
        client.attributes["loom.compute_seconds"] = rng.uniform(1e-6, 1e-4)  # a float, new every span
        server = tracer.server_span("ModelServicer/EvaluateModel", client.metadata(), served[model])
        server.attributes["loom.request_bytes"] = client.attributes["loom.request_bytes"]
        server.attributes["loom.response_bytes"] = client.attributes["loom.response_bytes"]
        server.end()
        client.end()
        records += [client, server]
    return records


def cpu_per_span(fn, clock=time.thread_time) -> float:  # noqa: ANN001
    t0 = clock()
    fn()
    return (clock() - t0) / BATCH


def report(rows: list[tuple[str, list[float]]], floor: list[float]) -> None:
    print(f"\n{'case':<66} {'CPU µs/span':>12} {'spread':>15} {'× floor':>8}")
    for name, values in rows:
        ratio = [v / f for v, f in zip(values, floor)]
        lo, hi = C.spread(values)
        print(f"{name:<66} {C.median(values) * 1e6:>12.2f} {lo * 1e6:>7.2f}–{hi * 1e6:<7.2f} {C.median(ratio):>8.2f}")


def bench_export(rounds: int) -> None:
    from opentelemetry.exporter.otlp.proto.common.trace_encoder import encode_spans

    tracer = _telemetry.Tracer("loom-bench", Keep(), env={"OTEL_BSP_SCHEDULE_DELAY": "600000"})
    tracer.queue = _NoQueue()  # records made here are timed, not exported
    rng = random.Random(10)
    encoder = tracer.encoder
    floor, old, warm, cold = [], [], [], []
    hop_records(tracer, rng)  # warm the imports, the encoder's cache and the allocator
    for _ in range(rounds):
        made: list = []
        floor.append(cpu_per_span(lambda: made.extend(hop_records(tracer, rng))))
        old.append(cpu_per_span(lambda: encode_spans([tracer._readable(r) for r in made]).SerializeToString()))
        warm.append(cpu_per_span(lambda: encoder.request(made).SerializeToString()))
        encoder._cache.clear()
        encoder._fixed.clear()
        encoder._names.clear()
        encoder._keys.clear()
        cold.append(cpu_per_span(lambda: encoder.request(made).SerializeToString()))
    print(f"\nexport: a batch of {BATCH} hop records to OTLP bytes, {rounds} rounds, CPU of this thread")
    report([("floor: make and end the records (start_span + end)", floor),
            ("old: ReadableSpan + the SDK's encode_spans + SerializeToString", old),
            ("new: _OtlpEncoder.request + SerializeToString (warm cache)", warm),
            ("new: the same, its caches emptied before the batch (cold)", cold)], floor)
    ratios = [o / w for o, w in zip(old, warm)]
    print(f"old / new (warm): median {C.median(ratios):.2f}× (spread {min(ratios):.2f}–{max(ratios):.2f}×)")
    tracer.shutdown()


class _NoQueue(list):
    """A tracer queue that drops what is appended (the benchmark times the encoding, not the thread)."""

    def append(self, span: object) -> None:
        pass

    def popleft(self) -> object:
        raise IndexError


def bench_send(rounds: int) -> None:
    from opentelemetry.exporter.otlp.proto.grpc.trace_exporter import OTLPSpanExporter

    children = C.Children()
    try:
        endpoint = children.otlp_sink().removeprefix("http://")
        sdk = OTLPSpanExporter(endpoint=endpoint, insecure=True)
        loom_exporter = _telemetry._otlp_exporter(endpoint=endpoint, insecure=True)
        tracer = _telemetry.Tracer("loom-bench", loom_exporter, env={"OTEL_BSP_SCHEDULE_DELAY": "600000"})
        tracer.queue = _NoQueue()
        rng = random.Random(11)
        encoder = tracer.encoder
        made = hop_records(tracer, rng)
        ready = encoder.request(made)
        sdk.export([tracer._readable(r) for r in made])  # connect both channels before timing
        loom_exporter.export(ready)
        floor, old, new = [], [], []
        clock = time.process_time
        for _ in range(rounds):
            made = hop_records(tracer, rng)
            ready = encoder.request(made)
            floor.append(cpu_per_span(lambda: loom_exporter._client.Export(ready, timeout=10), clock))
            old.append(cpu_per_span(lambda: sdk.export([tracer._readable(r) for r in made]), clock))
            new.append(cpu_per_span(lambda: loom_exporter.export(encoder.request(made)), clock))
        print(f"\nsend: a batch of {BATCH} hop records exported to a sink process, {rounds} rounds, CPU of this process")
        report([("floor: Export of the encoded request on the exporter's channel", floor),
                ("old: OTLPSpanExporter.export(ReadableSpans built from the records)", old),
                ("new: Loom's OTLPSpanExporter.export(_OtlpEncoder.request(records))", new)], floor)
        ratios = [o / n for o, n in zip(old, new)]
        print(f"old / new: median {C.median(ratios):.2f}× (spread {min(ratios):.2f}–{max(ratios):.2f}×)")
        sdk.shutdown()
        tracer.shutdown()
    finally:
        children.stop()


def bench_header(rounds: int, calls: int = 400) -> None:
    import grpc

    children = C.Children()
    try:
        (port,) = children.echo(1)
        with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
            ping = channel.unary_unary(C.ECHO_METHOD)
            payload = b"\x00" * 32
            rng = random.Random(12)
            fixed = (("traceparent", f"00-{rng.getrandbits(128):032x}-{rng.getrandbits(64):016x}-01"),)

            def fresh() -> tuple[tuple[str, str], ...]:
                return (("traceparent", f"00-{rng.getrandbits(128):032x}-{rng.getrandbits(64):016x}-01"),)

            cases = {
                "floor: no metadata": lambda: ping(payload, timeout=10),
                "one traceparent, the same every call": lambda: ping(payload, timeout=10, metadata=fixed),
                "one traceparent, fresh every call (as traced)": lambda: ping(payload, timeout=10, metadata=fresh()),
            }
            for fn in cases.values():  # connect, and warm each path
                C.time_calls(fn, 50)
            per: dict[str, list[float]] = {name: [] for name in cases}
            names = list(cases)
            for r in range(rounds):
                for name in names[r % 3:] + names[:r % 3]:  # each case first in a third of the rounds
                    per[name].append(C.median(C.time_calls(cases[name], calls)))
        floor = per[names[0]]
        print(f"\nheader: a bare unary round trip to an echo process, {rounds} rounds of {calls} calls a case, "
              f"median of each round")
        print(f"{'case':<52} {'per call':>10} {'spread':>17} {'× floor':>8} {'+ µs':>7}")
        for name, values in per.items():
            ratio = [v / f for v, f in zip(values, floor)]
            extra = [(v - f) * 1e6 for v, f in zip(values, floor)]
            print(f"{name:<52} {C.fmt_ms(C.median(values)):>10} {C.fmt_spread(values):>14} ms "
                  f"{C.median(ratio):>8.3f} {C.median(extra):>7.1f}")
    finally:
        children.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few rounds: a smoke run")
    parser.add_argument("--only", choices=["export", "send", "header"], action="append",
                        help="run only these (repeatable)")
    args = parser.parse_args(argv)
    which = args.only or ["export", "send", "header"]
    print(f"bench_telemetry {'--quick ' if args.quick else ''}on {platform.node()}, "
          f"Python {platform.python_version()}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC", flush=True)
    if "export" in which:
        bench_export(5 if args.quick else 60)
    if "send" in which:
        bench_send(5 if args.quick else 40)
    if "header" in which:
        bench_header(3 if args.quick else 30, 100 if args.quick else 400)
    return 0


if __name__ == "__main__":
    sys.exit(main())
