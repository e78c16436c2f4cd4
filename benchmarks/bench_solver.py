"""Solver benchmarks: every figure a ratio against a floor measured in the same run.

    .venv/bin/python benchmarks/bench_solver.py            # full, about 5 minutes on 2 cores
    .venv/bin/python benchmarks/bench_solver.py --quick    # smoke run, under 30 s
    .venv/bin/python benchmarks/bench_solver.py --only hop --profile

1. hop    — the solver's cost per model hop against a bare gRPC unary round trip
            (goal <= 1.3x).  Real processes: one model host per model, the solver
            service in its own process, this process as the client.
2. scale  — a change that reaches one model in projects of 10, 100 and 1,000 models,
            in-process (LocalModelClient, a Journal in a temp folder): the solver's own
            scaling (goal: 1,000 within 2x of 10).
3. loops  — sweeps to converge Sellar and the pump loop to 1e-10, with and without
            Aitken, and the final error against the published / closed-form solution.

4. tracing — tracing on against off in the same run (issue 10, goal: per hop within 5 %).  Three sets of
            the hop benchmark's chains (1 and 10 models, one host process per model, a solver each): one with
            every solver and host tracing (every span sampled, OTLP to a sink process that drops them), and
            two without — the second is the control, whose ratio to the first shows what the method can
            tell apart.  Single propagations of every set and chain are interleaved in a fresh random order,
            and each round's ratios are taken within the round, so the machine's drift does not enter them.
            Three blocks (``--blocks N``), the sets started afresh in each, each set started first in one
            (the set started first ran slower): the rounds of all of them are pooled.  Beside the wall time,
            the CPU time of each set's processes over each round (every thread, the kernel's schedstat),
            per hop and per call; and how much CPU the hypervisor stole during the run.  The hosts carry
            the trace context and record no span of their evaluations, as by default; ``--host-spans``
            measures them recording one each too (``LOOM_TRACE_HOST_SPANS=true``).

No figure is asserted: the benchmark prints ratios and the goals beside them.
See benchmarks/README.md for what each figure includes.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import hashlib
import inspect
import io
import json
import math
import platform
import random
import pstats
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import grpc  # noqa: E402

import _common as C  # noqa: E402
from loom.client import GrpcModelClient, SolverClient  # noqa: E402
from loom.evaluation import LocalModelClient  # noqa: E402
from loom.events import Change, LoopIteration, ModelFinished  # noqa: E402
from loom.journal import Journal  # noqa: E402
from loom.project import bind, load_project  # noqa: E402
from loom.services.model_host import instantiate  # noqa: E402
from loom.solver import Engine  # noqa: E402

HOP_GOAL = 1.3
#: Tracing on / off, per hop (issue 10).
TRACING_GOAL = 1.05
SCALE_GOAL = 2.0
#: The journal commit of one changed value, 1,000 models against 10.
JOURNAL_SCALE_GOAL = 1.2
ROWS: list[dict] = []


def row(bench: str, figure: str, values: list[float] | float, *, unit: str = "ms", ratio: list[float] | None = None,
        goal: float | None = None, note: str = "") -> None:
    vals = values if isinstance(values, list) else [values]
    r = {"bench": bench, "figure": figure, "unit": unit, "median": C.median(vals), "min": min(vals),
         "max": max(vals), "note": note}
    if ratio is not None:
        r.update(ratio=C.median(ratio), ratio_min=min(ratio), ratio_max=max(ratio), goal=goal)
    ROWS.append(r)


def print_table() -> None:
    print()
    head = f"{'bench':<6} {'figure':<58} {'median':>11} {'spread (min–max)':>19} {'ratio':>7} {'ratio spread':>13} {'goal':>6}"
    print(head)
    print("-" * len(head))
    for r in ROWS:
        scale = 1e3 if r["unit"] == "ms" else 1.0
        digits = 3 if r["unit"] == "ms" else 3
        if r["unit"] == "":
            med = f"{r['median']:.4g}"
            spr = f"{r['min']:.4g}–{r['max']:.4g}"
        else:
            med = f"{r['median'] * scale:.{digits}f} {r['unit']}"
            spr = f"{r['min'] * scale:.{digits}f}–{r['max'] * scale:.{digits}f}"
        ratio = f"{r['ratio']:.2f}x" if "ratio" in r else ""
        rs = f"{r['ratio_min']:.2f}–{r['ratio_max']:.2f}" if "ratio" in r else ""
        goal = f"<={r['goal']:g}x" if r.get("goal") else ""
        print(f"{r['bench']:<6} {r['figure']:<58} {med:>11} {spr:>19} {ratio:>7} {rs:>13} {goal:>6}")
        if r["note"]:
            print(f"{'':<6}   {r['note']}")


def profile_top(prof: cProfile.Profile, n: int, sort: str = "tottime") -> str:
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.strip_dirs().sort_stats(sort).print_stats(n)
    text = out.getvalue()
    start = text.find("   ncalls")
    return text[start:] if start >= 0 else text


# -- 1. cost per hop ----------------------------------------------------------------------------------------------
def chain_yaml(n: int, state: Path) -> str:
    lines = ["name: chain%d" % n, "models:"]
    lines += [f"  m{i}: {{run: \"_common:Inc\"}}" for i in range(n)]
    lines.append("connections:" if n > 1 else "connections: []")
    lines += [f"  - m{i}.x <- m{i - 1}.y" for i in range(1, n)]
    lines += ["solver:", f"  state: {state}"]
    return "\n".join(lines) + "\n"


def bench_hop(quick: bool, profile: bool) -> None:
    ns = [1, 5] if quick else [1, 4, 10]
    nmax = max(ns)
    rounds = 3 if quick else 7
    k_floor = 150 if quick else 400
    k_prop = 6 if quick else 15
    kids = C.Children()
    try:
        t0 = time.perf_counter()
        echo_ports = kids.echo(nmax)
        names = [f"m{i}" for i in range(nmax)]
        hosts = kids.model_hosts(names)                # one real model host process per model
        shared = {} if quick else kids.shared_host(names)  # every model in one process, one server each
        solvers, shared_solvers = {}, {}
        for n in ns:
            for tag, ports, out in (("", hosts, solvers), ("s", shared, shared_solvers)):
                if tag and (quick or n not in (1, nmax)):
                    continue
                project = kids.dir / f"chain{n}{tag}.yaml"
                project.write_text(chain_yaml(n, kids.dir / f"chain{n}{tag}-state"))
                out[n] = kids.solver(project, {f"m{i}": ports[f"m{i}"] for i in range(n)}, f"solver{n}{tag}")
        print(f"hop: {nmax} echo servers, {nmax} model hosts, {0 if quick else 1} shared host, "
              f"{len(solvers) + len(shared_solvers)} "
              f"solvers up in {time.perf_counter() - t0:.1f} s", flush=True)

        channels = [grpc.insecure_channel(f"127.0.0.1:{p}") for p in echo_ports]
        pings = [ch.unary_unary(C.ECHO_METHOD) for ch in channels]
        payload = b"\x00" * 32
        ping = pings[0]
        stream = channels[0].unary_stream(C.STREAM_METHOD)

        def drain(count: bytes) -> None:
            for _ in stream(count):
                pass
        host_clients = [GrpcModelClient(f"127.0.0.1:{hosts[m]}", name=m) for m in names]
        shared_clients = [GrpcModelClient(f"127.0.0.1:{shared[m]}", name=m) for m in names if m in shared]
        clients = {n: SolverClient(f"127.0.0.1:{p}") for n, p in solvers.items()}
        sclients = {n: SolverClient(f"127.0.0.1:{p}") for n, p in shared_solvers.items()}
        for c in [*clients.values(), *sclients.values()]:
            c.wait_ready()
            c.describe()
        counter = [0.0]
        tick = [0]

        def prop(client: SolverClient, dry: bool) -> None:
            counter[0] += 1.0
            client.propagate({"m0.x": counter[0] + (0.5 if dry else 0.0)}, dry_run=dry)

        def rotate(fns: list) -> None:
            tick[0] += 1
            fns[tick[0] % len(fns)]()

        ping_fns = [lambda p=p: p(payload) for p in pings]
        host_fns = [lambda c=c: c.evaluate({"x": 1.0}) for c in host_clients]
        shared_fns = [lambda c=c: c.evaluate({"x": 1.0}) for c in shared_clients]
        for _ in range(30):  # warm up every path
            for f in [*ping_fns, *host_fns, *shared_fns]:
                f()
        for c in [*clients.values(), *sclients.values()]:
            for _ in range(5):
                prop(c, False)
                prop(c, True)
        for n, c in [*clients.items(), *sclients.items()]:  # a propagation really runs the whole chain
            r = c.propagate({"m0.x": 100.0})
            assert len(r.evaluated_models) == n, (n, r.evaluated_models)
            assert abs(c.get([f"m{n - 1}.y"])[f"m{n - 1}.y"] - (100.0 + n)) < 1e-12

        fig: dict[str, list[float]] = {}

        def record(key: str, fn, k: int) -> None:
            fig.setdefault(key, []).append(C.median(C.time_calls(fn, k)))

        for _ in range(rounds):
            record("floor_a", lambda: ping(payload), k_floor)
            record("floor_rot", lambda: rotate(ping_fns), k_floor)
            record("stream3", lambda: drain(b"3"), k_floor // 2)
            record("stream21", lambda: drain(b"21"), k_floor // 2)
            record("host", host_fns[0], k_floor // 2)
            record("host_rot", lambda: rotate(host_fns), k_floor // 2)
            if shared_fns:
                record("shared_rot", lambda: rotate(shared_fns), k_floor // 2)
            for n in ns:
                record(f"c{n}", lambda: prop(clients[n], False), k_prop)
                record(f"d{n}", lambda: prop(clients[n], True), k_prop)
                if n in sclients:
                    record(f"sc{n}", lambda: prop(sclients[n], False), k_prop)
                    record(f"sd{n}", lambda: prop(sclients[n], True), k_prop)
            record("floor_b", lambda: ping(payload), k_floor)
        floor = [(a + b) / 2 for a, b in zip(fig["floor_a"], fig["floor_b"])]
        events = len(clients[nmax].propagate({"m0.x": -1.0}).events)

        def ratio(xs: list[float]) -> list[float]:
            return [x / f for x, f in zip(xs, floor)]

        def slope(prefix: str, sizes: list[int]) -> list[float]:
            return [C.fit_line(sizes, [fig[f"{prefix}{n}"][i] for n in sizes])[0] for i in range(rounds)]

        row("hop", "FLOOR: bare gRPC unary round trip, one echo process", floor,
            note="32 B of raw bytes, no protobuf; client here, trivial servicer in another process")
        row("hop", f"bare gRPC round trip rotating over {nmax} echo processes", fig["floor_rot"],
            ratio=ratio(fig["floor_rot"]), note="the cost of waking a different idle process on every call")
        row("hop", "bare gRPC server stream of 3 messages (chain-1 event count)", fig["stream3"],
            ratio=ratio(fig["stream3"]))
        row("hop", f"bare gRPC server stream of 21 messages (chain-{nmax} event count)", fig["stream21"],
            ratio=ratio(fig["stream21"]))
        per_msg = [(b - a) / 18 for a, b in zip(fig["stream3"], fig["stream21"])]
        row("hop", "  => cost of one more streamed message (2 per hop)", per_msg, ratio=ratio(per_msg))
        row("hop", "model host EvaluateModel (GrpcModelClient), one host", fig["host"], ratio=ratio(fig["host"]))
        row("hop", f"model host EvaluateModel rotating over {nmax} host processes", fig["host_rot"],
            ratio=ratio(fig["host_rot"]))
        if shared_fns:
            row("hop", f"model host EvaluateModel rotating over {nmax} servers, 1 proc", fig["shared_rot"],
                ratio=ratio(fig["shared_rot"]))
        for n in ns:
            row("hop", f"propagation, chain of {n}, committed (solver service)", fig[f"c{n}"], ratio=ratio(fig[f"c{n}"]),
                note=f"{events} streamed events per propagation at N={n}" if n == nmax else "")
            row("hop", f"propagation, chain of {n}, dry run (solver service)", fig[f"d{n}"], ratio=ratio(fig[f"d{n}"]))
        sc, sd = slope("c", ns), slope("d", ns)
        allin = [t / nmax for t in fig[f"c{nmax}"]]
        row("hop", f"PER HOP, committed: slope of time vs N (N={','.join(map(str, ns))})", sc, ratio=ratio(sc),
            goal=HOP_GOAL, note="one model host process per model, solver service, events streamed to the client")
        row("hop", "PER HOP, dry run: slope of time vs N", sd, ratio=ratio(sd), goal=HOP_GOAL)
        row("hop", f"all-in per hop: chain of {nmax} committed / {nmax}", allin, ratio=ratio(allin), goal=HOP_GOAL,
            note="includes the fixed cost (journal commit, Propagate stream set-up) amortized over the hops")
        if sclients:
            ss, ssd = slope("sc", [1, nmax]), slope("sd", [1, nmax])
            row("hop", f"per hop, all {nmax} models in one host process, committed", ss, ratio=ratio(ss),
                goal=HOP_GOAL)
            row("hop", f"per hop, all {nmax} models in one host process, dry run", ssd, ratio=ratio(ssd),
                goal=HOP_GOAL)

        # The engine in this process, talking to the same model hosts: no solver service, no event stream.
        inproc_engine_figures(kids, hosts, ns, rounds, k_prop, floor, profile)
        for c in [*clients.values(), *sclients.values(), *host_clients, *shared_clients]:
            c.close()
        for ch in channels:
            ch.close()
    finally:
        kids.stop()


# -- 4. tracing on vs off, in one run ------------------------------------------------------------------------------
#: The order the three sets are started in, one block each: the set started first was measured 5 % slower
#: than the others (2026-12-20), so each set starts first once and the blocks' rounds are pooled.
TRACING_ORDERS = (("off", "control", "on"), ("on", "off", "control"), ("control", "on", "off"))


def bench_tracing(quick: bool, blocks: int = len(TRACING_ORDERS), host_spans: bool = False) -> None:
    ns = [1, 4] if quick else [1, 10]
    nmax = max(ns)
    orders = TRACING_ORDERS[:1] if quick else [TRACING_ORDERS[b % len(TRACING_ORDERS)] for b in range(blocks)]
    rounds = 4 if quick else 10  # per block
    k_prop = 5 if quick else 11
    fig: dict[str, list[float]] = {}
    for block, order in enumerate(orders):
        tracing_block(order, ns, rounds, k_prop, fig, f"block {block + 1}/{len(orders)}", host_spans)

    def slope(key: str) -> list[float]:
        return [C.fit_line(ns, [fig[f"{key}{n}"][i] for n in ns])[0] for i in range(len(fig[f"{key}{ns[0]}"]))]

    def within(base: list[float], other: list[float]) -> list[float]:
        return [b / a for a, b in zip(base, other)]

    for what, key in (("committed", "c"), ("dry run", "d")):
        base = slope(f"off{key}")
        row("trace", f"per hop, {what}, tracing off", base)
        row("trace", f"per hop, {what}, tracing on: ratio on / off within each round", slope(f"on{key}"),
            ratio=within(base, slope(f"on{key}")), goal=TRACING_GOAL)
        row("trace", f"per hop, {what}, control (off too): ratio to off", slope(f"control{key}"),
            ratio=within(base, slope(f"control{key}")))
    base = [t / nmax for t in fig[f"offc{nmax}"]]
    row("trace", f"all-in per hop, chain of {nmax} committed / {nmax}, tracing off", base)
    row("trace", "all-in per hop, tracing on: ratio on / off within each round",
        [t / nmax for t in fig[f"onc{nmax}"]], ratio=within(base, [t / nmax for t in fig[f"onc{nmax}"]]),
        goal=TRACING_GOAL, note="every span sampled, " + (
            "the hosts' spans of each evaluation too (LOOM_TRACE_HOST_SPANS=true)" if host_spans else
            "the hosts carrying the context, recording no span of their evaluations (the default)") +
            "; solvers and hosts export OTLP/gRPC to a sink process; " + (
            f"{len(orders)} blocks, each set started first in as many" if len(orders) % len(TRACING_ORDERS) == 0
            else f"{len(orders)} block(s): the start order not balanced"))
    row("trace", "all-in per hop, control (off too): ratio to off", [t / nmax for t in fig[f"controlc{nmax}"]],
        ratio=within(base, [t / nmax for t in fig[f"controlc{nmax}"]]))
    row("trace", "CPU per hop, tracing off", fig["cpuhopoff"],
        note=f"the CPU time of the chain of {nmax}'s solver less the chain of {min(ns)}'s, and of the hosts only "
             f"the longer calls, every thread, over a round / the hops between them")
    row("trace", "CPU per hop, tracing on: ratio on / off within each round", fig["cpuhopon"],
        ratio=within(fig["cpuhopoff"], fig["cpuhopon"]), goal=TRACING_GOAL)
    row("trace", "CPU per hop, control (off too): ratio to off", fig["cpuhopcontrol"],
        ratio=within(fig["cpuhopoff"], fig["cpuhopcontrol"]))
    row("trace", "CPU per model call, all-in, tracing off", fig["cpuoff"],
        note="the CPU time of a set's hosts and solvers, every thread, over a round / its model calls")
    row("trace", "CPU per model call, all-in, tracing on: ratio on / off within each round", fig["cpuon"],
        ratio=within(fig["cpuoff"], fig["cpuon"]), goal=TRACING_GOAL,
        note="with the export threads' work (the sink's own is not counted)")
    row("trace", "CPU per model call, all-in, control (off too): ratio to off", fig["cpucontrol"],
        ratio=within(fig["cpuoff"], fig["cpucontrol"]))


def tracing_block(order: tuple[str, ...], ns: list[int], rounds: int, k_prop: int, fig: dict[str, list[float]],
                  label: str, host_spans: bool = False) -> None:
    """Start the three sets in ``order`` (with a sink), time ``rounds`` rounds into ``fig``, stop them."""
    nmax = max(ns)
    kids = C.Children()
    clients: dict[tuple[str, int], SolverClient] = {}
    try:
        t0 = time.perf_counter()
        endpoint = kids.otlp_sink()
        off = {"OTEL_EXPORTER_OTLP_ENDPOINT": "", "OTEL_EXPORTER_OTLP_TRACES_ENDPOINT": "", "OTEL_TRACES_EXPORTER": ""}
        on = {"OTEL_EXPORTER_OTLP_ENDPOINT": endpoint, "OTEL_EXPORTER_OTLP_INSECURE": "true",
              "OTEL_TRACES_SAMPLER": "always_on", "LOOM_TRACE_HOST_SPANS": "true" if host_spans else ""}
        names = [f"m{i}" for i in range(nmax)]
        pids: dict[str, list[int]] = {}  # each set's processes: its hosts and solvers
        for mode in order:
            env = on if mode == "on" else off
            first = len(kids.procs)
            hosts = kids.model_hosts(names, tag=f"-{mode}", env=env)
            for n in ns:
                project = kids.dir / f"chain{n}-{mode}.yaml"
                project.write_text(chain_yaml(n, kids.dir / f"chain{n}-{mode}-state"))
                port = kids.solver(project, {m: hosts[m] for m in names[:n]}, f"solver{n}-{mode}", env)
                clients[(mode, n)] = SolverClient(f"127.0.0.1:{port}")
            pids[mode] = [proc.pid for proc in kids.procs[first:]]  # m0 … m{nmax-1}, then a solver per chain
        print(f"tracing, {label}: 3 × {nmax} model hosts, {len(clients)} solvers and an OTLP sink up in "
              f"{time.perf_counter() - t0:.1f} s, started in the order {', '.join(order)}", flush=True)
        counter = [0.0]

        def prop(client: SolverClient, dry: bool) -> None:
            counter[0] += 1.0
            client.propagate({"m0.x": counter[0] + (0.5 if dry else 0.0)}, dry_run=dry)

        for client in clients.values():
            client.wait_ready()
            for _ in range(10):  # warm up every path
                prop(client, False)
                prop(client, True)
        keys = [(mode, n, dry) for mode in order for n in ns for dry in (False, True)]
        shuffle = random.Random(10 + len(fig.get("offc1", []))).shuffle
        clock = time.perf_counter
        calls = k_prop * 2 * sum(ns)  # model calls of each set in a round: committed and dry, every chain
        lo, hi = min(ns), nmax
        solver = {n: nmax + k for k, n in enumerate(ns)}  # where a chain's solver is in pids[mode]

        def cpu_of(mode: str) -> tuple[int, int]:  # the whole set's CPU; that of the longest chain's own hops
            each = [C.cpu_ns([pid]) for pid in pids[mode]]
            return sum(each), each[solver[hi]] - each[solver[lo]] + sum(each[lo:hi])

        for r in range(rounds):
            times: dict[tuple[str, int, bool], list[float]] = {key: [] for key in keys}
            before = {mode: cpu_of(mode) for mode in order}
            for _ in range(k_prop):
                shuffle(keys)  # one propagation of each set and chain, in a fresh order
                for mode, n, dry in keys:
                    t1 = clock()
                    prop(clients[(mode, n)], dry)
                    times[(mode, n, dry)].append(clock() - t1)
            for mode in order:
                (set_before, hops_before), (set_after, hops_after) = before[mode], cpu_of(mode)
                fig.setdefault(f"cpu{mode}", []).append((set_after - set_before) / 1e9 / calls)
                # per hop: the longest chain's solver less the shortest's, and the hosts only it calls
                fig.setdefault(f"cpuhop{mode}", []).append(
                    (hops_after - hops_before) / 1e9 / (2 * k_prop * (hi - lo)))
            for (mode, n, dry), seconds in times.items():
                fig.setdefault(f"{mode}{'d' if dry else 'c'}{n}", []).append(C.median(seconds))
            C.progress(r + 1, rounds, f"tracing, {label}, rounds")

        def ratios(mode: str, key: str) -> float:  # this block's median ratio of per-hop slopes to off's
            def slope(m: str, i: int) -> float:
                return C.fit_line(ns, [fig[f"{m}{key}{n}"][i] for n in ns])[0]
            last = range(len(fig[f"off{key}{ns[0]}"]) - rounds, len(fig[f"off{key}{ns[0]}"]))
            return C.median([slope(mode, i) / slope("off", i) for i in last])

        def cpu(mode: str) -> float:
            return C.median([a / b for a, b in zip(fig[f"cpuhop{mode}"][-rounds:], fig["cpuhopoff"][-rounds:])])

        print(f"tracing, {label}: per hop, ratio to off — on {ratios('on', 'c'):.3f} committed, "
              f"{ratios('on', 'd'):.3f} dry run, {cpu('on'):.3f} CPU; control {ratios('control', 'c'):.3f} "
              f"committed, {ratios('control', 'd'):.3f} dry run, {cpu('control'):.3f} CPU", flush=True)
    finally:
        for client in clients.values():
            client.close()
        kids.stop()


def grpc_engine(kids: C.Children, hosts: dict[str, int], n: int, tag: str) -> Engine:
    path = kids.dir / f"inproc{n}{tag}.yaml"
    path.write_text(chain_yaml(n, kids.dir / f"inproc{n}{tag}-state"))
    project = load_project(path)
    clients = {f"m{i}": GrpcModelClient(f"127.0.0.1:{hosts[f'm{i}']}", name=f"m{i}") for i in range(n)}
    bound = bind(project, {m: c.describe() for m, c in clients.items()})
    engine = Engine(bound, clients, Journal(project.state_dir / "journal.sqlite3"))
    engine.initial_solve()
    return engine


def change(path: str, value: float) -> Change:
    return Change(path, value)


def inproc_engine_figures(kids: C.Children, hosts: dict[str, int], ns: list[int], rounds: int, k_prop: int,
                          floor_round: list[float], profile: bool) -> None:
    engines = {n: grpc_engine(kids, hosts, n, "") for n in ns}
    counter = [0.0]
    sink = []

    def prop(e: Engine, dry: bool) -> None:
        counter[0] += 1.0
        e.propagate([change("m0.x", counter[0] + (0.5 if dry else 0.0))], dry_run=dry, emit=sink.append)
        sink.clear()

    for e in engines.values():
        for _ in range(5):
            prop(e, False)
    committed = {n: [] for n in ns}
    dry = {n: [] for n in ns}
    for _ in range(rounds):
        for n in ns:
            committed[n].append(C.median(C.time_calls(lambda: prop(engines[n], False), k_prop)))
            dry[n].append(C.median(C.time_calls(lambda: prop(engines[n], True), k_prop)))
    slope_c = [C.fit_line(ns, [committed[n][i] for n in ns])[0] for i in range(rounds)]
    slope_d = [C.fit_line(ns, [dry[n][i] for n in ns])[0] for i in range(rounds)]
    local = {n: local_engine(kids, n) for n in ns}
    for e in local.values():
        for _ in range(5):
            prop(e, True)
    ldry = {n: [] for n in ns}
    for _ in range(rounds):
        for n in ns:
            ldry[n].append(C.median(C.time_calls(lambda: prop(local[n], True), k_prop * 4)))
    slope_l = [C.fit_line(ns, [ldry[n][i] for n in ns])[0] for i in range(rounds)]
    row("hop", "engine in-process + gRPC models: chain of 1, dry run", dry[ns[0]],
        ratio=[t / f for t, f in zip(dry[ns[0]], floor_round)])
    row("hop", "engine in-process + gRPC models: chain of 1, committed", committed[ns[0]],
        ratio=[t / f for t, f in zip(committed[ns[0]], floor_round)],
        note="fixed cost of a committed propagation without the solver service (journal fsync dominates)")
    row("hop", "engine in-process + gRPC models: per hop, committed", slope_c,
        ratio=[s / f for s, f in zip(slope_c, floor_round)], goal=HOP_GOAL)
    row("hop", "engine in-process + gRPC models: per hop, dry run", slope_d,
        ratio=[s / f for s, f in zip(slope_d, floor_round)], goal=HOP_GOAL)
    row("hop", "engine in-process + LocalModelClient: per hop, dry run", slope_l,
        ratio=[s / f for s, f in zip(slope_l, floor_round)],
        note="the engine's own Python per hop (plus the model's checks), no RPC at all")
    row("hop", "engine in-process + LocalModelClient: chain of 1, dry run", ldry[ns[0]],
        ratio=[t / f for t, f in zip(ldry[ns[0]], floor_round)])

    if profile:
        n = max(ns)
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(100):
            prop(engines[n], True)
        prof.disable()
        print(f"\n== cProfile: 100 dry-run propagations of the chain of {n}, engine in this process, gRPC models ==")
        print(profile_top(prof, 28, "tottime"))
        print(profile_top(prof, 40, "cumulative"))
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(50):
            prop(engines[n], False)
        prof.disable()
        print(f"\n== cProfile: 50 committed propagations of the chain of {n} ==")
        print(profile_top(prof, 20, "tottime"))
    for e in [*engines.values(), *local.values()]:
        e.close()
        e.journal.close()


def local_engine(kids: C.Children, n: int) -> Engine:
    path = kids.dir / f"local{n}.yaml"
    path.write_text(chain_yaml(n, kids.dir / f"local{n}-state"))
    project = load_project(path)
    models = {m: C.Inc() for m in project.models}
    bound = bind(project, {m: mod.interface for m, mod in models.items()})
    engine = Engine(bound, {m: LocalModelClient(mod, name=m) for m, mod in models.items()},
                    Journal(project.state_dir / "journal.sqlite3"))
    engine.initial_solve()
    return engine


# -- 2. scaling with the project's size ---------------------------------------------------------------------------
CHAIN = 10


def scale_yaml(m: int, state: Path) -> str:
    """``m`` Add models in chains of 10: c<i>_<k>.x <- c<i>_<k-1>.y."""
    lines = [f"name: scale{m}", "models:"]
    conns = []
    for i in range(m // CHAIN):
        for k in range(CHAIN):
            lines.append(f"  c{i}_{k}: {{run: \"_common:Add\"}}")
            if k:
                conns.append(f"  - c{i}_{k}.x <- c{i}_{k - 1}.y")
    lines.append("connections:")
    lines += conns
    lines += ["solver:", f"  state: {state}"]
    return "\n".join(lines) + "\n"


def scale_engine(m: int, tmp: Path) -> tuple[Engine, float]:
    t0 = time.perf_counter()
    path = tmp / f"scale{m}.yaml"
    path.write_text(scale_yaml(m, tmp / f"scale{m}-state"))
    project = load_project(path)
    models = {name: C.Add() for name in project.models}
    bound = bind(project, {n: mod.interface for n, mod in models.items()})
    clients = {n: LocalModelClient(mod, name=n) for n, mod in models.items()}
    engine = Engine(bound, clients, Journal(project.state_dir / "journal.sqlite3"))
    engine.initial_solve()
    return engine, time.perf_counter() - t0


def bench_scale(quick: bool, profile: bool) -> None:
    sizes = [10, 100, 1000]
    rounds = 3 if quick else 7
    k = 10 if quick else 30
    tmp = Path(tempfile.mkdtemp(prefix="loom-bench-scale-"))
    engines, setup = {}, {}
    for m in sizes:
        engines[m], setup[m] = scale_engine(m, tmp)
    target = f"c0_{CHAIN - 1}.b"  # the tail of the first chain: reaches exactly that model
    counter = [1.0]
    sink = []

    def prop(e: Engine, dry: bool) -> None:
        counter[0] += 1.0
        out = e.propagate([change(target, counter[0] + (0.5 if dry else 0.0))], dry_run=dry, emit=sink.append)
        sink.clear()
        assert out.evaluated == [f"c0_{CHAIN - 1}"], out.evaluated

    ends = (sizes[0], sizes[-1])
    side = {m: Journal(tmp / f"journal-only-{m}.sqlite3") for m in ends}
    # The same commits without the fsync: the journal's own work, which the disk's noise hides otherwise.
    nosync = {m: Journal(tmp / f"journal-only-nosync-{m}.sqlite3") for m in ends}
    for j in nosync.values():
        j._writer.execute("PRAGMA synchronous = OFF")
    stamped = "models" in inspect.signature(Journal.commit).parameters  # the stamps with fingerprints exist
    stamp_side = {m: Journal(tmp / f"journal-only-stamps-{m}.sqlite3") for m in ends} if stamped else {}
    # What the engine passes: every model's version (built once: the interfaces do not change), and, with
    # stamps, every model's version and interface fingerprint (the engine computes those once too).
    versions = {m: {n: i.version for n, i in engines[m].project.interfaces.items()} for m in ends}
    stamps = {}
    if stamped:
        from loom.journal import ModelStamp
        stamps = {m: {n: ModelStamp(i.version, hashlib.sha256(f"{n} {i.version}".encode()).hexdigest())
                      for n, i in engines[m].project.interfaces.items()} for m in ends}

    def journal_only(m: int, journal: Journal, with_stamps: bool = False) -> None:
        """The same revision's commit alone, in a side journal."""
        from loom.journal import ChangeEntry, ValueChangeEntry
        from loom import ValueType
        counter[0] += 1.0
        v = counter[0]
        given = {"models": stamps[m]} if with_stamps else {"model_versions": versions[m]}
        journal.commit(changes=[ValueChangeEntry(target, v - 1, v, "", ValueType.REAL),
                                ValueChangeEntry(f"c0_{CHAIN - 1}.y", v, v + 1, "", ValueType.REAL)],
                       change_set=[ChangeEntry(target, v, "", ValueType.REAL)], timings={"c0_9": (1e-5, 1)},
                       **given)

    def interleaved(cases: dict[str, object], n: int) -> dict[str, float]:
        """Median seconds of each case, the cases called in turn so that they see the same disk and load."""
        times: dict[str, list[float]] = {key: [] for key in cases}
        clock = time.perf_counter
        for _ in range(n):
            for key, fn in cases.items():
                t0 = clock()
                fn()
                times[key].append(clock() - t0)
        return {key: C.median(ts) for key, ts in times.items()}

    for e in engines.values():
        for _ in range(5):
            prop(e, False)
            prop(e, True)
    committed = {m: [] for m in sizes}
    dry = {m: [] for m in sizes}
    side_cases = {}
    for m in ends:
        side_cases[f"sync{m}"] = lambda m=m: journal_only(m, side[m])
        side_cases[f"nosync{m}"] = lambda m=m: journal_only(m, nosync[m])
        if stamped:
            side_cases[f"stamps{m}"] = lambda m=m: journal_only(m, stamp_side[m], with_stamps=True)
    for fn in side_cases.values():
        for _ in range(5):
            fn()
    side_times: dict[str, list[float]] = {key: [] for key in side_cases}
    for _ in range(rounds):
        for m in sizes:
            committed[m].append(C.median(C.time_calls(lambda: prop(engines[m], False), k)))
            dry[m].append(C.median(C.time_calls(lambda: prop(engines[m], True), k)))
        for key, seconds in interleaved(side_cases, k).items():
            side_times[key].append(seconds)
    small = sizes[0]
    for m in sizes:
        row("scale", f"{m:>4} models: one-model change, committed", committed[m],
            ratio=[a / b for a, b in zip(committed[m], committed[small])],
            goal=SCALE_GOAL if m == sizes[-1] else None,
            note=f"setup (load, bind, engine, initial solve) {setup[m]:.2f} s" if m == sizes[-1] else "")
    for m in sizes:
        row("scale", f"{m:>4} models: one-model change, dry run", dry[m],
            ratio=[a / b for a, b in zip(dry[m], dry[small])], goal=SCALE_GOAL if m == sizes[-1] else None)
    for key, label, note in [
            ("sync", "the journal commit alone (same revision)",
             "floor of a committed propagation: SQLite WAL, synchronous=FULL; every model's version passed"),
            ("stamps", "the same, every model's version and fingerprint", ""),
            ("nosync", "the same commit without the fsync (synchronous=OFF)", "the journal's own work")]:
        if f"{key}{small}" not in side_times:
            continue
        for m in ends:
            xs, floor = side_times[f"{key}{m}"], side_times[f"{key}{small}"]
            row("scale", f"{m:>4} models: {label}", xs, ratio=[a / b for a, b in zip(xs, floor)],
                goal=JOURNAL_SCALE_GOAL if m == sizes[-1] and key != "nosync" else None,
                note=note if m == small else "")
    if profile:
        m = sizes[-1]
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(30):
            prop(engines[m], True)
        prof.disable()
        print(f"\n== cProfile: 30 dry-run one-model changes in the {m}-model project ==")
        print(profile_top(prof, 25, "tottime"))
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(30):
            prop(engines[m], False)
        prof.disable()
        print(f"\n== cProfile: 30 committed one-model changes in the {m}-model project ==")
        print(profile_top(prof, 25, "cumulative"))
    for e in engines.values():
        e.close()
        e.journal.close()
    for j in [*side.values(), *nosync.values(), *stamp_side.values()]:
        j.close()


