"""The Modbus bridge over real Modbus TCP on loopback, against the pump example project.

`loom modbus serve` is run as a user runs it and talked to by pymodbus's own
client and by `mbpoll`; `loom modbus poll` reads a simulated device
(modbus_device.py, served by pymodbus in its own process) that the tests kill
and bring back.  Every port is chosen by the kernel (port 0).
"""

from __future__ import annotations

import math
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from .conftest import EXAMPLES, HERE, Running, cli_env

pytestmark = pytest.mark.integration

PUMP = EXAMPLES / "pump" / "project.yaml"
MAPS = HERE / "maps"
DEVICE = HERE / "modbus_device.py"
F32 = ModbusTcpClient.DATATYPE.FLOAT32


def f32(value: float, word_order: str = "big") -> list[int]:
    return ModbusTcpClient.convert_to_registers(value, F32, word_order=word_order)


def as_f32(words: list[int], word_order: str = "big") -> float:
    return float(ModbusTcpClient.convert_from_registers(words, F32, word_order=word_order))


class Process:
    """A child process whose stderr (or stdout) lines are collected as they come."""

    def __init__(self, args: list[str], *, env: dict[str, str] | None = None, stream: str = "stderr") -> None:
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.lines: list[str] = []
        self._other: list[str] = []
        self._readers = [threading.Thread(target=self._read, args=(getattr(self.proc, name), sink), daemon=True)
                         for name, sink in (("stderr", self.lines if stream == "stderr" else self._other),
                                            ("stdout", self.lines if stream == "stdout" else self._other))]
        for reader in self._readers:
            reader.start()

    @staticmethod
    def _read(pipe, sink: list[str]) -> None:  # noqa: ANN001
        with pipe:
            for line in pipe:
                sink.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float = 20.0, start: int = 0, count: int = 1) -> re.Match[str]:
        """The ``count``-th line from ``start`` on that matches ``pattern``, once the process has printed it.

        Check a log line this way, never by reading ``output`` at once: a line the bridge logs before it
        answers can reach this reader's thread after the answer has reached the test."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [m for line in self.lines[start:] if (m := re.search(pattern, line))]
            if len(found) >= count:
                return found[count - 1]
            if self.proc.poll() is not None and not any(re.search(pattern, x) for x in self.lines[start:]):
                time.sleep(0.1)
                raise AssertionError(f"exited {self.proc.returncode} before {pattern!r}:\n" + self.output)
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r} within {timeout} s:\n" + self.output)

    @property
    def output(self) -> str:
        return "\n".join(self.lines + self._other)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            code = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(timeout=5)
        for reader in self._readers:
            reader.join(timeout=5)
        return code


def loom_process(run: Running, *args: str) -> Process:
    return Process([sys.executable, "-m", "loom", *args], env=cli_env(run.run_dir))


@contextmanager
def serving(run: Running, regmap: Path) -> Iterator[tuple[int, Process]]:
    server = loom_process(run, "modbus", "serve", str(regmap), "--port", "0")
    try:
        port = int(server.wait_for(r"serving Modbus TCP on 127\.0\.0\.1:(\d+)").group(1))
        yield port, server
    finally:
        assert server.stop() == 0, server.output
    assert "stopped serving" in server.output


def eventually(check: Callable[[], bool], timeout: float = 10.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout} s: {what}")
        time.sleep(0.02)


def snapshot(run: Running) -> tuple[int, dict]:
    return run.client.head(), run.client.get()


# -- the server --------------------------------------------------------------------------------------------------------
def test_server_serves_outputs_and_applies_writes_through_the_solver(up) -> None:
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server), ModbusTcpClient("127.0.0.1", port=port) as c:
        values = run.client.get()
        ir = c.read_input_registers(0, count=5, device_id=1)
        assert not ir.isError()
        assert as_f32(ir.registers[0:2]) == pytest.approx(values["pump.head"], rel=1e-6)
        assert as_f32(ir.registers[2:4]) == pytest.approx(values["pipe.flow"], rel=1e-6)
        assert ir.registers[4] == round(values["pump.flow"] / 0.1)
        hr = c.read_holding_registers(0, count=9, device_id=1)
        assert as_f32(hr.registers[0:2]) == values["pump.shutoff_head"] == 40.0
        assert as_f32(hr.registers[2:4], "little") == pytest.approx(values["pump.curve"], rel=1e-6)
        assert hr.registers[4] == 500  # pipe.static_head 5 m at 0.01 m a count
        assert as_f32(hr.registers[7:9]) == pytest.approx(values["pump.head"], rel=1e-6)

        # a whole float32 in one request: one change set, author modbus:<peer>
        head = run.client.head()
        assert not c.write_registers(0, f32(42.0), device_id=1).isError()
        assert run.client.head() == head + 1  # committed before the response came
        assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == 42.0
        assert re.fullmatch(r"modbus:127\.0\.0\.1:\d+", run.client.log(limit=1)[0].author)
        assert not c.write_registers(2, f32(4e-5, "little"), device_id=1).isError()
        assert run.client.get(["pump.curve"])["pump.curve"] == pytest.approx(4e-5, rel=1e-6)
        assert not c.write_register(4, 550, device_id=1).isError()
        assert run.client.get(["pipe.static_head"])["pipe.static_head"] == pytest.approx(5.5)

        # outputs follow every committed revision, whoever made it
        result = run.client.propagate({"pump.shutoff_head": 45.0}, author="test")
        eventually(lambda: as_f32(c.read_input_registers(0, count=2, device_id=1).registers)
                   == pytest.approx(result.value("pump.head"), rel=1e-6), what="pump.head refreshed")

        # refused writes: the exception code on the wire, and nothing changed in the solver
        before = snapshot(run)
        refused = [
            (lambda: c.write_registers(0, f32(-1.0), device_id=1), 0x03),       # below pump.shutoff_head's minimum 0
            (lambda: c.write_registers(0, f32(math.nan), device_id=1), 0x03),   # not a number
            (lambda: c.write_registers(9, [1], device_id=1), 0x02),             # unmapped
            (lambda: c.write_register(100, 1, device_id=1), 0x02),              # beyond the map
            (lambda: c.write_registers(7, f32(1.0), device_id=1), 0x02),        # writable: false
            (lambda: c.write_registers(5, f32(0.02), device_id=1), 0x02),       # write: [10.0.0.1] only
            (lambda: c.write_registers(8, [0, 1], device_id=1), 0x02),          # 8 is read-only, 9 unmapped
            (lambda: c.write_coil(0, True, device_id=1), 0x02),                 # no coils mapped
            (lambda: c.read_input_registers(5, count=1, device_id=1), 0x02),    # unmapped read
            (lambda: c.read_coils(0, count=1, device_id=1), 0x02),
            (lambda: c.read_holding_registers(0, count=2, device_id=9), 0x0B),  # no unit 9
        ]
        for i, (call, code) in enumerate(refused):
            response = call()
            assert response.isError(), i
            assert response.exception_code == code, (i, response)
        assert snapshot(run) == before
        server.wait_for(re.escape("pump.shutoff_head: -1 m is below the minimum 0 m (ILLEGAL DATA VALUE)"))
        server.wait_for(re.escape("pipe.resistance: 127.0.0.1 may not write holding registers 5–6 of unit 1"))


def test_a_float32_is_applied_only_when_both_halves_arrive(up) -> None:
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server), ModbusTcpClient("127.0.0.1", port=port) as c:
        def shutoff_head() -> float:
            return run.client.get(["pump.shutoff_head"])["pump.shutoff_head"]

        head = run.client.head()
        high, low = f32(43.0)
        assert c.write_register(0, high, device_id=1).registers == [high]  # staged; the echo is the word written
        assert run.client.head() == head and shutoff_head() == 40.0
        assert as_f32(c.read_holding_registers(0, count=2, device_id=1).registers) == 40.0  # reads: the committed value
        assert not c.write_register(1, low, device_id=1).isError()  # the pair is whole: applied
        assert run.client.head() == head + 1 and shutoff_head() == 43.0

        # low word first works too
        high, low = f32(44.0)
        c.write_register(1, low, device_id=1)
        c.write_register(0, high, device_id=1)
        assert run.client.head() == head + 2 and shutoff_head() == 44.0

        # a lone half is never applied: the other half comes after stage_timeout (0.5 s)
        before = snapshot(run)
        high, low = f32(30.0)
        c.write_register(0, high, device_id=1)
        time.sleep(0.7)
        assert not c.write_register(1, low, device_id=1).isError()  # staged again, not combined
        time.sleep(0.7)
        assert not c.write_register(0, f32(31.0)[0], device_id=1).isError()  # the low half expired too
        assert snapshot(run) == before
        server.wait_for(re.escape("pump.shutoff_head: dropped the half written"))

        # a pair whose value is out of bounds is refused on its second half, and nothing changes
        high, low = f32(-2.0)
        c.write_register(0, high, device_id=1)
        response = c.write_register(1, low, device_id=1)
        assert response.isError() and response.exception_code == 0x03
        assert snapshot(run) == before


def test_a_refused_pair_leaves_no_half_behind(up) -> None:
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server), ModbusTcpClient("127.0.0.1", port=port) as c:
        before = snapshot(run)
        # pump.curve is little-endian: register 2 holds the low word, register 3 the high word.
        # 0x8000_0001 is -1.4e-45, below pump.curve's minimum 0: the pair is refused on its second half
        assert c.write_register(3, 0x8000, device_id=1).registers == [0x8000]  # staged
        response = c.write_register(2, 0x0001, device_id=1)
        assert response.isError() and response.exception_code == 0x03
        # at once, a lone low half: with the high half still staged, 0x8000_0000 would commit -0.0
        assert not c.write_register(2, 0x0000, device_id=1).isError()
        assert snapshot(run) == before
        server.wait_for(re.escape("pump.curve: dropped the half staged by 127.0.0.1, with the write refused"))
        # the lone half is staged in its turn: a high half completes it (0x3800_0000 is 2**-15)
        assert not c.write_register(3, 0x3800, device_id=1).isError()
        assert run.client.head() == before[0] + 1
        assert run.client.get(["pump.curve"])["pump.curve"] == 2.0 ** -15

        # a whole write supersedes a half staged before it: a lone half after it is staged, not combined
        before = snapshot(run)
        assert not c.write_register(0, f32(30.0)[0], device_id=1).isError()   # staged high half of 30 m
        assert not c.write_registers(0, f32(45.0), device_id=1).isError()      # whole: 45 m committed
        assert not c.write_register(1, f32(30.0)[1], device_id=1).isError()    # staged; 30 m is never applied
        assert run.client.head() == before[0] + 1
        assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == 45.0

        # a write refused for its address drops the half it touched too: 16 on registers 3-4 where 4 is
        # pipe.static_head in bounds but 3 completes nothing; then 5 is read-only for this client
        before = snapshot(run)
        assert not c.write_register(2, 0x0000, device_id=1).isError()  # staged low half of pump.curve
        response = c.write_registers(3, [0x3900, 0, 0], device_id=1)    # 3, 4, then 5: not this client's
        assert response.isError() and response.exception_code == 0x02
        assert not c.write_register(3, 0x3900, device_id=1).isError()   # staged: the low half was dropped
        assert snapshot(run) == before


class Raw:
    """A raw TCP connection to the bridge: frames written byte for byte, responses read back as PDUs."""

    def __init__(self, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        self.tid = 0

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def ask(self, pdu: bytes, unit: int = 1) -> bytes:
        """Send one request PDU in a well-formed frame; the response PDU (its MBAP header checked)."""
        self.tid = (self.tid + 1) % 65536
        self.send(struct.pack(">HHHB", self.tid, 0, len(pdu) + 1, unit) + pdu)
        head = self._read(7)
        tid, protocol, length, got_unit = struct.unpack(">HHHB", head)
        assert (tid, protocol, got_unit) == (self.tid, 0, unit), head
        return self._read(length - 1)

    def _read(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError(f"closed after {len(data)} of {n} bytes")
            data += chunk
        return data

    def closed(self) -> bool:
        """Whether the bridge closes the connection (within the socket's timeout) without sending anything."""
        try:
            return self.sock.recv(1) == b""
        except ConnectionResetError:
            return True

    def close(self) -> None:
        self.sock.close()


def read_pdu(fc: int, address: int, count: int) -> bytes:
    return struct.pack(">BHH", fc, address, count)


def test_requests_outside_modbus_limits_get_the_exceptions_the_specification_gives(up) -> None:
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server):
        raw = Raw(port)
        before = snapshot(run)
        illegal_value = [
            read_pdu(3, 0, 0), read_pdu(3, 0, 126), read_pdu(4, 0, 0), read_pdu(4, 0, 126), read_pdu(4, 0, 65535),
            read_pdu(1, 0, 0), read_pdu(1, 0, 2001), read_pdu(2, 0, 0), read_pdu(2, 0, 2001),
            struct.pack(">BHH", 5, 0, 0x1234),                                        # a coil is 0xFF00 or 0
            struct.pack(">BHHB", 16, 0, 0, 0),                                        # 0 registers
            struct.pack(">BHHB", 16, 0, 124, 0),     # 124 registers (248 bytes of them would not fit in a frame)
            struct.pack(">BHHBHH", 16, 0, 1, 4, 0x4228, 0),                           # byte count 4 for 1 register
            struct.pack(">BHHB", 15, 0, 0, 0),                                        # 0 coils
            struct.pack(">BHHB", 15, 0, 1969, 247) + bytes(247),                      # 1969 coils
            struct.pack(">BHHHHBH", 23, 0, 0, 0, 1, 2, 0),                            # read 0
            struct.pack(">BHHHHBH", 23, 0, 126, 0, 1, 2, 0),                          # read 126
            struct.pack(">BHHHHB", 23, 0, 2, 0, 122, 0),                              # write 122
        ]
        for i, pdu in enumerate(illegal_value):
            assert raw.ask(pdu) == bytes((pdu[0] | 0x80, 0x03)), (i, pdu)
        for fc in (7, 8, 11, 12, 17, 20, 21, 24, 43, 0, 0x41, 0x7F, 0x83, 0xFF):
            assert raw.ask(bytes((fc, 0, 0, 0, 1))) == bytes(((fc | 0x80) & 0xFF, 0x01)), fc
        assert raw.ask(bytes((7,)), unit=9) == bytes((0x87, 0x01))           # the function is checked first
        assert raw.ask(read_pdu(3, 0, 126), unit=9) == bytes((0x83, 0x03))   # then the quantity
        assert raw.ask(read_pdu(3, 0, 2), unit=9) == bytes((0x83, 0x0B))     # then the unit
        assert raw.ask(read_pdu(3, 0, 125)) == bytes((0x83, 0x02))           # then the addresses
        assert raw.ask(read_pdu(3, 65535, 2)) == bytes((0x83, 0x02))         # past 65535
        assert snapshot(run) == before

        # the same connection still answers: function 23 writes, then reads back what is committed
        response = raw.ask(struct.pack(">BHHHHBHH", 23, 0, 2, 0, 2, 4, *f32(42.5)))
        assert response == bytes((23, 4)) + struct.pack(">HH", *f32(42.5))
        assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == 42.5
        # function 22, mask write, on pipe.static_head (500 counts = 0x01F4): (0x01F4 & 0xFF00) | (0x58 & 0x00FF)
        assert raw.ask(struct.pack(">BHHH", 22, 4, 0xFF00, 0x0058)) == struct.pack(">BHHH", 22, 4, 0xFF00, 0x0058)
        assert run.client.get(["pipe.static_head"])["pipe.static_head"] == pytest.approx(3.44)
        # two requests in one segment, a write then a read: answered in order, each with its transaction id
        write = struct.pack(">HHHB", 100, 0, 11, 1) + struct.pack(">BHHBHH", 16, 0, 2, 4, *f32(41.5))
        read = struct.pack(">HHHB", 200, 0, 6, 1) + read_pdu(3, 0, 2)
        raw.send(write + read)
        assert raw._read(12) == struct.pack(">HHHB", 100, 0, 6, 1) + struct.pack(">BHH", 16, 0, 2)
        assert raw._read(13) == struct.pack(">HHHB", 200, 0, 7, 1) + bytes((3, 4)) + struct.pack(">HH", *f32(41.5))
        raw.close()
        server.wait_for(re.escape("refused a write from 127.0.0.1:"))
        server.wait_for(re.escape("function 16: quantity 124 is outside 1–123 (ILLEGAL DATA VALUE)"))
        assert "function 3: quantity 126" not in server.output  # refused reads are logged only with -v


