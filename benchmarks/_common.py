"""Small shared helpers of the benchmarks: timing statistics, trivial models, child processes.

The trivial models live here so that a real model host can serve them by path
(``python -m loom.services.model_host --model _common:Inc`` with this folder on
``PYTHONPATH``).  Run as a script, this module is also the floor's trivial gRPC
servicer::

    python benchmarks/_common.py echo PORT_FILE

which serves ``/bench.Echo/Ping`` (bytes in, the same bytes out, no protobuf) and
``/bench.Echo/Stream`` (b"N" in, N messages of 32 bytes out) on
loopback with a 16-thread pool like every Loom server, until SIGTERM.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PYTHON = sys.executable

# -- trivial models -----------------------------------------------------------------------------------------------
from loom.function import func_model  # noqa: E402
from loom.services import supervisor  # noqa: E402


def inc(x: float = 0.0) -> float:
    """y = x + 1."""
    return x + 1.0


def add(x: float = 0.0, b: float = 1.0) -> float:
    """y = x + b."""
    return x + b


#: y = x + 1: the hop of the chain benchmark.
Inc = func_model(inc, name="Inc").input("x").output("y").build()
#: y = x + b: a chain link with a free input of its own, so a change can reach exactly one model.
Add = func_model(add, name="Add").input("x").input("b").output("y").build()


# -- statistics ---------------------------------------------------------------------------------------------------
def median(xs: Sequence[float]) -> float:
    return statistics.median(xs)


def spread(xs: Sequence[float]) -> tuple[float, float]:
    """(min, max)."""
    return min(xs), max(xs)


def time_calls(fn: Callable[[], object], n: int) -> list[float]:
    """Seconds of each of ``n`` calls of ``fn``."""
    out = []
    clock = time.perf_counter
    for _ in range(n):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return out


def progress(done: int, total: int, what: str) -> None:
    """``what: done/total`` on one line rewritten in place on a terminal, else a line at each tenth."""
    if sys.stdout.isatty():
        print(f"\r{what}: {done}/{total}", end="\n" if done == total else "", flush=True)
    elif done == total or done % max(1, total // 10) == 0:
        print(f"{what}: {done}/{total}", flush=True)


def fit_line(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float]:
    """(slope, intercept) of the least-squares line through (xs, ys)."""
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx
    return slope, my - slope * mx


def fmt_ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3f} ms"


def fmt_spread(values: Sequence[float], scale: float = 1e3, digits: int = 3) -> str:
    lo, hi = spread(values)
    return f"{lo * scale:.{digits}f}–{hi * scale:.{digits}f}"


# -- child processes ----------------------------------------------------------------------------------------------
def cpu_ns(pids: Sequence[int]) -> int:
    """The CPU time, in ns, that the processes ``pids`` have run so far, all their threads (the kernel's
    ``/proc/PID/task/TID/schedstat``, exact to the ns where ``/proc/PID/stat`` counts 10 ms ticks)."""
    total = 0
    for pid in pids:
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                total += int((task / "schedstat").read_text().split()[0])
            except (FileNotFoundError, ProcessLookupError):  # a thread that has just ended
                pass
    return total


def cpu_ticks() -> tuple[int, int]:
    """(stolen, all) CPU ticks of this machine so far (``/proc/stat``): a virtual machine's "steal" is time
    its CPUs were ready to run and the hypervisor ran something else, which slows every figure measured then."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def stolen_since(before: tuple[int, int]) -> str:
    """The share of the CPU stolen from this machine since ``before`` (:func:`cpu_ticks`), in words."""
    stolen, total = (b - a for a, b in zip(before, cpu_ticks()))
    return f"{100 * stolen / total:.1f} % of the CPU time was stolen by the hypervisor" if total else ""


