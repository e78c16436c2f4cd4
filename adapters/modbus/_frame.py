"""Modbus TCP frames, checked to the letter of the specification.

The server reads a frame in two steps: the 7-byte MBAP header
(:func:`header`: transaction id, protocol id, length, unit id), then the PDU of
the length the header gives (:func:`parse`: a function code and its data).
Both are pure functions of bytes, so every rule below is unit-tested without a
socket (tests/unit/test_modbus_frame.py).

Three outcomes, in this order:

- :class:`Malformed` — the frame cannot be trusted to say where it ends or what
  it holds: a protocol id other than 0, a length below 2 (a unit id and a
  function code) or above 254 (a unit id and the 253-byte largest PDU), or a
  PDU whose own structure disagrees with the length (a read of 3 bytes, a write
  of 16 registers whose byte count says 32 bytes that are not there).  The
  server closes the connection: after such a frame nothing says where the next
  one begins.
- :class:`Refused` with ILLEGAL FUNCTION (0x01) — a function code the bridge
  does not implement (anything but 1, 2, 3, 4, 5, 6, 15, 16, 22, 23); the
  length header still delimits the frame, so the connection stays open.
- :class:`Refused` with ILLEGAL DATA VALUE (0x03) — a quantity outside the
  limits of its function (1–2000 bits read, 1–125 registers read, 1–1968 coils
  and 1–123 registers written, 1–121 registers written by function 23), a byte
  count that does not match the quantity, or function 5 with a value other
  than 0x0000 or 0xFF00.

Otherwise :func:`parse` returns a :class:`Request`, and the bridge goes on to
check the unit and addresses (0x0B, 0x02) and the values (0x03, 0x04).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum


class Exc(IntEnum):
    """Modbus exception codes the bridge answers with."""

    ILLEGAL_FUNCTION = 0x01
    ILLEGAL_DATA_ADDRESS = 0x02
    ILLEGAL_DATA_VALUE = 0x03
    SERVER_DEVICE_FAILURE = 0x04
    GATEWAY_TARGET_FAILED = 0x0B


#: How the log names each exception.
NAMES = {Exc.ILLEGAL_FUNCTION: "ILLEGAL FUNCTION", Exc.ILLEGAL_DATA_ADDRESS: "ILLEGAL DATA ADDRESS",
         Exc.ILLEGAL_DATA_VALUE: "ILLEGAL DATA VALUE", Exc.SERVER_DEVICE_FAILURE: "SERVER DEVICE FAILURE",
         Exc.GATEWAY_TARGET_FAILED: "GATEWAY TARGET DEVICE FAILED TO RESPOND"}

READ_COILS, READ_DISCRETE_INPUTS, READ_HOLDING_REGISTERS, READ_INPUT_REGISTERS = 1, 2, 3, 4
WRITE_SINGLE_COIL, WRITE_SINGLE_REGISTER = 5, 6
WRITE_MULTIPLE_COILS, WRITE_MULTIPLE_REGISTERS = 15, 16
MASK_WRITE_REGISTER, READ_WRITE_MULTIPLE_REGISTERS = 22, 23
#: The function codes the bridge implements.
FUNCTIONS = (1, 2, 3, 4, 5, 6, 15, 16, 22, 23)
#: Functions that write.
WRITES = (5, 6, 15, 16, 22, 23)

HEADER_SIZE = 7
#: The largest MBAP length: the unit id and a PDU of 253 bytes.
MAX_LENGTH = 254

#: The quantity limits of the Modbus specification (V1.1b3), by function.
MAX_READ_BITS = 2000       # functions 1, 2
MAX_READ_REGISTERS = 125   # functions 3, 4, and the read part of 23
MAX_WRITE_COILS = 1968     # function 15
MAX_WRITE_REGISTERS = 123  # function 16
MAX_RW_WRITE = 121         # the write part of 23

#: Function 5's two values.
COIL_ON, COIL_OFF = 0xFF00, 0x0000


class Malformed(Exception):
    """A frame the server cannot answer: it closes the connection."""


@dataclass
class Refused(Exception):
    """A request answered with a Modbus exception; ``why`` is for the log."""

    code: Exc
    why: str


@dataclass(frozen=True, slots=True)
class Header:
    transaction: int
    unit: int
    #: Bytes of PDU that follow the header (the length field less the unit id).
    size: int


@dataclass(frozen=True, slots=True)
class Request:
    """One decoded request PDU.

    ``address``/``count`` are what a read reads (for 23: its read part);
    ``write_address``/``values`` what a write writes (words, or bits as 0/1).
    """

    function: int
    address: int = 0
    count: int = 0
    write_address: int = 0
    values: tuple[int, ...] = ()
    and_mask: int = 0
    or_mask: int = 0

    @property
    def writes(self) -> bool:
        return self.function in WRITES


def header(data: bytes) -> Header:
    """The MBAP header of a frame (7 bytes); Malformed if it is not one."""
    if len(data) != HEADER_SIZE:
        raise Malformed(f"a {len(data)}-byte header, not {HEADER_SIZE}")
    transaction, protocol, length, unit = struct.unpack(">HHHB", data)
    if protocol != 0:
        raise Malformed(f"protocol id {protocol}, not 0 (Modbus)")
    if length < 2:
        raise Malformed(f"length {length}: too short for a unit id and a function code")
    if length > MAX_LENGTH:
        raise Malformed(f"length {length}: longer than the {MAX_LENGTH} bytes a Modbus frame may have")
    return Header(transaction, unit, length - 1)


def _size(pdu: bytes, expected: int) -> None:
    if len(pdu) != expected:
        raise Malformed(f"function {pdu[0]} takes a {expected}-byte PDU; the length says {len(pdu)}")


def _quantity(function: int, count: int, high: int, what: str = "quantity") -> None:
    if not 1 <= count <= high:
        raise Refused(Exc.ILLEGAL_DATA_VALUE, f"function {function}: {what} {count} is outside 1–{high}")


def parse(pdu: bytes) -> Request:
    """The request in a PDU (function code and data); Malformed or Refused if it is not a valid one."""
    if not pdu:
        raise Malformed("an empty PDU")
    fc = pdu[0]
    if fc not in FUNCTIONS:
        raise Refused(Exc.ILLEGAL_FUNCTION, f"function {fc} is not supported")
    if fc in (1, 2, 3, 4):
        _size(pdu, 5)
        address, count = struct.unpack(">HH", pdu[1:5])
        _quantity(fc, count, MAX_READ_BITS if fc in (1, 2) else MAX_READ_REGISTERS)
        return Request(fc, address, count)
    if fc in (5, 6):
        _size(pdu, 5)
        address, value = struct.unpack(">HH", pdu[1:5])
        if fc == 5:
            if value not in (COIL_ON, COIL_OFF):
                raise Refused(Exc.ILLEGAL_DATA_VALUE, f"function 5: value 0x{value:04X} is neither 0xFF00 "
                                                      "nor 0x0000")
            value = int(value == COIL_ON)
        return Request(fc, address, 1, write_address=address, values=(value,))
    if fc in (15, 16):
        if len(pdu) < 6:
            raise Malformed(f"function {fc} takes at least 6 bytes of PDU; the length says {len(pdu)}")
        address, count, byte_count = struct.unpack(">HHB", pdu[1:6])
        _size(pdu, 6 + byte_count)
        if fc == 15:
            _quantity(fc, count, MAX_WRITE_COILS)
            if byte_count != (count + 7) // 8:
                raise Refused(Exc.ILLEGAL_DATA_VALUE, f"function 15: byte count {byte_count} for {count} coils "
                                                      f"(expected {(count + 7) // 8})")
            data = pdu[6:]
            bits = tuple((data[i // 8] >> (i % 8)) & 1 for i in range(count))
            return Request(fc, address, count, write_address=address, values=bits)
        _quantity(fc, count, MAX_WRITE_REGISTERS)
        if byte_count != 2 * count:
            raise Refused(Exc.ILLEGAL_DATA_VALUE, f"function 16: byte count {byte_count} for {count} registers "
                                                  f"(expected {2 * count})")
        words = struct.unpack(f">{count}H", pdu[6:])
        return Request(fc, address, count, write_address=address, values=words)
    if fc == 22:
        _size(pdu, 7)
        address, and_mask, or_mask = struct.unpack(">HHH", pdu[1:7])
        return Request(fc, address, 1, write_address=address, and_mask=and_mask, or_mask=or_mask)
    # 23: read/write multiple registers
    if len(pdu) < 10:
        raise Malformed(f"function 23 takes at least 10 bytes of PDU; the length says {len(pdu)}")
    read_address, read_count, write_address, write_count, byte_count = struct.unpack(">HHHHB", pdu[1:10])
    _size(pdu, 10 + byte_count)
    _quantity(fc, read_count, MAX_READ_REGISTERS, "read quantity")
    _quantity(fc, write_count, MAX_RW_WRITE, "write quantity")
    if byte_count != 2 * write_count:
        raise Refused(Exc.ILLEGAL_DATA_VALUE, f"function 23: byte count {byte_count} for {write_count} registers "
                                              f"(expected {2 * write_count})")
    words = struct.unpack(f">{write_count}H", pdu[10:])
    return Request(fc, read_address, read_count, write_address=write_address, values=words)


def frame(transaction: int, unit: int, pdu: bytes) -> bytes:
    """A whole Modbus TCP frame: the MBAP header, then ``pdu``."""
    return struct.pack(">HHHB", transaction, 0, len(pdu) + 1, unit) + pdu


def exception(function: int, code: Exc) -> bytes:
    """An exception response PDU."""
    return bytes(((function | 0x80) & 0xFF, int(code)))


def bits_response(function: int, bits: list[int]) -> bytes:
    """The response PDU of function 1 or 2: bits packed eight a byte, the first in the lowest bit."""
    packed = bytearray((len(bits) + 7) // 8)
    for i, bit in enumerate(bits):
        if bit:
            packed[i // 8] |= 1 << (i % 8)
    return bytes((function, len(packed))) + bytes(packed)


def words_response(function: int, words: list[int]) -> bytes:
    """The response PDU of function 3, 4 or 23."""
    return bytes((function, 2 * len(words))) + struct.pack(f">{len(words)}H", *words)


def written_response(function: int, address: int, count: int) -> bytes:
    """The response PDU of function 15 or 16."""
    return struct.pack(">BHH", function, address, count)
