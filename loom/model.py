"""The Model: a stateless function from typed inputs to typed outputs.

A model declares its parameters in :meth:`Model.setup` and computes in
:meth:`Model.evaluate`, the way an OpenMDAO component does::

    class Pane(Model):
        description = "A flat glass pane."

        def setup(self):
            self.add_input("width", unit="m", default=0.8, minimum=0.1)
            self.add_input("thickness", unit="mm", default=4.0, minimum=2, maximum=12)
            self.add_output("mass", unit="kg", depends_on=["width", "thickness"])

        def evaluate(self, inputs):
            return {"mass": 2500 * inputs["width"] * inputs["thickness"] / 1000}

Values are plain Python in the parameter's own unit: ``float``, ``int``,
``bool``, ``str`` (text and choices), a ``numpy.ndarray`` (arrays) or a
:class:`Blob`.  A model knows nothing of gRPC; ``services.model_host`` serves it.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from ._exceptions import DeclarationError
from .types import Causality, Interface, ParameterSpec, ValueType
from .units import UnitError, check_unit
from .values import check_value, normalize


_DEFAULTS: dict[ValueType, Any] = {
    ValueType.REAL: 0.0,
    ValueType.INTEGER: 0,
    ValueType.BOOLEAN: False,
    ValueType.TEXT: "",
}


class Model(abc.ABC):
    """Base of every model.  Subclass it, declare in ``setup``, compute in ``evaluate``.

    Options given to the constructor (from the project file's ``options:``) are in
    ``self.options`` before ``setup`` runs.
    """

    #: Shown in the interface; defaults to the class name.
    name: str = ""
    version: str = "1"
    description: str = ""

    def __init__(self, **options: Any) -> None:
        self.options: dict[str, Any] = dict(options)
        self._specs: dict[str, ParameterSpec] = {}
        self._deps: dict[str, tuple[str, ...]] = {}
        self.setup()
        self._check_declarations()
        self._interface = Interface(
            name=self.name or type(self).__name__,
            version=str(self.version),
            parameters=tuple(self._specs.values()),
            dependencies=dict(self._deps),
            description=self.description or (type(self).__doc__ or "").strip().split("\n\n")[0],
        )

    # -- declaration -------------------------------------------------------------
    def setup(self) -> None:
        """Declare parameters with :meth:`add_input` and :meth:`add_output`."""

    def add_input(
        self,
        name: str,
        *,
        type: ValueType = ValueType.REAL,
        unit: str = "",
        default: Any = None,
        minimum: float | None = None,
        maximum: float | None = None,
        choices: Sequence[str] = (),
        shape: Sequence[int] = (),
        description: str = "",
        media_type: str = "",
    ) -> None:
        """Declare an input.  ``default`` is required except for types with a natural zero."""
        if default is None:
            if type is ValueType.CHOICE and choices:
                default = choices[0]
            elif type in _DEFAULTS:
                default = _DEFAULTS[type]
            else:
                raise DeclarationError(f"{self._who}.{name}: an input of type {type.name} needs a default")
        self._declare(name, type, Causality.INPUT, unit, default, minimum, maximum, choices, shape, description,
                      media_type)

    def add_output(
        self,
        name: str,
        *,
        type: ValueType = ValueType.REAL,
        unit: str = "",
        depends_on: Sequence[str] | None = None,
        minimum: float | None = None,
        maximum: float | None = None,
        choices: Sequence[str] = (),
        shape: Sequence[int] = (),
        description: str = "",
        media_type: str = "",
    ) -> None:
        """Declare an output; ``depends_on`` names the inputs it depends on (default: all)."""
        self._declare(name, type, Causality.OUTPUT, unit, None, minimum, maximum, choices, shape, description,
                      media_type)
        if depends_on is not None:
            self._deps[name] = tuple(depends_on)

    def _declare(self, name, type, causality, unit, default, minimum, maximum, choices, shape, description,
                 media_type) -> None:
        who = f"{self._who}.{name}"
        if not name.isidentifier():
            raise DeclarationError(f"{who}: a parameter name must be an identifier")
        if name in self._specs:
            raise DeclarationError(f"{who}: declared twice")
        if not isinstance(type, ValueType):
            raise DeclarationError(f"{who}: type must be a loom.ValueType, not {type!r}")
        try:
            check_unit(unit)
        except UnitError as exc:
            raise DeclarationError(f"{who}: {exc.message}") from exc
        if type is ValueType.CHOICE and not choices:
            raise DeclarationError(f"{who}: a CHOICE parameter needs choices")
        if minimum is not None and maximum is not None and minimum > maximum:
            raise DeclarationError(f"{who}: minimum {minimum} is above maximum {maximum}")
        spec = ParameterSpec(
            name=name, type=type, causality=causality, unit=unit,
            minimum=None if minimum is None else float(minimum),
            maximum=None if maximum is None else float(maximum),
            choices=tuple(choices), shape=tuple(int(s) for s in shape),
            default=None, description=description, media_type=media_type,
        )
        if default is not None:
            try:
                default = normalize(spec, default)
            except (TypeError, ValueError) as exc:
                raise DeclarationError(f"{who}: default {default!r} is not a {type.name}: {exc}") from exc
            problems = check_value(spec, default, path=who)
            if problems:
                raise DeclarationError(f"default is invalid: {'; '.join(problems)}")
            spec = dataclasses.replace(spec, default=default)
        self._specs[name] = spec

    def _check_declarations(self) -> None:
        inputs = {n for n, s in self._specs.items() if s.is_input}
        for out, deps in self._deps.items():
            unknown = [d for d in deps if d not in inputs]
            if unknown:
                raise DeclarationError(
                    f"{self._who}.{out}: depends_on names {', '.join(unknown)}, which "
                    f"{'is not an input' if len(unknown) == 1 else 'are not inputs'}"
                )

    @property
    def _who(self) -> str:
        return self.name or type(self).__name__

    # -- use ---------------------------------------------------------------------
    @property
    def interface(self) -> Interface:
        return self._interface

    def evaluate_outputs(self, inputs: Mapping[str, Any], outputs: Collection[str]) -> dict[str, Any]:
        """Compute at least ``outputs`` (names of outputs); the rest may be left out.

        The default computes everything with :meth:`evaluate`.  Override it when some
        outputs are dear (a CAD export, a mesh) and can be skipped when nobody asks.
        """
        return self.evaluate(inputs)

    @abc.abstractmethod
    def evaluate(self, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """Compute outputs from every input (each in its unit).  Must not keep state.

        Raise :class:`loom.AnalysisError` when the inputs are valid but the model cannot
        compute for them; say which inputs caused it.
        """
