"""Fuzzing `loom modbus serve` with seeded random and mutated Modbus TCP frames over raw sockets.

Every frame is classified by this file's own reading of the Modbus specification
(not by the bridge's code), sent, and the bridge's reaction checked within 2 s:

- a malformed MBAP header (protocol id, length below 2 or above 254) or a PDU
  that disagrees with the length: the connection closes, nothing sent back;
- a frame cut short by the client closing its end: the connection closes;
- any other frame: a response within 2 s with the right MBAP header, either a
  normal response of the right shape or an exception — exactly 0x01 for an
  unsupported function, 0x03 for a quantity or byte count out of limits, 0x0B
  for an unmapped unit, else one of 0x02, 0x03, 0x04.

State: after every frame the solver's head revision is read. A frame that was
refused or closed must not move it. A frame that moved it must have committed
exactly the words last written by frames the bridge accepted (so a refused
frame's words, or a half superseded since, can never reach the project).
At the end the bridge is still running and logged no traceback.

LOOM_MODBUS_FUZZ_SEED and LOOM_MODBUS_FUZZ_FRAMES override the seed and the count.
"""

from __future__ import annotations

import os
import random
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass

import pytest

from loom.adapters.modbus.map import load_map

from .test_modbus import MAPS, PUMP, serving

pytestmark = pytest.mark.integration

SEED = int(os.environ.get("LOOM_MODBUS_FUZZ_SEED", "9006"))
FRAMES = int(os.environ.get("LOOM_MODBUS_FUZZ_FRAMES", "4000"))
#: The longest the bridge may take to answer, or to close, after a frame.
HANG = 2.0

FUNCTIONS = (1, 2, 3, 4, 5, 6, 15, 16, 22, 23)
#: (largest quantity) by function, from the specification; 23: (read, write).
LIMITS = {1: 2000, 2: 2000, 3: 125, 4: 125, 15: 1968, 16: 123}
UNIT = 1


# -- the oracle: the specification, read independently of adapters/modbus/_frame.py -----------------------------
@dataclass(frozen=True)
class Expect:
    kind: str                    # "close", "truncated" (the client shuts its end), "answer"
    code: int | None = None      # the one exception an "answer" must be, if any


def classify(frame: bytes) -> Expect:
    if len(frame) < 7:
        return Expect("truncated")
    _, protocol, length, unit = struct.unpack(">HHHB", frame[:7])
    if protocol != 0 or length < 2 or length > 254:
        return Expect("close")
    if len(frame) < 6 + length:
        return Expect("truncated")
    pdu = frame[7:6 + length]
    fc = pdu[0]
    if fc not in FUNCTIONS:
        return Expect("answer", 0x01)
    n = len(pdu)
    if fc in (1, 2, 3, 4, 5, 6):
        if n != 5:
            return Expect("close")
    elif fc in (15, 16):
        if n < 6 or n != 6 + pdu[5]:
            return Expect("close")
    elif fc == 22:
        if n != 7:
            return Expect("close")
    elif n < 10 or n != 10 + pdu[9]:  # 23
        return Expect("close")
    if fc in (1, 2, 3, 4):
        (count,) = struct.unpack(">H", pdu[3:5])
        if not 1 <= count <= LIMITS[fc]:
            return Expect("answer", 0x03)
    elif fc == 5:
        if pdu[3:5] not in (b"\xff\x00", b"\x00\x00"):
            return Expect("answer", 0x03)
    elif fc in (15, 16):
        (count,) = struct.unpack(">H", pdu[3:5])
        expected_bytes = (count + 7) // 8 if fc == 15 else 2 * count
        if not 1 <= count <= LIMITS[fc] or pdu[5] != expected_bytes:
            return Expect("answer", 0x03)
    elif fc == 23:
        read_count, _, write_count = struct.unpack(">HHH", pdu[3:9])
        if not 1 <= read_count <= 125 or not 1 <= write_count <= 121 or pdu[9] != 2 * write_count:
            return Expect("answer", 0x03)
    if unit != UNIT:
        return Expect("answer", 0x0B)
    return Expect("answer")


