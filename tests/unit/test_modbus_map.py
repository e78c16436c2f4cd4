"""The register map and the register encodings, without a network."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest

from loom import ProjectError
from loom.adapters.modbus import Encoding, load_map
from loom.adapters.modbus.poller import plan_reads
from loom.models.pump import Pipe, Pump

ROOT = Path(__file__).resolve().parents[2]
PUMP_PROJECT = SimpleNamespace(
    models={"pump": Pump().interface, "pipe": Pipe().interface},
    free_inputs=["pipe.resistance", "pipe.static_head", "pump.curve", "pump.shutoff_head"],
)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "map.yaml"
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def error(tmp_path: Path, text: str, *, mode: str | None = None) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ProjectError) as info:
        regmap = load_map(path)
        if mode:
            regmap.check(PUMP_PROJECT, mode=mode)  # type: ignore[arg-type]
    assert info.value.file == str(path)
    return info.value.message.removeprefix(f"{path}:")


# -- encodings -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("encoding", "value", "words"), [
    (Encoding(type="float32"), 41.5, [0x4226, 0x0000]),
    (Encoding(type="float32", word_order="little"), 41.5, [0x0000, 0x4226]),
    (Encoding(type="int16", scale=0.01), -1.5, [0xFF6A]),
    (Encoding(type="uint16", scale=0.1, offset=-40), 20.0, [600]),
    (Encoding(type="int32"), -2, [0xFFFF, 0xFFFE]),
    (Encoding(type="int32", word_order="little"), 65536 + 7, [7, 1]),
    (Encoding(type="uint32"), 2 ** 32 - 1, [0xFFFF, 0xFFFF]),
    (Encoding(type="bool"), True, [1]),
])
def test_encodings_round_trip(encoding: Encoding, value: float, words: list[int]) -> None:
    assert encoding.encode(value) == (words, False)
    assert encoding.decode(words) == pytest.approx(value)


def test_values_a_type_cannot_hold_are_saturated() -> None:
    assert Encoding(type="int16").encode(40000) == ([0x7FFF], True)
    assert Encoding(type="uint16", scale=0.1).encode(-1.0) == ([0], True)
    assert Encoding(type="float32").encode(1e39) == ([0x7F7F, 0xFFFF], True)
    assert Encoding(type="int16").encode(math.nan) == ([0], True)
    assert math.isnan(Encoding(type="float32").decode(Encoding(type="float32").encode(math.nan)[0]))


# -- loading ---------------------------------------------------------------------------------------------------------
def test_the_pump_example_map_loads_and_fits_the_pump_project() -> None:
    regmap = load_map(ROOT / "examples" / "pump" / "modbus.yaml")
    specs = regmap.check(PUMP_PROJECT, mode="serve")
    assert set(specs) == {"pump.shutoff_head", "pump.curve", "pipe.static_head", "pipe.resistance", "pump.head",
                          "pipe.flow", "pump.flow", "pipe.head"}
    by_path = {e.path: e for e in regmap.entries}
    assert by_path["pipe.static_head"].encoding == Encoding(type="uint16", scale=0.01)
    assert by_path["pipe.static_head"].deadband == 0.05
    assert by_path["pump.head"].writable is False
    assert by_path["pipe.resistance"].may_write("127.0.0.1") and not by_path["pipe.resistance"].may_write("10.0.0.2")
    assert by_path["pump.curve"].may_write("10.0.0.2")
    assert regmap.stage_timeout == 2.0 and regmap.server.port == 5020
    assert regmap.server.idle_timeout == 60.0 and regmap.server.max_connections == 256  # the defaults


def test_a_full_map_with_every_table(tmp_path: Path) -> None:
    regmap = load_map(write(tmp_path, """
        word_order: little
        stage_timeout: 500 ms
        write: [127.0.0.1, 10.1.0.0/16]
        device: {host: plc.local, port: 1502, interval: 0.25, timeout: 2 s}
        server: {port: 1503, idle_timeout: 500 ms, max_connections: 3}
        units:
          2:
            coils:
              - {address: 3, path: valve.open}
            discrete_inputs:
              - {address: 0, path: valve.closed, type: bool}
          1:
            holding_registers:
              - {address: 10, path: pump.shutoff_head, type: float32, word_order: big}
              - {address: 12, path: pump.curve, type: int32, count: 2}
              - {address: 20, path: pipe.static_head, type: int16}
            input_registers: []
    """))
    assert regmap.stage_timeout == 0.5
    assert (regmap.server.host, regmap.server.port, regmap.server.idle_timeout, regmap.server.max_connections) == \
        ("127.0.0.1", 1503, 0.5, 3)
    assert (regmap.device.host, regmap.device.port, regmap.device.interval, regmap.device.timeout) == \
        ("plc.local", 1502, 0.25, 2.0)
    assert regmap.units == (1, 2)
    first, second, third = regmap.table(1, "holding_registers")
    assert first.encoding.word_order == "big" and second.encoding.word_order == "little"
    assert first.may_write("10.1.200.3") and not first.may_write("10.2.0.1")
    coil = regmap.table(2, "coils")[0]
    assert coil.encoding.type == "bool" and coil.writable and coil.span == "coil 3 of unit 2"
    assert not regmap.table(2, "discrete_inputs")[0].writable
    runs = plan_reads(regmap)
    assert [(r.unit, r.table, r.address, r.count) for r in runs] == [
        (1, "holding_registers", 10, 4), (1, "holding_registers", 20, 1), (2, "coils", 3, 1),
        (2, "discrete_inputs", 0, 1)]


@pytest.mark.parametrize(("text", "message"), [
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutoff_head, type: float32}
              - {address: 1, path: pump.curve, type: float32}
     """, "5: pump.curve: holding registers 1–2 of unit 1 overlap pump.shutoff_head (line 4, holding registers "
          "0–1 of unit 1)"),
    ("""
        units:
          1:
            input_registers:
              - {address: 4, path: pump.head, type: uint16}
              - {address: 3, path: pipe.flow, type: int32}
     """, "5: pipe.flow: input registers 3–4 of unit 1 overlap pump.head (line 4, input register 4 of unit 1)"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutoff_head, type: float32, count: 1}
     """, "4: pump.shutoff_head: a float32 takes 2 registers, not 1"),
    ("""
        units:
          1:
            coils:
              - {address: 0, path: valve.open, type: float32}
     """, "4: valve.open: coils hold one bit each; a float32 needs holding or input registers"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutoff_head, type: float64}
     """, "4: pump.shutoff_head: unknown type float64 (did you mean float32?); expected float32, int16, uint16, "
          "int32, uint32"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutoff_head}
     """, "4: pump.shutoff_head: missing required key type (float32, int16, uint16, int32, uint32)"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 65535, path: pump.shutoff_head, type: float32}
     """, "4: pump.shutoff_head: a float32 at 65535 runs past address 65535"),
    ("""
        units:
          1:
            input_registers:
              - {address: 0, path: pump.head, type: float32, writable: true}
     """, "4: pump.head: Modbus clients cannot write input registers; map a writable input to a holding register"),
    ("""
        units:
          0:
            coils: []
     """, "2: units: 0 is outside 1–247"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutoff_head, type: float32, scael: 2}
     """, "4: units.1.holding_registers[0]: unknown key scael (did you mean scale?); expected address, path, type, "
          "word_order, scale, offset, count, writable, write, deadband"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutoff_head, type: float32, word_order: middle}
     """, "4: pump.shutoff_head.word_order: expected big or little, got 'middle'"),
    ("""
        write: [localhost]
        units: {1: {coils: []}}
     """, "1: write: 'localhost' is not an IP address or network"),
    ("""
        stage_timeout: 3 m
        units: {1: {coils: []}}
     """, "1: stage_timeout: expected a duration such as 2 s or 500 ms, got '3 m'"),
    ("""
        server: {idle_timeout: 0}
        units: {1: {coils: []}}
     """, "1: server.idle_timeout: expected a positive duration such as 2 s or 500 ms, got '0'"),
    ("""
        server: {max_connections: 0}
        units: {1: {coils: []}}
     """, "1: server.max_connections: 0 is outside 1–10000"),
    ("""
        server: {max_clients: 5}
        units: {1: {coils: []}}
     """, "1: server: unknown key max_clients (did you mean max_connections?); expected host, port, idle_timeout, "
          "max_connections"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: shutoff_head, type: float32}
     """, "4: units.1.holding_registers[0].path: 'shutoff_head' is not model.parameter"),
    ("""
        units:
          1:
            holding_registers: [{address: 0, path: a.b, type: int16}
     """, "4: YAML syntax error: expected ',' or ']', but got '<stream end>'"),
])
def test_map_errors_name_the_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    assert error(tmp_path, text) == message


# -- checking against the project ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("text", "mode", "message"), [
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.shutof_head, type: float32}
     """, "serve", "4: pump.shutof_head: pump has no parameter shutof_head (did you mean shutoff_head?)"),
    ("""
        units:
          1:
            input_registers:
              - {address: 0, path: pmp.head, type: float32}
     """, "serve", "4: pmp.head: the project has no model pmp (did you mean pump?)"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.head, type: float32}
     """, "serve", "4: pump.head: an output of pump cannot be written; map it to an input register, or set "
                   "writable: false"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pipe.head, type: float32}
     """, "serve", "4: pipe.head: driven by a connection, so it cannot be written; map it to an input register, "
                   "or set writable: false"),
    ("""
        units:
          1:
            coils:
              - {address: 0, path: pump.curve}
     """, "serve", "4: pump.curve: coils hold booleans; pump.curve is real (map it to a register)"),
    ("""
        units:
          1:
            input_registers:
              - {address: 0, path: pump.head, type: float32}
     """, "poll", "4: pump.head: an output of pump; the poller pushes device values into free inputs"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.flow, type: float32}
     """, "poll", "4: pump.flow: driven by a connection; the poller pushes device values into free inputs"),
    ("""
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.curve, type: float32}
            input_registers:
              - {address: 0, path: pump.curve, type: float32}
     """, "poll", "6: pump.curve: mapped twice (first at line 4); the poller would push two values into it"),
])
def test_map_errors_against_the_project(tmp_path: Path, text: str, mode: str, message: str) -> None:
    assert error(tmp_path, text, mode=mode) == message


def test_read_only_entries_may_map_anything_readable(tmp_path: Path) -> None:
    regmap = load_map(write(tmp_path, """
        units:
          1:
            holding_registers:
              - {address: 0, path: pump.head, type: float32, writable: false}
              - {address: 2, path: pipe.head, type: float32, writable: false}
            input_registers:
              - {address: 0, path: pump.flow, type: uint16, scale: 0.1}
    """))
    assert set(regmap.check(PUMP_PROJECT, mode="serve")) == {"pump.head", "pipe.head", "pump.flow"}
