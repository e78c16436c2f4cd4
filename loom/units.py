"""Units, by pint.

Loom never builds quantities on the hot path.  A connection's conversion is an
affine map ``target = source * scale + offset`` worked out once, when the
project loads (:func:`conversion`); a change set's entries are converted once,
when they are validated.  pint is used because its unit grammar and
definitions (including offset units such as degC) are what engineers already
write; see docs/decisions.md.

pint evaluates what it parses with Python numbers: ``m**9**9**9`` would compute
a number of 370 million digits, and its parser is quadratic in the length of
the text.  So every unit and quantity text is checked first (:func:`check_text`):
at most :data:`MAX_UNIT_LENGTH` characters, and every exponent a number no
larger than :data:`MAX_EXPONENT`.  The caches of parsed units, Loom's and
pint's own, hold at most :data:`CACHE_SIZE` entries each.
"""

from __future__ import annotations

import functools
import math
import operator
import re
import threading
from dataclasses import dataclass

import pint
from pint import pint_eval
from pint.util import string_preprocessor

from ._exceptions import LoomError

#: The one registry of the process.  Currencies are dimensions of their own;
#: exchange rates are a model's business, not the unit system's.
registry = pint.UnitRegistry(autoconvert_offset_to_baseunit=True)
registry.define("EUR = [currency]")
registry.define("USD = [currency_usd]")

#: The longest unit or quantity text read, in characters ("kg * m ** 2 / s ** 3" is 20).
MAX_UNIT_LENGTH = 256
#: The largest exponent, in absolute value, of a power in a unit or quantity text.
MAX_EXPONENT = 64
#: Entries each cache of parsed units and conversions holds, beyond pint's own definitions.
CACHE_SIZE = 1024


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


def _shown(text: str) -> str:
    """``text`` quoted for a message, cut to 40 characters."""
    return repr(text) if len(text) <= 40 else repr(text[:40]) + "..."


def _number(x: float) -> str:
    """A number for a message: whole numbers in full (387420489), others short (1e+60)."""
    return str(int(x)) if math.isfinite(x) and x.is_integer() and abs(x) < 1e15 else f"{x:g}"


def check_text(text: str, what: str = "unit") -> None:
    """UnitError unless ``text`` is short enough and its exponents small enough for pint to read.

    ``what`` ("unit", "quantity") starts the message:
    ``unit 'm**9**9**9': exponent 387420489 is larger than 64``.
    """
    if len(text) > MAX_UNIT_LENGTH:
        raise UnitError(f"{what} {_shown(text)} is {len(text)} characters long, more than {MAX_UNIT_LENGTH}")
    try:
        tree = pint_eval.build_eval_tree(pint_eval.tokenizer(string_preprocessor(text)))
    except Exception as exc:  # noqa: BLE001 - tokenize and pint raise many types for malformed text
        raise UnitError(f"{what} {_shown(text)} does not parse") from exc
    _measure(tree, text, what)


_ARITHMETIC = {"*": operator.mul, "": operator.mul, "/": operator.truediv, "//": operator.floordiv,
               "%": operator.mod, "+": operator.add, "-": operator.sub}


def _measure(node: pint_eval.EvalTreeNode, text: str, what: str) -> float | None:
    """The float value of a numeric sub-tree (None if it names a unit), checking every power on the way.

    Exponents are evaluated from the innermost outwards, so ``m**9**9**9`` stops at ``9**9``.
    """
    if node.right is not None:  # a binary operator, or implicit multiplication
        left = _measure(node.left, text, what)
        right = _measure(node.right, text, what)
        op = node.operator.string if node.operator else ""
        if op in ("**", "^"):
            if right is None:
                raise UnitError(f"{what} {_shown(text)}: an exponent must be a number")
            if not math.isfinite(right) or abs(right) > MAX_EXPONENT:
                raise UnitError(f"{what} {_shown(text)}: exponent {_number(right)} is larger than {MAX_EXPONENT}")
            if left is None:
                if right == 0:
                    raise UnitError(f"{what} {_shown(text)}: exponent 0 leaves no unit "
                                    "(an empty unit is dimensionless)")
                return None
            try:
                power = left ** right if left or right >= 0 else math.inf
            except OverflowError:
                raise UnitError(f"{what} {_shown(text)}: {_number(left)} ** {_number(right)} is too large") from None
            if isinstance(power, complex):
                raise UnitError(f"{what} {_shown(text)}: ({_number(left)}) ** {_number(right)} is not a real number")
            return float(power)
        if left is None or right is None:
            return None
        try:
            return _ARITHMETIC[op](left, right) if op in _ARITHMETIC else None
        except ZeroDivisionError:
            raise UnitError(f"{what} {_shown(text)}: division by zero") from None
    if node.operator is not None:  # unary + or -
        value = _measure(node.left, text, what)
        return None if value is None else (-value if node.operator.string == "-" else value)
    token = node.left
    if token.type == pint_eval.tokenlib.NUMBER:
        try:
            return float(token.string)
        except ValueError:
            return None
    return None


_lock = threading.Lock()
_BASELINE = {name: len(getattr(registry._cache, name)) for name in ("parse_unit", "root_units", "dimensionality",
                                                                    "conversion_factor")}


def _trim_pint_caches() -> None:
    """Drop what pint cached beyond its own definitions once a cache holds more than CACHE_SIZE of it.

    pint keeps every unit text and every combination of units it ever met; each
    of its lookups falls back to computing on a miss, so dropping entries costs
    only time.  Called with ``_lock`` held.
    """
    cache = registry._cache
    for name, baseline in _BASELINE.items():
        entries = getattr(cache, name)
        if len(entries) > baseline + CACHE_SIZE:
            for key in list(entries)[baseline:]:
                entries.pop(key, None)


@functools.lru_cache(maxsize=CACHE_SIZE)
def parse_unit(unit: str) -> pint.Unit:
    """The pint unit of ``unit`` ("" is dimensionless); UnitError if it does not parse or is too large."""
    if not unit.strip():
        return registry.dimensionless
    check_text(unit)
    with _lock:
        try:
            return registry.Unit(unit)
        except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError, AttributeError,
                TypeError, ValueError, AssertionError) as exc:
            raise UnitError(f"unknown unit {unit!r}") from exc
        except Exception as exc:  # noqa: BLE001 - pint's own failures on odd text ("m**0": KeyError)
            raise UnitError(f"unit {_shown(unit)} cannot be read") from exc
        finally:
            _trim_pint_caches()


def check_unit(unit: str) -> None:
    """Raise UnitError unless ``unit`` parses."""
    parse_unit(unit)


def dimensionality(unit: str) -> str:
    """A readable dimensionality, e.g. "[length]" or "dimensionless"."""
    dims = parse_unit(unit).dimensionality
    return str(dims) if dims else "dimensionless"


@functools.lru_cache(maxsize=CACHE_SIZE)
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
    with _lock:
        try:
            q0 = registry.Quantity(0.0, src).to(dst).magnitude
            q1 = registry.Quantity(1.0, src).to(dst).magnitude
        finally:
            _trim_pint_caches()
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
    check_text(text, "quantity")
    with _lock:
        try:
            q = registry.Quantity(text)
        except Exception as exc:  # pint raises a zoo of types for malformed text
            raise UnitError(f"cannot read {text!r} as a quantity") from exc
        finally:
            _trim_pint_caches()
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
