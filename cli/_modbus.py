"""``loom modbus serve MAP`` and ``loom modbus poll MAP``.

:func:`register` adds the ``modbus`` command to the ``loom`` parser.  Nothing
here imports pymodbus until ``poll`` runs (``serve`` does not need it), so
``loom --help`` stays fast and works without it.  Both commands check the map against the running project
first (one line, exit 1, on any problem), then run until SIGINT or SIGTERM and
stop gracefully; their log lines go to stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from typing import Any

from loom._exceptions import LoomError

from loom.adapters.modbus.map import RegisterMap, load_map

#: The log line format of both commands.
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def register(subparsers: Any) -> None:
    """Add ``modbus serve`` and ``modbus poll`` to the subparsers of the ``loom`` command."""
    p = subparsers.add_parser("modbus", help="bridge the project and Modbus TCP (serve, poll)",
                              description="Bridge the project and Modbus TCP devices (docs/modbus.md).")
    sub = p.add_subparsers(dest="modbus_command", required=True, metavar="ACTION")
    s = sub.add_parser("serve", help="serve the mapped parameters as a Modbus TCP server",
                       description="Serve the mapped parameters over Modbus TCP: outputs refreshed at every "
                                   "revision, writes to writable entries propagated through the solver.")
    s.set_defaults(func=cmd_serve)
    s.add_argument("map", help="the register map (YAML)")
    s.add_argument("--host", default=None, help="the address to bind (default: the map's server.host, else 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="the port (default: the map's server.port, else 5020; "
                                                          "0 for any free one)")
    s.add_argument("--insecure", action="store_true",
                   help="serve on an address other than loopback: Modbus TCP has neither encryption nor "
                        "authentication, so anyone who reaches it may write the writable entries")
    s.add_argument("-v", "--verbose", action="store_true", help="log every refresh")
    q = sub.add_parser("poll", help="poll a Modbus TCP device and push changed values into the project",
                       description="Read a device's mapped registers at an interval and push the values that "
                                   "changed (beyond each entry's deadband) into the project.")
    q.set_defaults(func=cmd_poll)
    q.add_argument("map", help="the register map (YAML)")
    q.add_argument("--device", default=None, metavar="HOST:PORT", help="the device (default: the map's device)")
    q.add_argument("--interval", type=float, default=None, help="seconds between polls (default: the map's, else 1)")
    q.add_argument("-v", "--verbose", action="store_true", help="log every reconnection attempt")


def _setup(args: argparse.Namespace, regmap: RegisterMap | None = None) -> tuple[RegisterMap, Any, dict[str, Any]]:
    """The map, a solver client and the checked specs; LoomError (one line) on any problem."""
    from ._up import service_client

    if args.func is cmd_poll:  # the server is asyncio's own; the poller is pymodbus's client
        try:
            import pymodbus  # noqa: F401
        except ImportError as exc:
            raise LoomError("pymodbus is not installed (pip install 'loom[modbus]')") from exc
    regmap = regmap or load_map(args.map)
    client = service_client(args, "modbus")  # in a secured project the bridge acts as `modbus`
    try:
        specs = regmap.check(client.describe(), mode="serve" if args.func is cmd_serve else "poll")
    except LoomError:
        client.close()
        raise
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format=LOG_FORMAT, stream=sys.stderr)
    logging.getLogger("loom.modbus").setLevel(logging.DEBUG if args.verbose else logging.INFO)
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # the bridge says what matters in its own words
    return regmap, client, specs


def _stop_event() -> asyncio.Event:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return stop


def cmd_serve(args: argparse.Namespace) -> int:
    """``loom modbus serve MAP``."""
    from loom.services._server import is_loopback

    regmap = load_map(args.map)
    host = args.host or regmap.server.host
    if not is_loopback(host) and not args.insecure:
        raise LoomError(f"refusing to serve Modbus TCP on {host}: it has neither encryption nor authentication, so "
                        "anyone who reaches it could write the project's inputs (limit writes with an entry's "
                        "write: [addresses], and pass --insecure)")
    regmap, client, specs = _setup(args, regmap)
    port = regmap.server.port if args.port is None else args.port
    log = logging.getLogger("loom.modbus.server")

    async def serve() -> None:
        from loom.adapters.modbus.server import BridgeServer

        stop = _stop_event()
        server = BridgeServer(regmap, client, specs, host=host, port=port)
        bound_host, bound_port = await server.start()
        try:
            units = regmap.units
            log.info("serving Modbus TCP on %s:%d: %d entries in unit%s %s of the project at %s (revision %d); "
                     "up to %d connections, idle ones closed after %g s", bound_host, bound_port,
                     len(regmap.entries), "s" if len(units) > 1 else "", ", ".join(map(str, units)), client.address,
                     server.revision, server.max_connections, server.idle_timeout)
            await stop.wait()
        finally:
            await server.stop()
        log.info("stopped serving on %s:%d", bound_host, bound_port)

    try:
        asyncio.run(serve())
    finally:
        client.close()
    return 0


def cmd_poll(args: argparse.Namespace) -> int:
    """``loom modbus poll MAP``."""
    given: tuple[str, int] | None = None
    if args.device:
        name, sep, text = args.device.rpartition(":")
        if not sep or not name or not text.isdigit():
            raise LoomError(f"--device {args.device}: expected HOST:PORT")
        given = name, int(text)
    if args.interval is not None and not args.interval > 0:
        raise LoomError(f"--interval {args.interval:g}: must be positive")
    regmap = load_map(args.map)
    device = regmap.device
    host, port = given or (device.host, device.port)
    if not host:
        raise LoomError(f"{regmap.file}: no device to poll; give device.host in the map, or --device HOST:PORT")
    interval = device.interval if args.interval is None else args.interval
    regmap, client, specs = _setup(args, regmap)
    log = logging.getLogger("loom.modbus.poller")

    async def poll() -> None:
        from loom.adapters.modbus.poller import Poller

        stop = _stop_event()
        poller = Poller(regmap, client, specs, host=host, port=port, interval=interval, timeout=device.timeout,
                        backoff=device.backoff, backoff_max=device.backoff_max)
        log.info("polling %s:%d every %g s: %d entries in %d requests, into the project at %s", host, port, interval,
                 len(regmap.entries), len(poller.runs), client.address)
        await poller.run(stop)
        log.info("stopped polling %s:%d", host, port)

    try:
        asyncio.run(poll())
    finally:
        client.close()
    return 0
