"""The register map: which parameter sits at which Modbus address, and how.

A register map is YAML (docs/modbus.md is its reference)::

    word_order: big                 # of 32-bit values, unless an entry says otherwise
    stage_timeout: 2 s              # how long half of a 32-bit write waits for its other half
    write: [127.0.0.1]              # clients allowed to write (default: any)
    server: {host: 127.0.0.1, port: 5020, idle_timeout: 60 s, max_connections: 256}   # loom modbus serve
    device: {host: 127.0.0.1, port: 502, interval: 1 s}     # loom modbus poll
    units:
      1:
        holding_registers:
          - {address: 0, path: pump.shutoff_head, type: float32}
          - {address: 2, path: pipe.static_head, type: int16, scale: 0.01}
        input_registers:
          - {address: 0, path: pump.head, type: float32}
        coils: []
        discrete_inputs: []

It is read in two phases, and both raise :class:`loom.ProjectError` naming the
file and the line of the offending entry:

1. :func:`load_map` checks everything that needs no project: the YAML, the keys,
   unit ids, addresses, types and their sizes, and that no two entries of a
   table overlap.
2. :meth:`RegisterMap.check` checks the map against the running project
   (:meth:`loom.client.SolverClient.describe`): every parameter exists, its type
   fits the table, and what is written is a free input — for ``serve`` the
   writable entries, for ``poll`` every entry.
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
import yaml.nodes

from loom._exceptions import ProjectError
from loom._yaml import Entries, YamlReader, read_text
from loom._yaml import hint as _hint
from loom._yaml import line as _line
from loom import ParameterSpec, ValueType
from loom.paths import is_path, split_path
from loom.units import UnitError, conversion, parse_quantity

from ._codec import BOOL, DEFAULT_WORD_ORDER, FORMATS, WORD_ORDERS, Encoding

#: The four Modbus tables, as the map names them.
COILS = "coils"
DISCRETE_INPUTS = "discrete_inputs"
HOLDING_REGISTERS = "holding_registers"
INPUT_REGISTERS = "input_registers"
TABLES = (COILS, DISCRETE_INPUTS, HOLDING_REGISTERS, INPUT_REGISTERS)
BIT_TABLES = (COILS, DISCRETE_INPUTS)
#: Tables a Modbus client can write.
WRITABLE_TABLES = (COILS, HOLDING_REGISTERS)

#: Where ``loom modbus serve`` listens unless told otherwise.
DEFAULT_SERVER_HOST = "127.0.0.1"
DEFAULT_SERVER_PORT = 5020
#: The device ``loom modbus poll`` reads unless told otherwise.
DEFAULT_DEVICE_PORT = 502
#: Seconds between two polls of the device.
DEFAULT_INTERVAL = 1.0
#: Seconds a device may take to answer one request.
DEFAULT_TIMEOUT = 1.0
#: Seconds before the first reconnection attempt; doubled each time up to the maximum.
DEFAULT_BACKOFF = 0.5
DEFAULT_BACKOFF_MAX = 10.0
#: Seconds half of a 32-bit value waits for its other half.
DEFAULT_STAGE_TIMEOUT = 2.0
#: Seconds ``serve`` keeps a connection that sends no complete frame.
DEFAULT_IDLE_TIMEOUT = 60.0
#: Connections ``serve`` keeps open at once; it closes new ones beyond.
DEFAULT_MAX_CONNECTIONS = 256

_TOP_KEYS = ("word_order", "stage_timeout", "write", "server", "device", "units")
_SERVER_KEYS = ("host", "port", "idle_timeout", "max_connections")
_DEVICE_KEYS = ("host", "port", "interval", "timeout", "backoff", "backoff_max")
_ENTRY_KEYS = ("address", "path", "type", "word_order", "scale", "offset", "count", "writable", "write",
               "deadband")
_TABLE_WORDS = {COILS: "coils", DISCRETE_INPUTS: "discrete inputs", HOLDING_REGISTERS: "holding registers",
                INPUT_REGISTERS: "input registers"}
_ONE_WORDS = {COILS: "coil", DISCRETE_INPUTS: "discrete input", HOLDING_REGISTERS: "holding register",
              INPUT_REGISTERS: "input register"}

Network = ipaddress.IPv4Network | ipaddress.IPv6Network


@dataclass(frozen=True, slots=True, kw_only=True)
class Entry:
    """One parameter at one place: a unit, a table, a first address and an encoding."""

    path: str
    unit: int
    table: str
    address: int
    encoding: Encoding
    #: Whether a Modbus client may write it (holding registers and coils only).
    writable: bool
    #: The client networks allowed to write it; None for any client.
    write: tuple[Network, ...] | None
    #: ``poll``: the smallest change, in the parameter's unit, worth pushing.
    deadband: float
    line: int

    @property
    def size(self) -> int:
        """Registers (bits, in a bit table) the entry occupies."""
        return self.encoding.size

    @property
    def last(self) -> int:
        return self.address + self.size - 1

    @property
    def is_bit(self) -> bool:
        return self.table in BIT_TABLES

    @property
    def span(self) -> str:
        """"holding registers 0–1 of unit 1", "coil 4 of unit 2"."""
        if self.size == 1:
            return f"{_ONE_WORDS[self.table]} {self.address} of unit {self.unit}"
        return f"{_TABLE_WORDS[self.table]} {self.address}–{self.last} of unit {self.unit}"

    def may_write(self, host: str) -> bool:
        """Whether a client at ``host`` may write this entry."""
        if not self.writable:
            return False
        if self.write is None:
            return True
        try:
            address = ipaddress.ip_address(host)
        except ValueError:
            return False
        return any(address in net for net in self.write)


@dataclass(frozen=True, slots=True, kw_only=True)
class DeviceSettings:
    """The device ``loom modbus poll`` reads, and how."""

    host: str = ""
    port: int = DEFAULT_DEVICE_PORT
    interval: float = DEFAULT_INTERVAL
    timeout: float = DEFAULT_TIMEOUT
    backoff: float = DEFAULT_BACKOFF
    backoff_max: float = DEFAULT_BACKOFF_MAX


@dataclass(frozen=True, slots=True, kw_only=True)
class ServerSettings:
    """Where ``loom modbus serve`` listens, and for how many clients."""

    host: str = DEFAULT_SERVER_HOST
    port: int = DEFAULT_SERVER_PORT
    idle_timeout: float = DEFAULT_IDLE_TIMEOUT
    max_connections: int = DEFAULT_MAX_CONNECTIONS


@dataclass(frozen=True)
class RegisterMap:
    """A loaded register map; :meth:`check` it against the project before use."""

    file: str
    entries: tuple[Entry, ...]
    stage_timeout: float = DEFAULT_STAGE_TIMEOUT
    server: ServerSettings = ServerSettings()
    device: DeviceSettings = DeviceSettings()

    @property
    def units(self) -> tuple[int, ...]:
        return tuple(sorted({e.unit for e in self.entries}))

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(e.path for e in self.entries))

    def table(self, unit: int, table: str) -> list[Entry]:
        """The entries of one table of one unit, by address."""
        return sorted((e for e in self.entries if e.unit == unit and e.table == table), key=lambda e: e.address)

    def check(self, project: Any, *, mode: Literal["serve", "poll"]) -> dict[str, ParameterSpec]:
        """Check the map against a project (a :class:`loom.client.ProjectInfo`); {path: spec}.

        ``serve``: writable entries must be free inputs.  ``poll``: every entry
        is pushed into the project, so every entry must be a free input, once.
        Raises ProjectError(file, line, what) on the first problem.
        """
        free = set(project.free_inputs)
        specs: dict[str, ParameterSpec] = {}
        seen: dict[str, Entry] = {}
        for e in self.entries:
            spec = self._lookup(e, project.models)
            model = split_path(e.path).model
            if e.is_bit and spec.type is not ValueType.BOOLEAN:
                raise self._error(e, f"{_TABLE_WORDS[e.table]} hold booleans; {e.path} is "
                                     f"{spec.type.name.lower()} (map it to a register)")
            if not e.is_bit and spec.type not in (ValueType.REAL, ValueType.INTEGER):
                hint = " (map it to a coil or a discrete input)" if spec.type is ValueType.BOOLEAN else ""
                raise self._error(e, f"registers hold numbers; {e.path} is {spec.type.name.lower()}{hint}")
            if mode == "serve" and e.writable:
                other = "an input register" if e.table == HOLDING_REGISTERS else "a discrete input"
                if not spec.is_input:
                    raise self._error(e, f"an output of {model} cannot be written; map it to {other}, "
                                         "or set writable: false")
                if e.path not in free:
                    raise self._error(e, f"driven by a connection, so it cannot be written; map it to {other}, "
                                         "or set writable: false")
            if mode == "poll":
                if not spec.is_input:
                    raise self._error(e, f"an output of {model}; the poller pushes device values into free inputs")
                if e.path not in free:
                    raise self._error(e, "driven by a connection; the poller pushes device values into free inputs")
                if e.path in seen:
                    raise self._error(e, f"mapped twice (first at line {seen[e.path].line}); the poller would "
                                         "push two values into it")
                seen[e.path] = e
            specs[e.path] = spec
        return specs

    def _lookup(self, e: Entry, models: Mapping[str, Any]) -> ParameterSpec:
        model, param = split_path(e.path)
        if model not in models:
            raise self._error(e, f"the project has no model {model}{_hint(model, models)}")
        interface = models[model]
        if param not in interface:
            names = [p.name for p in interface.parameters]
            raise self._error(e, f"{model} has no parameter {param}{_hint(param, names)}")
        return interface[param]

    def _error(self, e: Entry, what: str) -> ProjectError:
        return ProjectError(self.file, e.line, f"{e.path}: {what}")


# -- phase 1: load -----------------------------------------------------------------------------------------------
def load_map(path: str | Path) -> RegisterMap:
    """Read and check a register map file; ProjectError(file, line, what) on the first problem."""
    return _Loader(str(path)).load(read_text(path, "register map"))


_Entries = Entries


class _Loader(YamlReader):
    """Phase 1, over the composed YAML node tree (which keeps line numbers)."""

    def load(self, text: str) -> RegisterMap:
        root = self.compose(text, "register map")
        top = self.mapping(root, "", _TOP_KEYS, required=("units",))
        word_order = self.word_order(top["word_order"][1], "word_order") if "word_order" in top \
            else DEFAULT_WORD_ORDER
        stage_timeout = self.seconds(top["stage_timeout"][1], "stage_timeout") if "stage_timeout" in top \
            else DEFAULT_STAGE_TIMEOUT
        write = self.networks(top["write"][1], "write") if "write" in top else None
        server = self.server(top["server"][1]) if "server" in top else ServerSettings()
        device = self.device(top["device"][1]) if "device" in top else DeviceSettings()
        entries = self.units(top["units"][1], word_order, write)
        return RegisterMap(self.file, tuple(entries), stage_timeout, server, device)

    # -- helpers ----------------------------------------------------------------------------------------------------
    def integer(self, node: yaml.nodes.Node, where: str, low: int, high: int) -> int:
        value = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(node, f"{where}: expected a whole number, got {self.describe(node)}")
        if not low <= value <= high:
            raise self.error(node, f"{where}: {value} is outside {low}–{high}")
        return value

    def number(self, node: yaml.nodes.Node, where: str) -> float:
        value = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                value = None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.error(node, f"{where}: expected a number, got {self.describe(node)}")
        return float(value)

    def boolean(self, node: yaml.nodes.Node, where: str) -> bool:
        value = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if not isinstance(value, bool):
            raise self.error(node, f"{where}: expected true or false, got {self.describe(node)}")
        return value

    def seconds(self, node: yaml.nodes.Node, where: str) -> float:
        """A positive duration: a number of seconds, or a quantity such as "500 ms"."""
        value = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if isinstance(value, str):
            try:
                magnitude, unit = parse_quantity(value)
                value = magnitude if not unit else conversion(unit, "s").apply(magnitude)
            except UnitError:
                raise self.error(node, f"{where}: expected a duration such as 2 s or 500 ms, "
                                       f"got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 \
                or not math.isfinite(value):
            raise self.error(node, f"{where}: expected a positive duration such as 2 s or 500 ms, "
                                   f"got {self.describe(node)}")
        return float(value)

    def word_order(self, node: yaml.nodes.Node, where: str) -> str:
        value = self.text(node, where)
        if value not in WORD_ORDERS:
            raise self.error(node, f"{where}: expected {' or '.join(WORD_ORDERS)}, got {value!r}")
        return value

    def networks(self, node: yaml.nodes.Node, where: str) -> tuple[Network, ...]:
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, f"{where}: expected a list of client addresses, got {self.describe(node)}")
        nets = []
        for item in node.value:
            text = self.text(item, where)
            try:
                nets.append(ipaddress.ip_network(text, strict=False))
            except ValueError:
                raise self.error(item, f"{where}: {text!r} is not an IP address or network") from None
        return tuple(nets)

    # -- sections ---------------------------------------------------------------------------------------------------
    def server(self, node: yaml.nodes.Node) -> ServerSettings:
        keys = self.mapping(node, "server", _SERVER_KEYS)
        got: dict[str, Any] = {}
        if "host" in keys:
            got["host"] = self.text(keys["host"][1], "server.host")
        if "port" in keys:
            got["port"] = self.integer(keys["port"][1], "server.port", 0, 65535)
        if "idle_timeout" in keys:
            got["idle_timeout"] = self.seconds(keys["idle_timeout"][1], "server.idle_timeout")
        if "max_connections" in keys:
            got["max_connections"] = self.integer(keys["max_connections"][1], "server.max_connections", 1, 10000)
        return ServerSettings(**got)

    def device(self, node: yaml.nodes.Node) -> DeviceSettings:
        keys = self.mapping(node, "device", _DEVICE_KEYS)
        got: dict[str, Any] = {}
        if "host" in keys:
            got["host"] = self.text(keys["host"][1], "device.host")
        if "port" in keys:
            got["port"] = self.integer(keys["port"][1], "device.port", 1, 65535)
        for name in ("interval", "timeout", "backoff", "backoff_max"):
            if name in keys:
                got[name] = self.seconds(keys[name][1], f"device.{name}")
        return DeviceSettings(**got)

    def units(self, node: yaml.nodes.Node, word_order: str, write: tuple[Network, ...] | None) -> list[Entry]:
        if not isinstance(node, yaml.MappingNode) or not node.value:
            raise self.error(node, "units: expected a mapping of unit ids (1–247) to tables, "
                                   f"got {self.describe(node)}")
        entries: list[Entry] = []
        seen: dict[int, int] = {}
        for key, value in node.value:
            unit = self.integer(key, "units", 1, 247)
            if unit in seen:
                raise self.error(key, f"units: unit {unit} appears twice (first at line {seen[unit]})")
            seen[unit] = _line(key)
            tables = self.mapping(value, f"units.{unit}", TABLES)
            for table, (_, items) in tables.items():
                entries.extend(self.table(items, unit, table, word_order, write))
        return entries

    def table(self, node: yaml.nodes.Node, unit: int, table: str, word_order: str,
              write: tuple[Network, ...] | None) -> list[Entry]:
        where = f"units.{unit}.{table}"
        if node.tag == "tag:yaml.org,2002:null":
            return []
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, f"{where}: expected a list of entries, got {self.describe(node)}")
        entries = [self.entry(item, f"{where}[{i}]", unit, table, word_order, write)
                   for i, item in enumerate(node.value)]
        placed = sorted(entries, key=lambda e: (e.address, e.line))
        for before, after in zip(placed, placed[1:]):
            if after.address <= before.last:
                first, second = sorted((before, after), key=lambda e: e.line)
                raise self.error(second.line, f"{second.path}: {second.span} overlap{'s' if second.size == 1 else ''} "
                                              f"{first.path} (line {first.line}, {first.span})")
        return entries

    def entry(self, node: yaml.nodes.Node, where: str, unit: int, table: str, word_order: str,
              write: tuple[Network, ...] | None) -> Entry:
        keys = self.mapping(node, where, _ENTRY_KEYS, required=("path", "address"))
        path = self.text(keys["path"][1], f"{where}.path")
        if not is_path(path):
            raise self.error(keys["path"][1], f"{where}.path: {path!r} is not model.parameter")
        is_bit = table in BIT_TABLES
        if "type" in keys:
            kind = self.text(keys["type"][1], f"{path}.type")
            known = (BOOL,) if is_bit else tuple(FORMATS)
            if kind not in known:
                if is_bit and kind in FORMATS:
                    raise self.error(keys["type"][1], f"{path}: {_TABLE_WORDS[table]} hold one bit each; "
                                                      f"a {kind} needs holding or input registers")
                if not is_bit and kind == BOOL:
                    raise self.error(keys["type"][1], f"{path}: a bool goes in a coil or a discrete input, "
                                                      "not in registers")
                raise self.error(keys["type"][1], f"{path}: unknown type {kind}{_hint(kind, known)}; "
                                                  f"expected {', '.join(known)}")
        elif is_bit:
            kind = BOOL
        else:
            raise self.error(node, f"{path}: missing required key type ({', '.join(FORMATS)})")
        order = self.word_order(keys["word_order"][1], f"{path}.word_order") if "word_order" in keys else word_order
        scale = self.number(keys["scale"][1], f"{path}.scale") if "scale" in keys else 1.0
        if scale == 0:
            raise self.error(keys["scale"][1], f"{path}.scale: must not be 0")
        offset = self.number(keys["offset"][1], f"{path}.offset") if "offset" in keys else 0.0
        if is_bit:
            for name in ("word_order", "scale", "offset"):
                if name in keys:
                    raise self.error(keys[name][0], f"{path}: {name} does not apply to a bit")
        encoding = Encoding(type=kind, word_order=order, scale=scale, offset=offset)
        address_node = keys["address"][1]
        address = self.integer(address_node, f"{path}.address", 0, 65535)
        if address + encoding.size - 1 > 65535:
            raise self.error(address_node, f"{path}: a {kind} at {address} runs past address 65535")
        if "count" in keys:
            count = self.integer(keys["count"][1], f"{path}.count", 1, 65536)
            if count != encoding.size:
                noun = "register" if encoding.size == 1 else "registers"
                raise self.error(keys["count"][1], f"{path}: a {kind} takes {encoding.size} {noun}, not {count}")
        default_writable = table in WRITABLE_TABLES
        writable = self.boolean(keys["writable"][1], f"{path}.writable") if "writable" in keys else default_writable
        if writable and table not in WRITABLE_TABLES:
            raise self.error(keys["writable"][1], f"{path}: Modbus clients cannot write {_TABLE_WORDS[table]}; "
                                                  f"map a writable input to {'a coil' if is_bit else 'a holding register'}")
        allowed = self.networks(keys["write"][1], f"{path}.write") if "write" in keys else write
        if "write" in keys and not writable:
            raise self.error(keys["write"][0], f"{path}: write lists clients of an entry that is not writable")
        deadband = 0.0
        if "deadband" in keys:
            deadband = self.number(keys["deadband"][1], f"{path}.deadband")
            if deadband < 0:
                raise self.error(keys["deadband"][1], f"{path}.deadband: must not be negative")
        return Entry(path=path, unit=unit, table=table, address=address, encoding=encoding, writable=writable,
                     write=allowed if writable else None, deadband=deadband, line=_line(node))