def test_malformed_frames_close_the_connection(up) -> None:
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server):
        before = snapshot(run)
        malformed = {
            "protocol id 1": struct.pack(">HHHB", 1, 1, 6, 1) + read_pdu(3, 0, 2),
            "protocol id 65535": struct.pack(">HHHB", 1, 0xFFFF, 6, 1) + read_pdu(3, 0, 2),
            "length 0": struct.pack(">HHHB", 1, 0, 0, 1),
            "length 1": struct.pack(">HHHB", 1, 0, 1, 1) + read_pdu(3, 0, 2),
            "length 255": struct.pack(">HHHB", 1, 0, 255, 1) + bytes(254),
            "length 65535": struct.pack(">HHHB", 1, 0, 0xFFFF, 1),       # closed at once, not after 64 KiB
            "function 3 takes a 5-byte PDU; the length says 3": struct.pack(">HHHB", 1, 0, 4, 1) + b"\x03\x00\x00",
            "function 3 takes a 5-byte PDU; the length says 6": struct.pack(">HHHB", 1, 0, 7, 1)
                                                                 + read_pdu(3, 0, 2) + b"\x00",
            "function 16 takes a 10-byte PDU; the length says 8": struct.pack(">HHHB", 1, 0, 9, 1)
                                                                  + struct.pack(">BHHBH", 16, 0, 2, 4, 0x4228),
            "function 23 takes at least 10 bytes": struct.pack(">HHHB", 1, 0, 5, 1) + b"\x17\x00\x00\x00",
        }
        for why, data in malformed.items():
            raw = Raw(port)
            raw.send(data)
            assert raw.closed(), why
            raw.close()
            assert re.search(r"closed the connection from 127\.0\.0\.1:\d+: a malformed frame \(.*"
                             + re.escape(why), server.output) or server.wait_for(re.escape(why), timeout=5), why
        # a frame cut short by the client's end is not answered either
        raw = Raw(port)
        raw.send(struct.pack(">HHHB", 1, 0, 6, 1) + b"\x03\x00")
        raw.sock.shutdown(socket.SHUT_WR)
        assert raw.closed()
        raw.close()
        server.wait_for(r"the connection from 127\.0\.0\.1:\d+ closed in the middle of a frame")
        # and the bridge serves the next client as before; nothing changed
        raw = Raw(port)
        assert raw.ask(read_pdu(3, 0, 2)) == bytes((3, 4)) + struct.pack(">HH", *f32(40.0))
        raw.close()
        assert snapshot(run) == before


