"""The Modbus bridge: the model network meets the shop floor.

- :func:`load_map` reads a register map (YAML; docs/modbus.md) and
  :meth:`RegisterMap.check` checks it against the running project.
- :class:`BridgeServer` serves the project as a Modbus TCP server
  (``loom modbus serve MAP``).
- :class:`Poller` reads a Modbus TCP device and pushes its values into the
  project (``loom modbus poll MAP``).

Neither the map nor :class:`BridgeServer` (asyncio's own Modbus TCP, checked by
``_frame``) needs pymodbus; :class:`Poller` imports its client when first used,
so ``import loom.adapters.modbus`` stays light.
"""

from __future__ import annotations

from typing import Any

from ._codec import Encoding
from .map import DeviceSettings, Entry, RegisterMap, ServerSettings, load_map

__all__ = ["BridgeServer", "DeviceSettings", "Encoding", "Entry", "Poller", "RegisterMap", "ServerSettings",
           "load_map"]


def __getattr__(name: str) -> Any:
    if name == "BridgeServer":
        from .server import BridgeServer

        return BridgeServer
    if name == "Poller":
        from .poller import Poller

        return Poller
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