def check_response(frame: bytes, response: bytes, expect: Expect) -> str:
    """What is wrong with ``response`` (a whole frame) to ``frame``; "" if nothing. The kind of answer otherwise."""
    tid, _, _, unit = struct.unpack(">HHHB", frame[:7])
    pdu = frame[7:]
    fc = pdu[0]
    r_tid, r_protocol, r_length, r_unit = struct.unpack(">HHHB", response[:7])
    body = response[7:]
    assert (r_tid, r_protocol, r_unit) == (tid, 0, unit), (frame.hex(), response.hex())
    assert r_length == len(body) + 1, (frame.hex(), response.hex())
    if body[0] == (fc | 0x80) & 0xFF and len(body) == 2:
        if expect.code is not None:
            assert body[1] == expect.code, (frame.hex(), response.hex(), expect)
        else:
            assert body[1] in (0x02, 0x03, 0x04), (frame.hex(), response.hex())
        return f"exception 0x{body[1]:02X}"
    assert expect.code is None, ("a normal response where an exception was due", frame.hex(), response.hex(), expect)
    assert body[0] == fc, (frame.hex(), response.hex())
    if fc in (1, 2):
        (count,) = struct.unpack(">H", pdu[3:5])
        assert body[1] == (count + 7) // 8 and len(body) == 2 + body[1], (frame.hex(), response.hex())
    elif fc in (3, 4, 23):
        (count,) = struct.unpack(">H", pdu[3:5])
        assert body[1] == 2 * count and len(body) == 2 + body[1], (frame.hex(), response.hex())
    elif fc in (5, 6, 22):
        assert body == pdu, (frame.hex(), response.hex())
    else:  # 15, 16
        assert body == pdu[:5], (frame.hex(), response.hex())
    return "normal"


# -- frames ---------------------------------------------------------------------------------------------------------
def f32(value: float) -> tuple[int, int]:
    return struct.unpack(">HH", struct.pack(">f", value))