# -- 3. loops -----------------------------------------------------------------------------------------------------
def sellar_exact() -> tuple[float, float]:
    """y1 = 26.6 − 0.2·√y1 at z = (5, 2), x = 1, by Newton to machine precision; y2 = √y1 + 7."""
    y = 25.0
    for _ in range(50):
        f = y - 26.6 + 0.2 * math.sqrt(y)
        y -= f / (1.0 + 0.1 / math.sqrt(y))
    return y, math.sqrt(y) + 7.0


def loop_engine(project_file: Path, tmp: Path, tag: str, **settings) -> Engine:
    project = load_project(project_file)
    project = dataclasses.replace(project, settings=dataclasses.replace(project.settings, **settings),
                                  state_dir=tmp / tag)
    models = {n: instantiate(d.run, dict(d.options)) for n, d in project.models.items()}
    bound = bind(project, {n: m.interface for n, m in models.items()})
    clients = {n: LocalModelClient(m, name=n) for n, m in models.items()}
    return Engine(bound, clients, Journal(project.state_dir / "journal.sqlite3"))


def bench_loops(quick: bool) -> list[dict]:
    from loom.models.pump import operating_point
    from loom.models.sellar import SOLUTION

    tmp = Path(tempfile.mkdtemp(prefix="loom-bench-loops-"))
    results = []
    y1x, y2x = sellar_exact()
    head_x, flow_x = operating_point()
    cases = [
        ("sellar", C.ROOT / "examples/sellar/project.yaml",
         lambda s: [("y1 vs published", s["d1.y1"], SOLUTION["y1"]), ("y2 vs published", s["d2.y2"], SOLUTION["y2"]),
                    ("y1 vs exact", s["d1.y1"], y1x), ("y2 vs exact", s["d2.y2"], y2x)]),
        ("pump", C.ROOT / "examples/pump/project.yaml",
         lambda s: [("head vs closed form", s["pump.head"], head_x), ("flow vs closed form", s["pipe.flow"], flow_x)]),
    ]
    for name, path, errors in cases:
        for aitken in (False, True):
            engine = loop_engine(path, tmp, f"{name}-{aitken}", tolerance=1e-10, aitken=aitken, max_iterations=100000)
            events: list = []
            t0 = time.perf_counter()
            engine.initial_solve(emit=events.append)
            seconds = time.perf_counter() - t0
            its = [e for e in events if isinstance(e, LoopIteration)]
            evals = sum(1 for e in events if isinstance(e, ModelFinished))
            errs = [(label, abs(got - want) / max(abs(want), 1.0)) for label, got, want in errors(engine.state)]
            results.append({"project": name, "aitken": aitken, "iterations": len(its), "evaluations": evals,
                            "final_residual": its[-1].residual if its else float("nan"),
                            "final_relaxation": its[-1].relaxation if its else float("nan"),
                            "errors": errs, "seconds": seconds})
            engine.close()
            engine.journal.close()
    for r in results:
        errs = "; ".join(f"{label} {e:.2e}" for label, e in r["errors"])
        ROWS.append({"bench": "loops", "figure": f"{r['project']} {'Aitken' if r['aitken'] else 'plain GS'}: "
                     f"sweeps to 1e-10", "unit": "", "median": r["iterations"], "min": r["iterations"],
                     "max": r["iterations"],
                     "note": f"{r['evaluations']} evaluations; last residual {r['final_residual']:.2e}, "
                             f"omega {r['final_relaxation']:.3f}; rel. error {errs}"})
    by = {(r["project"], r["aitken"]): r for r in results}
    for p in ("sellar", "pump"):
        a, b = by[(p, True)]["iterations"], by[(p, False)]["iterations"]
        ROWS.append({"bench": "loops", "figure": f"{p}: Aitken sweeps / plain sweeps", "unit": "",
                     "median": a / b, "min": a / b, "max": a / b, "note": ""})
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds and sizes: a smoke run under 30 s")
    parser.add_argument("--only", choices=["hop", "scale", "loops", "tracing"], action="append",
                        help="run only these benchmarks (repeatable)")
    parser.add_argument("--profile", action="store_true", help="print cProfile tables of the engine's hot paths")
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--blocks", type=int, default=len(TRACING_ORDERS), metavar="N",
                        help=f"tracing: N blocks of rounds, the start order rotating (default {len(TRACING_ORDERS)}; "
                             f"a multiple of {len(TRACING_ORDERS)} keeps it balanced)")
    parser.add_argument("--host-spans", action="store_true",
                        help="tracing: the traced set's model hosts record a span of each evaluation too "
                             "(LOOM_TRACE_HOST_SPANS=true), to measure what that option costs")
    parser.add_argument("--tracing", action="store_true",
                        help="turn OpenTelemetry tracing on in every solver and model host (OTLP over gRPC to a "
                             "sink process that counts and drops the spans), to compare with tracing off")
    args = parser.parse_args(argv)
    if args.blocks < 1:
        parser.error(f"--blocks {args.blocks}: at least 1")
    sink = None
    if args.tracing:
        import os

        sink = C.Children()
        os.environ["OTEL_EXPORTER_OTLP_ENDPOINT"] = sink.otlp_sink()
        os.environ["OTEL_EXPORTER_OTLP_INSECURE"] = "true"
        print(f"tracing on: spans to the OTLP sink at {os.environ['OTEL_EXPORTER_OTLP_ENDPOINT']}", flush=True)
    which = args.only or ["hop", "scale", "loops", "tracing"]
    started, ticks = time.perf_counter(), C.cpu_ticks()
    print(f"bench_solver {'--quick ' if args.quick else ''}on {platform.node()} "
          f"({platform.processor() or platform.machine()}), {__import__('os').cpu_count()} cores, "
          f"Python {platform.python_version()}, grpcio {grpc.__version__}, "
          f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC", flush=True)
    loops = []
    if "hop" in which:
        bench_hop(args.quick, args.profile)
    if "scale" in which:
        bench_scale(args.quick, args.profile)
    if "loops" in which:
        loops = bench_loops(args.quick)
    if "tracing" in which:
        bench_tracing(args.quick, args.blocks, args.host_spans)
    print_table()
    print(f"\n(ms figures: median over rounds of per-round medians; spread = min–max of the round medians; "
          f"ratios computed per round against that round's floor)\ntotal {time.perf_counter() - started:.1f} s; "
          f"{C.stolen_since(ticks)} (steal, /proc/stat)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": ROWS, "loops": loops}, indent=2, default=str))
    if sink is not None:
        sink.stop()  # the sink says how many spans it received as it stops
        print((sink.dir / "otlp-sink.log").read_text().strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
