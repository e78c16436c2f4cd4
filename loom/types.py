"""The types every layer of Loom stands on: value types, causality, blobs, specs, interfaces.

Plain Python, no protobuf and no gRPC: the engine, the journal and the models
use these; :mod:`loom.codec` translates them to and from the wire.  The numbers
of :class:`ValueType` and :class:`Causality` are those of ``loom.v1``.
"""

from __future__ import annotations

import enum
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


class ValueType(enum.IntEnum):
    """The type of a parameter; the numbers are those of ``loom.v1.ValueType``."""

    REAL = 1
    INTEGER = 2
    BOOLEAN = 3
    TEXT = 4
    CHOICE = 5
    ARRAY = 6
    BLOB = 7


class Causality(enum.IntEnum):
    """Input or output; the numbers are those of ``loom.v1.Causality``."""

    INPUT = 1
    OUTPUT = 2


@dataclass(frozen=True, slots=True)
class Blob:
    """Bytes with a media type: a mesh, a CAD file, a picture."""

    media_type: str
    data: bytes = b""
    #: The hash when only the hash travelled (data empty); computed otherwise.
    digest: str = ""
    size: int = -1

    @property
    def sha256(self) -> str:
        return self.digest or hashlib.sha256(self.data).hexdigest()

    @property
    def size_bytes(self) -> int:
        return self.size if self.size >= 0 else len(self.data)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Blob) and self.media_type == other.media_type and self.sha256 == other.sha256

    def __hash__(self) -> int:
        return hash((self.media_type, self.sha256))

    def __repr__(self) -> str:
        return f"Blob({self.media_type}, {self.size_bytes} bytes, sha256={self.sha256[:12]})"


@dataclass(frozen=True, slots=True)
class ParameterSpec:
    """The declaration of one parameter; mirrors ``loom.v1.ParameterSpec``."""

    name: str
    type: ValueType
    causality: Causality
    unit: str = ""
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] = ()
    #: For arrays: the required extent of each axis, -1 for any; () for any shape.
    shape: tuple[int, ...] = ()
    default: Any = None
    description: str = ""
    #: For blobs: the media type of the content.
    media_type: str = ""

    @property
    def is_input(self) -> bool:
        return self.causality is Causality.INPUT

    @property
    def is_numeric(self) -> bool:
        return self.type in (ValueType.REAL, ValueType.INTEGER, ValueType.ARRAY)


@dataclass(frozen=True)
class Interface:
    """A model's published interface; mirrors ``loom.v1.Interface``."""

    name: str
    version: str
    parameters: tuple[ParameterSpec, ...]
    #: output name -> the input names it depends on.
    dependencies: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        # Derived once: these are on the hot path of every model call.
        object.__setattr__(self, "_by_name", {p.name: p for p in self.parameters})
        object.__setattr__(self, "_inputs", tuple(p for p in self.parameters if p.causality is Causality.INPUT))
        object.__setattr__(self, "_outputs", tuple(p for p in self.parameters if p.causality is Causality.OUTPUT))
        object.__setattr__(self, "output_order", tuple(p.name for p in self._outputs))  # type: ignore[attr-defined]
        object.__setattr__(self, "output_names", frozenset(self.output_order))  # type: ignore[attr-defined]

    def __getitem__(self, name: str) -> ParameterSpec:
        return self._by_name[name]  # type: ignore[attr-defined]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name  # type: ignore[attr-defined]

    @property
    def inputs(self) -> tuple[ParameterSpec, ...]:
        return self._inputs  # type: ignore[attr-defined]

    @property
    def outputs(self) -> tuple[ParameterSpec, ...]:
        return self._outputs  # type: ignore[attr-defined]

    @property
    def fingerprint(self) -> str:
        """Lower-case hex SHA-256 of the interface in a canonical form: equal for equal interfaces, whichever
        host described it; the journal records it with every revision the model took part in."""
        cached = self.__dict__.get("_fingerprint")
        if cached is None:
            cached = hashlib.sha256(json.dumps(self.canonical(), sort_keys=True, separators=(",", ":"),
                                               default=_canonical_value).encode()).hexdigest()
            object.__setattr__(self, "_fingerprint", cached)
        return cached

    def canonical(self) -> dict[str, Any]:
        """The interface as plain JSON-able data (what :attr:`fingerprint` hashes)."""
        return {
            "name": self.name, "version": self.version, "description": self.description,
            "parameters": [{
                "name": p.name, "type": p.type.name, "causality": p.causality.name, "unit": p.unit,
                "minimum": p.minimum, "maximum": p.maximum, "choices": list(p.choices), "shape": list(p.shape),
                "default": p.default, "description": p.description, "media_type": p.media_type,
            } for p in self.parameters],
            "dependencies": {o: list(i) for o, i in sorted(self.dependencies.items())},
        }

    def depends_on(self, output: str) -> tuple[str, ...]:
        """The inputs ``output`` depends on; every input when the model did not say."""
        deps = self.dependencies.get(output)
        return deps if deps is not None else tuple(p.name for p in self.inputs)

    def outputs_affected_by(self, inputs: Sequence[str] | set[str]) -> set[str]:
        """The outputs that depend on any of ``inputs``."""
        changed = set(inputs)
        return {o.name for o in self.outputs if changed.intersection(self.depends_on(o.name))}


def _canonical_value(value: Any) -> Any:
    """Defaults that JSON does not know: arrays as nested lists, blobs by media type and hash."""
    if isinstance(value, Blob):
        return {"media_type": value.media_type, "sha256": value.sha256}
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return tolist()
    raise TypeError(f"cannot fingerprint a default of type {type(value).__name__}")
