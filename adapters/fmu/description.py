"""What an FMU's ``modelDescription.xml`` says, as Loom parameters.

:func:`variables` maps each scalar variable that a caller can set or read to a
:class:`Variable`: its Loom name, type, causality, unit (a pint unit text),
bounds, default and choices.  :func:`pint_unit` maps one FMI unit to pint.
The mapping tables are in docs/interop.md ("FMU").

FMI defines a unit by its name and, optionally, a ``BaseUnit``: the exponents
of kg, m, s, A, K, mol, cd and rad and an affine map to them
(``value_SI = factor * value + offset``).  A unit is mapped to pint by its
name -- as pint reads it, else read as Modelica writes units (``N.m``,
``kg/m3``, ``s-1``) -- checked against its ``BaseUnit`` when it has one; a name
pint cannot read, whose ``BaseUnit`` is plain SI (factor 1, offset 0), becomes
that SI product (``kg*m**2/s**2``).  Anything else has no pint equivalent and is
an error naming the variable.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from typing import Any

from loom._exceptions import DeclarationError
from loom.types import ValueType
from loom.units import UnitError, check_unit, conversion

#: FMI variable types (2.0 and 3.0) → Loom types.  Binary, Clock and arrays are not exposed.
TYPES: dict[str, ValueType] = {
    "Real": ValueType.REAL, "Float64": ValueType.REAL, "Float32": ValueType.REAL,
    "Integer": ValueType.INTEGER, "Int8": ValueType.INTEGER, "UInt8": ValueType.INTEGER,
    "Int16": ValueType.INTEGER, "UInt16": ValueType.INTEGER, "Int32": ValueType.INTEGER,
    "UInt32": ValueType.INTEGER, "Int64": ValueType.INTEGER, "UInt64": ValueType.INTEGER,
    "Boolean": ValueType.BOOLEAN, "String": ValueType.TEXT, "Enumeration": ValueType.CHOICE,
}
#: The SI base units of FMI's BaseUnit, in its order, as pint writes them.
BASE_UNITS = (("kg", "kg"), ("m", "m"), ("s", "s"), ("A", "A"), ("K", "K"), ("mol", "mol"), ("cd", "cd"),
              ("rad", "rad"))
#: Relative tolerance when a unit's name, read by pint, is compared with its BaseUnit.
UNIT_RTOL = 1e-9
_MODELICA_FACTOR = re.compile(r"^([A-Za-z_%]+)(-?\d+)?$")


@dataclasses.dataclass(frozen=True)
class Variable:
    """One FMU variable as a Loom parameter."""

    #: The Loom parameter name (the FMU's name, with every character that is not a letter, digit or _ as _).
    name: str
    #: The FMU's own name, for start values and messages.
    fmi_name: str
    value_reference: int
    #: The FMI type ("Real", "Float64", "Enumeration", ...).
    fmi_type: str
    type: ValueType
    #: "input" (FMI parameter or input) or "output" (FMI output or calculatedParameter).
    causality: str
    fmi_causality: str
    unit: str = ""
    minimum: float | None = None
    maximum: float | None = None
    #: The start value in Loom's terms (an enumeration's item name), or None.
    default: Any = None
    #: An enumeration's item names, and the FMI value of each.
    choices: tuple[str, ...] = ()
    items: Mapping[str, int] = dataclasses.field(default_factory=dict)
    description: str = ""

    @property
    def is_input(self) -> bool:
        return self.causality == "input"

    def to_fmi(self, value: Any) -> Any:
        """A Loom value of this variable as the FMU takes it (an enumeration's item name → its integer)."""
        if self.type is ValueType.CHOICE:
            return self.items[value]
        return value

    def from_fmi(self, value: Any) -> Any:
        """A value read from the FMU as Loom's (an enumeration's integer → its item name)."""
        if self.type is ValueType.CHOICE:
            for name, number in self.items.items():
                if number == value:
                    return name
            return value  # not an item: the solver's check of the reply names it
        if self.type is ValueType.REAL:
            return float(value)
        if self.type is ValueType.INTEGER:
            return int(value)
        if self.type is ValueType.BOOLEAN:
            return bool(value)
        if isinstance(value, bytes):
            return value.decode("utf-8", "replace")
        return str(value)


def loom_name(fmi_name: str) -> str:
    """``body.mass`` → ``body_mass``, ``der(x)`` → ``der_x_``: a Loom parameter name (an identifier)."""
    name = re.sub(r"\W", "_", fmi_name, flags=re.ASCII)
    return f"_{name}" if not name or name[0].isdigit() else name


def _float(text: Any) -> float | None:
    if text is None or text == "":
        return None
    value = float(text)
    return value if math.isfinite(value) else None


def _si_product(base: Any) -> str:
    """The SI product of a BaseUnit's exponents: ``kg*m**2/s**2``; "" for none."""
    num, den = [], []
    for attr, symbol in BASE_UNITS:
        exponent = int(getattr(base, attr) or 0)
        if exponent > 0:
            num.append(symbol if exponent == 1 else f"{symbol}**{exponent}")
        elif exponent < 0:
            den.append(symbol if exponent == -1 else f"{symbol}**{-exponent}")
    text = "*".join(num) or ("1" if den else "")
    return text + "".join(f"/{d}" for d in den)


def _base_words(base: Any) -> str:
    exps = ", ".join(f"{attr}={int(getattr(base, attr))}" for attr, _ in BASE_UNITS if getattr(base, attr))
    return f"BaseUnit({exps or 'dimensionless'}, factor={float(base.factor):g}, offset={float(base.offset):g})"


def _modelica(name: str) -> str | None:
    """A Modelica unit text (``N.m``, ``kg/m3``, ``s-1``, ``1/s``) as pint's, or None if it is not one."""
    parts = name.split("/")
    out = []
    for k, part in enumerate(parts):
        factors = []
        for factor in part.split("."):
            if factor == "1" and len(parts) > 1 and k == 0:
                factors.append("1")
                continue
            match = _MODELICA_FACTOR.match(factor)
            if not match:
                return None
            symbol, exponent = match.groups()
            factors.append(symbol if exponent in (None, "1") else f"{symbol}**{exponent}")
        out.append("*".join(factors) if len(factors) == 1 else f"({'*'.join(factors)})")
    return "/".join(out)


def _reads(text: str) -> bool:
    try:
        check_unit(text)
        return True
    except UnitError:
        return False


def pint_unit(name: str | None, base: Any | None, *, who: str) -> str:
    """The pint unit text of the FMI unit ``name`` with BaseUnit ``base`` (None if it has none).

    DeclarationError naming ``who`` (the variable) if it has no pint equivalent.
    """
    if not name or name == "1":
        return ""
    candidates = [c for c in (name, _modelica(name)) if c and _reads(c)]
    if base is None:
        if candidates:
            return candidates[0]
        raise DeclarationError(f"{who}: unit {name!r} has no pint equivalent (pint cannot read it, and the FMU "
                               "gives it no BaseUnit)")
    si = _si_product(base) or ""
    factor, offset = float(base.factor), float(base.offset)
    for candidate in candidates:
        try:
            conv = conversion(candidate, si)  # value_SI = value * scale + offset
        except UnitError:
            continue
        if math.isclose(conv.scale, factor, rel_tol=UNIT_RTOL) and \
                math.isclose(conv.offset, offset, rel_tol=UNIT_RTOL, abs_tol=UNIT_RTOL * max(1.0, abs(offset))):
            return candidate
    if factor == 1.0 and offset == 0.0:
        return si
    if candidates:
        raise DeclarationError(f"{who}: unit {name!r} is defined as {_base_words(base)}, which is not what pint "
                               f"reads {candidates[0]!r} as; it has no pint equivalent")
    raise DeclarationError(f"{who}: unit {name!r} ({_base_words(base)}) has no pint equivalent: pint cannot "
                           "read its name, and it is not a product of SI base units")


def variables(model_description: Any, *, fmu: str) -> list[Variable]:
    """The variables of a model description (fmpy's) that Loom exposes, in their order.

    Inputs: FMI ``input`` and ``parameter`` variables (not constants); outputs: ``output`` and
    ``calculatedParameter``.  Structural parameters, locals, arrays, Binary and Clock variables are left
    out.  ``fmu`` names the FMU in messages.
    """
    units = {u.name: u for u in model_description.unitDefinitions}
    out: list[Variable] = []
    seen: dict[str, str] = {}
    for var in model_description.modelVariables:
        if var.causality in ("input", "parameter"):
            causality = "input"
        elif var.causality in ("output", "calculatedParameter"):
            causality = "output"
        else:
            continue
        if var.variability == "constant" or var.type not in TYPES or var.dimensions or var.shape:
            continue
        who = f"{fmu}: variable {var.name}"
        name = loom_name(var.name)
        if name in seen:
            raise DeclarationError(f"{who}: its Loom name {name} is also that of variable {seen[name]}")
        seen[name] = var.name
        declared = var.declaredType
        kind = TYPES[var.type]
        unit = ""
        if kind is ValueType.REAL:
            unit_name = var.unit or (declared.unit if declared is not None else None)
            definition = units.get(unit_name) if unit_name else None
            unit = pint_unit(unit_name, definition.baseUnit if definition is not None else None, who=who)
        minimum = _float(var.min if var.min is not None else (declared.min if declared is not None else None))
        maximum = _float(var.max if var.max is not None else (declared.max if declared is not None else None))
        items: dict[str, int] = {}
        if kind is ValueType.CHOICE:
            if declared is None or not declared.items:
                raise DeclarationError(f"{who}: an enumeration without items")
            for number, item in enumerate(declared.items, start=1):
                items[item.name] = int(item.value) if item.value not in (None, "") else number
            minimum = maximum = None
        default = _start(var, kind, items, who) if causality == "input" else None
        out.append(Variable(
            name=name, fmi_name=var.name, value_reference=int(var.valueReference), fmi_type=var.type, type=kind,
            causality=causality, fmi_causality=var.causality, unit=unit, minimum=minimum, maximum=maximum,
            default=default, choices=tuple(items), items=items, description=var.description or "",
        ))
    return out


def _start(var: Any, kind: ValueType, items: Mapping[str, int], who: str) -> Any:
    start = var.start
    if start is None:
        return next(iter(items)) if kind is ValueType.CHOICE else None
    if kind is ValueType.REAL:
        return float(start)
    if kind is ValueType.INTEGER:
        return int(float(start))
    if kind is ValueType.BOOLEAN:
        return str(start).strip().lower() in ("true", "1")
    if kind is ValueType.CHOICE:
        number = int(start)
        for name, value in items.items():
            if value == number:
                return name
        raise DeclarationError(f"{who}: start value {start} is not one of its enumeration's items")
    return str(start)

