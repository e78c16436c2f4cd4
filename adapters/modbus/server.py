"""``loom modbus serve``: the project as a Modbus TCP server.

Clients read the mapped parameters — refreshed at every committed revision from
the solver's watch stream — and write the writable ones; each accepted write is
one change set through the solver (:meth:`loom.client.SolverClient.propagate`,
author ``modbus:<host>:<port>`` of the client).  The Modbus response is sent
only after the solver committed, so a client that got a normal response knows
its value is in the project.

Refused writes change nothing and get a Modbus exception response:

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
    and reads keep showing the committed value until the pair is complete.

Built on pymodbus's current server API: :class:`pymodbus.server.ModbusTcpServer`
over :class:`pymodbus.simulator.SimDevice` devices whose ``action`` hook
answers every request from the bridge's own image of the project.  The one
internal piece is a subclass of pymodbus's per-connection request handler
(``pymodbus.server.requesthandler.ServerRequestHandler``), which is the only
place that knows the client's address (docs/modbus.md says why).
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
import logging
import math
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pymodbus.constants import ExcCodes
from pymodbus.pdu import ModbusPDU
from pymodbus.server import ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler
from pymodbus.simulator import DataType, SimData, SimDevice

from loom._exceptions import LoomError, ValidationError
from loom.client import SolverClient
from loom import ParameterSpec, ValueType

from .map import BIT_TABLES, COILS, DISCRETE_INPUTS, HOLDING_REGISTERS, INPUT_REGISTERS, Entry, RegisterMap

log = logging.getLogger("loom.modbus.server")

#: function code -> the table it reads or writes.
_TABLE_OF: dict[int, str] = {1: COILS, 5: COILS, 15: COILS, 2: DISCRETE_INPUTS, 4: INPUT_REGISTERS,
                             3: HOLDING_REGISTERS, 6: HOLDING_REGISTERS, 16: HOLDING_REGISTERS,
                             22: HOLDING_REGISTERS, 23: HOLDING_REGISTERS}
_NAMES = {ExcCodes.ILLEGAL_ADDRESS: "ILLEGAL DATA ADDRESS", ExcCodes.ILLEGAL_VALUE: "ILLEGAL DATA VALUE",
          ExcCodes.DEVICE_FAILURE: "SERVER DEVICE FAILURE"}


@dataclass
class _Request:
    """The request being answered: who sent it, and whether its write part is done."""

    host: str
    port: int
    pdu: ModbusPDU | None
    wrote: bool = False

    @property
    def peer(self) -> str:
        return f"{self.host}:{self.port}"


_REQUEST: contextvars.ContextVar[_Request | None] = contextvars.ContextVar("loom_modbus_request", default=None)


class _Handler(ServerRequestHandler):
    """pymodbus's connection handler, telling the bridge which client sent each request."""

    async def handle_request(self) -> None:
        peer = self.transport.get_extra_info("peername") if self.transport else None
        host, port = (str(peer[0]), int(peer[1])) if peer else ("", 0)
        token = _REQUEST.set(_Request(host, port, self.last_pdu))
        try:
            await super().handle_request()
        finally:
            _REQUEST.reset(token)


class _TcpServer(ModbusTcpServer):
    def callback_new_connection(self) -> ServerRequestHandler:
        return _Handler(self, self.trace_packet, self.trace_pdu, self.trace_connect)


@dataclass
class _Staged:
    """Words of a 32-bit entry written without their other half."""

    host: str
    words: dict[int, int]
    at: float


@dataclass
class _Refused(Exception):
    code: ExcCodes
    why: str