def limits_map(tmp_path: Path, server_settings: str) -> Path:
    path = tmp_path / "serve_limits.yaml"
    path.write_text((MAPS / "serve.yaml").read_text() + f"server: {{{server_settings}}}\n")
    return path


def test_idle_connections_time_out_and_their_number_is_bounded(up, tmp_path: Path) -> None:
    run = up(PUMP)
    with serving(run, limits_map(tmp_path, "idle_timeout: 1 s, max_connections: 3")) as (port, server):
        server.wait_for(re.escape("up to 3 connections, idle ones closed after 1 s"))
        held = [Raw(port) for _ in range(3)]
        for raw in held:
            assert raw.ask(read_pdu(4, 0, 2))[:2] == b"\x04\x04"
        extra = Raw(port)  # the fourth: accepted by the kernel, closed by the bridge at once
        extra.send(struct.pack(">HHHB", 1, 0, 6, 1) + read_pdu(4, 0, 2))
        assert extra.closed()
        extra.close()
        server.wait_for(r"refused a connection from 127\.0\.0\.1:\d+: 3 connections are open, the most "
                        r"server\.max_connections allows")
        mark = len(server.lines)
        held.pop().close()
        server.wait_for(r"accepting connections again \(2 open; refused 1 meanwhile\)", start=mark)
        held.append(Raw(port))
        assert held[-1].ask(read_pdu(4, 0, 2))[:2] == b"\x04\x04"

        # an idle connection is closed after idle_timeout; one that stops in the middle of a frame too
        for raw in held:
            raw.close()
        mark = len(server.lines)
        idle, partial = Raw(port), Raw(port)
        partial.send(b"\x00\x01\x00")
        started = time.monotonic()
        assert idle.closed() and partial.closed()
        assert time.monotonic() - started >= 0.9
        # the bridge logs each closing; its log reaches this test after the socket's close does
        server.wait_for(r"no complete frame in 1 s \(server\.idle_timeout\)", start=mark, count=2)
        idle.close()
        partial.close()
        # a connection that keeps asking is not idle
        busy = Raw(port)
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            assert busy.ask(read_pdu(4, 0, 2))[:2] == b"\x04\x04"
        busy.close()


