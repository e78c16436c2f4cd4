"""``loom modbus poll``: a Modbus TCP device's registers pushed into the project.

Every ``interval`` the poller reads each mapped run of addresses from the
device (contiguous entries of one table and unit in one request), decodes the
values and pushes those that changed by more than their entry's ``deadband``
into the project as one change set (author ``modbus:<host>:<port>`` of the
device).  The reference for "changed" is the project's value when the poller
starts, then the last value it pushed.

A value the parameter cannot take (out of its bounds, not finite, not whole
for an integer) is not pushed; the poller says so once per value.  When the
device goes away the poller says so in one line, closes the connection and
tries again after ``backoff`` seconds, doubling up to ``backoff_max``; when the
device answers again it says so in one line, with how long it was away.

Built on :class:`pymodbus.client.AsyncModbusTcpClient`, with pymodbus's own
reconnection switched off (``reconnect_delay=0``) so that the poller owns the
backoff and the log lines.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException

from loom._exceptions import LoomError
from loom.client import SolverClient
from loom import ParameterSpec, ValueType

from .map import COILS, DISCRETE_INPUTS, HOLDING_REGISTERS, INPUT_REGISTERS, TABLES, Entry, RegisterMap

log = logging.getLogger("loom.modbus.poller")

#: The most registers, and bits, one read request may ask for (the Modbus limits).
MAX_REGISTERS = 125
MAX_BITS = 2000
_EXCEPTIONS = {1: "ILLEGAL FUNCTION", 2: "ILLEGAL DATA ADDRESS", 3: "ILLEGAL DATA VALUE", 4: "SERVER DEVICE FAILURE",
               6: "SERVER DEVICE BUSY", 10: "GATEWAY PATH UNAVAILABLE", 11: "GATEWAY TARGET FAILED TO RESPOND"}


@dataclass(frozen=True)
class _Run:
    """Entries read by one request: one unit, one table, contiguous addresses."""

    unit: int
    table: str
    address: int
    count: int
    entries: tuple[Entry, ...]

    @property
    def what(self) -> str:
        words = {COILS: "coils", DISCRETE_INPUTS: "discrete inputs", HOLDING_REGISTERS: "holding registers",
                 INPUT_REGISTERS: "input registers"}[self.table]
        return f"{words} {self.address}–{self.address + self.count - 1} of unit {self.unit}"


def plan_reads(regmap: RegisterMap) -> list[_Run]:
    """The read requests of one poll: contiguous entries merged, within the Modbus limits."""
    runs: list[_Run] = []
    for unit in regmap.units:
        for table in TABLES:
            limit = MAX_BITS if table in (COILS, DISCRETE_INPUTS) else MAX_REGISTERS
            current: list[Entry] = []
            for e in regmap.table(unit, table):
                if current and (e.address != current[-1].last + 1 or e.last - current[0].address + 1 > limit):
                    runs.append(_run(unit, table, current))
                    current = []
                current.append(e)
            if current:
                runs.append(_run(unit, table, current))
    return runs


def _run(unit: int, table: str, entries: list[Entry]) -> _Run:
    return _Run(unit, table, entries[0].address, entries[-1].last - entries[0].address + 1, tuple(entries))


class DeviceLost(Exception):
    """The device stopped answering (connection refused, reset, or timed out)."""


class Poller:
    """Polls one device for the entries of ``regmap`` and pushes changes into the project.

    ``specs`` is what :meth:`RegisterMap.check` returned for ``mode="poll"``.
    """

    def __init__(self, regmap: RegisterMap, client: SolverClient, specs: Mapping[str, ParameterSpec], *,
                 host: str, port: int, interval: float, timeout: float, backoff: float,
                 backoff_max: float) -> None:
        self.regmap = regmap
        self.client = client
        self.specs = dict(specs)
        self.host = host
        self.port = port
        self.interval = interval
        self.timeout = timeout
        self.backoff = backoff
        self.backoff_max = backoff_max
        self.runs = plan_reads(regmap)
        self.device = f"{host}:{port}"
        self.last: dict[str, Any] = {}
        self._said: set[str] = set()
        #: Revisions this poller committed, in order.
        self.revisions: list[int] = []

    async def run(self, stop: asyncio.Event) -> None:
        """Poll until ``stop`` is set, reconnecting with backoff whenever the device goes away."""
        self.last = await asyncio.to_thread(self.client.get, list(self.specs))
        delay = self.backoff
        lost_at: float | None = None
        ever = False
        while not stop.is_set():
            modbus = AsyncModbusTcpClient(self.host, port=self.port, timeout=self.timeout, retries=0,
                                          reconnect_delay=0, name="loom-poll")
            try:
                if not await modbus.connect():
                    if lost_at is None:
                        lost_at = time.monotonic()
                        log.warning("cannot reach the device at %s; retrying from %g s up to every %g s",
                                    self.device, delay, self.backoff_max)
                    else:
                        log.debug("the device at %s is still away; next try in %g s", self.device, delay)
                    if await _wait(stop, delay):
                        return
                    delay = min(delay * 2, self.backoff_max)
                    continue
                if not ever:
                    log.info("connected to the device at %s", self.device)
                elif lost_at is not None:
                    log.info("the device at %s is back after %.1f s", self.device, time.monotonic() - lost_at)
                ever, lost_at, delay = True, None, self.backoff
                await self._poll(modbus, stop)
            except DeviceLost as exc:
                lost_at = time.monotonic()
                log.warning("lost the device at %s: %s; reconnecting from %g s up to every %g s", self.device, exc,
                            delay, self.backoff_max)
                if await _wait(stop, delay):
                    return
            finally:
                modbus.close()

    async def _poll(self, modbus: AsyncModbusTcpClient, stop: asyncio.Event) -> None:
        while not stop.is_set():
            started = time.monotonic()
            values: dict[str, Any] = {}
            for run in self.runs:
                values.update(await self._read(modbus, run))
            await self._push(values)
            if await _wait(stop, max(0.0, self.interval - (time.monotonic() - started))):
                return

    async def _read(self, modbus: AsyncModbusTcpClient, run: _Run) -> dict[str, Any]:
        if not modbus.connected:
            raise DeviceLost("the connection closed")
        read = {COILS: modbus.read_coils, DISCRETE_INPUTS: modbus.read_discrete_inputs,
                HOLDING_REGISTERS: modbus.read_holding_registers, INPUT_REGISTERS: modbus.read_input_registers}
        try:
            response = await read[run.table](run.address, count=run.count, device_id=run.unit)
        except (ModbusException, OSError, asyncio.TimeoutError) as exc:
            raise DeviceLost(str(exc).strip() or type(exc).__name__) from exc
        if response.isError():
            code = getattr(response, "exception_code", 0)
            self._once(f"reading {run.what} from {self.device}: the device answered exception "
                       f"0x{code:02X} ({_EXCEPTIONS.get(code, 'unknown')})")
            return {}
        data = response.bits if run.table in (COILS, DISCRETE_INPUTS) else response.registers
        values: dict[str, Any] = {}
        for e in run.entries:
            i = e.address - run.address
            raw = e.encoding.decode([int(w) for w in data[i:i + e.size]])
            value = self._accept(e, raw)
            if value is not None:
                values[e.path] = value
        return values

    def _accept(self, e: Entry, raw: float | int | bool) -> Any:
        """The device's value as the parameter takes it; None (said once) if it cannot."""
        spec = self.specs[e.path]
        if spec.type is ValueType.BOOLEAN:
            return bool(raw)
        value = float(raw)
        unit = f" {spec.unit}" if spec.unit else ""
        problem = ""
        if not math.isfinite(value):
            problem = f"{value} is not a finite number"
        elif spec.minimum is not None and value < spec.minimum:
            problem = f"{value:g}{unit} is below the minimum {spec.minimum:g}{unit}"
        elif spec.maximum is not None and value > spec.maximum:
            problem = f"{value:g}{unit} is above the maximum {spec.maximum:g}{unit}"
        elif spec.type is ValueType.INTEGER and not value.is_integer():
            problem = f"{value:g} is not a whole number"
        if problem:
            self._once(f"{e.path}: the device's value {problem}, {e.span}; not pushed")
            return None
        return int(value) if spec.type is ValueType.INTEGER else value

    async def _push(self, values: Mapping[str, Any]) -> None:
        changes = {p: v for p, v in values.items() if self._changed(p, v)}
        if not changes:
            return
        author = f"modbus:{self.device}"
        try:
            result = await asyncio.to_thread(self.client.propagate, changes, author=author)
        except LoomError as exc:
            self._once(f"the solver refused {', '.join(changes)} from {self.device}: {exc.message}")
            return
        self.last.update(changes)
        self.revisions.append(result.revision)
        log.info("pushed %s from %s: revision %d",
                 ", ".join(f"{p}={v}" if isinstance(v, bool) else f"{p}={v:g}" for p, v in changes.items()),
                 self.device, result.revision)

    def _changed(self, path: str, value: Any) -> bool:
        old = self.last.get(path)
        if old is None or isinstance(value, bool) or isinstance(old, bool):
            return old != value
        deadband = max(e.deadband for e in self.regmap.entries if e.path == path)
        return abs(float(value) - float(old)) > deadband if deadband > 0 else value != old

    def _once(self, message: str) -> None:
        if message not in self._said:
            self._said.add(message)
            log.warning("%s", message)


async def _wait(stop: asyncio.Event, seconds: float) -> bool:
    """Sleep up to ``seconds``; True if ``stop`` was set meanwhile."""
    try:
        await asyncio.wait_for(stop.wait(), timeout=seconds)
    except asyncio.TimeoutError:
        return False
    return True
