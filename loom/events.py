"""What a propagation tells as it runs, and what it changed: plain values, no protobuf.

The engine emits these; the solver service turns them into ``loom.v1`` messages
and the client SDK turns the messages back into these, so a Python caller sees
the same objects in-process and over the wire.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ._exceptions import LoomError


@dataclass(frozen=True, slots=True)
class Change:
    """One entry of a change set: a free input, its new value, and the unit the value is in ("" for its own)."""

    path: str
    value: Any
    unit: str = ""


@dataclass(frozen=True, slots=True)
class ValueChange:
    """One value that changed; ``old`` is None if the parameter had no value yet."""

    path: str
    old: Any
    new: Any
    unit: str = ""


@dataclass(frozen=True, slots=True)
class ModelStarted:
    model: str
    #: The loop sweep, from 1; 0 outside loops.
    iteration: int = 0


@dataclass(frozen=True, slots=True)
class ModelFinished:
    model: str
    seconds: float
    iteration: int = 0
    #: (path, new value, unit) of each output whose value changed.
    changed: tuple[tuple[str, Any, str], ...] = ()


@dataclass(frozen=True, slots=True)
class LoopIteration:
    models: tuple[str, ...]
    iteration: int
    residual: float
    relaxation: float = 1.0


@dataclass(frozen=True, slots=True)
class Committed:
    """The propagation ended well; for a dry run, ``revision`` is the one it was computed against."""

    revision: int
    dry_run: bool
    changes: tuple[ValueChange, ...]
    seconds: float
    evaluated_models: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Failed:
    """The propagation failed; nothing was committed."""

    error: LoomError


Event = ModelStarted | ModelFinished | LoopIteration | Committed | Failed


@dataclass(frozen=True)
class Outcome:
    """The result of a propagation: the revision (the base one for a dry run) and every change, sorted by path."""

    revision: int
    dry_run: bool
    changes: list[ValueChange]
    seconds: float
    evaluated: list[str]
    #: model -> (seconds, evaluations)
    timings: dict[str, tuple[float, int]] = field(default_factory=dict)
    #: e.g. "re-solve: cost 1 → 2"; what the journal recorded as the revision's message.
    message: str = ""
