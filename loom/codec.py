"""The wire codec: Loom's Python values, specs and interfaces as ``loom.v1`` messages and back.

The value layer (:mod:`loom.types`, :mod:`loom.values`) knows nothing of
protobuf; this module is where the two meet, used only by the clients
(:mod:`loom.client`) and the services.  The engine never sees a message.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ._exceptions import DeclarationError
from google.protobuf import duration_pb2

from .types import Blob, Causality, Interface, ParameterSpec, ValueType
from .v1 import parameter_pb2 as pb

_TYPE_OF_KIND = {
    "real": ValueType.REAL, "integer": ValueType.INTEGER, "boolean": ValueType.BOOLEAN, "text": ValueType.TEXT,
    "choice": ValueType.CHOICE, "array": ValueType.ARRAY, "blob": ValueType.BLOB,
}

_VALUE_TYPES = {int(t) for t in ValueType}
#: The most axes of an array read off the wire (numpy's own limit is 64).
MAX_AXES = 32
_CAUSALITIES = {int(c) for c in Causality}


def to_proto(value: Any, type: ValueType | None = None, *, blob_data: bool = True) -> pb.Value:
    """A ``loom.v1.Value`` for a Python value; ``type`` tells text from choice."""
    if type is ValueType.CHOICE:
        return pb.Value(choice=value)
    if isinstance(value, Blob):
        return pb.Value(blob=pb.Blob(media_type=value.media_type, data=value.data if blob_data else b"",
                                     sha256=value.sha256, size_bytes=value.size_bytes))
    if isinstance(value, (bool, np.bool_)):
        return pb.Value(boolean=bool(value))
    if isinstance(value, (int, np.integer)) and type is not ValueType.REAL:
        return pb.Value(integer=int(value))
    if isinstance(value, str):
        return pb.Value(text=value)
    if isinstance(value, np.ndarray) or type is ValueType.ARRAY:
        arr = np.asarray(value, dtype=float)
        return pb.Value(array=pb.RealArray(shape=list(arr.shape), data=arr.ravel().tolist()))
    return pb.Value(real=float(value))


def from_proto(value: pb.Value) -> Any:
    """The Python value of a ``loom.v1.Value``; None if no kind is set.

    The Python type says which kind was sent (``str`` for text and choices), so
    the value layer's checks work on the result alone.
    """
    kind = value.WhichOneof("kind")
    if kind is None:
        return None
    if kind == "array":
        shape = tuple(value.array.shape)
        data = np.array(value.array.data, dtype=float)
        # A foreign sender's mistake (a shape that does not hold the data, more axes than numpy takes): keep the
        # data flat for the checks to name.  The product is Python's: numpy's would wrap around.
        if len(shape) > MAX_AXES or math.prod(shape) != data.size:
            return data
        try:
            return data.reshape(shape)
        except ValueError:  # axes whose product overflows numpy's sizes though the array is empty
            return data
    if kind == "blob":
        b = value.blob
        return Blob(b.media_type, bytes(b.data), digest=b.sha256, size=b.size_bytes if b.sha256 else -1)
    return getattr(value, kind)


def kind_of(value: pb.Value) -> ValueType | None:
    """The ValueType a wire value carries."""
    kind = value.WhichOneof("kind")
    return _TYPE_OF_KIND.get(kind) if kind else None


def duration(seconds: float) -> duration_pb2.Duration:
    """A ``google.protobuf.Duration`` of ``seconds``, to the nanosecond."""
    d = duration_pb2.Duration()
    d.FromNanoseconds(round(seconds * 1e9))
    return d


def seconds(d: duration_pb2.Duration) -> float:
    """The seconds a ``google.protobuf.Duration`` stands for."""
    return d.ToNanoseconds() / 1e9


def decode_values(values: Mapping[str, pb.Value]) -> dict[str, Any]:
    """Wire values to Python values, by name; the value layer checks them against their specs."""
    return {name: from_proto(v) for name, v in values.items()}


def encode_values(interface: Interface, values: Mapping[str, Any], *, blob_data: bool = True) -> dict[str, pb.Value]:
    return {name: to_proto(v, interface[name].type if name in interface else None, blob_data=blob_data)
            for name, v in values.items()}


def spec_to_proto(spec: ParameterSpec) -> pb.ParameterSpec:
    msg = pb.ParameterSpec(
        name=spec.name, type=int(spec.type), unit=spec.unit, choices=list(spec.choices), shape=list(spec.shape),
        causality=int(spec.causality), description=spec.description, media_type=spec.media_type,
    )
    if spec.minimum is not None:
        msg.minimum = spec.minimum
    if spec.maximum is not None:
        msg.maximum = spec.maximum
    if spec.default is not None:
        msg.default.CopyFrom(to_proto(spec.default, spec.type))
    return msg


def spec_from_proto(msg: pb.ParameterSpec, *, who: str = "") -> ParameterSpec:
    """The spec a message declares; DeclarationError naming the parameter if its type or causality is unset."""
    where = f"{who}.{msg.name}" if who else msg.name
    if msg.type not in _VALUE_TYPES:
        raise DeclarationError(f"{where}: the interface declares no valid type ({msg.type})")
    if msg.causality not in _CAUSALITIES:
        raise DeclarationError(f"{where}: the interface declares neither input nor output ({msg.causality})")
    default = from_proto(msg.default) if msg.HasField("default") else None
    return ParameterSpec(
        name=msg.name, type=ValueType(msg.type), causality=Causality(msg.causality), unit=msg.unit,
        minimum=msg.minimum if msg.HasField("minimum") else None,
        maximum=msg.maximum if msg.HasField("maximum") else None,
        choices=tuple(msg.choices), shape=tuple(msg.shape), default=default,
        description=msg.description, media_type=msg.media_type,
    )


def interface_to_proto(interface: Interface) -> pb.Interface:
    return pb.Interface(
        name=interface.name, version=interface.version, description=interface.description,
        parameters=[spec_to_proto(p) for p in interface.parameters],
        dependencies=[pb.Dependency(output=o, inputs=list(i)) for o, i in interface.dependencies.items()],
    )


def interface_from_proto(msg: pb.Interface, *, who: str = "") -> Interface:
    return Interface(
        name=msg.name, version=msg.version, description=msg.description,
        parameters=tuple(spec_from_proto(p, who=who) for p in msg.parameters),
        dependencies={d.output: tuple(d.inputs) for d in msg.dependencies},
    )
