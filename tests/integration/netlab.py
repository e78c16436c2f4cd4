"""A network of namespaces for the tests: each model host on a machine of its own, as far as the network sees.

Every :class:`Node` is a network namespace joined to the root namespace (where the
solver and the test run) by a veth pair of its own, point to point, in a /24 of
10.77.0.0/16 that no interface of this machine uses yet.  Nothing is routed and
nothing leaves the machine.  Faults are real ones: a link set down, nftables rules
in a node's namespace, a second interface with another address.  :meth:`Lab.close`
removes every namespace, link and process it made, also after a failure.

Root and ``ip`` (iproute2) and ``nft`` (nftables) are needed: :func:`missing` says
what is not there.
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

SUBNET = "10.77"
#: The port every model host binds in its own namespace (each namespace has its own ports).
PORT = 7001
#: The metric of each subnet's unreachable route, behind the connected route of its link.
FALLBACK_METRIC = 4077


def missing() -> str:
    """Why namespaces cannot be made here ("" if they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    absent = [t for t in ("ip", "nft", "ss") if shutil.which(t) is None]
    if absent:
        return f"{', '.join(absent)} not installed (apt-get install iproute2 nftables)"
    probe = f"loomprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot make a network namespace: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


def run(*argv: str) -> str:
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {proc.stderr.strip()}")
    return proc.stdout


class Output:
    """A process's output, line by line, with a wait for a line that matches."""

    def __init__(self, proc: subprocess.Popen, log: Path) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._closed = False
        self._pipe = proc.stdout
        self._thread = threading.Thread(target=self._read, args=(proc, log), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen, log: Path) -> None:
        with open(log, "a") as out:
            for line in proc.stdout:  # type: ignore[union-attr]
                out.write(line)
                out.flush()
                with self._cond:
                    self.lines.append(line.rstrip("\n"))
                    self._cond.notify_all()
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def close(self) -> None:
        """Once the process has ended: the rest of its output read, the pipe closed."""
        self._thread.join(10)
        self._pipe.close()

    def mark(self) -> int:
        with self._cond:
            return len(self.lines)

    def wait(self, pattern: str, *, after: int = 0, timeout: float = 60.0) -> str:
        """The first line from ``after`` on matching ``pattern``; AssertionError if the process ends or time runs out."""
        regex = re.compile(pattern)
        found: list[str] = []

        def seen() -> bool:
            found[:] = [line for line in self.lines[after:] if regex.search(line)][:1]
            return bool(found) or self._closed

        with self._cond:
            self._cond.wait_for(seen, timeout=timeout)
        if not found:
            tail = "\n".join(self.lines[-15:])
            raise AssertionError(f"no line matching {pattern!r} within {timeout:g} s:\n{tail}")
        return found[0]


@dataclass
class Service:
    """A process the lab started: a model host in a node, or the solver."""

    name: str
    proc: subprocess.Popen
    output: Output
    log: Path

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.output.close()


@dataclass
class Link:
    """A veth pair: ``outer`` in the root namespace, ``inner`` in the node's."""

    outer: str
    inner: str
    subnet: int

    @property
    def root_ip(self) -> str:
        return f"{SUBNET}.{self.subnet}.1"

    @property
    def node_ip(self) -> str:
        return f"{SUBNET}.{self.subnet}.2"


@dataclass
class Node:
    """A namespace standing for one machine."""

    lab: Lab
    name: str
    ns: str
    links: list[Link] = field(default_factory=list)

    @property
    def ip(self) -> str:
        """The node's address on its newest link."""
        return self.links[-1].node_ip

    @property
    def address(self) -> str:
        return f"{self.ip}:{PORT}"

    def sh(self, *argv: str) -> str:
        """``argv`` inside the node's namespace."""
        return run("ip", "netns", "exec", self.ns, *argv)

    def link(self, index: int = -1) -> Link:
        return self.links[index]

    def set_link(self, up: bool, index: int = -1) -> None:
        """The link's root end up or down: down, the node is unreachable and its route is gone."""
        run("ip", "link", "set", self.links[index].outer, "up" if up else "down")

    def add_link(self) -> Link:
        """Another interface, with an address of its own subnet: a machine that came back on another network."""
        return self.lab._connect(self)

    def remove_link(self, index: int) -> None:
        link = self.links.pop(index)
        run("ip", "link", "del", link.outer)

    # -- nftables, in the node's own namespace (gone with it) ------------------------------------
    def drop(self, rule: str = f"tcp dport {PORT}") -> None:
        """Drop every packet ``rule`` matches, coming in or going out: a partition."""
        self.sh("nft", "add", "table", "inet", "loomtest")
        for chain, hook in (("in", "input"), ("out", "output")):
            self.sh("nft", "add", "chain", "inet", "loomtest", chain,
                    f"{{ type filter hook {hook} priority 0 ; policy accept ; }}")
        self.sh("nft", "add", "rule", "inet", "loomtest", "in", *rule.split(), "drop")
        self.sh("nft", "add", "rule", "inet", "loomtest", "out",
                *rule.replace("dport", "sport").split(), "drop")

    def kill_connections(self, port: int = PORT) -> None:
        """Destroy every connection established to ``port`` here (``ss -K``): the kernel resets each peer."""
        self.sh("ss", "-K", "-tn", "state", "established", f"( sport = :{port} )")

    def heal(self) -> None:
        """Every rule gone."""
        self.sh("nft", "delete", "table", "inet", "loomtest")

    def rules(self) -> str:
        return self.sh("nft", "list", "ruleset")

    def peers(self, port: int = PORT) -> list[int]:
        """The client ports of every connection established to ``port`` in this node."""
        out = self.sh("ss", "-Htn", "state", "established", f"( sport = :{port} )")
        return sorted(int(line.split()[-1].rpartition(":")[2]) for line in out.splitlines() if line.strip())

    # -- the model host --------------------------------------------------------------------------
    def serve(self, name: str, model: str, pki_dir: Path, *, options: str = "{}") -> Service:
        """A model host of ``model`` as ``name`` on this node's address, mutual TLS, serving the solver only."""
        files = [pki_dir / "certs" / f"{name}.crt", pki_dir / "certs" / f"{name}.key", pki_dir / "ca.crt"]
        argv = ["ip", "netns", "exec", self.ns, sys.executable, "-m", "loom.services.model_host",
                "--model", model, "--name", name, "--options", options, "--host", self.ip, "--port", str(PORT),
                "--tls-cert", str(files[0]), "--tls-key", str(files[1]), "--tls-ca", str(files[2]),
                "--allow", "solver", "--grace", "0"]
        service = self.lab.spawn(f"{name}@{self.name}", argv)
        service.output.wait(r"serving on port")
        return service


class Lab:
    """Namespaces, links and processes made for one test module; all gone at :meth:`close`."""

    def __init__(self, work: Path) -> None:
        self.work = work
        self.tag = f"{os.getpid() % 10000:04d}"
        self.nodes: list[Node] = []
        self.services: list[Service] = []
        #: Subnets given an unreachable route of last resort (removed at close).
        self.fallbacks: list[int] = []

    def node(self, name: str) -> Node:
        node = Node(self, name, f"loom{self.tag}{name}")
        run("ip", "netns", "add", node.ns)
        self.nodes.append(node)
        node.sh("ip", "link", "set", "lo", "up")
        self._connect(node)
        return node

    def _free_subnet(self) -> int:
        used = set(re.findall(rf"inet {re.escape(SUBNET)}\.(\d+)\.", run("ip", "-4", "-o", "addr")))
        used |= set(re.findall(rf"{re.escape(SUBNET)}\.(\d+)\.0/24", run("ip", "-4", "route")))
        used |= {str(subnet) for subnet in self.fallbacks}
        return next(s for s in range(1, 255) if str(s) not in used)

    def _connect(self, node: Node) -> Link:
        subnet = self._free_subnet()
        index = sum(len(n.links) for n in self.nodes)
        link = Link(f"lm{self.tag}{node.name[:3]}{index}", f"eth{len(node.links)}", subnet)
        # Without its link the subnet must be unreachable, not routed out of the machine by the default route:
        # a route of last resort for it, behind the link's own (metric 0).
        run("ip", "route", "add", "unreachable", f"{SUBNET}.{subnet}.0/24", "metric", str(FALLBACK_METRIC))
        self.fallbacks.append(subnet)
        run("ip", "link", "add", link.outer, "type", "veth", "peer", "name", link.inner, "netns", node.ns)
        run("ip", "addr", "add", f"{link.root_ip}/24", "dev", link.outer)
        run("ip", "link", "set", link.outer, "up")
        node.sh("ip", "addr", "add", f"{link.node_ip}/24", "dev", link.inner)
        node.sh("ip", "link", "set", link.inner, "up")
        node.links.append(link)
        return link

    def spawn(self, name: str, argv: Sequence[str]) -> Service:
        log = self.work / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PYTHONUNBUFFERED": "1",
               "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parent), os.environ.get("PYTHONPATH")]))}
        proc = subprocess.Popen(list(argv), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                text=True, env=env)
        service = Service(name, proc, Output(proc, log), log)
        self.services.append(service)
        return service

    def close(self) -> None:
        for service in reversed(self.services):
            service.stop()
        for node in self.nodes:
            for link in node.links:
                subprocess.run(["ip", "link", "del", link.outer], capture_output=True)
            subprocess.run(["ip", "netns", "del", node.ns], capture_output=True)
        self.nodes.clear()
        for subnet in self.fallbacks:
            subprocess.run(["ip", "route", "del", "unreachable", f"{SUBNET}.{subnet}.0/24", "metric",
                            str(FALLBACK_METRIC)], capture_output=True)
        self.fallbacks.clear()


class SlowLink:
    """A TCP relay on loopback to ``target`` that holds every chunk ``delay`` seconds each way: a distant host.

    (The kernel here has no netem qdisc, so the latency is added by this relay instead of by the link.)
    """

    def __init__(self, target: str, delay: float) -> None:
        self.delay = delay
        host, _, port = target.rpartition(":")
        self._target = (host, int(port))
        self._ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self._ready.wait(10)

    def _run(self) -> None:
        async def pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            try:
                while data := await reader.read(65536):
                    await asyncio.sleep(self.delay)
                    writer.write(data)
                    await writer.drain()
            except OSError:
                pass
            finally:
                writer.close()

        async def relay(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            up_reader, up_writer = await asyncio.open_connection(*self._target)
            await asyncio.gather(pipe(reader, up_writer), pipe(up_reader, writer))

        async def main() -> None:
            self._server = await asyncio.start_server(relay, "127.0.0.1", 0)
            self.address = f"127.0.0.1:{self._server.sockets[0].getsockname()[1]}"
            self._ready.set()
            await self._server.serve_forever()

        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(main())
        except BaseException:  # noqa: BLE001 - cancelled at close
            pass

    def close(self) -> None:
        async def stop() -> None:
            self._server.close()
            for task in asyncio.all_tasks():
                if task is not asyncio.current_task():
                    task.cancel()

        asyncio.run_coroutine_threadsafe(stop(), self._loop).result(10)
        self._thread.join(10)
        self._loop.close()
