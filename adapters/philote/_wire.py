"""Philote's wire format: the generated contract, chunked arrays and discrete values.

The contract's Python code (``data_pb2``, ``disciplines_pb2``, ``disciplines_pb2_grpc``
beside this file) is generated from the descriptors in philote-mdo's sdist
(scripts/gen_proto.py): by ``make setup`` in a checkout, by the build in a wheel
(setup.py); it is build output, not in the tree.

A continuous variable travels as ``Array`` messages, each a chunk of the flattened
values with ``start`` and ``end`` its first and *last* index (Philote's convention:
``end`` is inclusive); a discrete one as a ``DiscreteVariable`` holding a
``google.protobuf.Value``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from loom._exceptions import LoomError

try:
    from . import data_pb2, disciplines_pb2, disciplines_pb2_grpc  # noqa: F401
except ImportError as exc:  # pragma: no cover - a checkout without `make setup`, a wheel built without the sdist
    raise ImportError("Philote's contract is not generated: in a checkout, run `make setup`; a wheel must be built "
                      "with philote-mdo's sdist at hand (LOOM_PHILOTE_SDIST=philote_mdo-0.8.0.tar.gz, setup.py): "
                      f"{exc}") from exc

from google.protobuf import struct_pb2

#: Doubles in one Array message unless the peer asks otherwise (SetStreamOptions); philote-mdo's default.
DEFAULT_CHUNK = 1000
#: The largest chunk a peer may ask for: a message of 8 MB of doubles stays under gRPC's usual limits.
MAX_CHUNK = 1 << 20


class WireError(LoomError):
    """A Philote message that does not fit the variables declared."""

    reason = "INVALID_ARGUMENT"


def chunks(name: str, kind: int, values: np.ndarray, size: int, subname: str = "") -> Iterator[Any]:
    """``values`` (flattened) as VariableMessages of at most ``size`` doubles each."""
    flat = np.asarray(values, dtype=float).ravel()
    for start in range(0, max(flat.size, 1), size):
        part = flat[start:start + size]
        yield data_pb2.VariableMessage(continuous=data_pb2.Array(
            name=name, subname=subname, type=kind, start=start, end=start + part.size - 1, data=part))


class Assembler:
    """Flattened arrays of known sizes filled from chunks; every index checked, so bad input costs linear work."""

    def __init__(self, sizes: dict[str, int], what: str) -> None:
        self.arrays = {name: np.zeros(size) for name, size in sizes.items()}
        self.seen = {name: np.zeros(size, dtype=bool) for name, size in sizes.items()}
        self.what = what

    def add(self, name: str, start: int, end: int, data: Iterable[float]) -> None:
        if name not in self.arrays:
            known = ", ".join(sorted(self.arrays)) or "none"
            raise WireError(f"{self.what} {name!r} is not declared (declared: {known})")
        target = self.arrays[name]
        values = np.asarray(data, dtype=float)
        if not values.size:
            raise WireError(f"{self.what} {name}: an empty chunk")
        if start < 0 or end < start or end >= target.size or end - start + 1 != values.size:
            raise WireError(f"{self.what} {name}: chunk [{start}, {end}] with {values.size} values does not fit "
                            f"its {target.size} values")
        target[start:end + 1] = values
        self.seen[name][start:end + 1] = True

    def sent(self) -> list[str]:
        """The variables of which some value arrived."""
        return [name for name, seen in self.seen.items() if seen.any()]

    def incomplete(self) -> list[str]:
        """The variables of which some values arrived, but not all."""
        return [name for name, seen in self.seen.items() if seen.any() and not seen.all()]


def to_value(value: Any) -> struct_pb2.Value:
    """A discrete value (bool, int, float, str) as a google.protobuf.Value."""
    out = struct_pb2.Value()
    if isinstance(value, (bool, np.bool_)):
        out.bool_value = bool(value)
    elif isinstance(value, (int, float, np.integer, np.floating)):
        out.number_value = float(value)
    elif isinstance(value, str):
        out.string_value = value
    elif value is None:
        out.null_value = struct_pb2.NULL_VALUE
    else:
        raise WireError(f"cannot send a {type(value).__name__} as a Philote discrete value")
    return out


def from_value(value: struct_pb2.Value) -> Any:
    """A google.protobuf.Value as plain Python (None for null, no list or struct)."""
    kind = value.WhichOneof("kind")
    if kind in (None, "null_value"):
        return None
    if kind == "bool_value":
        return value.bool_value
    if kind == "number_value":
        return value.number_value
    if kind == "string_value":
        return value.string_value
    raise WireError(f"a Philote discrete value of kind {kind} has no Loom equivalent")
