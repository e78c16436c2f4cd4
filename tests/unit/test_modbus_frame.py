"""Modbus TCP frames checked to the specification's limits (loom.adapters.modbus._frame), without a socket."""

from __future__ import annotations

import struct

import pytest

from loom.adapters.modbus._frame import Exc, Malformed, Refused, Request, bits_response, exception, frame, header, parse


def mbap(length: int, protocol: int = 0, unit: int = 1, transaction: int = 7) -> bytes:
    return struct.pack(">HHHB", transaction, protocol, length, unit)


def test_a_header() -> None:
    h = header(mbap(6, unit=9, transaction=0xBEEF))
    assert (h.transaction, h.unit, h.size) == (0xBEEF, 9, 5)
    assert header(mbap(254)).size == 253


@pytest.mark.parametrize(("data", "message"), [
    (mbap(6, protocol=1), "protocol id 1, not 0 (Modbus)"),
    (mbap(6, protocol=0xFFFF), "protocol id 65535, not 0 (Modbus)"),
    (mbap(0), "length 0: too short for a unit id and a function code"),
    (mbap(1), "length 1: too short for a unit id and a function code"),
    (mbap(255), "length 255: longer than the 254 bytes a Modbus frame may have"),
    (mbap(0xFFFF), "length 65535: longer than the 254 bytes a Modbus frame may have"),
])
def test_a_malformed_header(data: bytes, message: str) -> None:
    with pytest.raises(Malformed) as info:
        header(data)
    assert str(info.value) == message


def pdu(fc: int, fmt: str = "", *fields: int) -> bytes:
    return bytes((fc,)) + struct.pack(">" + fmt, *fields)


def test_requests() -> None:
    assert parse(pdu(3, "HH", 10, 125)) == Request(3, 10, 125)
    assert parse(pdu(4, "HH", 0, 1)) == Request(4, 0, 1)
    assert parse(pdu(1, "HH", 0, 2000)) == Request(1, 0, 2000)
    assert parse(pdu(2, "HH", 65535, 1)) == Request(2, 65535, 1)
    assert parse(pdu(5, "HH", 4, 0xFF00)) == Request(5, 4, 1, write_address=4, values=(1,))
    assert parse(pdu(5, "HH", 4, 0)) == Request(5, 4, 1, write_address=4, values=(0,))
    assert parse(pdu(6, "HH", 4, 0xABCD)) == Request(6, 4, 1, write_address=4, values=(0xABCD,))
    assert parse(pdu(16, "HHBHH", 2, 2, 4, 0x4228, 0)) == Request(16, 2, 2, write_address=2, values=(0x4228, 0))
    assert parse(pdu(15, "HHBB", 0, 3, 1, 0b101)) == Request(15, 0, 3, write_address=0, values=(1, 0, 1))
    assert parse(pdu(22, "HHH", 4, 0xF0F0, 0x0101)) == Request(22, 4, 1, write_address=4, and_mask=0xF0F0,
                                                              or_mask=0x0101)
    assert parse(pdu(23, "HHHHBH", 0, 4, 2, 1, 2, 9)) == Request(23, 0, 4, write_address=2, values=(9,))
    words = tuple(range(123))
    assert parse(pdu(16, "HHB" + "H" * 123, 0, 123, 246, *words)).values == words
    assert len(parse(pdu(15, "HHB" + "B" * 246, 0, 1968, 246, *[0xFF] * 246)).values) == 1968