class BridgeServer:
    """The register map of a project, served over Modbus TCP.

    ``specs`` is what :meth:`RegisterMap.check` returned for ``mode="serve"``.
    Use :meth:`start` (it binds and returns the address) and :meth:`stop`
    inside one event loop; ``port=0`` binds any free port.
    """

    def __init__(self, regmap: RegisterMap, client: SolverClient, specs: Mapping[str, ParameterSpec], *,
                 host: str = "127.0.0.1", port: int = 0) -> None:
        self.regmap = regmap
        self.client = client
        self.specs = dict(specs)
        self.host = host
        self.port = port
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
        self._staged: dict[tuple[int, str, int], _Staged] = {}
        self._saturated: set[str] = set()
        self._server: _TcpServer | None = None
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
        if self.port:
            try:  # pymodbus only says that it could not listen; find out why first
                socket.create_server((self.host, self.port)).close()
            except OSError as exc:
                raise LoomError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from exc
        self._server = _TcpServer(self._devices(), address=(self.host, self.port))
        try:
            await self._server.serve_forever(background=True)
        except RuntimeError as exc:
            raise LoomError(f"cannot listen on {self.host}:{self.port}: {exc}") from exc
        bound = self._server.transport.sockets[0].getsockname()  # type: ignore[union-attr]
        self.port = int(bound[1])
        self._watcher = SolverClient(self.client.address)
        self._thread = threading.Thread(target=self._watch, args=(revision,), name="loom-modbus-watch", daemon=True)
        self._thread.start()
        return self.host, self.port

    async def stop(self) -> None:
        """Stop serving and watching (gracefully: the listener closes, the watch stream is cancelled)."""
        self._stopping.set()
        if self._server is not None:
            await self._server.shutdown()
        if self._watcher is not None:
            self._watcher.close()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 5.0)

    def _devices(self) -> list[SimDevice]:
        devices = [SimDevice(0, simdata=(
            [SimData(0, values=[False] * 65536, datatype=DataType.BITS)],
            [SimData(0, values=[False] * 65536, datatype=DataType.BITS)],
            [SimData(0, count=65536, values=0, datatype=DataType.REGISTERS)],
            [SimData(0, count=65536, values=0, datatype=DataType.REGISTERS)]), action=_no_such_unit)]
        for unit in self.regmap.units:
            blocks: list[list[SimData]] = []
            for table in (COILS, DISCRETE_INPUTS, HOLDING_REGISTERS, INPUT_REGISTERS):
                addresses = sorted(self._at.get((unit, table), {}))
                if table in BIT_TABLES:
                    blocks.append([SimData(a, values=False, datatype=DataType.BITS) for a in addresses]
                                  or [SimData(0, values=False, datatype=DataType.BITS)])
                else:  # one block up to the last mapped address: the action checks every address in it
                    blocks.append([SimData(0, count=addresses[-1] + 1, values=0, datatype=DataType.REGISTERS)]
                                  if addresses else [SimData(0, datatype=DataType.INVALID)])
            devices.append(SimDevice(unit, simdata=(blocks[0], blocks[1], blocks[2], blocks[3]),
                                     action=functools.partial(self._action, unit)))
        return devices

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
    async def _action(self, unit: int, function_code: int, start_address: int, address: int, count: int,
                      registers: list[int], set_values: Sequence[int] | Sequence[bool] | None) -> ExcCodes | None:
        """pymodbus's hook, called for every request on a mapped unit before it touches its registers."""
        request = _REQUEST.get() or _Request("", 0, None)
        table = _TABLE_OF.get(function_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        try:
            if set_values is not None and function_code not in (1, 2, 3, 4):
                if function_code == 23 and request.pdu is not None:  # check the read half before writing
                    pdu: Any = request.pdu
                    self._check_read(unit, table, pdu.read_address, pdu.read_count)
                await self._write(unit, table, address, [int(v) for v in set_values], request)
                request.wrote = True
                return None
            n = count
            if table in BIT_TABLES:
                n = getattr(request.pdu, "count", 1) if function_code in (1, 2) else 1
            self._check_read(unit, table, address, n)
            if not request.wrote:  # a write's read-back shows what was written (a staged half too)
                self._sync(unit, table, start_address, address, n, registers)
            return None
        except _Refused as refused:
            log.log(logging.WARNING if set_values is not None else logging.DEBUG,
                    "refused %s from %s: %s (%s)", "a write" if set_values is not None else "a read",
                    request.peer or "?", refused.why, _NAMES.get(refused.code, refused.code.name))
            return refused.code
        except Exception:  # a bug here must not kill the connection; the client gets 0x04
            log.exception("failed to answer function %d at %d of unit %d", function_code, address, unit)
            return ExcCodes.DEVICE_FAILURE

    def _check_read(self, unit: int, table: str, address: int, count: int) -> None:
        at = self._at.get((unit, table), {})
        for a in range(address, address + count):
            if a not in at:
                raise _Refused(ExcCodes.ILLEGAL_ADDRESS, f"{_word(table)} {a} of unit {unit} is not mapped")

    def _sync(self, unit: int, table: str, start_address: int, address: int, count: int,
              registers: list[int]) -> None:
        image = self._image[(unit, table)]
        if table in BIT_TABLES:  # pymodbus keeps bits 16 to a word, bit 0 first
            for w in range(address // 16, (address + count - 1) // 16 + 1):
                registers[w - start_address] = sum(1 << k for k in range(16) if image.get(w * 16 + k))
        else:
            for a in range(address, address + count):
                registers[a - start_address] = image[a]

    async def _write(self, unit: int, table: str, address: int, values: list[int], request: _Request) -> None:
        """Check a write whole, then stage its halves or propagate it; _Refused, with nothing applied, if not.

        A refused write also drops the staged words, from its host, of every entry it touched, so that a
        refused pair leaves no half behind for a later lone half to combine with.
        """
        touched: dict[Entry, dict[int, int]] = {}
        try:
            await self._checked_write(unit, table, address, values, request, touched)
        except _Refused:
            for e in touched:
                key = (e.unit, e.table, e.address)
                staged = self._staged.get(key)
                if staged is not None and staged.host == request.host:
                    del self._staged[key]
                    log.info("%s: dropped the half staged by %s, with the write refused; nothing applied", e.path,
                             request.host)
            raise

    async def _checked_write(self, unit: int, table: str, address: int, values: list[int], request: _Request,
                             touched: dict[Entry, dict[int, int]]) -> None:
        at = self._at.get((unit, table), {})
        for i, word in enumerate(values):
            a = address + i
            e = at.get(a)
            if e is None:
                raise _Refused(ExcCodes.ILLEGAL_ADDRESS, f"{_word(table)} {a} of unit {unit} is not mapped")
            if not e.writable:
                raise _Refused(ExcCodes.ILLEGAL_ADDRESS, f"{e.path}: {e.span} is read-only")
            if not e.may_write(request.host):
                raise _Refused(ExcCodes.ILLEGAL_ADDRESS, f"{e.path}: {request.host} may not write {e.span}")
            touched.setdefault(e, {})[a - e.address] = word
        async with self._write_lock:
            now = time.monotonic()
            changes: dict[str, Any] = {}
            consumed: list[tuple[int, str, int]] = []
            staged: dict[tuple[int, str, int], _Staged] = {}
            for e, words in touched.items():
                key = (e.unit, e.table, e.address)
                if len(words) < e.size:
                    before = self._staged.get(key)
                    if before is not None and before.host == request.host and not before.words.keys() & words.keys():
                        waited = now - before.at
                        if waited <= self.regmap.stage_timeout:
                            words = {**before.words, **words}
                            consumed.append(key)
                        else:
                            log.warning("%s: dropped the half written %.1f s ago (longer than %g s); "
                                        "nothing applied", e.path, waited, self.regmap.stage_timeout)
                    if len(words) < e.size:
                        staged[key] = _Staged(request.host, words, now)
                        continue
                changes[e.path] = self._value(e, e.encoding.decode([words[i] for i in range(e.size)]))
            if changes:
                author = f"modbus:{request.peer}"
                try:
                    result = await asyncio.to_thread(self.client.propagate, changes, author=author)
                except ValidationError as exc:
                    raise _Refused(ExcCodes.ILLEGAL_VALUE, exc.message) from exc
                except LoomError as exc:
                    raise _Refused(ExcCodes.DEVICE_FAILURE, exc.message) from exc
                self._refresh({**changes, **{c.path: c.new for c in result.changes}}, result.revision)
                log.info("%s wrote %s: revision %d", author,
                         ", ".join(f"{p}={v:g}" if not isinstance(v, bool) else f"{p}={v}"
                                   for p, v in changes.items()), result.revision)
            for key in consumed:
                self._staged.pop(key, None)
            for key, st in staged.items():
                self._staged[key] = st
                e = at[key[2]]
                log.info("%s: staged %s from %s; waiting up to %g s for the other half", e.path,
                         " and ".join(f"register {e.address + i}" for i in sorted(st.words)), request.peer,
                         self.regmap.stage_timeout)

    def _value(self, e: Entry, raw: float | int | bool) -> Any:
        """The written value as the parameter takes it; _Refused(ILLEGAL_VALUE) if it cannot be."""
        spec = self.specs[e.path]
        if spec.type is ValueType.BOOLEAN:
            return bool(raw)
        value = float(raw)
        if not math.isfinite(value):
            raise _Refused(ExcCodes.ILLEGAL_VALUE, f"{e.path}: {value} is not a finite number")
        unit = f" {spec.unit}" if spec.unit else ""
        if spec.minimum is not None and value < spec.minimum:
            raise _Refused(ExcCodes.ILLEGAL_VALUE, f"{e.path}: {value:g}{unit} is below the minimum "
                                                   f"{spec.minimum:g}{unit}")
        if spec.maximum is not None and value > spec.maximum:
            raise _Refused(ExcCodes.ILLEGAL_VALUE, f"{e.path}: {value:g}{unit} is above the maximum "
                                                   f"{spec.maximum:g}{unit}")
        if spec.type is ValueType.INTEGER:
            if not value.is_integer():
                raise _Refused(ExcCodes.ILLEGAL_VALUE, f"{e.path}: {value:g} is not a whole number")
            return int(value)
        return value


def _word(table: str) -> str:
    return {COILS: "coil", DISCRETE_INPUTS: "discrete input", HOLDING_REGISTERS: "holding register",
            INPUT_REGISTERS: "input register"}[table]


async def _no_such_unit(function_code: int, start_address: int, address: int, count: int,
                        registers: list[int], set_values: list[int] | list[bool] | None) -> ExcCodes:
    """The action of the catch-all device: every unit id the map does not have."""
    return ExcCodes.GATEWAY_NO_RESPONSE