def test_200_idle_connections_do_not_hold_up_a_propagation(up) -> None:
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server):
        idle = [Raw(port, timeout=30) for _ in range(200)]  # connected, and silent
        try:
            with ModbusTcpClient("127.0.0.1", port=port) as c:  # the client's normal timeout (3 s)
                head = run.client.head()
                assert not c.write_registers(0, f32(41.0), device_id=1).isError()
                assert run.client.head() == head + 1
                assert as_f32(c.read_holding_registers(0, count=2, device_id=1).registers) == 41.0
            for raw in idle:  # every one of the 200 was held open, and is answered
                assert raw.ask(read_pdu(3, 0, 2)) == bytes((3, 4)) + struct.pack(">HH", *f32(41.0))
        finally:
            for raw in idle:
                raw.close()


def test_server_with_mbpoll(up) -> None:
    mbpoll = shutil.which("mbpoll")
    if mbpoll is None:
        pytest.skip("mbpoll is not installed (apt-get install mbpoll)")
    run = up(PUMP)
    with serving(run, MAPS / "serve.yaml") as (port, server):
        def poll(*args: str) -> subprocess.CompletedProcess[str]:
            # mbpoll counts references from 1 (reference 1 is address 0); -t 3 input, -t 4 holding registers
            return subprocess.run([mbpoll, "-m", "tcp", "-p", str(port), "-a", "1", "-1", "-q", *args],
                                  capture_output=True, text=True, timeout=20)

        values = run.client.get()
        read = poll("-t", "3:float", "-B", "-r", "1", "-c", "2", "127.0.0.1")
        assert read.returncode == 0, read.stderr
        found = dict(re.findall(r"\[(\d+)\]:\s+(\S+)", read.stdout))
        assert float(found["1"]) == pytest.approx(values["pump.head"], rel=1e-5)
        assert float(found["3"]) == pytest.approx(values["pipe.flow"], rel=1e-5)

        wrote = poll("-t", "4:float", "-B", "-r", "1", "127.0.0.1", "41.5")
        assert wrote.returncode == 0, wrote.stderr
        assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == 41.5
        eventually(lambda: float(dict(re.findall(r"\[(\d+)\]:\s+(\S+)", poll(
            "-t", "3:float", "-B", "-r", "1", "127.0.0.1").stdout))["1"])
            == pytest.approx(run.client.get(["pump.head"])["pump.head"], rel=1e-5), what="mbpoll sees the new head")

        before = snapshot(run)
        too_low = poll("-t", "4:float", "-B", "-r", "1", "127.0.0.1", "--", "-5")
        assert too_low.returncode != 0 and "Illegal data value" in too_low.stderr
        unmapped = poll("-t", "4", "-r", "10", "127.0.0.1", "7")
        assert unmapped.returncode != 0 and "Illegal data address" in unmapped.stderr
        read_only = poll("-t", "4:float", "-B", "-r", "8", "127.0.0.1", "1.5")
        assert read_only.returncode != 0 and "Illegal data address" in read_only.stderr
        assert snapshot(run) == before

        # two single-register writes from two mbpoll runs make one float32
        high, low = f32(39.0)
        assert poll("-t", "4", "-r", "1", "127.0.0.1", str(high)).returncode == 0
        assert snapshot(run) == before
        assert poll("-t", "4", "-r", "2", "127.0.0.1", str(low)).returncode == 0
        assert run.client.get(["pump.shutoff_head"])["pump.shutoff_head"] == 39.0
        assert run.client.head() == before[0] + 1


