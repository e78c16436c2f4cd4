"""Values: the Python form of every parameter value, and checking it against a spec.

A value is ``float``, ``int``, ``bool``, ``str`` (text and choices), a
``numpy.ndarray`` (arrays) or a :class:`Blob`, always in its parameter's unit.
Which given type a parameter of each type accepts is one table,
:data:`ACCEPTS`, used alike for change sets, model inputs and model replies.
Problems are returned as lines that start with the parameter's path and say
what is wrong in the parameter's unit, e.g.
``"glass.thickness: 20 mm is above the maximum 12 mm"``.  No protobuf here:
:mod:`loom.codec` carries values over the wire.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .types import Blob, ParameterSpec, ValueType
from .units import format_unit

_KIND = {
    ValueType.REAL: "real",
    ValueType.INTEGER: "integer",
    ValueType.BOOLEAN: "boolean",
    ValueType.TEXT: "text",
    ValueType.CHOICE: "choice",
    ValueType.ARRAY: "array",
    ValueType.BLOB: "blob",
}
_TYPE_OF_KIND = {v: k for k, v in _KIND.items()}


def _fmt(x: float, unit: str) -> str:
    u = format_unit(unit)
    return f"{x:g} {u}" if u else f"{x:g}"


#: For each parameter type, the types of value it accepts.  An integer is a real
#: number; a real is an integer when it is whole (``normalize`` checks); a
#: choice is given as its name's text.
ACCEPTS: dict[ValueType, frozenset[ValueType]] = {
    ValueType.REAL: frozenset({ValueType.REAL, ValueType.INTEGER}),
    ValueType.INTEGER: frozenset({ValueType.INTEGER, ValueType.REAL}),
    ValueType.BOOLEAN: frozenset({ValueType.BOOLEAN}),
    ValueType.TEXT: frozenset({ValueType.TEXT}),
    ValueType.CHOICE: frozenset({ValueType.CHOICE, ValueType.TEXT}),
    ValueType.ARRAY: frozenset({ValueType.ARRAY}),
    ValueType.BLOB: frozenset({ValueType.BLOB}),
}


def kind_word(t: ValueType | None) -> str:
    """``real``, ``integer`` ... as messages say it; ``no value`` for None."""
    return _KIND[t] if t is not None else "no value"


def type_of(value: Any) -> ValueType | None:
    """The type a Python value is of (text for any ``str``); None for what no parameter takes."""
    if isinstance(value, (bool, np.bool_)):
        return ValueType.BOOLEAN
    if isinstance(value, (int, np.integer)):
        return ValueType.INTEGER
    if isinstance(value, (float, np.floating)):
        return ValueType.REAL
    if isinstance(value, str):
        return ValueType.TEXT
    if isinstance(value, (Blob, bytes, bytearray)):
        return ValueType.BLOB
    if isinstance(value, np.ndarray):
        return ValueType.REAL if value.ndim == 0 and value.dtype.kind in "fiu" else ValueType.ARRAY
    if isinstance(value, (list, tuple)):
        return ValueType.ARRAY
    return None


def accepts(spec: ParameterSpec, given: ValueType | None) -> bool:
    """Whether a parameter of ``spec``'s type takes a value of type ``given``."""
    return given is not None and given in ACCEPTS[spec.type]