class Children:
    """Child processes that write a port file once they serve; each stopped by its own pid at exit."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="loom-bench-"))
        self.procs: list[subprocess.Popen] = []
        self._n = 0

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(HERE), env.get("PYTHONPATH", "")]))
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def spawn(self, argv: list[str], name: str, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, Path]:
        """Start ``argv + [--port-file F]``-style child; the caller passes the port file inside argv.
        ``env``: variables to add to (or, empty, remove from) this process's environment."""
        log = open(self.dir / f"{name}.log", "wb")
        full = self.env()
        for key, value in (env or {}).items():
            if value:
                full[key] = value
            else:
                full.pop(key, None)
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=full, cwd=str(ROOT))
        log.close()
        self.procs.append(proc)
        return proc, self.dir / f"{name}.log"

    def port_file(self, name: str) -> Path:
        return self.dir / f"{name}.port"

    def wait_port(self, port_file: Path, proc: subprocess.Popen, log: Path, timeout: float = 120.0) -> int:
        return supervisor.Process(log.stem, proc, port_file, log).wait_serving(timeout)

    def echo(self, n: int = 1) -> list[int]:
        """Start ``n`` processes, each serving the floor's trivial servicer; their ports."""
        started = []
        for i in range(n):
            pf = self.port_file(f"echo{i}")
            proc, log = self.spawn([PYTHON, str(HERE / "_common.py"), "echo", str(pf)], f"echo{i}")
            started.append((pf, proc, log))
        return [self.wait_port(pf, proc, log) for pf, proc, log in started]

    def otlp_sink(self) -> str:
        """An OTLP/gRPC sink process (``_otlp_sink.py``) that counts and drops spans; its endpoint."""
        port_file = self.port_file("otlp-sink")
        proc, log = self.spawn([PYTHON, str(HERE / "_otlp_sink.py"), str(port_file)], "otlp-sink")
        return f"http://127.0.0.1:{self.wait_port(port_file, proc, log)}"

    def shared_host(self, names: Sequence[str], tag: str = "shared") -> dict[str, int]:
        """One process serving every name, each model on its own real model-host server; {name: port}."""
        pf = self.port_file(tag)
        proc, log = self.spawn([PYTHON, str(HERE / "_common.py"), "hosts", str(pf), *names], tag)
        self.wait_port(pf, proc, log)
        return {name: int(port) for name, port in (line.split() for line in pf.read_text().splitlines()[1:])}

    def model_hosts(self, names: Sequence[str], model: str = "_common:Inc", *, tag: str = "",
                    env: dict[str, str] | None = None) -> dict[str, int]:
        """One real model host process per name, all started before waiting; {name: port}."""
        started = []
        for name in names:
            pf = self.port_file(f"{name}{tag}")
            proc, log = self.spawn([PYTHON, "-m", "loom.services.model_host", "--model", model, "--name", name,
                                    "--port", "0", "--port-file", str(pf), "--log-level", "WARNING"],
                                   f"{name}{tag}", env)
            started.append((name, pf, proc, log))
        return {name: self.wait_port(pf, proc, log) for name, pf, proc, log in started}

    def solver(self, project: Path, addresses: dict[str, int], name: str, env: dict[str, str] | None = None) -> int:
        pf = self.port_file(name)
        models = ",".join(f"{m}=127.0.0.1:{p}" for m, p in addresses.items())
        proc, log = self.spawn([PYTHON, "-m", "loom.services.solver", str(project), "--model", models,
                                "--state-dir", str(self.dir / f"{name}-state"), "--port", "0",
                                "--port-file", str(pf), "--log-level", "WARNING"], name, env)
        return self.wait_port(pf, proc, log)

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for proc in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.procs.clear()


# -- the floor's servicer -----------------------------------------------------------------------------------------
ECHO_METHOD = "/bench.Echo/Ping"
STREAM_METHOD = "/bench.Echo/Stream"


def serve_echo(port_file: str) -> None:
    from concurrent import futures

    import grpc

    def ping(request: bytes, context: object) -> bytes:
        return request

    def stream(request: bytes, context: object):
        for _ in range(int(request or b"1")):  # the request is the count, as ASCII digits
            yield b"\x00" * 32

    handler = grpc.method_handlers_generic_handler("bench.Echo", {
        "Ping": grpc.unary_unary_rpc_method_handler(ping),  # no (de)serializers: raw bytes
        "Stream": grpc.unary_stream_rpc_method_handler(stream),
    })
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=16))
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    stopped = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopped.set())
    signal.signal(signal.SIGINT, lambda *_: stopped.set())
    server.start()
    tmp = f"{port_file}.tmp"
    Path(tmp).write_text(f"{port}\n")
    os.replace(tmp, port_file)
    stopped.wait()
    server.stop(1).wait()


def serve_models(port_file: str, names: Sequence[str]) -> None:
    """Several Inc models in this one process, each on its own ``model_host.build_server``."""
    from loom.services.model_host import build_server

    servers = []
    lines = []
    for name in names:
        served = build_server(Inc(), name=name)
        served.server.start()
        servers.append(served.server)
        lines.append(f"{name} {served.port}")
    stopped = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopped.set())
    signal.signal(signal.SIGINT, lambda *_: stopped.set())
    tmp = f"{port_file}.tmp"
    Path(tmp).write_text("0\n" + "\n".join(lines) + "\n")
    os.replace(tmp, port_file)
    stopped.wait()
    for server in servers:
        server.stop(1)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "echo":
        serve_echo(sys.argv[2])
    elif len(sys.argv) >= 4 and sys.argv[1] == "hosts":
        serve_models(sys.argv[2], sys.argv[3:])
    else:
        sys.exit("usage: _common.py echo PORT_FILE | hosts PORT_FILE NAME...")