def test_map_errors_against_the_project_are_one_line(up) -> None:
    run = up(PUMP)
    for name, message in [
        ("unknown_parameter.yaml", "6: pump.shutof_head: pump has no parameter shutof_head (did you mean "
                                   "shutoff_head?)"),
        ("output_writable.yaml", "5: pump.head: an output of pump cannot be written; map it to an input "
                                 "register, or set writable: false"),
        ("overlap.yaml", "6: pump.curve: holding registers 1–2 of unit 1 overlap pump.shutoff_head (line 5, "
                         "holding registers 0–1 of unit 1)"),
    ]:
        proc = run.loom("modbus", "serve", str(MAPS / name), "--port", "0")
        assert proc.returncode == 1
        assert proc.stderr == f"loom modbus: {MAPS / name}:{message}\n"
    proc = run.loom("modbus", "poll", str(MAPS / "serve.yaml"), "--device", "127.0.0.1:1")
    assert proc.returncode == 1
    assert proc.stderr == (f"loom modbus: {MAPS / 'serve.yaml'}:10: pump.head: an output of pump; the poller pushes "
                           "device values into free inputs\n")


# -- the poller --------------------------------------------------------------------------------------------------------
def start_device(*args: str) -> tuple[Process, int]:
    device = Process([sys.executable, str(DEVICE), *args], stream="stdout")
    return device, int(device.wait_for(r"listening on 127\.0\.0\.1:(\d+)").group(1))


