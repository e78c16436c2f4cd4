"""Units, by pint.

Loom never builds quantities on the hot path.  A connection's conversion is an
affine map ``target = source * scale + offset`` worked out once, when the
project loads (:func:`conversion`); a change set's entries are converted once,
when they are validated.  pint is used because its unit grammar and
definitions (including offset units such as degC) are what engineers already
write; see docs/decisions.md.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import pint

from ._exceptions import LoomError

#: The one registry of the process.  Currencies are dimensions of their own;
#: exchange rates are a model's business, not the unit system's.
registry = pint.UnitRegistry(autoconvert_offset_to_baseunit=True)
registry.define("EUR = [currency]")
registry.define("USD = [currency_usd]")


class UnitError(LoomError):
    """A unit that does not parse, or two units that cannot be converted."""

    reason = "UNIT_INVALID"


@dataclass(frozen=True, slots=True)
class Conversion:
    """``target = source * scale + offset``."""

    scale: float = 1.0
    offset: float = 0.0

    @property
    def is_identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0

    def apply(self, value):  # float or numpy array
        if self.is_identity:
            return value
        return value * self.scale + self.offset


IDENTITY = Conversion()


@functools.lru_cache(maxsize=None)
def parse_unit(unit: str) -> pint.Unit:
    """The pint unit of ``unit`` ("" is dimensionless); UnitError if it does not parse."""
    if not unit.strip():
        return registry.dimensionless
    try:
        return registry.Unit(unit)
    except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError, AttributeError,
            TypeError, ValueError, AssertionError) as exc:
        raise UnitError(f"unknown unit {unit!r}") from exc


def check_unit(unit: str) -> None:
    """Raise UnitError unless ``unit`` parses."""
    parse_unit(unit)


def dimensionality(unit: str) -> str:
    """A readable dimensionality, e.g. "[length]" or "dimensionless"."""
    dims = parse_unit(unit).dimensionality
    return str(dims) if dims else "dimensionless"


@functools.lru_cache(maxsize=None)
def conversion(source_unit: str, target_unit: str) -> Conversion:
    """The affine map from ``source_unit`` to ``target_unit``; UnitError if incompatible."""
    src, dst = parse_unit(source_unit), parse_unit(target_unit)
    if src == dst:
        return IDENTITY
    if src.dimensionality != dst.dimensionality:
        raise UnitError(
            f"cannot convert {source_unit or 'dimensionless'} ({dimensionality(source_unit)}) "
            f"to {target_unit or 'dimensionless'} ({dimensionality(target_unit)})"
        )
    q0 = registry.Quantity(0.0, src).to(dst).magnitude
    q1 = registry.Quantity(1.0, src).to(dst).magnitude
    scale, offset = q1 - q0, q0
    if math.isclose(scale, 1.0, rel_tol=0, abs_tol=1e-15) and offset == 0.0:
        return IDENTITY
    return Conversion(scale, offset)


def compatible(a: str, b: str) -> bool:
    """Whether values in unit ``a`` convert to unit ``b``."""
    try:
        conversion(a, b)
    except UnitError:
        return False
    return True


_NUMBER = re.compile(r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*")


def parse_quantity(text: str) -> tuple[float, str]:
    """Split "4.5 mm" into (4.5, "mm"); a bare number has unit "".

    UnitError if malformed: "unknown unit 'mmm'" when a number is followed by
    something that is not a unit, "cannot read ... as a quantity" otherwise.
    """
    text = text.strip()
    number = _NUMBER.match(text)
    if number and number.end() < len(text) and not text[number.end():].startswith(("*", "/", "e", "E")):
        parse_unit(text[number.end():])  # names the unit that is wrong
    try:
        q = registry.Quantity(text)
    except Exception as exc:  # pint raises a zoo of types for malformed text
        raise UnitError(f"cannot read {text!r} as a quantity") from exc
    if not isinstance(q, registry.Quantity):
        return float(q), ""
    unit = "" if q.unitless else f"{q.units:~}"
    return float(q.magnitude), unit


def format_unit(unit: str) -> str:
    """A short form for tables: "millimeter" -> "mm"."""
    if not unit:
        return ""
    try:
        return f"{parse_unit(unit):~}"
    except UnitError:
        return unit
