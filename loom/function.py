"""Function models: a plain Python function with declared inputs and outputs.

In the spirit of OpenMDAO's ``func_api``: a small chainable builder checks every
declaration against what the function really takes (``inspect.signature``) and
builds an ordinary :class:`loom.Model` subclass::

    from loom import func_model

    def pane(width, height, thickness=4.0):
        area = width * height
        return area, area * thickness * 2.5

    Pane = (func_model(pane, name="Pane", description="A flat glass pane.")
            .input("width", unit="m", default=0.8, minimum=0.1)
            .input("height", unit="m", default=0.5)
            .input("thickness", unit="mm", minimum=2, maximum=12)   # default 4.0, from the signature
            .output("area", unit="m**2", depends_on=["width", "height"])
            .output("mass", unit="kg")
            .build())

``Pane()`` is a normal model.  Assign the built class to a module-level name, as
above: its ``__module__`` is the module that called :meth:`FunctionModelBuilder.build`
and its ``__qualname__`` is the class name, so a project file can host it by path
(``run: mypackage.glass:Pane``), exactly like a hand-written model.

Declarations
    Every input must be an argument of the function; a declared input without a
    ``default`` takes the argument's default from the signature.  An argument
    that is not declared must have a default: it stays a constant of the
    function, which a project may set through the model's options
    (``Pane(density=2600)`` passes ``density=2600`` on every call).  ``*args`` and
    ``**kwargs`` are refused: every input is passed by name.  An input's type is
    REAL unless ``type=`` says otherwise or its default tells (a ``bool``, a
    ``str``, an array or a :class:`loom.Blob`; ``choices`` make it a CHOICE).
    Every mistake is a :class:`loom.DeclarationError` whose message starts with
    the function's name.

Results
    With one output the function returns its value (a tuple is the value too,
    e.g. an array); with several, a tuple in declared order.  Either way it may
    return a dict by output name instead.  A result of the wrong shape is a bug in
    the model: :class:`loom.ModelError` (not :class:`loom.AnalysisError`, which
    the function raises itself when it cannot compute and which passes through
    untouched).  Values are returned as the function gives them; the model host
    normalises and checks them against the declared outputs.
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._exceptions import DeclarationError, ModelError
from .model import Model
from .types import Blob, ValueType

_KINDS_REFUSED = {
    inspect.Parameter.VAR_POSITIONAL: "*",
    inspect.Parameter.VAR_KEYWORD: "**",
}


@dataclass(frozen=True)
class _Input:
    name: str
    type: ValueType | None
    unit: str
    default: Any
    minimum: float | None
    maximum: float | None
    choices: tuple[str, ...]
    shape: tuple[int, ...]
    description: str
    media_type: str


@dataclass(frozen=True)
class _Output:
    name: str
    type: ValueType
    unit: str
    depends_on: tuple[str, ...] | None
    minimum: float | None
    maximum: float | None
    choices: tuple[str, ...]
    shape: tuple[int, ...]
    description: str
    media_type: str


def func_model(func: Callable[..., Any], *, name: str = "", description: str = "",
               version: str = "1") -> FunctionModelBuilder:
    """Start declaring a model around ``func``; finish with :meth:`FunctionModelBuilder.build`.

    ``name`` is the model's (and the built class's) name, by default the
    function's; ``description`` defaults to the first paragraph of its docstring.
    """
    return FunctionModelBuilder(func, name=name, description=description, version=version)


class FunctionModelBuilder:
    """Declares the inputs and outputs of a function model, one chained call each."""

    def __init__(self, func: Callable[..., Any], *, name: str = "", description: str = "",
                 version: str = "1") -> None:
        if not callable(func):
            raise DeclarationError(f"func_model: {func!r} is not a function")
        self._who = getattr(func, "__name__", type(func).__name__)
        try:
            self._signature = inspect.signature(func)
        except (TypeError, ValueError) as exc:
            raise DeclarationError(f"{self._who}: its signature cannot be read: {exc}") from exc
        for param in self._signature.parameters.values():
            if param.kind in _KINDS_REFUSED:
                raise DeclarationError(
                    f"{self._who}: {self._who}() takes {_KINDS_REFUSED[param.kind]}{param.name}; "
                    f"a function model passes every input by name, so declare each as an argument")
        self._func = func
        self._name = name
        self._description = description
        self._version = str(version)
        self._inputs: dict[str, _Input] = {}
        self._outputs: dict[str, _Output] = {}

    def input(
        self,
        name: str,
        *,
        type: ValueType | None = None,
        unit: str = "",
        default: Any = None,
        minimum: float | None = None,
        maximum: float | None = None,
        choices: Sequence[str] = (),
        shape: Sequence[int] = (),
        description: str = "",
        media_type: str = "",
    ) -> FunctionModelBuilder:
        """Declare the function's argument ``name`` as an input; arguments as :meth:`loom.Model.add_input`.

        ``default`` falls back to the argument's default in the signature;
        ``type`` to what that default tells (see the module docstring).
        """
        who = self._who
        if name in self._inputs:
            raise DeclarationError(f"{who}: declares input '{name}' twice")
        if name in self._outputs:
            raise DeclarationError(f"{who}: declares input '{name}', but '{name}' is already an output")
        if name not in self._signature.parameters:
            raise DeclarationError(f"{who}: declares input '{name}', but {who}() takes no argument '{name}'")
        if default is None:
            default = _signature_default(self._signature.parameters[name])
        if type is None:
            type = _infer_type(default, choices)
        self._inputs[name] = _Input(name, type, unit, default, minimum, maximum, tuple(choices),
                                    tuple(shape), description, media_type)
        return self

    def output(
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
    ) -> FunctionModelBuilder:
        """Declare the next value the function returns; arguments as :meth:`loom.Model.add_output`.

        Outputs are declared in the order the function returns them in a tuple.
        """
        who = self._who
        if name in self._outputs:
            raise DeclarationError(f"{who}: declares output '{name}' twice")
        if name in self._inputs:
            raise DeclarationError(f"{who}: declares output '{name}', but '{name}' is already an input")
        if isinstance(depends_on, str):
            raise DeclarationError(
                f"{who}: output '{name}' depends_on must be a list of input names, not the string {depends_on!r}")
        self._outputs[name] = _Output(name, type, unit, None if depends_on is None else tuple(depends_on),
                                      minimum, maximum, tuple(choices), tuple(shape), description, media_type)
        return self

    def build(self, *, module: str | None = None) -> type[Model]:
        """The model class; every declaration is checked here, including the model's own checks.

        ``module`` is the class's ``__module__``, by default the caller's: assign the
        result to a module-level name of that module so it can be hosted by path.
        """
        who = self._who
        if not self._outputs:
            raise DeclarationError(f"{who}: declares no outputs; declare each value {who}() returns with .output()")
        for param in self._signature.parameters.values():
            if param.name not in self._inputs and param.default is inspect.Parameter.empty:
                raise DeclarationError(
                    f"{who}: {who}() takes argument '{param.name}' without a default, "
                    f"but declares no input '{param.name}'")
        for out in self._outputs.values():
            unknown = [d for d in out.depends_on or () if d not in self._inputs]
            if unknown:
                listed = ", ".join(f"'{d}'" for d in unknown)
                which = "which is not a declared input" if len(unknown) == 1 else "which are not declared inputs"
                raise DeclarationError(f"{who}: output '{out.name}' depends on {listed}, {which}")
        if module is None:
            module = sys._getframe(1).f_globals.get("__name__", self._func.__module__)
        cls = _make_class(self._func, who, self._signature, tuple(self._inputs.values()),
                          tuple(self._outputs.values()), name=self._name, description=self._description,
                          version=self._version, module=module)
        cls()  # the Model's own checks: units, bounds, defaults, choices
        return cls


def _signature_default(param: inspect.Parameter) -> Any:
    return None if param.default is inspect.Parameter.empty else param.default


def _infer_type(default: Any, choices: Sequence[str]) -> ValueType:
    if choices:
        return ValueType.CHOICE
    if isinstance(default, (bool, np.bool_)):
        return ValueType.BOOLEAN
    if isinstance(default, str):
        return ValueType.TEXT
    if isinstance(default, (Blob, bytes, bytearray)):
        return ValueType.BLOB
    if isinstance(default, (np.ndarray, list, tuple)):
        return ValueType.ARRAY
    return ValueType.REAL


def _make_class(func: Callable[..., Any], who: str, signature: inspect.Signature, inputs: tuple[_Input, ...],
                outputs: tuple[_Output, ...], *, name: str, description: str, version: str,
                module: str) -> type[Model]:
    model_name = name or who
    class_name = model_name if model_name.isidentifier() else "FunctionModel"
    declared = {i.name for i in inputs}
    output_names = tuple(o.name for o in outputs)
    # Positional-only arguments go by position, up to the last one that is declared.
    positional = [p for p in signature.parameters.values() if p.kind is inspect.Parameter.POSITIONAL_ONLY]
    while positional and positional[-1].name not in declared:
        positional.pop()
    by_position = tuple(p.name for p in positional)
    by_keyword = tuple(i.name for i in inputs if i.name not in by_position)
    constants = {p.name for p in signature.parameters.values()
                 if p.name not in declared and p.kind is not inspect.Parameter.POSITIONAL_ONLY}

    def __init__(self: Model, **options: Any) -> None:
        for option in options:
            if option in declared:
                raise DeclarationError(f"{who}: option '{option}' is an input; set it through the project instead")
            if option not in constants:
                raise DeclarationError(f"{who}: option '{option}' is not an argument of {who}()")
        Model.__init__(self, **options)

    def setup(self: Model) -> None:
        for i in inputs:
            self.add_input(i.name, type=i.type or ValueType.REAL, unit=i.unit, default=i.default,
                           minimum=i.minimum, maximum=i.maximum, choices=i.choices, shape=i.shape,
                           description=i.description, media_type=i.media_type)
        for o in outputs:
            self.add_output(o.name, type=o.type, unit=o.unit, depends_on=o.depends_on, minimum=o.minimum,
                            maximum=o.maximum, choices=o.choices, shape=o.shape, description=o.description,
                            media_type=o.media_type)

    def evaluate(self: Model, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """Call the function with every input (a missing one takes its default) and name its results."""
        def value(arg: str) -> Any:
            if arg in inputs:
                return inputs[arg]
            if arg in declared:
                return self.interface[arg].default
            return signature.parameters[arg].default

        args = [value(a) for a in by_position]
        kwargs = {a: value(a) for a in by_keyword}
        kwargs.update(self.options)
        result = func(*args, **kwargs)
        return _name_results(model_name, who, output_names, result)

    doc = inspect.getdoc(func) or ""
    namespace = {
        "__module__": module,
        "__qualname__": class_name,
        "__doc__": doc or f"The function model of {who}().",
        "__init__": __init__,
        "name": model_name,
        "version": version,
        "description": description or doc.split("\n\n")[0].strip(),
        "function": staticmethod(func),
        "setup": setup,
        "evaluate": evaluate,
    }
    return type(class_name, (Model,), namespace)


def _name_results(model: str, who: str, names: tuple[str, ...], result: Any) -> dict[str, Any]:
    """The function's result as {output: value}; ModelError when its shape does not fit the outputs."""
    listed = ", ".join(names)
    if isinstance(result, Mapping):
        missing = [n for n in names if n not in result]
        extra = [k for k in result if k not in names]
        if missing or extra:
            parts = []
            if missing:
                parts.append("without " + ", ".join(f"'{n}'" for n in missing))
            if extra:
                parts.append("with unknown " + ", ".join(repr(k) for k in extra))
            raise ModelError(model, f"{model}: {who}() returned a dict {' and '.join(parts)}; "
                                    f"the model declares outputs {listed}")
        return {n: result[n] for n in names}
    if len(names) == 1:
        return {names[0]: result}
    if not isinstance(result, tuple):
        raise ModelError(model, f"{model}: {who}() returned {_a(result)}, but the model declares {len(names)} "
                                f"outputs ({listed}); return a tuple in that order or a dict by name")
    if len(result) != len(names):
        raise ModelError(model, f"{model}: {who}() returned {len(result)} values, but the model declares "
                                f"{len(names)} outputs ({listed})")
    return dict(zip(names, result))


def _a(value: Any) -> str:
    kind = type(value).__name__
    if value is None:
        return "None"
    return f"an {kind}" if kind[:1].lower() in "aeiou" else f"a {kind}"