def test_poller_pushes_changes_and_survives_the_device_going_away(up) -> None:
    run = up(PUMP)
    device, port = start_device("--port", "0", *[f"--set={a}={w}" for a, w in enumerate(f32(41.0))], "--set=2=500")
    poller = None
    try:
        poller = loom_process(run, "modbus", "poll", str(MAPS / "poll.yaml"), "--device", f"127.0.0.1:{port}")
        poller.wait_for(rf"connected to the device at 127\.0\.0\.1:{port}")
        values = run.client.get

        eventually(lambda: values(["pump.shutoff_head"])["pump.shutoff_head"] == 41.0, what="41 m pushed")
        assert run.client.log(limit=1)[0].author == f"modbus:127.0.0.1:{port}"
        assert values(["pipe.static_head"])["pipe.static_head"] == 5.0  # 500 counts: what the project had

        with ModbusTcpClient("127.0.0.1", port=port) as c:
            head = run.client.head()
            c.write_register(2, 503, device_id=1)  # 5.03 m: within the 0.05 m deadband
            time.sleep(0.6)
            assert run.client.head() == head
            c.write_register(2, 510, device_id=1)  # 5.10 m: beyond it
            eventually(lambda: values(["pipe.static_head"])["pipe.static_head"] == pytest.approx(5.1),
                       what="5.1 m pushed")
            pushed = [r.change_set.get("pipe.static_head") for r in run.client.log() if r.author.startswith("modbus")]
            assert pytest.approx(5.03) not in pushed  # the poller saw 5.03 (it polled since) and held it back
            before = snapshot(run)
            c.write_registers(0, f32(-3.0), device_id=1)  # below pump.shutoff_head's minimum: not pushed
            poller.wait_for(r"pump\.shutoff_head: the device's value -3 m is below the minimum 0 m")
            assert snapshot(run) == before

        device.proc.kill()
        device.stop()
        mark = len(poller.lines)
        poller.wait_for(rf"lost the device at 127\.0\.0\.1:{port}", start=mark)
        time.sleep(0.5)  # a few failed reconnection attempts
        device, _ = start_device("--port", str(port), *[f"--set={a}={w}" for a, w in enumerate(f32(38.0))],
                                 "--set=2=510")
        poller.wait_for(rf"the device at 127\.0\.0\.1:{port} is back after \d+\.\d s", start=mark)
        eventually(lambda: values(["pump.shutoff_head"])["pump.shutoff_head"] == 38.0, what="38 m pushed")
        assert sum("lost the device" in line for line in poller.lines) == 1
        assert sum("is back after" in line for line in poller.lines) == 1
    finally:
        device.stop()
        if poller is not None:
            assert poller.stop() == 0, poller.output
    assert "stopped polling" in poller.output