@pytest.mark.parametrize(("data", "code", "why"), [
    (pdu(3, "HH", 0, 0), Exc.ILLEGAL_DATA_VALUE, "function 3: quantity 0 is outside 1–125"),
    (pdu(3, "HH", 0, 126), Exc.ILLEGAL_DATA_VALUE, "function 3: quantity 126 is outside 1–125"),
    (pdu(4, "HH", 0, 0xFFFF), Exc.ILLEGAL_DATA_VALUE, "function 4: quantity 65535 is outside 1–125"),
    (pdu(1, "HH", 0, 0), Exc.ILLEGAL_DATA_VALUE, "function 1: quantity 0 is outside 1–2000"),
    (pdu(2, "HH", 0, 2001), Exc.ILLEGAL_DATA_VALUE, "function 2: quantity 2001 is outside 1–2000"),
    (pdu(5, "HH", 0, 1), Exc.ILLEGAL_DATA_VALUE, "function 5: value 0x0001 is neither 0xFF00 nor 0x0000"),
    (pdu(16, "HHB", 0, 0, 0), Exc.ILLEGAL_DATA_VALUE, "function 16: quantity 0 is outside 1–123"),
    (pdu(16, "HHB" + "H" * 124, 0, 124, 248, *range(124)), Exc.ILLEGAL_DATA_VALUE,
     "function 16: quantity 124 is outside 1–123"),
    (pdu(16, "HHBHH", 0, 1, 4, 1, 2), Exc.ILLEGAL_DATA_VALUE, "function 16: byte count 4 for 1 registers (expected 2)"),
    (pdu(15, "HHB", 0, 0, 0), Exc.ILLEGAL_DATA_VALUE, "function 15: quantity 0 is outside 1–1968"),
    (pdu(15, "HHB" + "B" * 247, 0, 1969, 247, *[0] * 247), Exc.ILLEGAL_DATA_VALUE,
     "function 15: quantity 1969 is outside 1–1968"),
    (pdu(15, "HHBBB", 0, 8, 2, 0, 0), Exc.ILLEGAL_DATA_VALUE, "function 15: byte count 2 for 8 coils (expected 1)"),
    (pdu(23, "HHHHBH", 0, 0, 0, 1, 2, 0), Exc.ILLEGAL_DATA_VALUE, "function 23: read quantity 0 is outside 1–125"),
    (pdu(23, "HHHHBH", 0, 126, 0, 1, 2, 0), Exc.ILLEGAL_DATA_VALUE,
     "function 23: read quantity 126 is outside 1–125"),
    (pdu(23, "HHHHB" + "H" * 122, 0, 1, 0, 122, 244, *range(122)), Exc.ILLEGAL_DATA_VALUE,
     "function 23: write quantity 122 is outside 1–121"),
    (pdu(23, "HHHHB", 0, 1, 0, 0, 0), Exc.ILLEGAL_DATA_VALUE, "function 23: write quantity 0 is outside 1–121"),
    (pdu(7), Exc.ILLEGAL_FUNCTION, "function 7 is not supported"),
    (pdu(8, "HH", 0, 0), Exc.ILLEGAL_FUNCTION, "function 8 is not supported"),
    (pdu(43, "BBB", 14, 1, 0), Exc.ILLEGAL_FUNCTION, "function 43 is not supported"),
    (pdu(0), Exc.ILLEGAL_FUNCTION, "function 0 is not supported"),
    (pdu(0x83, "B", 2), Exc.ILLEGAL_FUNCTION, "function 131 is not supported"),
])
def test_refused_requests(data: bytes, code: Exc, why: str) -> None:
    with pytest.raises(Refused) as info:
        parse(data)
    assert (info.value.code, info.value.why) == (code, why)


@pytest.mark.parametrize(("data", "message"), [
    (b"", "an empty PDU"),
    (pdu(3, "H", 0), "function 3 takes a 5-byte PDU; the length says 3"),
    (pdu(3, "HHB", 0, 1, 0), "function 3 takes a 5-byte PDU; the length says 6"),
    (pdu(6, "B", 0), "function 6 takes a 5-byte PDU; the length says 2"),
    (pdu(16, "HH", 0, 1), "function 16 takes at least 6 bytes of PDU; the length says 5"),
    (pdu(16, "HHBH", 0, 2, 4, 1), "function 16 takes a 10-byte PDU; the length says 8"),  # 4 bytes said, 2 sent
    (pdu(16, "HHBHH", 0, 1, 2, 1, 2), "function 16 takes a 8-byte PDU; the length says 10"),
    (pdu(15, "HHB", 0, 8, 1), "function 15 takes a 7-byte PDU; the length says 6"),
    (pdu(22, "HH", 0, 1), "function 22 takes a 7-byte PDU; the length says 5"),
    (pdu(23, "HHHH", 0, 1, 0, 1), "function 23 takes at least 10 bytes of PDU; the length says 9"),
    (pdu(23, "HHHHB", 0, 1, 0, 1, 2), "function 23 takes a 12-byte PDU; the length says 10"),
])
def test_a_pdu_inconsistent_with_its_length_is_malformed(data: bytes, message: str) -> None:
    with pytest.raises(Malformed) as info:
        parse(data)
    assert str(info.value) == message


def test_responses() -> None:
    assert frame(0x0102, 3, b"\x03\x02\x00\x07") == b"\x01\x02\x00\x00\x00\x05\x03\x03\x02\x00\x07"
    assert exception(3, Exc.ILLEGAL_DATA_VALUE) == b"\x83\x03"
    assert exception(0x83, Exc.ILLEGAL_FUNCTION) == b"\x83\x01"
    assert bits_response(1, [1, 0, 1, 1, 0, 0, 0, 0, 1]) == b"\x01\x02\x0d\x01"