class Frames:
    """Seeded frames: valid ones aimed at the map, mutations of them, random bytes, other function codes."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.tid = 0

    def next(self) -> tuple[str, bytes]:
        r = self.rng.random()
        if r < 0.45:
            return "valid", self.valid()
        if r < 0.85:
            return "mutated", self.mutate(self.valid())
        if r < 0.93:
            return "random", self.rng.randbytes(self.rng.choice((self.rng.randrange(0, 14),
                                                                 self.rng.randrange(0, 270))))
        return "function", self.wrap(bytes((self.rng.choice([c for c in range(256) if c not in FUNCTIONS]),))
                                     + self.rng.randbytes(self.rng.randrange(0, 8)))

    def wrap(self, pdu: bytes, unit: int | None = None) -> bytes:
        self.tid = (self.tid + 1) % 65536
        if unit is None:
            unit = UNIT if self.rng.random() < 0.9 else self.rng.randrange(256)
        return struct.pack(">HHHB", self.tid, 0, len(pdu) + 1, unit) + pdu

    def address(self) -> int:
        return self.rng.randrange(0, 10) if self.rng.random() < 0.85 else self.rng.randrange(65536)

    def count(self, high: int) -> int:
        return self.rng.choice((0, 1, 2, 2, 3, 4, high, high + 1, self.rng.randrange(1, 9),
                                self.rng.randrange(0, 65536)))

    def word(self) -> int:
        choice = self.rng.random()
        if choice < 0.35:
            return f32(self.rng.uniform(-5, 80))[self.rng.randrange(2)]
        if choice < 0.5:
            return self.rng.randrange(0, 1200)
        return self.rng.randrange(65536)

    def valid(self) -> bytes:
        fc = self.rng.choice(FUNCTIONS + (3, 3, 4, 6, 6, 16, 16, 16))
        a = self.address()
        if fc in (1, 2, 3, 4):
            return self.wrap(struct.pack(">BHH", fc, a, self.count(LIMITS[fc])))
        if fc == 5:
            value = self.rng.choice((0xFF00, 0x0000, self.rng.randrange(65536)))
            return self.wrap(struct.pack(">BHH", fc, a, value))
        if fc == 6:
            return self.wrap(struct.pack(">BHH", fc, a, self.word()))
        if fc == 15:
            n = min(self.count(1968), 1968 + 8)
            nbytes = min((n + 7) // 8, 247)
            return self.wrap(struct.pack(">BHHB", fc, a, n, nbytes) + self.rng.randbytes(nbytes))
        if fc == 16:
            n = self.rng.choice((1, 2, 2, 2, 3, 4, 5, 7, 0, 124, self.rng.randrange(1, 124)))
            if self.rng.random() < 0.5 and a < 9:  # a whole float32 at an even address, often
                a, n = self.rng.choice((0, 2, 5)), 2
                words = list(f32(self.rng.uniform(-5, 80)))
                if a == 2:
                    words.reverse()  # pump.curve is little-endian
                return self.wrap(struct.pack(">BHHB", fc, a, n, 4) + struct.pack(">HH", *words))
            words = [self.word() for _ in range(min(n, 123))]
            return self.wrap(struct.pack(">BHHB", fc, a, n, 2 * len(words)) + struct.pack(f">{len(words)}H", *words))
        if fc == 22:
            return self.wrap(struct.pack(">BHHH", fc, a, self.rng.randrange(65536), self.rng.randrange(65536)))
        n = self.rng.choice((1, 2, 2, 0, 122, self.rng.randrange(1, 8)))  # 23
        words = [self.word() for _ in range(min(n, 121))]
        return self.wrap(struct.pack(">BHHHHB", fc, self.address(), self.count(125), a, n, 2 * len(words))
                         + struct.pack(f">{len(words)}H", *words))

    def mutate(self, frame: bytes) -> bytes:
        data = bytearray(frame)
        for _ in range(self.rng.choice((1, 1, 1, 2, 3))):
            how = self.rng.randrange(7)
            if how == 0 and data:      # a byte anywhere
                data[self.rng.randrange(len(data))] = self.rng.randrange(256)
            elif how == 1 and data:    # a bit anywhere
                data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
            elif how == 2:             # the length field
                data[4:6] = struct.pack(">H", self.rng.choice((0, 1, 2, len(data) - 7, len(data) - 5, 254, 255,
                                                               self.rng.randrange(65536))) & 0xFFFF)
            elif how == 3:             # the protocol id
                data[2:4] = struct.pack(">H", self.rng.randrange(1, 65536))
            elif how == 4:             # cut short
                del data[self.rng.randrange(len(data) + 1):]
            elif how == 5:             # bytes added, the length field following them or not
                data += self.rng.randbytes(self.rng.randrange(1, 6))
                if self.rng.random() < 0.5 and len(data) >= 6:
                    data[4:6] = struct.pack(">H", min(len(data) - 6, 65535))
            elif len(data) > 8:        # the data of the PDU
                data[8 + self.rng.randrange(len(data) - 8)] = self.rng.randrange(256)
        return bytes(data)


# -- the run ------------------------------------------------------------------------------------------------------
@dataclass
class Connection:
    port: int
    sock: socket.socket | None = None
    opened: int = 0

    def get(self) -> socket.socket:
        if self.sock is None:
            self.sock = socket.create_connection(("127.0.0.1", self.port), timeout=HANG)
            self.opened += 1
        return self.sock

    def drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def read_frame(sock: socket.socket) -> bytes:
    """One response frame; TimeoutError (a hang) or ConnectionError (closed)."""
    data = b""
    need = 7
    while len(data) < need:
        chunk = sock.recv(need - len(data))
        if not chunk:
            raise ConnectionError(f"closed after {len(data)} bytes of a response")
        data += chunk
        if len(data) == 7:
            need = 6 + struct.unpack(">H", data[4:6])[0]
    return data


def wait_closed(sock: socket.socket) -> bytes:
    """Whatever the bridge sent before closing (b"" if nothing); TimeoutError if it does not close in time."""
    got = b""
    try:
        while chunk := sock.recv(512):
            got += chunk
    except ConnectionResetError:
        pass
    return got


def test_fuzzing_the_bridge_with_random_and_mutated_frames(up) -> None:
    run = up(PUMP)
    regmap = load_map(MAPS / "serve.yaml")
    writable = [e for e in regmap.entries if e.table == "holding_registers" and e.may_write("127.0.0.1")]
    with serving(run, MAPS / "serve.yaml") as (port, server):
        frames = Frames(SEED)
        conn = Connection(port)
        written: dict[int, int] = {}  # holding register of unit 1 -> the word an accepted frame wrote there last
        slowest = 0.0
        tally: Counter[str] = Counter()
        head = run.client.head()
        values = run.client.get([e.path for e in writable])
        for i in range(FRAMES):
            source, frame = frames.next()
            expect = classify(frame)
            if expect.kind == "answer":
                frame = frame[:6 + struct.unpack(">H", frame[4:6])[0]]  # bytes past the length are another frame
            sock = conn.get()
            what = f"frame {i} ({source}, {expect}): {frame.hex()}"
            started = time.monotonic()
            sock.sendall(frame)
            accepted = False
            try:
                if expect.kind == "answer":
                    outcome = check_response(frame, read_frame(sock), expect)
                    accepted = outcome == "normal"
                else:
                    if expect.kind == "truncated":
                        sock.shutdown(socket.SHUT_WR)
                    assert wait_closed(sock) == b"", what
                    conn.drop()
                    outcome = "closed" if expect.kind == "close" else "closed (cut short)"
            except TimeoutError:
                raise AssertionError(f"no answer within {HANG} s to {what}") from None
            except ConnectionError as exc:
                raise AssertionError(f"the bridge closed the connection on {what}: {exc}") from None
            slowest = max(slowest, time.monotonic() - started)
            tally[outcome] += 1
            tally[f"source {source}"] += 1

            if accepted and frame[6] == UNIT and frame[7] in (6, 16, 22, 23):
                fc = frame[7]
                pdu = frame[7:]
                if fc == 6:
                    address, words = struct.unpack(">H", pdu[1:3])[0], [struct.unpack(">H", pdu[3:5])[0]]
                elif fc == 16:
                    address, count = struct.unpack(">HH", pdu[1:5])
                    words = list(struct.unpack(f">{count}H", pdu[6:]))
                elif fc == 23:
                    address, count = struct.unpack(">HH", pdu[5:9])
                    words = list(struct.unpack(f">{count}H", pdu[10:]))
                else:  # 22: the masks applied to the committed word
                    address, and_mask, or_mask = struct.unpack(">HHH", pdu[1:7])
                    entry = next(e for e in writable if e.address <= address <= e.last)
                    current = entry.encoding.encode(values[entry.path])[0][address - entry.address]
                    words = [(current & and_mask) | (or_mask & ~and_mask & 0xFFFF)]
                for k, word in enumerate(words):
                    written[address + k] = word

            now = run.client.head()
            if now != head:
                assert accepted, f"the head moved from {head} to {now} on a refused {what}"
                tally["commits"] += 1
                new = run.client.get([e.path for e in writable])
                for e in writable:
                    if new[e.path] != values[e.path]:
                        words, _ = e.encoding.encode(new[e.path])
                        assert words == [written.get(a) for a in range(e.address, e.last + 1)], \
                            f"{e.path} = {new[e.path]} committed by {what}, not from the words accepted last"
                head, values = now, new
        conn.drop()
        assert run.client.get([e.path for e in writable]) == values
        assert server.proc.poll() is None, server.output
        assert "Traceback" not in server.output and "failed to answer" not in server.output, server.output
    print(f"\nmodbus fuzz: seed {SEED}, {FRAMES} frames over {conn.opened} connections, slowest reaction "
          f"{slowest * 1000:.0f} ms: "
          + ", ".join(f"{k} {v}" for k, v in sorted(tally.items())))
    assert tally["closed"] > FRAMES // 20 and tally["normal"] > FRAMES // 20 and tally["commits"] > 10
