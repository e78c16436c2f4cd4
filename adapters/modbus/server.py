"""``loom modbus serve``: the project as a Modbus TCP server.

Clients read the mapped parameters — refreshed at every committed revision from
the solver's watch stream — and write the writable ones; each accepted write is
one change set through the solver (:meth:`loom.client.SolverClient.propagate`,
author ``modbus:<host>:<port>`` of the client).  The Modbus response is sent
only after the solver committed, so a client that got a normal response knows
its value is in the project.

Frames are read and checked by :mod:`._frame`: a malformed MBAP header or a PDU
that disagrees with its length closes the connection; an unsupported function
gets ILLEGAL FUNCTION (0x01) and a quantity outside its function's limits
ILLEGAL DATA VALUE (0x03).  Refused writes change nothing and get a Modbus
exception response:

- ILLEGAL DATA ADDRESS (0x02): an unmapped address, a read-only entry
  (``writable: false``, or a client not in the entry's ``write`` list);
- ILLEGAL DATA VALUE (0x03): a value out of the parameter's bounds, not a
  finite number, not a whole number for an integer parameter, or refused by
  the solver's validation;
- SERVER DEVICE FAILURE (0x04): the solver could not propagate it (a model
  failed, a loop did not converge, the solver is down);
- GATEWAY TARGET DEVICE FAILED TO RESPOND (0x0B): a unit id the map does not have.

The half-write rule
    A 32-bit value (float32, int32, uint32) is applied whole or not at all.  A
    write that covers both of its registers is applied at once.  A write that
    covers one of them only stages that word, for the writing client's host;
    when the other word arrives from the same host within ``stage_timeout``
    (2 s by default) the two are decoded together, checked and propagated.  A
    staged word that waits longer is dropped — a lone half is never applied —
    and reads keep showing the committed value until the pair is complete.  A
    refused write drops the staged words, from its host, of every entry it
    touched: a refused pair leaves nothing behind to combine with; so does a
    write of the whole value, which supersedes the half staged before it.

Connections
    At most ``server.max_connections`` at once (256 by default); beyond that a
    new connection is closed as soon as it is accepted, and the log says so
    (once, until the number drops again).  A connection that sends no complete
    frame for ``server.idle_timeout`` (60 s by default) is closed.  Requests of
    one connection are answered in order; reads never wait for a write of
    another connection to reach the solver.

The server is asyncio's own (:func:`asyncio.start_server`) rather than
pymodbus's; docs/modbus.md says why.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from loom._exceptions import LoomError, ValidationError
from loom.client import SolverClient
from loom import ParameterSpec, ValueType

from . import _frame
from ._frame import Exc, Refused
from .map import COILS, DISCRETE_INPUTS, HOLDING_REGISTERS, INPUT_REGISTERS, Entry, RegisterMap

log = logging.getLogger("loom.modbus.server")

#: function code -> the table it reads or writes.
_TABLE_OF: dict[int, str] = {1: COILS, 5: COILS, 15: COILS, 2: DISCRETE_INPUTS, 4: INPUT_REGISTERS,
                             3: HOLDING_REGISTERS, 6: HOLDING_REGISTERS, 16: HOLDING_REGISTERS,
                             22: HOLDING_REGISTERS, 23: HOLDING_REGISTERS}


@dataclass
class _Staged:
    """Words of a 32-bit entry written without their other half."""

    host: str
    words: dict[int, int]
    at: float


class BridgeServer:
    """The register map of a project, served over Modbus TCP.

    ``specs`` is what :meth:`RegisterMap.check` returned for ``mode="serve"``.
    Use :meth:`start` (it binds and returns the address) and :meth:`stop`
    inside one event loop; ``port=0`` binds any free port.  ``idle_timeout``
    and ``max_connections`` default to the map's ``server`` settings;
    ``clock`` (seconds, monotonic) times the half-write rule.
    """

    def __init__(self, regmap: RegisterMap, client: SolverClient, specs: Mapping[str, ParameterSpec], *,
                 host: str = "127.0.0.1", port: int = 0, idle_timeout: float | None = None,
                 max_connections: int | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.regmap = regmap
        self.client = client
        self.specs = dict(specs)
        self.host = host
        self.port = port
        self.idle_timeout = idle_timeout if idle_timeout is not None else regmap.server.idle_timeout
        self.max_connections = max_connections if max_connections is not None else regmap.server.max_connections
        self._clock = clock
        #: The newest revision in the image.
        self.revision = -1
        #: (unit, table) -> {address: entry}, for every address an entry occupies.
        self._at: dict[tuple[int, str], dict[int, Entry]] = {}
        #: (unit, table) -> {address: word, or bit as 0/1}: what clients read.
        self._image: dict[tuple[int, str], dict[int, int]] = {}
        self._by_path: dict[str, list[Entry]] = {}
        for e in regmap.entries:
            at = self._at.setdefault((e.unit, e.table), {})
            image = self._image.setdefault((e.unit, e.table), {})
            for a in range(e.address, e.last + 1):
                at[a] = e
                image[a] = 0
            self._by_path.setdefault(e.path, []).append(e)
        self._units = set(regmap.units)
        self._staged: dict[tuple[int, str, int], _Staged] = {}
        self._saturated: set[str] = set()
        self._server: asyncio.Server | None = None
        self._connections: dict[asyncio.Task[None], asyncio.StreamWriter] = {}
        #: Connections closed at accept time since the bound was last reached.
        self._turned_away = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._write_lock = asyncio.Lock()
        self._stopping = threading.Event()
        self._watcher: SolverClient | None = None
        self._thread: threading.Thread | None = None

    # -- life cycle ---------------------------------------------------------------------------------------------
    async def start(self) -> tuple[str, int]:
        """Read the project, bind, start watching revisions; the (host, port) bound."""
        self._loop = asyncio.get_running_loop()
        revision, values = await asyncio.to_thread(self.client.get_values, list(self.regmap.paths))
        self._refresh({p: v for p, (v, _) in values.items()}, revision)
        try:
            self._server = await asyncio.start_server(self._connection, self.host, self.port,
                                                      backlog=min(max(self.max_connections, 16), 1024))
        except OSError as exc:
            raise LoomError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from exc
        bound = self._server.sockets[0].getsockname()
        self.port = int(bound[1])
        self._watcher = self.client.another()
        self._thread = threading.Thread(target=self._watch, args=(revision,), name="loom-modbus-watch", daemon=True)
        self._thread.start()
        return self.host, self.port

    async def stop(self) -> None:
        """Stop serving and watching (gracefully: the listener and every connection close, the watch stream
        is cancelled)."""
        self._stopping.set()
        if self._server is not None:
            self._server.close()
        for task, writer in list(self._connections.items()):
            writer.close()
            task.cancel()
        if self._connections:
            await asyncio.wait(list(self._connections), timeout=5.0)
        if self._server is not None:
            await self._server.wait_closed()
        if self._watcher is not None:
            self._watcher.close()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 5.0)

    @property
    def connections(self) -> int:
        """Connections open now."""
        return len(self._connections)

    # -- connections --------------------------------------------------------------------------------------------
    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        host, port = (str(peer[0]), int(peer[1])) if peer else ("", 0)
        name = f"{host}:{port}"
        if len(self._connections) >= self.max_connections or self._stopping.is_set():
            if not self._turned_away:
                log.warning("refused a connection from %s: %d connections are open, the most server."
                            "max_connections allows; refusing new ones until one closes", name, len(self._connections))
            else:
                log.debug("refused a connection from %s (%d open)", name, len(self._connections))
            self._turned_away += 1
            _abort(writer)
            return
        task = asyncio.current_task()
        assert task is not None
        self._connections[task] = writer
        log.debug("connection from %s (%d open)", name, len(self._connections))
        try:
            await self._serve(reader, writer, host, port)
        except (ConnectionError, OSError) as exc:
            log.debug("connection from %s lost: %s", name, exc)
        except asyncio.CancelledError:
            pass
        finally:
            del self._connections[task]
            _abort(writer)
            if self._turned_away and len(self._connections) < self.max_connections:
                log.info("accepting connections again (%d open; refused %d meanwhile)", len(self._connections),
                         self._turned_away)
                self._turned_away = 0

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, host: str, port: int) -> None:
        """Answer the requests of one connection, in order, until it closes, idles or sends a malformed frame."""
        name = f"{host}:{port}"
        while True:
            try:
                data = await asyncio.wait_for(reader.readexactly(_frame.HEADER_SIZE), self.idle_timeout)
                head = _frame.header(data)
                pdu = await asyncio.wait_for(reader.readexactly(head.size), self.idle_timeout)
                response = await self._answer(head.unit, pdu, host, port)
            except TimeoutError:
                log.info("closed the connection from %s: no complete frame in %g s (server.idle_timeout)", name,
                         self.idle_timeout)
                return
            except asyncio.IncompleteReadError as exc:
                if exc.partial:
                    log.info("the connection from %s closed in the middle of a frame", name)
                return
            except _frame.Malformed as exc:
                log.warning("closed the connection from %s: a malformed frame (%s)", name, exc)
                return
            writer.write(_frame.frame(head.transaction, head.unit, response))
            try:
                await asyncio.wait_for(writer.drain(), self.idle_timeout)
            except TimeoutError:
                log.info("closed the connection from %s: it reads no responses", name)
                return

    async def _answer(self, unit: int, pdu: bytes, host: str, port: int) -> bytes:
        """The response PDU to one request PDU; Malformed if the frame must close the connection."""
        request: _frame.Request | None = None
        try:
            request = _frame.parse(pdu)
            if unit not in self._units:
                raise Refused(Exc.GATEWAY_TARGET_FAILED, f"unit {unit} is not in the map")
            return await self._execute(unit, request, host, port)
        except Refused as refused:
            writes = request.writes if request is not None else pdu[0] in _frame.WRITES
            log.log(logging.WARNING if writes else logging.DEBUG, "refused %s from %s:%d: %s (%s)",
                    "a write" if writes else "a request", host, port, refused.why,
                    _frame.NAMES.get(refused.code, refused.code.name))
            return _frame.exception(pdu[0], refused.code)
        except _frame.Malformed:
            raise
        except Exception:  # a bug here must not kill the connection; the client gets 0x04
            log.exception("failed to answer function %d of unit %d", pdu[0], unit)
            return _frame.exception(pdu[0], Exc.SERVER_DEVICE_FAILURE)

    async def _execute(self, unit: int, r: _frame.Request, host: str, port: int) -> bytes:
        fc = r.function
        table = _TABLE_OF[fc]
        if fc in (1, 2):
            self._check_read(unit, table, r.address, r.count)
            return _frame.bits_response(fc, self._read(unit, table, r.address, r.count))
        if fc in (3, 4):
            self._check_read(unit, table, r.address, r.count)
            return _frame.words_response(fc, self._read(unit, table, r.address, r.count))
        if fc == 23:  # the read half is checked before anything is written; it reads after the write
            self._check_read(unit, table, r.address, r.count)
            await self._write(unit, table, r.write_address, list(r.values), host, port)
            return _frame.words_response(fc, self._read(unit, table, r.address, r.count))
        if fc == 22:
            self._check_read(unit, table, r.address, 1)
            (current,) = self._read(unit, table, r.address, 1)
            word = (current & r.and_mask) | (r.or_mask & ~r.and_mask & 0xFFFF)
            await self._write(unit, table, r.address, [word], host, port)
            return bytes((fc,)) + r.address.to_bytes(2, "big") + r.and_mask.to_bytes(2, "big") \
                + r.or_mask.to_bytes(2, "big")
        await self._write(unit, table, r.write_address, list(r.values), host, port)
        if fc in (5, 6):  # the echo of the request
            value = (_frame.COIL_ON if r.values[0] else _frame.COIL_OFF) if fc == 5 else r.values[0]
            return bytes((fc,)) + r.address.to_bytes(2, "big") + value.to_bytes(2, "big")
        return _frame.written_response(fc, r.write_address, r.count)

    # -- the project -> the image -------------------------------------------------------------------------------------
    def _watch(self, revision: int) -> None:
        assert self._watcher is not None
        paths = set(self.regmap.paths)
        while not self._stopping.is_set():
            try:
                for rev in self._watcher.watch(after_revision=revision):
                    revision = rev.revision
                    self._post({c.path: c.new for c in rev.changes if c.path in paths}, revision)
                if self._stopping.is_set():
                    return
                raise LoomError("the stream ended")
            except (LoomError, ValueError) as exc:
                if self._stopping.is_set():
                    return
                log.warning("lost the solver's revision stream (%s); reconnecting in 1 s",
                            getattr(exc, "message", exc))
                if self._stopping.wait(1.0):
                    return
                try:
                    revision, values = self._watcher.get_values(list(paths))
                except (LoomError, ValueError):
                    continue
                self._post({p: v for p, (v, _) in values.items()}, revision)
                log.info("the solver's revision stream is back at revision %d", revision)

    def _post(self, values: dict[str, Any], revision: int) -> None:
        try:
            assert self._loop is not None
            self._loop.call_soon_threadsafe(self._refresh, values, revision)
        except RuntimeError:  # the loop has closed: we are stopping
            pass

    def _refresh(self, values: Mapping[str, Any], revision: int) -> None:
        """Put committed values into the image (on the event loop)."""
        for path, value in values.items():
            for e in self._by_path.get(path, ()):
                self._set(e, value)
        self.revision = max(self.revision, revision)
        log.debug("image at revision %d (%d values)", revision, len(values))

    def _set(self, e: Entry, value: Any) -> None:
        if value is None or (not e.is_bit and not isinstance(value, (int, float))):
            return
        words, saturated = e.encoding.encode(value)
        if saturated and e.path not in self._saturated:
            log.warning("%s: %s does not fit %s (%s); clients read the nearest value it holds", e.path, value,
                        e.span, e.encoding.type)
            self._saturated.add(e.path)
        elif not saturated:
            self._saturated.discard(e.path)
        image = self._image[(e.unit, e.table)]
        for i, w in enumerate(words):
            image[e.address + i] = w

    # -- requests -----------------------------------------------------------------------------------------------
    def _check_read(self, unit: int, table: str, address: int, count: int) -> None:
        at = self._at.get((unit, table), {})
        for a in range(address, address + count):
            if a not in at:
                raise Refused(Exc.ILLEGAL_DATA_ADDRESS, f"{_word(table)} {a} of unit {unit} is not mapped")

    def _read(self, unit: int, table: str, address: int, count: int) -> list[int]:
        image = self._image[(unit, table)]
        return [image[a] for a in range(address, address + count)]

    async def _write(self, unit: int, table: str, address: int, values: list[int], host: str, port: int) -> None:
        """Check a write whole, then stage its halves or propagate it; Refused, with nothing applied, if not.

        A refused write also drops what it would have completed: the staged words, from ``host``, of every
        entry it touched.
        """
        at = self._at.get((unit, table), {})
        touched: dict[Entry, dict[int, int]] = {}
        try:
            for i, word in enumerate(values):
                a = address + i
                e = at.get(a)
                if e is None:
                    raise Refused(Exc.ILLEGAL_DATA_ADDRESS, f"{_word(table)} {a} of unit {unit} is not mapped")
                if not e.writable:
                    raise Refused(Exc.ILLEGAL_DATA_ADDRESS, f"{e.path}: {e.span} is read-only")
                if not e.may_write(host):
                    raise Refused(Exc.ILLEGAL_DATA_ADDRESS, f"{e.path}: {host} may not write {e.span}")
                touched.setdefault(e, {})[a - e.address] = word
        except Refused:
            self._drop_staged(touched, host)
            raise
        async with self._write_lock:
            try:
                await self._apply(touched, host, port)
            except Refused:
                self._drop_staged(touched, host)
                raise

    def _drop_staged(self, touched: Mapping[Entry, object], host: str) -> None:
        for e in touched:
            staged = self._staged.get(_key(e))
            if staged is not None and staged.host == host:
                del self._staged[_key(e)]
                log.info("%s: dropped the half staged by %s, with the write refused; nothing applied", e.path, host)

    async def _apply(self, touched: dict[Entry, dict[int, int]], host: str, port: int) -> None:
        now = self._clock()
        changes: dict[str, Any] = {}
        consumed: list[tuple[int, str, int]] = []
        staged: dict[tuple[int, str, int], tuple[Entry, _Staged]] = {}
        for e, words in touched.items():
            key = _key(e)
            if len(words) < e.size:
                before = self._staged.get(key)
                if before is not None and before.host == host and not before.words.keys() & words.keys():
                    waited = now - before.at
                    if waited <= self.regmap.stage_timeout:
                        words = {**before.words, **words}
                        consumed.append(key)
                    else:
                        log.warning("%s: dropped the half written %.1f s ago (longer than %g s); "
                                    "nothing applied", e.path, waited, self.regmap.stage_timeout)
                if len(words) < e.size:
                    staged[key] = (e, _Staged(host, words, now))
                    continue
            elif key in self._staged and self._staged[key].host == host:
                consumed.append(key)  # written whole: the host's half staged before is superseded
            changes[e.path] = self._value(e, e.encoding.decode([words[i] for i in range(e.size)]))
        if changes:
            author = f"modbus:{host}:{port}"
            try:
                result = await asyncio.to_thread(self.client.propagate, changes, author=author,
                                                   message=f"written over Modbus TCP by {host}:{port}")
            except ValidationError as exc:
                raise Refused(Exc.ILLEGAL_DATA_VALUE, exc.message) from exc
            except LoomError as exc:
                raise Refused(Exc.SERVER_DEVICE_FAILURE, exc.message) from exc
            self._refresh({**changes, **{c.path: c.new for c in result.changes}}, result.revision)
            log.info("%s wrote %s: revision %d", author,
                     ", ".join(f"{p}={v:g}" if not isinstance(v, bool) else f"{p}={v}"
                               for p, v in changes.items()), result.revision)
        for key in consumed:
            self._staged.pop(key, None)
        for key, (e, st) in staged.items():
            self._staged[key] = st
            log.info("%s: staged %s from %s:%d; waiting up to %g s for the other half", e.path,
                     " and ".join(f"register {e.address + i}" for i in sorted(st.words)), host, port,
                     self.regmap.stage_timeout)

    def _value(self, e: Entry, raw: float | int | bool) -> Any:
        """The written value as the parameter takes it; Refused(ILLEGAL_VALUE) if it cannot be."""
        spec = self.specs[e.path]
        if spec.type is ValueType.BOOLEAN:
            return bool(raw)
        value = float(raw)
        if not math.isfinite(value):
            raise Refused(Exc.ILLEGAL_DATA_VALUE, f"{e.path}: {value} is not a finite number")
        unit = f" {spec.unit}" if spec.unit else ""
        if spec.minimum is not None and value < spec.minimum:
            raise Refused(Exc.ILLEGAL_DATA_VALUE, f"{e.path}: {value:g}{unit} is below the minimum "
                                                  f"{spec.minimum:g}{unit}")
        if spec.maximum is not None and value > spec.maximum:
            raise Refused(Exc.ILLEGAL_DATA_VALUE, f"{e.path}: {value:g}{unit} is above the maximum "
                                                  f"{spec.maximum:g}{unit}")
        if spec.type is ValueType.INTEGER:
            if not value.is_integer():
                raise Refused(Exc.ILLEGAL_DATA_VALUE, f"{e.path}: {value:g} is not a whole number")
            return int(value)
        return value


def _key(e: Entry) -> tuple[int, str, int]:
    return e.unit, e.table, e.address


def _word(table: str) -> str:
    return {COILS: "coil", DISCRETE_INPUTS: "discrete input", HOLDING_REGISTERS: "holding register",
            INPUT_REGISTERS: "input register"}[table]


def _abort(writer: asyncio.StreamWriter) -> None:
    """Close a connection now, without waiting for the client (a reset if it left data unread)."""
    with contextlib.suppress(OSError, RuntimeError):
        writer.transport.abort()
