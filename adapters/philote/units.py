"""Units across the bridge: Loom's (pint) and Philote's (OpenMDAO's unit strings).

Philote carries a variable's unit as text in OpenMDAO's grammar (``m``, ``m/s``,
``N*m``, ``m**2``, ``degC``).  Loom's units are pint's.  The two name units
differently (pint ``inch``/``in``, OpenMDAO ``inch``; pint ``lb``, OpenMDAO
``lbm``), so each unit is mapped by name through :data:`TABLE`, one entry per unit,
and composed with the powers of the unit: ``kg * m / s ** 2`` becomes
``kg*m/s**2``.  A unit with no entry — a currency, a unit OpenMDAO does not know —
is a :class:`UnitMappingError` naming it.  An offset unit (``degC``, ``degF``) maps
only on its own: in a product pint reads it as a difference (``delta_degree_Celsius``),
which has no entry.  Every entry is checked against OpenMDAO's own conversion factors by
tests/interop/test_philote_interop.py (in OpenMDAO's venv).
"""

from __future__ import annotations

import re

from loom._exceptions import LoomError
from loom.units import UnitError, check_unit, parse_unit

#: pint's canonical unit name -> OpenMDAO's unit name.  docs/interop.md shows this table.
TABLE: dict[str, str] = {
    # length
    "meter": "m", "millimeter": "mm", "centimeter": "cm", "kilometer": "km", "micrometer": "um",
    "nanometer": "nm", "inch": "inch", "foot": "ft", "mile": "mi", "nautical_mile": "nmi",
    # mass
    "kilogram": "kg", "gram": "g", "milligram": "mg", "pound": "lbm", "slug": "slug", "metric_ton": "t",
    # time
    "second": "s", "millisecond": "ms", "microsecond": "us", "minute": "min", "hour": "h", "day": "d",
    # force
    "newton": "N", "kilonewton": "kN", "meganewton": "MN", "force_pound": "lbf",
    # pressure and stress
    "pascal": "Pa", "kilopascal": "kPa", "megapascal": "MPa", "gigapascal": "GPa", "bar": "bar",
    "pound_force_per_square_inch": "psi", "standard_atmosphere": "atm",
    # energy and power
    "joule": "J", "kilojoule": "kJ", "megajoule": "MJ", "watt": "W", "kilowatt": "kW", "megawatt": "MW",
    "horsepower": "hp", "watt_hour": "W*h", "kilowatt_hour": "kW*h",
    # temperature (offset units only on their own)
    "kelvin": "degK", "degree_Celsius": "degC", "degree_Fahrenheit": "degF", "degree_Rankine": "degR",
    # angle, frequency
    "radian": "rad", "degree": "deg", "hertz": "Hz", "revolutions_per_minute": "rpm",
    # electricity, amount, volume
    "ampere": "A", "volt": "V", "ohm": "ohm", "coulomb": "C", "farad": "F", "henry": "H", "tesla": "T",
    "mole": "mol", "liter": "L",
}
#: OpenMDAO's unit name -> pint's, for units coming from a Philote discipline (with OpenMDAO's ``K`` too).
REVERSE: dict[str, str] = {om: pint for pint, om in TABLE.items() if re.fullmatch(r"\w+", om)} | {"K": "kelvin"}
_NAME = re.compile(r"[A-Za-z_]\w*")
#: OpenMDAO's grammar, as far as the bridge reads it: names, numbers, * / ** and parentheses.
_OPENMDAO = re.compile(r"^[\w\s*/().+-]*$")
MAX_UNIT_LENGTH = 256


class UnitMappingError(LoomError):
    """A unit that has no equivalent on the other side of the bridge."""

    reason = "UNIT_INVALID"


def to_openmdao(unit: str) -> str | None:
    """OpenMDAO's text for the pint unit ``unit``; None for a dimensionless one; UnitMappingError if none exists."""
    if not unit.strip():
        return None
    try:
        parsed = parse_unit(unit)
    except UnitError as exc:
        raise UnitMappingError(exc.message) from None
    factors = list(parsed._units.items())  # noqa: SLF001  (pint's UnitsContainer: name -> exponent)
    if not factors:
        return None
    missing = [name for name, _ in factors if name not in TABLE]
    if missing:
        raise UnitMappingError(f"unit {unit!r}: {', '.join(missing)} has no OpenMDAO equivalent "
                               f"(the units that map are listed in docs/interop.md)")

    def power(name: str, exponent: float) -> str:
        text = TABLE[name]
        text = f"({text})" if "*" in text and exponent != 1 else text
        if exponent == 1:
            return text
        e = int(exponent) if float(exponent).is_integer() else exponent
        return f"{text}**{e}"

    up = [power(n, e) for n, e in factors if e > 0]
    down = [power(n, -e) for n, e in factors if e < 0]
    text = "*".join(up) or "1"
    if down:
        text += "/" + (down[0] if len(down) == 1 else "(" + "*".join(down) + ")")
    return text


def from_openmdao(unit: str) -> str:
    """pint's text for OpenMDAO's unit ``unit`` ("" for none); UnitMappingError if it has no equivalent."""
    text = unit.strip()
    if not text or text.lower() == "none" or text == "1":
        return ""
    if len(text) > MAX_UNIT_LENGTH or not _OPENMDAO.match(text):
        raise UnitMappingError(f"unit {unit[:40]!r} is not an OpenMDAO unit")
    unknown = sorted({name for name in _NAME.findall(text) if name not in REVERSE})
    if unknown:
        raise UnitMappingError(f"unit {unit!r}: {', '.join(unknown)} has no Loom equivalent "
                               f"(the units that map are listed in docs/interop.md)")
    pint_text = _NAME.sub(lambda m: REVERSE[m.group(0)], text)
    try:
        check_unit(pint_text)
    except UnitError as exc:
        raise UnitMappingError(f"unit {unit!r}: {exc.message}") from None
    return pint_text