def normalize(spec: ParameterSpec, value: Any, given: ValueType | None = None) -> Any:
    """``value`` as the Python type of ``spec``; TypeError or ValueError if it cannot be.

    ``given`` is the type the value was sent as, when the sender said (the wire
    does); otherwise it is read off the Python value.
    """
    t = spec.type
    kind = type(value)
    if given is None and ((kind is float and t is ValueType.REAL) or (kind is str and t is ValueType.TEXT)):
        return value  # the common case, already in its Python type
    given = type_of(value) if given is None else given
    if not accepts(spec, given):
        got = kind_word(given) if given is not None else type(value).__name__
        raise TypeError(f"expected {_KIND[t]}, got {got}")
    if t is ValueType.REAL:
        return float(value)
    if t is ValueType.INTEGER:
        f = float(value)
        if not f.is_integer():
            raise ValueError(f"expected an integer, got {value!r}")
        return int(f)
    if t is ValueType.BOOLEAN:
        return bool(value)
    if t in (ValueType.TEXT, ValueType.CHOICE):
        return str(value)
    if t is ValueType.ARRAY:
        try:
            return np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"expected an array of numbers ({exc})") from None
    if isinstance(value, Blob):
        return value
    return Blob(spec.media_type or "application/octet-stream", bytes(value))


def check_value(spec: ParameterSpec, value: Any, *, path: str) -> list[str]:
    """Every problem of an already normalized ``value`` against ``spec``, one line each."""
    problems: list[str] = []
    t = spec.type
    if t in (ValueType.REAL, ValueType.INTEGER):
        x = float(value)
        if not math.isfinite(x):
            return [f"{path}: {x} is not a finite number"]
        if spec.minimum is not None and x < spec.minimum:
            problems.append(f"{path}: {_fmt(x, spec.unit)} is below the minimum {_fmt(spec.minimum, spec.unit)}")
        if spec.maximum is not None and x > spec.maximum:
            problems.append(f"{path}: {_fmt(x, spec.unit)} is above the maximum {_fmt(spec.maximum, spec.unit)}")
    elif t is ValueType.CHOICE:
        if value not in spec.choices:
            problems.append(f"{path}: {value!r} is not one of {', '.join(spec.choices)}")
    elif t is ValueType.ARRAY:
        arr = np.asarray(value)
        if spec.shape and (arr.ndim != len(spec.shape) or any(
                want != -1 and want != got for want, got in zip(spec.shape, arr.shape))):
            want = "x".join("any" if s == -1 else str(s) for s in spec.shape)
            got = "x".join(str(s) for s in arr.shape) or "scalar"
            problems.append(f"{path}: shape {got} does not match {want}")
        if arr.size and not np.isfinite(arr).all():
            problems.append(f"{path}: the array holds {'NaN' if np.isnan(arr).any() else 'infinity'}")
        elif arr.size:
            lo, hi = float(arr.min()), float(arr.max())
            if spec.minimum is not None and lo < spec.minimum:
                problems.append(f"{path}: element {_fmt(lo, spec.unit)} is below the minimum "
                                f"{_fmt(spec.minimum, spec.unit)}")
            if spec.maximum is not None and hi > spec.maximum:
                problems.append(f"{path}: element {_fmt(hi, spec.unit)} is above the maximum "
                                f"{_fmt(spec.maximum, spec.unit)}")
    return problems


def same(a: Any, b: Any) -> bool:
    """Whether two Python values are equal (arrays elementwise, with shape)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        return a.shape == b.shape and bool(np.array_equal(a, b))
    if type(a) is not type(b):
        return False
    return bool(a == b)


def describe(value: Any, unit: str = "") -> str:
    """A short human form for tables: "1.4", "812 mm", "array 5x2x2x3", "model/stl 2.1 kB"."""
    if isinstance(value, Blob):
        size = value.size_bytes
        human = f"{size / 1e6:.1f} MB" if size >= 1e6 else f"{size / 1e3:.1f} kB" if size >= 1e3 else f"{size} B"
        return f"{value.media_type} {human}"
    if isinstance(value, np.ndarray):
        if value.size <= 4:
            inner = ", ".join(f"{x:.6g}" for x in value.ravel())
            return f"[{inner}]" + (f" {format_unit(unit)}" if unit else "")
        return f"array {'x'.join(map(str, value.shape))}" + (f" {format_unit(unit)}" if unit else "")
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _fmt(value, unit)
    if isinstance(value, int):
        return f"{value} {format_unit(unit)}".strip()
    return str(value)
